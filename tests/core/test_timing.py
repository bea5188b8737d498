"""The latency histogram the simulator and driver keep."""

from __future__ import annotations

import math

import numpy as np

from furuta_core.timing import BIN_US, Histogram


def test_percentiles_match_numpy_to_one_bin() -> None:
    rng = np.random.default_rng(0)
    values = rng.gamma(2.0, 150.0, 20000)
    h = Histogram()
    for v in values:
        h.add(float(v))
    for p in (50.0, 99.0, 99.9):
        exact = np.percentile(values, p, method='inverted_cdf')   # nearest rank
        assert 0.0 <= h.percentile(p) - exact <= BIN_US
    assert h.max_us == values.max()
    assert h.count == len(values)


def test_overflow_and_empty() -> None:
    h = Histogram()
    assert math.isnan(h.percentile(50.0))
    h.add(50_000.0)
    h.add(float('nan'))
    assert h.percentile(99.0) == 50_000.0
    assert h.summary('x')['x_count'] == 2


def test_spread_of_a_period() -> None:
    h = Histogram()
    for us in [995.0] * 98 + [500.0, 2500.0]:
        h.add(us)
    # nearest rank, to the upper edge of its 10 us bin
    assert h.spread('period') == {'period_p1_us': 510.0, 'period_p50_us': 1000.0,
                                  'period_p99_us': 1000.0}
