"""A test-only composed graph whose controller is late on purpose (test_instrumentation).

``python -m delayed_graph`` (with this folder on PYTHONPATH) takes the arguments of
``furuta_bringup.composed`` and runs the same graph, but its controller sleeps
``$FURUTA_TEST_CONTROLLER_DELAY`` seconds in every state callback, inside the time the
controller measures, before it publishes: a fault the timing instrumentation must count.
The production controller has no such knob.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from typing import Any

from furuta_bringup import composed
from furuta_control.controller_node import ControllerNode

#: The delay (s), from the environment: GraphRun passes its own environment on.
DELAY_ENV = 'FURUTA_TEST_CONTROLLER_DELAY'


class _DelayedWriter:
    """The controller's JointStateWriter, sleeping ``delay`` s before each new output."""

    def __init__(self, writer: Any, delay: float) -> None:
        self._writer = writer
        self._delay = delay

    def publish(self, *args: Any, **kwargs: Any) -> None:
        time.sleep(self._delay)
        self._writer.publish(*args, **kwargs)

    def republish(self) -> None:
        self._writer.republish()


class DelayedControllerNode(ControllerNode):
    """The controller with every new output ``$FURUTA_TEST_CONTROLLER_DELAY`` s late."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        delay = float(os.environ.get(DELAY_ENV, '0'))
        if delay:
            self._out = _DelayedWriter(self._out, delay)


def main(args: Sequence[str] | None = None) -> int:
    """furuta_bringup.composed's main() with the delayed controller."""
    composed.ControllerNode = DelayedControllerNode  # type: ignore[misc]
    return composed.main(args)


if __name__ == '__main__':
    raise SystemExit(main())
