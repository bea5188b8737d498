"""Throttled logging that costs nothing while it is throttled.

rclpy 7.1.6 (Jazzy) finds the caller of every log call at INFO and above with
``inspect`` (``getsourcefile`` and ``realpath``: file-system calls) *before* it looks at
``throttle_duration_sec``: a throttled warning that prints nothing still costs about
0.8 ms on a 2-core machine. Called per sample it takes most of a core: a flood of bad
input would wedge the node, and on the hardware path the PC watchdog's warning pushed a
late loop later still. Here the throttle is decided first, per call site (as rcutils
does), with one clock read; rclpy is called only for a message that goes out.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from types import CodeType
from typing import Any

from rclpy.node import Node

_ATTRIBUTE = '_furuta_throttled_logger'


class ThrottledLogger:
    """A node logger whose ``throttle_duration_sec`` is checked before rclpy is called.

    Every other attribute is the wrapped logger's. ``clock`` returns s (monotonic).
    """

    def __init__(self, logger: Any, clock: Callable[[], float] = time.monotonic) -> None:
        self._logger = logger
        self._clock = clock
        self._next: dict[tuple[CodeType, int], float] = {}
        #: messages the throttle held back (not passed to rclpy)
        self.suppressed = 0

    def _held(self, throttle: float | None) -> bool:
        """Whether the calling site (two frames up) printed less than ``throttle`` s ago."""
        if throttle is None:
            return False
        caller = sys._getframe(2)
        site = (caller.f_code, caller.f_lineno)
        now = self._clock()
        if now < self._next.get(site, -1.0):
            self.suppressed += 1
            return True
        self._next[site] = now + throttle
        return False

    # one rclpy call per severity, each on its own line: rclpy keeps a context per calling
    # line and refuses a second severity from the same one

    def debug(self, message: str, throttle_duration_sec: float | None = None) -> bool:
        """Log at DEBUG (at most once per ``throttle_duration_sec`` s from this call site)."""
        return not self._held(throttle_duration_sec) and bool(self._logger.debug(message))

    def info(self, message: str, throttle_duration_sec: float | None = None) -> bool:
        """Log at INFO (at most once per ``throttle_duration_sec`` s from this call site)."""
        return not self._held(throttle_duration_sec) and bool(self._logger.info(message))

    def warn(self, message: str, throttle_duration_sec: float | None = None) -> bool:
        """Log at WARN (at most once per ``throttle_duration_sec`` s from this call site)."""
        return not self._held(throttle_duration_sec) and bool(self._logger.warn(message))

    def warning(self, message: str, throttle_duration_sec: float | None = None) -> bool:
        """Log at WARN (at most once per ``throttle_duration_sec`` s from this call site)."""
        return not self._held(throttle_duration_sec) and bool(self._logger.warning(message))

    def error(self, message: str, throttle_duration_sec: float | None = None) -> bool:
        """Log at ERROR (at most once per ``throttle_duration_sec`` s from this call site)."""
        return not self._held(throttle_duration_sec) and bool(self._logger.error(message))

    def __getattr__(self, name: str) -> Any:
        return getattr(self._logger, name)


def throttled_logger(node: Node) -> ThrottledLogger:
    """The node's logger behind a cheap throttle (one per node, kept on the node)."""
    log: ThrottledLogger | None = node.__dict__.get(_ATTRIBUTE)
    if log is None:
        log = ThrottledLogger(node.get_logger())
        node.__dict__[_ATTRIBUTE] = log
    return log
