"""Run statistics: Table 1's columns, the limit cycle of phi, and the smoothness of F_hat.

How transients are cut: the *balancing window* starts ``settle`` seconds (default 2 s,
about three time constants of the slowest closed-loop pole pair, 1/(zeta2 omega2) =
0.29 s, plus the build-up of the friction limit cycle) after the supervisor first
reports ``balancing`` and ends at the last balancing sample before any fault. An explicit
window (``window=(start, end)`` in s from the first sample) overrides it.

sigma_* are standard deviations about the window's mean (Table 1). The paper's second
column is read as sigma_theta (its text in 5.3 names theta; the header says phi_dot).

Bag maths (no bag reading here): :func:`stamp_gaps` and :func:`loop_drops` count lost
samples from header stamps on the sampling grid, :func:`latency_stats` gives percentiles
of receive time - stamp, :func:`align_to` puts one topic's values on another's stamps,
:func:`fault_entries` counts supervisor faults, :func:`total_variation_per_second` is the
smoothness measure of F_hat.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .contract import sample_steps_array
from .errors import InputError

FloatArray = NDArray[np.float64]

DEFAULT_SETTLE = 2.0

#: Table 1 of the paper: (sigma_phi, sigma_theta, sigma_u_bar).
PAPER_TABLE1: dict[str, tuple[float, float, float]] = {
    'none': (0.26, 0.040, 0.22),
    'coulomb': (0.086, 0.020, 0.11),
    'stiction': (0.066, 0.0092, 0.065),
    'lugre': (0.048, 0.012, 0.062),
}


@dataclass(frozen=True)
class RunStats:
    """Statistics of one run over its balancing window (rad, V, s)."""

    samples: int
    window_start: float
    window_end: float
    sigma_phi: float
    sigma_theta: float
    sigma_u_bar: float
    limit_cycle_amplitude: float
    limit_cycle_period: float
    f_hat_total_variation_per_s: float

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN becomes None)."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in asdict(self).items()}


def balancing_window(t: FloatArray, balancing: NDArray[np.bool_], settle: float = DEFAULT_SETTLE
                     ) -> tuple[float, float]:
    """(start, end) in s of the balancing window; InputError when there is none."""
    idx = np.flatnonzero(balancing)
    if idx.size == 0:
        raise InputError('the run never balanced: no balancing window')
    first = int(idx[0])
    # the window ends where balancing first stops after it began (a fault or disarm)
    stops = np.flatnonzero(~balancing[first:])
    last = first + int(stops[0]) - 1 if stops.size else len(t) - 1
    start = float(t[first]) + settle
    end = float(t[last])
    if end <= start:
        raise InputError(f'the balancing window is empty: balanced from {t[first]:.3f} s to '
                         f'{end:.3f} s, less than the {settle:g} s settling time')
    return start, end


def limit_cycle(t: FloatArray, y: FloatArray, hysteresis: float | None = None
                ) -> tuple[float, float]:
    """Amplitude (half peak-to-peak, averaged per cycle) and period (s) of oscillation in y.

    Cycles are counted between upward crossings of y's mean with a hysteresis band
    (default: 20 % of y's standard deviation) so that noise does not add crossings.
    Returns (NaN, NaN) when fewer than two full cycles are in the data.
    """
    if len(y) < 3:
        return math.nan, math.nan
    centred = y - float(np.mean(y))
    band = 0.2 * float(np.std(centred)) if hysteresis is None else hysteresis
    if band <= 0.0:
        return 0.0, math.nan
    ups: list[int] = []
    armed = False
    for i, v in enumerate(centred):
        if v < -band:
            armed = True
        elif v > band and armed:
            ups.append(i)
            armed = False
    if len(ups) < 3:
        return math.nan, math.nan
    amplitudes = [0.5 * float(np.ptp(centred[a:b])) for a, b in itertools.pairwise(ups)]
    periods = np.diff(t[ups])
    return float(np.mean(amplitudes)), float(np.mean(periods))


def run_stats(t: FloatArray, phi: FloatArray, theta: FloatArray, u_bar: FloatArray,
              f_hat: FloatArray, balancing: NDArray[np.bool_], settle: float = DEFAULT_SETTLE,
              window: tuple[float, float] | None = None) -> RunStats:
    """Statistics of one run. All arrays are per sample; ``t`` in s, increasing."""
    arrays = {'phi': phi, 'theta': theta, 'u_bar': u_bar, 'f_hat': f_hat}
    for name, a in arrays.items():
        if a.shape != t.shape:
            raise InputError(f'{name} has {a.shape[0]} samples, t has {t.shape[0]}')
    start, end = window if window is not None else balancing_window(t, balancing, settle)
    sel = (t >= start) & (t <= end)
    n = int(sel.sum())
    if n < 2:
        raise InputError(f'the window {start:g}..{end:g} s holds {n} samples; need at least 2')
    ts = t[sel]
    amp, period = limit_cycle(ts, phi[sel])
    tv = total_variation_per_second(ts, f_hat[sel])
    return RunStats(samples=n, window_start=float(start), window_end=float(end),
                    sigma_phi=float(np.std(phi[sel])), sigma_theta=float(np.std(theta[sel])),
                    sigma_u_bar=float(np.std(u_bar[sel])), limit_cycle_amplitude=amp,
                    limit_cycle_period=period, f_hat_total_variation_per_s=tv)


def total_variation_per_second(t: FloatArray, y: FloatArray) -> float:
    """sum |y_k+1 - y_k| / (t_last - t_first) in y's unit per s; steps touching NaN are skipped.

    NaN when the span is not positive or no step is finite.
    """
    if t.shape != y.shape:
        raise InputError(f'y has {y.shape[0]} samples, t has {t.shape[0]}')
    if len(t) < 2:
        return math.nan
    duration = float(t[-1] - t[0])
    steps = np.abs(np.diff(y))
    finite = np.isfinite(steps)
    if duration <= 0.0 or not finite.any():
        return math.nan
    return float(steps[finite].sum()) / duration


@dataclass(frozen=True)
class StampGaps:
    """Header-stamp bookkeeping of one topic on the sampling grid (period in ns).

    received: messages; unique: distinct stamps; expected: grid points from the first to
    the last stamp; dropped: expected - unique (missing samples inside the span);
    duplicates: repeated stamps; out_of_order: stamps older than their predecessor
    (in arrival order); off_grid: stamps not on the grid of the first stamp.
    """

    received: int
    unique: int
    expected: int
    dropped: int
    duplicates: int
    out_of_order: int
    off_grid: int
    first_ns: int | None
    last_ns: int | None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return asdict(self)


def stamp_gaps(stamps_ns: NDArray[np.int64], period_ns: int) -> StampGaps:
    """Gaps in the header stamps (ns, in arrival order) of one topic sampled every period_ns."""
    if period_ns <= 0:
        raise InputError(f'period_ns={period_ns} must be > 0')
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if stamps.size == 0:
        return StampGaps(0, 0, 0, 0, 0, 0, 0, None, None)
    unique = np.unique(stamps)
    first, last = int(unique[0]), int(unique[-1])
    steps = sample_steps_array(unique - first, period_ns)
    off_grid = int(np.count_nonzero(np.abs(unique - first - steps * period_ns)
                                    > period_ns // 4))
    expected = int(steps[-1]) + 1
    distinct_slots = int(np.unique(steps).size)
    return StampGaps(received=int(stamps.size), unique=int(unique.size), expected=expected,
                     dropped=expected - distinct_slots,
                     duplicates=int(stamps.size - unique.size),
                     out_of_order=int(np.count_nonzero(np.diff(stamps) < 0)),
                     off_grid=off_grid, first_ns=first, last_ns=last)


def loop_drops(stamp_sets: Sequence[NDArray[np.int64]], period_ns: int) -> int:
    """Samples missing from at least one topic, on the grid where all topics overlap.

    The span is [latest first stamp, earliest last stamp] of the sets (so a topic that
    starts later or stops earlier, e.g. at recorder start/stop, does not count as drops);
    each grid point of the span (period_ns apart, on the grid of the earliest stamp) must
    appear in every set. 0 when any set is empty or the sets do not overlap.
    """
    if period_ns <= 0:
        raise InputError(f'period_ns={period_ns} must be > 0')
    sets = [np.unique(np.asarray(s, dtype=np.int64)) for s in stamp_sets]
    if not sets or any(s.size == 0 for s in sets):
        return 0
    origin = min(int(s[0]) for s in sets)
    slots = [np.unique(np.rint((s - origin) / period_ns).astype(np.int64)) for s in sets]
    lo = max(int(s[0]) for s in slots)
    hi = min(int(s[-1]) for s in slots)
    if hi < lo:
        return 0
    present = np.ones(hi - lo + 1, dtype=bool)
    for s in slots:
        inside = s[(s >= lo) & (s <= hi)] - lo
        mask = np.zeros(hi - lo + 1, dtype=bool)
        mask[inside] = True
        present &= mask
    return int(np.count_nonzero(~present))


@dataclass(frozen=True)
class LatencyStats:
    """Percentiles of receive time - header stamp, in microseconds."""

    count: int
    p50_us: float
    p99_us: float
    max_us: float

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN becomes None)."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in asdict(self).items()}


def latency_stats(receive_ns: NDArray[np.int64], stamp_ns: NDArray[np.int64]) -> LatencyStats:
    """p50, p99 and max of receive_ns - stamp_ns (both ns, same clock), in us; NaN if empty."""
    receive = np.asarray(receive_ns, dtype=np.int64)
    stamp = np.asarray(stamp_ns, dtype=np.int64)
    if receive.shape != stamp.shape:
        raise InputError(f'receive_ns has {receive.size} values, stamp_ns {stamp.size}')
    if receive.size == 0:
        return LatencyStats(0, math.nan, math.nan, math.nan)
    delay_us = (receive - stamp).astype(np.float64) * 1e-3
    p50, p99 = np.percentile(delay_us, [50.0, 99.0])
    return LatencyStats(int(receive.size), float(p50), float(p99), float(delay_us.max()))


def align_to(reference_ns: NDArray[np.int64], stamps_ns: NDArray[np.int64],
             values: NDArray[Any], fill: Any = math.nan) -> NDArray[Any]:
    """``values`` (one row per stamp) placed on ``reference_ns``; ``fill`` where absent.

    Duplicate stamps keep the last value. ``values`` may be 1-D or 2-D (rows).
    """
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if values.shape[0] != stamps.shape[0]:
        raise InputError(f'{values.shape[0]} values for {stamps.shape[0]} stamps')
    ref = np.asarray(reference_ns, dtype=np.int64)
    out = np.full((ref.shape[0], *values.shape[1:]), fill, dtype=values.dtype)
    if stamps.size == 0 or ref.size == 0:
        return out
    # last occurrence of each stamp
    order = np.argsort(stamps, kind='stable')
    s_sorted = stamps[order]
    last = np.r_[s_sorted[1:] != s_sorted[:-1], True]
    keys = s_sorted[last]
    rows = order[last]
    idx = np.searchsorted(keys, ref)
    idx_c = np.minimum(idx, keys.size - 1)
    hit = keys[idx_c] == ref
    out[hit] = values[rows[idx_c[hit]]]
    return out


def fault_entries(states: Sequence[str] | NDArray[Any]) -> int:
    """How many times the supervisor state sequence enters 'fault' (a latched fault = 1)."""
    fault = np.asarray([s == 'fault' for s in states], dtype=bool)
    if fault.size == 0:
        return 0
    return int(fault[0]) + int(np.count_nonzero(fault[1:] & ~fault[:-1]))
