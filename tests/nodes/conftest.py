"""Node tests: each test gets its own rclpy Context and executor; no launch, no processes."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.node import Node  # noqa: E402

from furuta_ros.main import make_executor  # noqa: E402


class Harness:
    """A private context, an executor ('single' or 'events', furuta_ros.main.make_executor),
    and a test node that publishes and collects."""

    def __init__(self, executor: str = 'single') -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = make_executor(executor, self.context)
        self.node = Node('test_harness', context=self.context)
        self.executor.add_node(self.node)
        self.nodes: list[Node] = [self.node]

    def add(self, factory: Callable[..., Node], **kwargs: Any) -> Any:
        node = factory(context=self.context, **kwargs)
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def spin_until(self, condition: Callable[[], bool], timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return condition()

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        self.executor.shutdown()
        for node in self.nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def harness() -> Iterator[Harness]:
    h = Harness()
    try:
        yield h
    finally:
        h.close()


@pytest.fixture
def events_harness() -> Iterator[Harness]:
    """A harness on the EventsExecutor, the nodes' default."""
    h = Harness('events')
    try:
        yield h
    finally:
        h.close()
