"""Least-squares identification of the linear model (2) and the arm's Coulomb friction (5.1).

Model, near upright and while the arm slides (x = (phi, phi', theta, theta'), u in V)::

    phi''   = a23 theta + b21 (u - F),   theta'' = a43 theta + b41 (u - F)
    F       = Fc sign(phi') + dF                        (dF: half the asymmetry)

Method (a *state-variable filter* regression): the same zero-phase low-pass (Butterworth,
``cutoff`` Hz, run forwards and backwards) is applied to every signal; because the model is
linear in its signals, the filtered signals obey the same equations, and their derivatives
can be taken numerically without amplifying the sensor noise above the cutoff. Per equation
the regression is ``y = [theta, u, -sign(phi'), -1, theta phi'^2] p`` with y = phi'' or
theta''; the last column absorbs the centrifugal term J1 theta phi'^2 of the nonlinear model
(it vanishes at upright, but biases a43 by several % when the arm moves at ~1 rad/s) and the
constant absorbs friction asymmetry and a potentiometer offset (the two constants of the two
equations separate them).

Data used: contiguous stretches of the balancing window (no dropped samples), minus
``edge`` s at each stretch end (filter transients) and minus every sample within ``margin``
s of a sample where the arm is (nearly) stuck, |phi'| < ``stick_velocity``: while stuck the
friction is the holding torque, not Fc sign(phi'), so those stretches do not obey the model.
The input is u from /command (what the actuator got); a command u_k is held over
[t_k, t_k + h], which the regression models by its sample-midpoint value (u_{k-1} + u_k) / 2
at t_k (the half-sample lag of a zero-order hold).

Fit quality: R^2 and residual std (rad/s^2) per equation; 95 % confidence half-widths from
a Newey-West (Bartlett) covariance, because the filtered residuals are strongly correlated
from sample to sample and the plain least-squares formula would understate them by ~10x.
Fc is estimated from both equations (Fc = p3 / b) and combined with inverse-variance
weights (delta method). Fs (for the stiction compensator) is the median breakaway holding
torque |u + (a23 / b21) theta| at the last stuck sample before motion, when at least
``min_breakaways`` stuck-to-moving transitions are in the data; otherwise Fs = Fc.

:class:`Prbs` is the excitation (a maximum-length pseudo-random binary sequence added to
u_bar while balancing); :class:`ExcitedClosedLoop` runs the ROS-free loop with it, as the
controller's excitation option does in the node graph.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import scipy.signal
from numpy.typing import NDArray

from .closed_loop import STATE_CODES, ClosedLoop, Trajectory, resolve_all
from .errors import InputError, ParameterError, check_range
from .model import FurutaConstants, LinearModel
from .loop import actuator_command, linear_control, stamp_seconds
from .params import ParamValue
from .supervisor import SupervisorState

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Feedback taps (1-based) of maximum-length Fibonacci LFSRs, by register length.
_LFSR_TAPS: dict[int, tuple[int, ...]] = {
    5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4), 9: (9, 5), 10: (10, 7), 11: (11, 9),
    12: (12, 6, 4, 1), 13: (13, 4, 3, 1), 14: (14, 5, 3, 1), 15: (15, 14), 16: (16, 15, 13, 4),
}

_Z95 = 1.959963984540054


# --- excitation -----------------------------------------------------------------------

class Prbs:
    """Maximum-length PRBS: +-amplitude (V), one bit per ``bit_period`` s, period 2^order - 1.

    ``at(t)`` is the value at time t (s) since the excitation started (0 for t < 0);
    ``seed`` (1 .. 2^order - 1) is the initial register, so a seed fixes the sequence.
    """

    def __init__(self, amplitude: float, bit_period: float, order: int = 11,
                 seed: int = 1) -> None:
        self.amplitude = check_range('excitation amplitude', amplitude, 0.0, 10.0)
        self.bit_period = check_range('excitation bit period', bit_period, 0.0, 10.0,
                                      low_open=True)
        if order not in _LFSR_TAPS:
            raise ParameterError(f'PRBS order={order!r} is not allowed: one of '
                                 f'{min(_LFSR_TAPS)}..{max(_LFSR_TAPS)}')
        if isinstance(seed, bool) or not isinstance(seed, int) or not 1 <= seed < 2 ** order:
            raise ParameterError(f'PRBS seed={seed!r} is outside the allowed range '
                                 f'[1, {2 ** order - 1}]')
        self.order = order
        self.seed = seed
        self.bits = _m_sequence(order, seed)

    def at(self, t: float) -> float:
        """Excitation (V) at ``t`` s after it started."""
        if t < 0.0 or self.amplitude == 0.0:
            return 0.0
        i = int(math.floor(t / self.bit_period + 1e-9)) % len(self.bits)
        return self.amplitude if self.bits[i] else -self.amplitude


def _m_sequence(order: int, seed: int) -> list[bool]:
    taps = _LFSR_TAPS[order]
    state = seed
    out: list[bool] = []
    for _ in range(2 ** order - 1):
        out.append(bool(state & 1))
        fb = 0
        for tap in taps:
            fb ^= (state >> (order - tap)) & 1
        state = (state >> 1) | (fb << (order - 1))
    return out


class ExcitedClosedLoop(ClosedLoop):
    """:class:`ClosedLoop` with ``excitation`` added to u_bar while balancing.

    The excitation clock starts at the first balancing sample. Also records the raw
    potentiometer angle of every sample in ``meta['theta_raw']`` (rad), which /joint_states
    carries and a plain Trajectory does not. Per-sample arithmetic is ClosedLoop.step's
    with u_bar = -L x + e(t - t_balance) (keep the two in step).
    """

    def __init__(self, params: Mapping[str, Mapping[str, ParamValue]],
                 excitation: Prbs | None = None) -> None:
        super().__init__(params)
        self.excitation = excitation
        self.theta_raw: list[float] = []
        self._t_balance: float | None = None

    def step(self) -> tuple[float, list[float], float, float, float, SupervisorState]:
        """One sample: (t_k, x_k, u_bar_k, F_hat_k, u_k, supervisor state)."""
        m = self.rig.measure()
        self.theta_raw.append(m.theta)
        theta_f, theta_f_dot = self.filter.step(m.theta)
        x = [m.phi, m.phi_dot, theta_f, theta_f_dot]
        t = stamp_seconds(m.stamp_ns)
        state = self.supervisor.update(x, t)
        enabled = state is SupervisorState.BALANCING
        u_bar = 0.0
        if enabled:
            if self._t_balance is None:
                self._t_balance = t
            u_bar = linear_control(self.gain, x)
            if self.excitation is not None:
                u_bar += self.excitation.at(t - self._t_balance)
        f_hat = self.compensator.step(x, u_bar)
        u = actuator_command(u_bar, f_hat, enabled)
        self.rig.advance(u)
        return t, x, u_bar, f_hat, u, state

    def run(self, duration: float) -> Trajectory:
        """Run ``duration`` s of sim time; ``meta['theta_raw']`` holds the raw pot angles."""
        start = len(self.theta_raw)
        traj = super().run(duration)
        traj.meta['theta_raw'] = np.asarray(self.theta_raw[start:], dtype=np.float64)
        traj.meta['parameters'] = {node: dict(values) for node, values in self.params.items()}
        if self.excitation is not None:
            traj.meta['excitation'] = {'kind': 'prbs', 'amplitude': self.excitation.amplitude,
                                       'bit_period': self.excitation.bit_period,
                                       'order': self.excitation.order,
                                       'seed': self.excitation.seed}
        return traj


def simulate_excited(duration: float, overrides: Mapping[str, Mapping[str, Any]] | None = None,
                     excitation: Prbs | None = None) -> Trajectory:
    """paper.yaml + ``overrides``, run ``duration`` s with ``excitation`` on u_bar."""
    return ExcitedClosedLoop(resolve_all(overrides), excitation).run(duration)


# --- identification -------------------------------------------------------------------

@dataclass(frozen=True)
class EquationFit:
    """One regression: coefficients of [theta, u, -sign(phi'), -1, theta phi'^2]."""

    coefficients: tuple[float, ...]
    half_widths_95: tuple[float, ...]
    r2: float
    residual_std: float         # rad/s^2

    def covariance_diag(self) -> tuple[float, ...]:
        """Variances of the coefficients (from the 95 % half-widths)."""
        return tuple((h / _Z95) ** 2 for h in self.half_widths_95)


@dataclass(frozen=True)
class Identification:
    """Identified model (2) and friction levels with their fit quality.

    Coefficients in 1/s^2 (a23, a43) and rad/(V s^2) (b21, b41); friction in V.
    ``ci95`` maps each estimate to its 95 % confidence half-width.
    """

    a23: float
    a43: float
    b21: float
    b41: float
    fc: float
    fs: float
    fc_pos: float
    fc_neg: float
    theta_offset: float             # rad, potentiometer zero error
    ci95: dict[str, float]
    r2_phi: float
    r2_theta: float
    residual_std_phi: float         # rad/s^2
    residual_std_theta: float       # rad/s^2
    samples: int                    # samples offered
    samples_used: int               # samples in the regression
    stuck_stretches: int            # stretches where the arm stuck (for Fs)
    settings: dict[str, float]
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN becomes None)."""
        return _json_ready(asdict(self))

    def parameters(self) -> dict[str, dict[str, float]]:
        """{node: {dotted parameter: value}} for a ROS 2 parameter file."""
        fs = max(self.fs, self.fc)
        return {
            '/**': {'model.a23': self.a23, 'model.a43': self.a43, 'model.b21': self.b21,
                    'model.b41': self.b41},
            'friction_compensator': {'coulomb.fc': self.fc, 'stiction.fs': fs,
                                     'lugre.alpha0': self.fc, 'lugre.alpha1': fs - self.fc},
        }


def _json_ready(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    return value


def _segments(mask: BoolArray, min_len: int) -> list[tuple[int, int]]:
    """[start, stop) index ranges of the True runs of ``mask`` at least ``min_len`` long."""
    padded = np.concatenate(([False], mask, [False]))
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)
            if b - a >= min_len]


