"""The bag maths of furuta_core.analysis: drops, latency, alignment, faults, smoothness."""

from __future__ import annotations

import math

import numpy as np
import pytest

from furuta_core.analysis import (
    align_to,
    fault_entries,
    latency_stats,
    loop_drops,
    run_stats,
    stamp_gaps,
    total_variation_per_second,
)
from furuta_core.errors import InputError

P = 1_000_000  # 1 ms in ns


def test_stamp_gaps_counts_missing_duplicate_and_late_samples() -> None:
    stamps = np.array([0, 1, 2, 5, 4, 4, 6, 9], dtype=np.int64) * P + 10**9
    g = stamp_gaps(stamps, P)
    assert (g.received, g.unique, g.expected) == (8, 7, 10)
    assert g.dropped == 3          # 3, 7, 8
    assert g.duplicates == 1
    assert g.out_of_order == 1     # 4 after 5
    assert g.off_grid == 0
    assert g.first_ns == 10**9 and g.last_ns == 10**9 + 9 * P


def test_stamp_gaps_empty_and_bad_period() -> None:
    assert stamp_gaps(np.array([], dtype=np.int64), P).dropped == 0
    with pytest.raises(InputError, match='period_ns'):
        stamp_gaps(np.array([1]), 0)


def test_loop_drops_uses_the_common_span() -> None:
    full = np.arange(100, dtype=np.int64) * P
    late_start = full[10:]                       # recorder joined late: not a drop
    holes = np.delete(full, [50, 51, 70])
    assert loop_drops([full, late_start, holes], P) == 3
    assert loop_drops([full, full], P) == 0
    assert loop_drops([full, np.array([], dtype=np.int64)], P) == 0


def test_latency_percentiles_in_microseconds() -> None:
    stamp = np.arange(1000, dtype=np.int64) * P
    delay_us = np.arange(1000) % 100 + 200.0
    s = latency_stats(stamp + (delay_us * 1000).astype(np.int64), stamp)
    assert s.count == 1000
    assert s.p50_us == pytest.approx(np.percentile(delay_us, 50))
    assert s.p99_us == pytest.approx(np.percentile(delay_us, 99))
    assert s.max_us == 299.0
    empty = latency_stats(np.array([], dtype=np.int64), np.array([], dtype=np.int64))
    assert empty.count == 0 and empty.as_dict()['p99_us'] is None


def test_align_to_fills_missing_and_keeps_last_duplicate() -> None:
    ref = np.array([1, 2, 3, 4], dtype=np.int64)
    out = align_to(ref, np.array([4, 2, 2]), np.array([40.0, 20.0, 21.0]))
    assert out[0] != out[0] and out[2] != out[2]          # NaN where absent
    assert out[1] == 21.0 and out[3] == 40.0
    rows = align_to(ref, np.array([3]), np.array([[1.0, 2.0]]))
    assert rows.shape == (4, 2) and rows[2].tolist() == [1.0, 2.0]
    labels = align_to(ref, np.array([1]), np.array(['balancing']), fill='')
    assert labels.tolist() == ['balancing', '', '', '']
    with pytest.raises(InputError):
        align_to(ref, np.array([1, 2]), np.array([1.0]))


def test_fault_entries_counts_each_entry_once() -> None:
    assert fault_entries(['waiting', 'balancing', 'fault', 'fault', 'waiting', 'balancing',
                          'fault']) == 2
    assert fault_entries(['fault', 'fault']) == 1
    assert fault_entries([]) == 0


def test_total_variation_per_second_skips_nan_steps() -> None:
    t = np.arange(5) * 0.5
    assert total_variation_per_second(t, np.array([0.0, 1.0, 0.0, 1.0, 0.0])) == 2.0
    assert total_variation_per_second(t, np.array([0.0, math.nan, 0.0, 1.0, 0.0])) == 1.0
    assert math.isnan(total_variation_per_second(t[:1], np.array([0.0])))


def test_run_stats_uses_the_shared_total_variation() -> None:
    t = np.arange(5000) * 1e-3
    bal = np.ones_like(t, dtype=bool)
    f = 0.21 * np.sign(np.sin(2 * np.pi * t))
    s = run_stats(t, np.sin(t), t * 0, t * 0, f, bal, window=(0.0, 4.999))
    assert s.f_hat_total_variation_per_s == pytest.approx(
        total_variation_per_second(t, f))
