"""The recorder's close() from another thread (the launcher-death watcher's) while the main
thread is in the middle of a write: it waits for that write, and a write stuck beyond
CLOSE_WAIT_S leaves the bag unclosed rather than closed under it."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from furuta_bringup import recorder_node
from furuta_bringup.bagio import load_run
from furuta_bringup.recorder_node import RecorderNode
from furuta_ros.qos import CONTROL_QOS
from furuta_ros.stamps import ns_to_stamp

from .conftest import Harness


def sample(k: int) -> JointState:
    msg = JointState(name=['arm', 'pendulum'], position=[0.0, 0.01 * k], velocity=[0.0, 0.0])
    msg.header.stamp = ns_to_stamp(1_000_000_000 + k * 1_000_000)
    return msg


def recording(harness: Harness, bag: Path, messages: int) -> RecorderNode:
    """A recorder that has recorded ``messages`` samples of /state."""
    recorder: RecorderNode = harness.add(RecorderNode, parameter_overrides=[
        Parameter('bag_path', value=str(bag))])
    pub = harness.node.create_publisher(JointState, 'state', CONTROL_QOS)
    assert harness.spin_until(lambda: pub.get_subscription_count() > 0)
    tally = recorder.tallies['/state']
    for k in range(messages):
        pub.publish(sample(k))
        assert harness.spin_until(lambda k=k: tally.count > k)
    return recorder


def held_write(recorder: RecorderNode
               ) -> tuple[threading.Event, threading.Event, Callable[[], None]]:
    """The next bag write blocks until released: (entered, release, write it in a thread)."""
    assert recorder.writer is not None
    writer = recorder.writer
    entered, release = threading.Event(), threading.Event()
    real_write = writer.write

    def slow_write(*args: Any) -> None:
        entered.set()
        assert release.wait(10.0)
        real_write(*args)
    writer.write = slow_write  # type: ignore[method-assign]
    conn = recorder._connections['/state']
    data = bytes(serialize_message(sample(99)))

    def write() -> None:
        recorder._write(conn, data, 2_000_000_000)
    return entered, release, write


def test_close_from_another_thread_waits_for_the_write_under_way(
        harness: Harness, tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    recorder = recording(harness, bag, 3)
    entered, release, write = held_write(recorder)
    main = threading.Thread(target=write)
    main.start()
    assert entered.wait(5.0)
    closer = threading.Thread(target=recorder.close)
    closer.start()
    closer.join(0.3)
    assert closer.is_alive(), 'close() did not wait for the write under way'
    release.set()
    main.join(5.0)
    closer.join(5.0)
    assert not main.is_alive() and not closer.is_alive()
    assert recorder.writer is None and recorder.written == 4
    assert (bag / 'metadata.yaml').is_file()                       # closed, not repaired
    run = load_run(bag, require=('state',))
    assert run.topics['/state'][1] == 4


def test_a_write_stuck_past_the_wait_leaves_the_bag_open(
        harness: Harness, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capfd: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(recorder_node, 'CLOSE_WAIT_S', 0.2)
    recorder = recording(harness, tmp_path / 'bag', 2)
    entered, release, write = held_write(recorder)
    main = threading.Thread(target=write)
    main.start()
    try:
        assert entered.wait(5.0)
        recorder.close()
        assert recorder.writer is not None          # not closed under the write
        assert 'left unclosed' in capfd.readouterr().err
    finally:
        release.set()
        main.join(5.0)
    recorder.close()                                # the write ended: now it closes
    assert recorder.writer is None and recorder.written == 3
