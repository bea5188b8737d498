"""Header stamps as integer nanoseconds, and drops counted as stamp gaps.
"""

from __future__ import annotations

from builtin_interfaces.msg import Time as TimeMsg


def stamp_to_ns(stamp: TimeMsg) -> int:
    """builtin_interfaces/Time -> integer ns."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> TimeMsg:
    """Integer ns -> builtin_interfaces/Time."""
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