def _dilate(mask: BoolArray, radius: int) -> BoolArray:
    """True within ``radius`` samples of any True of ``mask``."""
    if radius <= 0 or not mask.any():
        return mask.copy()
    counts = np.convolve(mask.astype(np.float64), np.ones(2 * radius + 1), mode='same')
    out: BoolArray = counts > 0.5
    return out


def _ratio(num: float, den: float, var_num: float, var_den: float) -> tuple[float, float]:
    """num/den and its delta-method variance (covariance neglected)."""
    r = num / den
    return r, var_num / den ** 2 + r ** 2 * var_den / den ** 2


@dataclass
class _Stretch:
    """The filtered signals of one gap-free stretch (rad, rad/s, rad/s^2, V)."""

    theta: FloatArray
    theta_d: FloatArray
    theta_dd: FloatArray
    phi_d: FloatArray
    phi_dd: FloatArray
    u: FloatArray
    sign: FloatArray
    keep: BoolArray


def _stretches(valid: BoolArray, gap: BoolArray, min_len: int) -> list[tuple[int, int]]:
    """[start, stop) of the runs of ``valid`` with no gap inside, at least ``min_len`` long."""
    out: list[tuple[int, int]] = []
    for a, b in _segments(valid, 1):
        cuts = [a, *[int(i) for i in np.flatnonzero(gap[a + 1:b]) + a + 1], b]
        out.extend((c0, c1) for c0, c1 in itertools.pairwise(cuts) if c1 - c0 >= min_len)
    return out


