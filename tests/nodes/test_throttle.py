"""Throttled logging decided before rclpy is called (rclpy's own throttle costs ~0.8 ms)."""

from __future__ import annotations

import math
import time

from furuta_control.theta_filter_node import ThetaFilterNode
from furuta_ros.throttle import ThrottledLogger, throttled_logger

from .conftest import Harness
from .test_nodes import Wire, joint, now_ns


class RecordingLogger:
    """Stands in for rclpy's logger: keeps what it was asked to print."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []
        self.name = 'recording'

    def warn(self, message: str) -> bool:
        self.lines.append(('warn', message))
        return True

    def error(self, message: str) -> bool:
        self.lines.append(('error', message))
        return True

    def warning(self, message: str) -> bool:
        return self.warn(message)

    def info(self, message: str) -> bool:
        self.lines.append(('info', message))
        return True


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def warn_a(log: ThrottledLogger, text: str) -> bool:
    return log.warn(text, throttle_duration_sec=1.0)


def warn_b(log: ThrottledLogger, text: str) -> bool:
    return log.warn(text, throttle_duration_sec=1.0)


def test_each_call_site_prints_at_most_once_per_period() -> None:
    inner, clock = RecordingLogger(), FakeClock()
    log = ThrottledLogger(inner, clock)
    assert [warn_a(log, f'a{i}') for i in range(5)] == [True, False, False, False, False]
    assert warn_b(log, 'b0')                       # another call site has its own period
    clock.t += 0.999
    assert not warn_a(log, 'a5') and not warn_b(log, 'b1')
    clock.t += 0.002
    assert warn_a(log, 'a6') and warn_b(log, 'b2')
    assert inner.lines == [('warn', 'a0'), ('warn', 'b0'), ('warn', 'a6'), ('warn', 'b2')]
    assert log.suppressed == 6


def test_unthrottled_calls_and_other_attributes_pass_through() -> None:
    inner = RecordingLogger()
    log = ThrottledLogger(inner, FakeClock())
    for _ in range(3):
        log.error('every time')
    log.info('once')
    log.warning('as warn')
    assert inner.lines == [('error', 'every time')] * 3 + [('info', 'once'), ('warn', 'as warn')]
    assert log.name == 'recording' and log.suppressed == 0


def test_a_flood_of_bad_states_reaches_rclpys_logger_once_a_second(harness: Harness) -> None:
    """200 non-finite states: all refused; one warning per second of the flood is printed."""
    node = harness.add(ThetaFilterNode)
    wire = Wire(harness, 'state', ('joint_states',))
    t0 = now_ns(harness)
    started = time.monotonic()
    for k in range(200):
        wire.send('joint_states', joint(t0 + k * 1_000_000, [0.0, math.nan], [0.0, 0.0]))
        assert harness.spin_until(lambda n=k + 1: node.rejected == n)
    elapsed = time.monotonic() - started
    log = throttled_logger(node)
    assert log is throttled_logger(node)           # one per node
    printed = 200 - log.suppressed
    print(f'\n200 bad states in {elapsed:.2f} s: {printed} warning(s) printed')
    assert 1 <= printed <= 1 + math.ceil(elapsed)
    assert not wire.received
