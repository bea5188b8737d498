"""Timing instrumentation that stays in the nodes: a latency histogram, a stamp-gap counter.

Adding a value is O(1) and allocation-free, so the simulator/driver can record the
latency of every sample at 1 kHz and report p50/p99/p99.9/max in /diagnostics.
Bins are 10 us wide up to 10 ms; later values land in one overflow bin (the exact max
is kept separately).
"""

from __future__ import annotations

import math
import time

from .contract import sample_steps

BIN_US = 10.0
BINS = 1000


class Histogram:
    """Counts of durations in microseconds."""

    __slots__ = ('counts', 'count', 'max_us', 'total_us')

    def __init__(self) -> None:
        self.counts = [0] * (BINS + 1)
        self.count = 0
        self.max_us = 0.0
        self.total_us = 0.0

    def add(self, us: float) -> None:
        """Record one duration (us); negative or NaN values count as 0."""
        if not us > 0.0:
            us = 0.0
        i = int(us / BIN_US)
        self.counts[i if i < BINS else BINS] += 1
        self.count += 1
        self.total_us += us
        if us > self.max_us:
            self.max_us = us

    def percentile(self, p: float) -> float:
        """The p-th percentile (0..100) in us, to the upper edge of its bin; NaN if empty."""
        if self.count == 0:
            return math.nan
        rank = math.ceil(p / 100.0 * self.count)
        seen = 0
        for i, c in enumerate(self.counts):
            seen += c
            if seen >= rank and c:
                return self.max_us if i == BINS else min((i + 1) * BIN_US, self.max_us)
        return self.max_us

    def summary(self, prefix: str) -> dict[str, float | int]:
        """{prefix_p50_us, prefix_p99_us, prefix_p999_us, prefix_max_us, prefix_count}."""
        return {f'{prefix}_p50_us': self.percentile(50.0),
                f'{prefix}_p99_us': self.percentile(99.0),
                f'{prefix}_p999_us': self.percentile(99.9),
                f'{prefix}_max_us': self.max_us, f'{prefix}_count': self.count}

    def spread(self, prefix: str) -> dict[str, float]:
        """{prefix_p1_us, prefix_p50_us, prefix_p99_us}: e.g. the jitter of a period."""
        return {f'{prefix}_p{p:g}_us': self.percentile(p) for p in (1.0, 50.0, 99.0)}

    def reset(self) -> None:
        """Forget everything."""
        self.counts = [0] * (BINS + 1)
        self.count = 0
        self.max_us = 0.0
        self.total_us = 0.0


class StampCounter:
    """Counts messages of one topic and the samples lost between them (stamp gaps)."""

    def __init__(self, period_ns: int) -> None:
        self.period_ns = period_ns
        self.received = 0
        self.dropped = 0
        self.out_of_order = 0
        self.last_ns: int | None = None
        self._window_start = time.monotonic()
        self._window_count = 0

    def add(self, stamp_ns: int) -> None:
        """Record one message with header stamp ``stamp_ns``."""
        self.received += 1
        self._window_count += 1
        if self.last_ns is not None:
            gap = sample_steps(stamp_ns - self.last_ns, self.period_ns)
            if gap > 1:
                self.dropped += gap - 1
            elif gap < 1:
                self.out_of_order += 1
        if self.last_ns is None or stamp_ns > self.last_ns:
            self.last_ns = stamp_ns

    def rate(self) -> float:
        """Messages per second (wall) since the previous call."""
        now = time.monotonic()
        rate = self._window_count / max(now - self._window_start, 1e-9)
        self._window_start, self._window_count = now, 0
        return rate