def identify(t: FloatArray, phi: FloatArray, phi_dot: FloatArray, theta: FloatArray,
             u: FloatArray, valid: BoolArray, *, cutoff: float = 15.0,
             stick_velocity: float = 0.02, margin: float | None = None,
             edge: float | None = None, nonlinear: bool = True,
             min_breakaways: int = 3) -> Identification:
    """Identify (a23, a43, b21, b41, Fc, Fs) from sampled data (see the module docstring).

    t: sample times (s), uniformly spaced where valid; phi (rad, encoder), phi_dot (rad/s,
    tachometer; NaN if none: the encoder's derivative is used), theta (rad, raw
    potentiometer), u (V, the applied command); valid: samples to use (balancing).
    cutoff: filter corner (Hz); stick_velocity (rad/s); margin, edge (s): default 2 / cutoff
    and 3 / cutoff; nonlinear: correct for the terms of the nonlinear model that vanish
    at upright (fixed-point iteration).
    """
    n = t.shape[0]
    for name, a in (('phi', phi), ('phi_dot', phi_dot), ('theta', theta), ('u', u),
                    ('valid', valid)):
        if a.shape != (n,):
            raise InputError(f'{name} has shape {a.shape}; expected ({n},) like t')
    if n < 3:
        raise InputError(f'identification needs data: got {n} samples')
    h = float(np.median(np.diff(t)))
    if not h > 0.0:
        raise InputError('t must increase')
    check_range('cutoff', cutoff, 0.0, 0.2 / h, low_open=True)
    check_range('stick_velocity', stick_velocity, 0.0, low_open=True)
    margin = 2.0 / cutoff if margin is None else check_range('margin', margin, 0.0)
    edge = 3.0 / cutoff if edge is None else check_range('edge', edge, 0.0)
    notes: list[str] = []

    has_tach = bool(np.isfinite(phi_dot[valid]).all()) and bool(valid.any())
    if not has_tach:
        notes.append('no tachometer velocity: the encoder derivative is used (noisier)')
    finite = np.isfinite(phi) & np.isfinite(theta) & np.isfinite(u)
    if has_tach:
        finite &= np.isfinite(phi_dot)
    usable = valid & finite
    gap = np.ones(n, dtype=bool)
    gap[1:] = np.abs(np.diff(t) - h) > 0.25 * h        # sample k does not follow k - 1
    edge_n = int(round(edge / h))
    margin_n = int(round(margin / h))
    bounds = _stretches(usable, gap, 2 * edge_n + max(10, int(round(1.0 / (cutoff * h)))))
    if not bounds:
        raise InputError(f'no gap-free balancing stretch longer than {2 * edge:g} s in the '
                         f'data ({int(usable.sum())} usable samples)')
    sos = scipy.signal.butter(4, cutoff, fs=1.0 / h, output='sos')

    def lp(x: FloatArray) -> FloatArray:
        out: FloatArray = scipy.signal.sosfiltfilt(sos, x)
        return out

    # tachometer calibration against the encoder: w_true = gain * w_tach + offset
    gain, offset = 1.0, 0.0
    if has_tach:
        enc_v = np.concatenate([np.gradient(lp(phi[a:b]), h)[edge_n:b - a - edge_n]
                                for a, b in bounds])
        tach_v = np.concatenate([lp(phi_dot[a:b])[edge_n:b - a - edge_n] for a, b in bounds])
        (gain, offset), *_ = np.linalg.lstsq(np.column_stack([tach_v, np.ones_like(tach_v)]),
                                             enc_v, rcond=None)
        gain, offset = float(gain), float(offset)
        if not 0.5 < gain < 2.0:
            raise InputError(f'the tachometer does not match the encoder: gain {gain:.3g} '
                             '(allowed 0.5..2); check sensors.tach_gain')
    u_mid = u.copy()
    u_mid[1:] = 0.5 * (u[1:] + u[:-1])

    stretches: list[_Stretch] = []
    for a, b in bounds:
        sl = slice(a, b)
        phi_f = lp(phi[sl])
        if has_tach:
            w_raw = gain * phi_dot[sl] + offset
            w_f = lp(w_raw)
        else:
            w_f = np.gradient(phi_f, h)
            w_raw = w_f
        stuck = np.abs(w_raw) < stick_velocity
        sign = np.where(stuck, 0.0, np.sign(w_raw))
        th = lp(theta[sl])
        th_d = np.gradient(th, h)
        keep = ~_dilate(stuck, margin_n)
        keep[:edge_n] = False
        keep[len(keep) - edge_n:] = False
        stretches.append(_Stretch(theta=th, theta_d=th_d, theta_dd=np.gradient(th_d, h),
                                  phi_d=w_f, phi_dd=np.gradient(w_f, h), u=lp(u_mid[sl]),
                                  sign=lp(sign), keep=keep))
    used = sum(int(s.keep.sum()) for s in stretches)
    if used < 200:
        raise InputError(
            f'too little usable data for identification: {used} samples after removing '
            f'stuck-arm stretches (|phi_dot| < {stick_velocity:g} rad/s, +-{margin:g} s) and '
            f'filter edges from {int(usable.sum())} valid samples; record a longer run with '
            'more excitation (the arm must keep sliding)')
    kept = [s for s in stretches if s.keep.any()]
    cat = {name: np.concatenate([getattr(s, name)[s.keep] for s in kept])
           for name in ('theta', 'theta_d', 'theta_dd', 'phi_d', 'phi_dd', 'u', 'sign')}
    x = np.column_stack([cat['theta'], cat['u'], -cat['sign'], -np.ones(used)])
    lengths = [int(s.keep.sum()) for s in kept]
    lag = max(1, int(round(3.0 / (cutoff * h))))
    corr1 = np.zeros(used)
    corr2 = np.zeros(used)
    iterations = 0
    for iterations in range(1, 21 if nonlinear else 2):
        fit_phi = _fit(x, cat['phi_dd'] - corr1, lengths, lag)
        fit_theta = _fit(x, cat['theta_dd'] - corr2, lengths, lag)
        if not nonlinear:
            break
        new1, new2 = _nonlinear_terms(fit_phi, fit_theta, cat)
        if new1 is None or new2 is None:
            notes.append('the estimate is not a physical Furuta pendulum: no nonlinear '
                         'correction')
            break
        step = max(float(np.abs(new1 - corr1).max()), float(np.abs(new2 - corr2).max()))
        corr1, corr2 = new1, new2
        if step < 1e-9:
            break
    a23, b21, c1, k1 = fit_phi.coefficients
    a43, b41, c2, k2 = fit_theta.coefficients
    v1 = fit_phi.covariance_diag()
    v2 = fit_theta.covariance_diag()
    fc1, vf1 = _ratio(c1, b21, v1[2], v1[1])
    fc2, vf2 = _ratio(c2, b41, v2[2], v2[1])
    w1, w2 = 1.0 / max(vf1, 1e-300), 1.0 / max(vf2, 1e-300)
    fc = (w1 * fc1 + w2 * fc2) / (w1 + w2)
    fc_var = 1.0 / (w1 + w2)
    # constants: k1 = a23 th0 + b21 dF, k2 = a43 th0 + b41 dF (th0: pot zero error,
    # dF: friction asymmetry (fc_pos - fc_neg) / 2)
    det = a23 * b41 - a43 * b21
    if abs(det) > 1e-12:
        th0 = (k1 * b41 - k2 * b21) / det
        d_f = (a23 * k2 - a43 * k1) / det
    else:
        th0, d_f = math.nan, math.nan
        notes.append('the two offset equations are singular: asymmetry not separated')
    w_all = gain * phi_dot + offset if has_tach else np.gradient(phi, h)
    fs, holds = _holding_level(w_all, theta - (th0 if math.isfinite(th0) else 0.0), u,
                               usable, a23, b21, stick_velocity)
    if holds < min_breakaways:
        notes.append(f'{holds} stuck stretches (< {min_breakaways}): Fs not identified, '
                     'Fs = Fc written')
        fs = fc
    elif not fs > 1.1 * fc:
        notes.append(f'largest holding torque seen {fs:.3g} V is not above Fc: no stiction '
                     'seen, Fs = Fc written')
        fs = fc
    if fit_phi.r2 < 0.9 or fit_theta.r2 < 0.9:
        notes.append('R^2 below 0.9: the excitation may be too small for the noise')
    ci = {'a23': fit_phi.half_widths_95[0], 'b21': fit_phi.half_widths_95[1],
          'a43': fit_theta.half_widths_95[0], 'b41': fit_theta.half_widths_95[1],
          'fc': _Z95 * math.sqrt(fc_var)}
    return Identification(
        a23=a23, a43=a43, b21=b21, b41=b41, fc=fc, fs=fs,
        fc_pos=fc + d_f, fc_neg=fc - d_f, theta_offset=th0, ci95=ci,
        r2_phi=fit_phi.r2, r2_theta=fit_theta.r2, residual_std_phi=fit_phi.residual_std,
        residual_std_theta=fit_theta.residual_std, samples=int(usable.sum()),
        samples_used=used, stuck_stretches=holds,
        settings={'cutoff_hz': cutoff, 'stick_velocity': stick_velocity, 'margin_s': margin,
                  'edge_s': edge, 'period_s': h, 'fc_from_phi': fc1, 'fc_from_theta': fc2,
                  'tach_gain': gain, 'tach_offset': offset, 'nonlinear': float(nonlinear),
                  'iterations': float(iterations)},
        notes=notes)


