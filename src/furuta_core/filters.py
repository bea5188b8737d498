"""The theta low-pass filter / differentiator of section 5.1.

Continuous filter (cutoff = natural frequency wc in rad/s, damping zeta)::

    theta_f'' = wc^2 (theta - theta_f) - 2 zeta wc theta_f'
    H(s) = theta_f / theta = wc^2 / (s^2 + 2 zeta wc s + wc^2),   unit DC gain

with state s = (theta_f rad, theta_f' rad/s); theta_f' is the velocity estimate of
theta_dot, as in the paper. The -3 dB frequency equals wc only for zeta = 1/sqrt(2)
(:attr:`ThetaFilter.bandwidth` gives it for any zeta; 1.01 wc at zeta = 0.7).

Discretisation: exact (matrix exponential, once in the constructor) for an assumed
inter-sample shape of theta, and ``step(theta_k)`` returns s_k, the state *after* the
update with theta_k::

    s_k = Ad s_{k-1} + Bp theta_{k-1} + Bn theta_k

* ``hold='zoh'`` (default): theta_k held over one period, Bp = 0, Bn = Bd. s_k is the
  continuous filter's state one period after theta_k was applied; against the continuous
  filter driven by the smooth signal itself this is a lead of h/2 (0.5 ms at 1 kHz) and,
  on a ramp, a derivative low by (wc h)^2 / 12 (8e-4 at 100 rad/s, 1 kHz), both
  negligible against the 7 rad/s loop.
* ``hold='foh'``: theta linear between samples (triangle hold); s_k is exactly the
  continuous filter's state at t_k for such inputs (what ``scipy.signal.lsim`` computes),
  so a ramp's slope is returned exactly and there is no lead.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import scipy.linalg

from .errors import InputError, ParameterError, check_range


def _param(values: Mapping[str, Any], name: str) -> Any:
    try:
        return values[name]
    except KeyError:
        raise ParameterError(f'parameter {name!r} is missing') from None


class ThetaFilter:
    """Second-order low-pass of theta (rad) that also returns its derivative (rad/s)."""

    def __init__(self, cutoff: float, damping: float, period: float,
                 hold: str = 'zoh') -> None:
        if hold not in ('zoh', 'foh'):
            raise ParameterError(f"hold={hold!r} is not allowed: one of 'zoh', 'foh'")
        self.hold = hold
        self.cutoff = check_range('cutoff', cutoff, 0.0, low_open=True)
        self.damping = check_range('damping', damping, 0.0, 10.0, low_open=True)
        self.period = check_range('period', period, 0.0, 10.0, low_open=True)
        nyquist = math.pi / self.period
        if self.cutoff >= nyquist:
            raise ParameterError(
                f'cutoff={self.cutoff:g} rad/s is outside the allowed range (0, {nyquist:g}) '
                f'rad/s: it must be below the Nyquist frequency pi/period')
        wc, z, h = self.cutoff, self.damping, self.period
        # expm of [[A h, B h, 0], [0, 0, 1], [0, 0, 0]]: s(t_k) = Ad s(t_{k-1}) + G1 u0
        # + G2 (u1 - u0) for an input going linearly from u0 to u1 over the period
        m = np.zeros((4, 4))
        m[0, 1] = h
        m[1, 0] = -wc * wc * h
        m[1, 1] = -2.0 * z * wc * h
        m[1, 2] = wc * wc * h
        m[2, 3] = 1.0
        e = scipy.linalg.expm(m)
        self._a00, self._a01 = float(e[0, 0]), float(e[0, 1])
        self._a10, self._a11 = float(e[1, 0]), float(e[1, 1])
        if hold == 'zoh':
            self._p0 = self._p1 = 0.0
            self._n0, self._n1 = float(e[0, 2]), float(e[1, 2])
        else:
            self._p0, self._p1 = float(e[0, 2] - e[0, 3]), float(e[1, 2] - e[1, 3])
            self._n0, self._n1 = float(e[0, 3]), float(e[1, 3])
        self._x0 = 0.0
        self._x1 = 0.0
        self._prev = 0.0
        self._primed = False
        #: times the state went non-finite (an input near the float range) and was reset
        self.resets = 0

    @classmethod
    def from_params(cls, values: Mapping[str, Any]) -> ThetaFilter:
        """From the theta_filter node's parameters 'cutoff', 'damping', 'period'."""
        return cls(cutoff=_param(values, 'cutoff'), damping=_param(values, 'damping'),
                   period=_param(values, 'period'))

    @property
    def matrices(self) -> tuple[tuple[tuple[float, float], tuple[float, float]],
                                tuple[float, float], tuple[float, float]]:
        """(Ad, Bp, Bn) of the discretised filter as nested tuples."""
        return (((self._a00, self._a01), (self._a10, self._a11)), (self._p0, self._p1),
                (self._n0, self._n1))

    @property
    def bandwidth(self) -> float:
        """-3 dB frequency (rad/s) of the continuous filter."""
        q = 1.0 - 2.0 * self.damping ** 2
        return self.cutoff * math.sqrt(q + math.sqrt(q * q + 1.0))

    @property
    def state(self) -> tuple[float, float]:
        """Current (theta_f rad, theta_f' rad/s)."""
        return self._x0, self._x1

    @property
    def primed(self) -> bool:
        """False until the state has been set (by reset(theta) or the first step)."""
        return self._primed

    def reset(self, theta: float | None = None) -> None:
        """State -> (theta, 0) at rest; with no theta the next step() starts at its input."""
        if theta is None:
            self._x0 = self._x1 = self._prev = 0.0
            self._primed = False
            return
        v = float(theta)
        if not math.isfinite(v):
            raise InputError(f'theta must be finite, got {v}')
        self._x0, self._x1, self._prev = v, 0.0, v
        self._primed = True

    def step(self, theta: float) -> tuple[float, float]:
        """Update with sample theta_k (rad); returns (theta_f, theta_f') after the update.

        The first step after construction or reset() starts from (theta_k, 0), so there
        is no start transient. NaN/inf raises InputError and leaves the state unchanged.
        A finite input so large that the state overflows (e.g. 1.7e308) restarts the filter
        at (theta_k, 0), counted in ``resets``: the state is never left non-finite.
        """
        theta = float(theta)
        if not math.isfinite(theta):
            raise InputError(f'theta must be finite, got {theta}')
        if not self._primed:
            self._x0, self._x1, self._prev = theta, 0.0, theta
            self._primed = True
        x0, x1, p = self._x0, self._x1, self._prev
        y0 = self._a00 * x0 + self._a01 * x1 + self._p0 * p + self._n0 * theta
        y1 = self._a10 * x0 + self._a11 * x1 + self._p1 * p + self._n1 * theta
        if not (math.isfinite(y0) and math.isfinite(y1)):
            self.resets += 1
            y0, y1 = theta, 0.0
        self._x0, self._x1, self._prev = y0, y1, theta
        return y0, y1
