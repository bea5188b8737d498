"""Run statistics: Table 1's columns, the limit cycle of phi, and the smoothness of F_hat.

How transients are cut: the *balancing window* starts ``settle`` seconds (default 2 s,
about three time constants of the slowest closed-loop pole pair, 1/(zeta2 omega2) =
0.29 s, plus the build-up of the friction limit cycle) after the supervisor first
reports ``balancing`` and ends at the last balancing sample before any fault. An explicit
window (``window=(start, end)`` in s from the first sample) overrides it.

sigma_* are standard deviations about the window's mean (Table 1). The paper's second
column is read as sigma_theta (its text in 5.3 names theta; the header says phi_dot).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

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
    duration = float(ts[-1] - ts[0])
    tv = float(np.abs(np.diff(f_hat[sel])).sum()) / duration if duration > 0 else math.nan
    return RunStats(samples=n, window_start=float(start), window_end=float(end),
                    sigma_phi=float(np.std(phi[sel])), sigma_theta=float(np.std(theta[sel])),
                    sigma_u_bar=float(np.std(u_bar[sel])), limit_cycle_amplitude=amp,
                    limit_cycle_period=period, f_hat_total_variation_per_s=tv)