def _nonlinear_terms(fit_phi: EquationFit, fit_theta: EquationFit,
                     cat: Mapping[str, FloatArray]) -> tuple[FloatArray | None,
                                                            FloatArray | None]:
    """Nonlinear-minus-linear accelerations (rad/s^2) of the current estimate, per sample."""
    a23, b21, c1, k1 = fit_phi.coefficients
    a43, b41 = fit_theta.coefficients[:2]
    try:
        consts = FurutaConstants.from_linear(LinearModel(a23=a23, a43=a43, b21=b21, b41=b41))
    except ParameterError:
        return None, None
    # torque u - F with F = Fc sign + offset, as the phi equation sees it (in V)
    torque = cat['u'] - (c1 * cat['sign'] + k1) / b21
    th, w, th_d = cat['theta'], cat['phi_d'], cat['theta_d']
    acc = [consts.accelerations(float(q), float(v), float(qd), float(tq))
           for q, v, qd, tq in zip(th, w, th_d, torque, strict=True)]
    nl = np.asarray(acc, dtype=np.float64)
    lin1 = a23 * th + b21 * torque
    lin2 = a43 * th + b41 * torque
    return nl[:, 0] - lin1, nl[:, 1] - lin2


def _fit(x: FloatArray, y: FloatArray, lengths: Sequence[int], lag: int) -> EquationFit:
    """OLS; Newey-West covariance summed per stretch (no lags across stretches)."""
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    resid = y - x @ coef
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(np.sum(resid ** 2)) / ss_tot if ss_tot > 0.0 else math.nan
    xtx_inv = np.linalg.pinv(x.T @ x)
    s = np.zeros((x.shape[1], x.shape[1]))
    start = 0
    for length in lengths:
        z = x[start:start + length] * resid[start:start + length, None]
        start += length
        s += z.T @ z
        for j in range(1, min(lag, length - 1) + 1):
            g = z[j:].T @ z[:-j]
            s += (1.0 - j / (lag + 1.0)) * (g + g.T)
    cov = xtx_inv @ s @ xtx_inv
    half = _Z95 * np.sqrt(np.maximum(np.diag(cov), 0.0))
    return EquationFit(tuple(float(c) for c in coef), tuple(float(v) for v in half), r2,
                       float(np.std(resid)))


def _holding_level(w: FloatArray, theta: FloatArray, u: FloatArray, usable: BoolArray,
                   a23: float, b21: float, stick_velocity: float, min_len: int = 10,
                   tail: int = 5) -> tuple[float, int]:
    """Breakaway level Fs (V) from the holding torque |u + (a23 / b21) theta| when stuck.

    Stuck stretches: at least ``min_len`` samples with |w| < stick_velocity / 2. The last
    ``tail`` samples of each are dropped (the arm may already be breaking loose below the
    tachometer's noise); the maximum of the rest is the largest torque that stretch held.
    Returns (upper quartile of those maxima, number of stretches): with a PRBS input most
    stretches end by a jump of u well past Fs, so their maxima scatter below Fs.
    """
    stuck = (np.abs(w) < 0.5 * stick_velocity) & usable
    runs = [(a, b) for a, b in _segments(stuck, min_len)]
    if not runs:
        return math.nan, 0
    maxima = [float(np.abs(u[a:b - tail] + a23 / b21 * theta[a:b - tail]).max())
              for a, b in runs]
    return float(np.percentile(maxima, 75.0)), len(runs)


def trajectory_arrays(traj: Trajectory) -> dict[str, FloatArray | BoolArray]:
    """The inputs of :func:`identify` from a Trajectory (raw theta if recorded)."""
    theta_raw = traj.meta.get('theta_raw')
    theta = np.asarray(theta_raw, dtype=np.float64) if theta_raw is not None else traj.x[:, 2]
    valid: BoolArray = traj.supervisor == STATE_CODES[SupervisorState.BALANCING]
    return {'t': traj.t, 'phi': traj.x[:, 0], 'phi_dot': traj.x[:, 1], 'theta': theta,
            'u': traj.u, 'valid': valid}


def params_yaml(ident: Identification, source: str = '') -> str:
    """A ROS 2 parameter file (YAML text) with the identified values and the fit in comments."""
    lines = [
        '# Identified by `furuta identify` (least squares, paper section 5.1)'
        + (f' from {source}' if source else ''),
        f"# R^2: phi'' {ident.r2_phi:.4f}, theta'' {ident.r2_theta:.4f}; residual std "
        f'{ident.residual_std_phi:.3g}, {ident.residual_std_theta:.3g} rad/s^2; '
        f'{ident.samples_used} samples used',
        '# 95 % half-widths: ' + ', '.join(f'{k} {v:.3g}' for k, v in ident.ci95.items()
                                          if not k.startswith('fc_from')),
        f'# friction asymmetry: fc_pos {ident.fc_pos:.4g} V, fc_neg {ident.fc_neg:.4g} V '
        '(the compensators take one symmetric level: their mean is written)',
    ]
    lines += [f'# note: {n}' for n in ident.notes]
    for node, values in ident.parameters().items():
        lines.append(f'{node}:')
        lines.append('  ros__parameters:')
        groups: dict[str, list[tuple[str, float]]] = {}
        for name, v in values.items():
            group, leaf = name.split('.', 1)
            groups.setdefault(group, []).append((leaf, v))
        for group, items in groups.items():
            lines.append(f'    {group}:')
            lines += [f'      {leaf}: {_yaml_float(v)}' for leaf, v in items]
    return '\n'.join(lines) + '\n'


def _yaml_float(v: float) -> str:
    if not math.isfinite(v):
        raise InputError(f'cannot write a non-finite parameter value {v}')
    text = repr(float(v))
    return text if ('.' in text or 'e' in text) else text + '.0'
