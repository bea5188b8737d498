"""Least-squares identification of the linear model (2) and the arm's Coulomb friction (5.1).

Model near upright (x = (phi, phi', theta, theta'), u and friction F in V)::

    phi'' = a23 theta + b21 (u - F),   theta'' = a43 theta + b41 (u - F)
    sliding: F = Fc sign(phi') + Fv phi' + dF    (dF: half the asymmetry fc_pos - fc_neg)
    stuck:   phi' = phi'' = 0, F = u + (a23 / b21) theta (the holding torque)

Method: a *state-variable filter* regression. One zero-phase low-pass (Butterworth,
``cutoff`` Hz, forwards and backwards) is applied to every signal; the model is linear in
its signals, so the filtered signals obey the same equations and their derivatives can be
taken numerically without amplifying the noise above the cutoff. Substituting the two
friction cases, with s = slide indicator and k = stuck indicator per sample::

    phi''   = a23 (theta s) + b21 (u s) - b21 Fc (sign s) - b21 Fv (phi' s)
              - (a23 th0 + b21 dF) s
    theta'' = a43 (theta s) + b41 (u s) - b41 Fc (sign s) - b41 Fv (phi' s)
              - (a43 th0 + b41 dF) s + kappa (theta k) + c k

so every regressor is a filtered product of measured signals and indicators, and stuck
stretches are used as well. kappa = G / J1 = a43 - b41 a23 / b21 is not free: it is
moved to the left-hand side with the current estimate (fixed point). th0 is the
potentiometer zero error; the two constants give th0 and dF. The viscous level Fv is
not in the paper's model and no compensator uses it, but without it a plant with viscous
friction biases a23 by tens of % (it is reported, not written).

phi'' is the derivative of the tachometer velocity (calibrated against the
encoder in the same data: gain and offset by least squares), theta'' the second
derivative of the raw potentiometer angle, u the applied command from /command with the
zero-order hold modelled by the sample-midpoint value (u_{k-1} + u_k) / 2.

Sliding / stuck: from the tachometer velocity filtered at 100 Hz: |v| below the threshold
(``stick_velocity``, raised to 4 sigma of the velocity noise measured in the data) for at
least ``stick_time`` is stuck (3 ms trimmed at both ends), above it sliding; a short dip
(a reversal) or a trimmed end is ambiguous, and every sample within ``margin`` s of one is
left out of the regression (its friction is neither of the two models). ``edge`` s at
both ends of each gap-free balancing stretch are left out too (filter transients).

Nonlinear correction (``nonlinear=True``): the terms of the nonlinear Furuta model
(furuta_core.model) that vanish at upright (theta phi'^2, theta phi' theta', ...) bias
a23 and a43 by several % once the arm moves at ~1 rad/s. They are computed from the
current estimate, moved to the left-hand side and the fit repeated (fixed point, a few
passes).

Fit quality: R^2 and residual std (rad/s^2) per equation; 95 % confidence half-widths from
a Newey-West (Bartlett) covariance, because the filtered residuals are strongly correlated
from sample to sample (the plain least-squares formula would understate them ~10x). Fc is
estimated from both equations and combined with inverse-variance weights (delta method).

Per-direction levels (paper 5.6, a brushed motor is asymmetric): Fc+ = Fc + dF (motion
towards +phi) and Fc- = Fc - dF. Their 95 % intervals come from the *joint* Newey-West
covariance of both regressions (the two equations share the samples, so their
coefficients are correlated) by the delta method with a numerical Jacobian of
(coefficients -> Fc+, Fc-, Fc+ - Fc-); the asymmetry is called significant when the
interval of Fc+ - Fc- excludes 0.

Fs (for the stiction compensator) is the upper quartile of the largest holding torque of
each stuck stretch (see :func:`_holding_maxima`), overall and per direction (the sign
of the holding torque at its maximum is the direction the arm would break away to); its
95 % interval is a percentile bootstrap over the stuck stretches (``bootstrap``
resamples, fixed seed). Fs is written only when that interval lies above 1.15 Fc (of
the same direction); otherwise Fs = Fc (and lugre.alpha1 = 0) is written and a note
gives the level, its interval and why. Why it is usually not seen from the PRBS
excitation: most stuck stretches end with a PRBS step of u (2 x amplitude, 1 V) far past
Fs, so the largest torque a stretch held scatters anywhere below Fs; and u carries the
tachometer noise through L, so a stretch's maximum includes micro-slips above the true
level. Measured on the simulator (0.5 V, 0.1 s bits, 30 s, seeds 0 1 2; docs/observer.md):
a Coulomb plant (Fs = Fc = 0.21) reads 0.216-0.226 V, the default plant (Fc 0.21, Fs
0.25) 0.237-0.254 V with interval lower ends 0.212-0.236 V: a Fs - Fc of 20 % of Fc is
inside the statistic's scatter. Balancing without excitation does not resolve it either
(0.230-0.233 against 0.221-0.224 V, both below the true 0.25). A slow torque ramp through
breakaway from rest (the arm alone, the pendulum hanging, u ramped at ~0.1 V/s in both
directions, so that the torque at the first motion is the breakaway torque) would show
Fs; that is not an experiment the balancing loop can run (not tried here).

Excitation: the controller's PRBS on u_bar (``excitation.*`` parameters,
furuta_core.excitation), e.g. 0.5 V with 0.1 s bits (:func:`excitation_overrides`); 30 s of
balancing then give a23 within ~2 % and the other four within ~0.5 % on the simulator.
:class:`RecordingClosedLoop` runs the ROS-free loop and keeps the raw potentiometer angle
that /joint_states carries.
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
from .params import ParamValue
from .rig import Measurement, RigSimulation
from .supervisor import SupervisorState

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_Z95 = 1.959963984540054
#: Zero-phase low-pass (Hz) of the velocity that decides stuck / sliding / ambiguous.
_DETECT_HZ = 100.0
#: Samples trimmed (s) at both ends of a stuck stretch (breakaway and arrival).
_TRIM = 0.003
#: Passes of the fixed-point iteration at most.
_MAX_PASSES = 50
#: Fs is written only when its bootstrap interval lies above this multiple of Fc.
STICTION_MARGIN = 1.15


# --- simulated data -------------------------------------------------------------------

class _RecordingRig(RigSimulation):
    """RigSimulation that keeps the raw potentiometer angle (rad) of every sample."""

    def __init__(self, values: Mapping[str, ParamValue]) -> None:
        super().__init__(values)
        self.theta_raw: list[float] = []

    def measure(self) -> Measurement:
        """Sensor readings of the current sample; the pot angle is recorded."""
        m = super().measure()
        self.theta_raw.append(m.theta)
        return m


class RecordingClosedLoop(ClosedLoop):
    """:class:`ClosedLoop` whose trajectories also carry what /joint_states has.

    ``run`` adds ``meta['theta_raw']`` (the raw potentiometer angle per sample, rad; a plain
    Trajectory has only the filtered one) and ``meta['parameters']`` (every node's values).
    The excitation is the controller's own (``excitation.*`` parameters, a PRBS on u_bar
    while balancing), exactly as in the node graph.
    """

    def __init__(self, params: Mapping[str, Mapping[str, ParamValue]]) -> None:
        super().__init__(params)
        # a fresh rig of the same parameters (same seed): nothing has sampled the first one
        self.rig: _RecordingRig = _RecordingRig(params['simulator'])

    def run(self, duration: float) -> Trajectory:
        """Run ``duration`` s of sim time (see the class docstring for ``meta``)."""
        start = len(self.rig.theta_raw)
        traj = super().run(duration)
        traj.meta['theta_raw'] = np.asarray(self.rig.theta_raw[start:], dtype=np.float64)
        traj.meta['parameters'] = {node: dict(values) for node, values in self.params.items()}
        return traj


def excitation_overrides(amplitude: float = 0.5, bit_period: float = 0.1, seed: int = 1
                         ) -> dict[str, dict[str, Any]]:
    """Controller overrides that switch the PRBS excitation on: amplitude V, bit period s.

    0.5 V with 0.1 s bits excites the band where theta and u are not collinear in closed
    loop (a23 is the hardest coefficient); faster bits (e.g. the 0.05 s default of the
    parameter) leave a23 at +-4 % after 30 s, 0.7 V with 0.1 s bits faults the supervisor.
    """
    return {'controller': {'excitation.amplitude': amplitude,
                           'excitation.bit_period': bit_period, 'excitation.seed': seed}}


def simulate_recorded(duration: float,
                      overrides: Mapping[str, Mapping[str, Any]] | None = None) -> Trajectory:
    """The declared defaults + ``overrides``, run for ``duration`` s by RecordingClosedLoop."""
    return RecordingClosedLoop(resolve_all(overrides)).run(duration)


# --- identification -------------------------------------------------------------------

@dataclass(frozen=True)
class EquationFit:
    """One regression (see the module docstring for the columns; s: sliding, k: stuck).

    phi'': [theta s, u s, -sign s, -s, -phi' s]; theta'': the same and [k].
    """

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
    fv: float                       # viscous friction V s/rad (reported, not written)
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
    #: fc / fs / alpha0 / alpha1 per direction with 95 % intervals (module docstring;
    #: direction_parameters() gives the *_dir values)
    per_direction: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN becomes None)."""
        out: dict[str, Any] = json_ready(asdict(self))
        return out

    def parameters(self) -> dict[str, dict[str, float]]:
        """{node: {dotted parameter: value}} for a ROS 2 parameter file."""
        fs = max(self.fs, self.fc)
        return {
            '/**': {'model.a23': self.a23, 'model.a43': self.a43, 'model.b21': self.b21,
                    'model.b41': self.b41},
            'friction_compensator': {'coulomb.fc': self.fc, 'stiction.fs': fs,
                                     'lugre.alpha0': self.fc, 'lugre.alpha1': fs - self.fc},
        }

    def direction_parameters(self) -> dict[str, dict[str, list[float]]]:
        """The ``*_dir`` values [towards +phi, towards -phi] (V) for friction_compensator.

        Fc+- are the per-direction Coulomb levels; Fs+- the breakaway levels where they
        were resolved (else Fc+-); alpha0 = Fc, alpha1 = Fs - Fc per direction.
        """
        d = self.per_direction
        if not d:
            raise InputError('no per-direction levels were identified')

        def pair(name: str) -> list[float]:
            return [float(d[name]['pos']['value']), float(d[name]['neg']['value'])]

        return {'friction_compensator': {
            'coulomb.fc_dir': pair('fc'), 'stiction.fs_dir': pair('fs'),
            'lugre.alpha0_dir': pair('alpha0'), 'lugre.alpha1_dir': pair('alpha1')}}


def json_ready(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None (for JSON)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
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


def _combined(c1: float, b1: float, c2: float, b2: float, v1: Sequence[float],
              v2: Sequence[float], j: int) -> tuple[float, float, float, float]:
    """A level estimated twice, as c1 / b1 and c2 / b2 (coefficient j over coefficient 1).

    Returns (from eq. 1, from eq. 2, inverse-variance weighted mean, its variance).
    """
    r1, var1 = _ratio(c1, b1, v1[j], v1[1])
    r2, var2 = _ratio(c2, b2, v2[j], v2[1])
    w1, w2 = 1.0 / max(var1, 1e-300), 1.0 / max(var2, 1e-300)
    return r1, r2, (w1 * r1 + w2 * r2) / (w1 + w2), 1.0 / (w1 + w2)


def _stretches(valid: BoolArray, gap: BoolArray, min_len: int) -> list[tuple[int, int]]:
    """[start, stop) of the runs of ``valid`` with no gap inside, at least ``min_len`` long."""
    out: list[tuple[int, int]] = []
    for a, b in _segments(valid, 1):
        cuts = [a, *[int(i) for i in np.flatnonzero(gap[a + 1:b]) + a + 1], b]
        out.extend((c0, c1) for c0, c1 in itertools.pairwise(cuts) if c1 - c0 >= min_len)
    return out


def identify(t: FloatArray, phi: FloatArray, phi_dot: FloatArray, theta: FloatArray,
             u: FloatArray, valid: BoolArray, *, cutoff: float = 15.0,
             stick_velocity: float = 0.02, stick_time: float = 0.02,
             margin: float | None = None, edge: float | None = None, nonlinear: bool = True,
             min_breakaways: int = 3, bootstrap: int = 2000) -> Identification:
    """Identify (a23, a43, b21, b41, Fc, Fs) from sampled data (see the module docstring).

    t: sample times (s), uniformly spaced where valid; phi (rad, encoder), phi_dot (rad/s,
    tachometer; NaN if none: the encoder's derivative is used), theta (rad, raw
    potentiometer), u (V, the applied command); valid: samples to use (balancing).
    cutoff: filter corner (Hz); stick_velocity (rad/s); margin, edge (s): default 2 / cutoff
    and 3 / cutoff; nonlinear: correct for the terms of the nonlinear model that vanish
    at upright (fixed-point iteration); min_breakaways: stuck stretches needed for Fs (per
    direction too); bootstrap: resamples of the Fs interval.
    """
    n = t.shape[0]
    for name, arr in (('phi', phi), ('phi_dot', phi_dot), ('theta', theta), ('u', u),
                      ('valid', valid)):
        if arr.shape != (n,):
            raise InputError(f'{name} has shape {arr.shape}; expected ({n},) like t')
    if n < 3:
        raise InputError(f'identification needs data: got {n} samples')
    h = float(np.median(np.diff(t)))
    if not h > 0.0:
        raise InputError('t must increase')
    check_range('cutoff', cutoff, 0.0, 0.2 / h, low_open=True)
    check_range('stick_velocity', stick_velocity, 0.0, low_open=True)
    margin = 2.0 / cutoff if margin is None else check_range('margin', margin, 0.0)
    if bootstrap < 100:
        raise ParameterError(f'bootstrap must be >= 100 resamples, got {bootstrap}')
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

    detect_hz = min(_DETECT_HZ, 0.2 / h)
    fast = scipy.signal.butter(2, detect_hz, fs=1.0 / h, output='sos')
    # stuck threshold: at least 4 sigma of the velocity noise left after the 100 Hz filter;
    # the tachometer's white noise sigma from the MAD of its second difference (robust to
    # the sparse kinks of stick-slip and PRBS steps)
    v_threshold = stick_velocity
    noise = math.nan
    if has_tach:
        d2 = np.concatenate([np.diff(gain * phi_dot[a:b], 2) for a, b in bounds])
        noise = 1.4826 * float(np.median(np.abs(d2))) / math.sqrt(6.0)
        noise *= math.sqrt(detect_hz * 2.0 * h)
        v_threshold = max(stick_velocity, 4.0 * noise)
    stick_n = max(1, int(round(stick_time / h)))
    trim_n = int(round(_TRIM / h))
    cols: dict[str, list[FloatArray]] = {k: [] for k in (
        'theta', 'theta_d', 'theta_dd', 'phi_d', 'phi_dd', 'u', 'u_s', 'theta_s', 'sign',
        'slide', 'theta_k', 'stuck', 'w_s')}
    lengths: list[int] = []
    w_filtered = np.full(n, math.nan)          # calibrated arm velocity, 100 Hz (rad/s)
    n_amb = 0
    n_stuck = 0
    for a, b in bounds:
        sl = slice(a, b)
        w_r = gain * phi_dot[sl] + offset if has_tach else np.gradient(lp(phi[sl]), h)
        w_d = scipy.signal.sosfiltfilt(fast, w_r)
        w_filtered[sl] = w_d
        low = np.abs(w_d) < v_threshold
        stuck = np.zeros(b - a, dtype=bool)
        for r0, r1 in _segments(low, stick_n):
            stuck[r0 + trim_n:r1 - trim_n] = True
        amb = low & ~stuck
        n_amb += int(amb.sum())
        n_stuck += int(stuck.sum())
        slide = ~low
        keep = ~_dilate(amb, margin_n)
        sign = np.where(slide, np.sign(w_d), 0.0)
        keep[:edge_n] = False
        keep[len(keep) - edge_n:] = False
        if not keep.any():
            continue
        w_f = lp(w_r)
        th = lp(theta[sl])
        th_d = np.gradient(th, h)
        fs_ = slide.astype(np.float64)
        fk = stuck.astype(np.float64)
        sig = {'theta': th, 'theta_d': th_d, 'theta_dd': np.gradient(th_d, h), 'phi_d': w_f,
               'phi_dd': np.gradient(w_f, h), 'u': lp(u_mid[sl]),
               'u_s': lp(u_mid[sl] * fs_), 'theta_s': lp(theta[sl] * fs_),
               'sign': lp(sign), 'slide': lp(fs_), 'theta_k': lp(theta[sl] * fk),
               'stuck': lp(fk), 'w_s': lp(w_r * fs_)}
        for k, v in sig.items():
            cols[k].append(v[keep])
        lengths.append(int(keep.sum()))
    used = sum(lengths)
    if used < 200:
        raise InputError(
            f'too little usable data for identification: {used} samples after removing '
            f'the +-{margin:g} s around velocity reversals and filter edges from '
            f'{int(usable.sum())} balancing samples; record a longer run with excitation '
            '(e.g. furuta run --excitation 0.5 --set controller.excitation.bit_period=0.1)')
    cat = {k: np.concatenate(v) for k, v in cols.items()}
    x1 = np.column_stack([cat['theta_s'], cat['u_s'], -cat['sign'], -cat['slide'],
                          -cat['w_s']])
    x2 = np.column_stack([x1, cat['stuck']])
    lag = max(1, int(round(3.0 / (cutoff * h))))
    corr1 = np.zeros(used)
    corr2 = np.zeros(used)
    kappa = 0.0
    theta_k_max = float(np.abs(cat['theta_k']).max())
    iterations = 0
    converged = False
    while iterations < _MAX_PASSES and not converged:
        iterations += 1
        y1 = cat['phi_dd'] - corr1
        y2 = cat['theta_dd'] - corr2 - kappa * cat['theta_k']
        fit_phi = _fit(x1, y1, lengths, lag)
        fit_theta = _fit(x2, y2, lengths, lag)
        # stuck: theta'' = kappa theta, kappa = G / J1 = a43 - b41 a23 / b21 (moved to the
        # left-hand side with the current estimate, like the nonlinear terms)
        (p_a23, p_b21), (p_a43, p_b41) = fit_phi.coefficients[:2], fit_theta.coefficients[:2]
        new_kappa = p_a43 - p_b41 * p_a23 / p_b21
        new1, new2 = corr1, corr2
        if nonlinear:
            terms = _nonlinear_terms(fit_phi, fit_theta, cat)
            if terms is None:
                notes.append('an intermediate estimate is not a physical Furuta pendulum: '
                             'no nonlinear correction')
                nonlinear = False
            else:
                new1, new2 = terms[0] * cat['slide'], terms[1] * cat['slide']
        step = max(float(np.abs(new1 - corr1).max()), float(np.abs(new2 - corr2).max()),
                   abs(new_kappa - kappa) * theta_k_max)
        corr1, corr2, kappa = new1, new2, new_kappa
        converged = step < 1e-9
    if not converged:
        notes.append(f'the fixed-point iteration did not converge in {_MAX_PASSES} passes')
    a23, b21, c1, k1, cv1 = fit_phi.coefficients
    a43, b41, c2, k2, cv2 = fit_theta.coefficients[:5]
    v1 = fit_phi.covariance_diag()
    v2 = fit_theta.covariance_diag()
    fc1, fc2, fc, fc_var = _combined(c1, b21, c2, b41, v1, v2, 2)
    _, _, fv, fv_var = _combined(cv1, b21, cv2, b41, v1, v2, 4)
    # constants: k1 = a23 th0 + b21 dF, k2 = a43 th0 + b41 dF (th0: pot zero error,
    # dF: friction asymmetry (fc_pos - fc_neg) / 2)
    det = a23 * b41 - a43 * b21
    if abs(det) > 1e-12:
        th0 = (k1 * b41 - k2 * b21) / det
    else:
        th0 = math.nan
        notes.append('the two offset equations are singular: asymmetry not separated')
    # per direction: both regressions' coefficients jointly (they share the samples)
    p_all = np.array([*fit_phi.coefficients, *fit_theta.coefficients])
    cov_all = _joint_covariance([x1, x2], [y1 - x1 @ p_all[:5], y2 - x2 @ p_all[5:]],
                                lengths, lag)
    w_phi = (1.0 / max(v1[2], 1e-300)) / (1.0 / max(v1[2], 1e-300) + 1.0 / max(v2[2], 1e-300))
    levels, levels_cov = _delta_method(lambda p: _direction_levels(p, w_phi), p_all, cov_all)
    levels_half = _Z95 * np.sqrt(np.maximum(np.diag(levels_cov), 0.0))
    maxima, signs = _holding_maxima(w_filtered, theta - (th0 if math.isfinite(th0) else 0.0),
                                    u, usable, a23, b21, v_threshold,
                                    min_len=max(2, int(round(0.02 / h))),
                                    tail=int(round(0.01 / h)))
    holds = int(maxima.size)
    rng = np.random.default_rng(0)
    fs_stat = _breakaway(maxima, rng, bootstrap)
    fs, fs_note = _decide_fs(fs_stat, holds, fc, min_breakaways, '')
    if fs_note:
        notes.append(fs_note)
    per_dir: dict[str, Any] = {
        'method': {
            'fc': 'delta method on the joint Newey-West covariance of both regressions',
            'fs': f'percentile bootstrap over the stuck stretches ({bootstrap} resamples)'},
        'fc': {}, 'fs': {}, 'alpha0': {}, 'alpha1': {}}
    for i, (key, direction) in enumerate((('pos', 1.0), ('neg', -1.0))):
        fc_d = float(levels[i])
        fc_lo, fc_hi = fc_d - float(levels_half[i]), fc_d + float(levels_half[i])
        m = maxima[signs == direction]
        stat = _breakaway(m, rng, bootstrap)
        fs_d, note = _decide_fs(stat, int(m.size), fc_d, min_breakaways,
                                'towards +phi: ' if direction > 0 else 'towards -phi: ')
        if note:
            notes.append(note)
        per_dir['fc'][key] = {'value': fc_d, 'ci95': [fc_lo, fc_hi]}
        per_dir['fs'][key] = {'value': fs_d, 'breakaway_level': stat[0],
                              'breakaway_ci95': [stat[1], stat[2]], 'stretches': int(m.size),
                              'resolved': fs_d != fc_d}
        per_dir['alpha0'][key] = {'value': fc_d, 'ci95': [fc_lo, fc_hi]}
        per_dir['alpha1'][key] = {'value': fs_d - fc_d}
    diff, diff_half = float(levels[2]), float(levels_half[2])
    per_dir['fc_asymmetry'] = {'value': diff, 'ci95': [diff - diff_half, diff + diff_half],
                               'significant': bool(abs(diff) > diff_half)}
    if fit_phi.r2 < 0.9 or fit_theta.r2 < 0.9:
        notes.append('R^2 below 0.9: the excitation may be too small for the noise')
    ci = {'a23': fit_phi.half_widths_95[0], 'b21': fit_phi.half_widths_95[1],
          'a43': fit_theta.half_widths_95[0], 'b41': fit_theta.half_widths_95[1],
          'fc': _Z95 * math.sqrt(fc_var), 'fv': _Z95 * math.sqrt(fv_var),
          'fc_pos': float(levels_half[0]), 'fc_neg': float(levels_half[1])}
    for name, value in (('a23', a23), ('a43', a43), ('b21', b21), ('b41', b41), ('fc', fc)):
        if ci[name] > 0.1 * abs(value):
            notes.append(f'{name} is poorly determined (95 % half-width '
                         f'{100.0 * ci[name] / abs(value):.0f} %): more excitation or a '
                         'longer run would help')
    return Identification(
        a23=a23, a43=a43, b21=b21, b41=b41, fc=fc, fs=fs, fv=fv,
        fc_pos=float(levels[0]), fc_neg=float(levels[1]), theta_offset=th0, ci95=ci,
        r2_phi=fit_phi.r2, r2_theta=fit_theta.r2, residual_std_phi=fit_phi.residual_std,
        residual_std_theta=fit_theta.residual_std, samples=int(usable.sum()),
        samples_used=used, stuck_stretches=holds,
        settings={'cutoff_hz': cutoff, 'stick_velocity': v_threshold, 'margin_s': margin,
                  'edge_s': edge, 'period_s': h, 'fc_from_phi': fc1, 'fc_from_theta': fc2,
                  'tach_gain': gain, 'tach_offset': offset, 'nonlinear': float(nonlinear),
                  'iterations': float(iterations), 'stuck_samples': float(n_stuck),
                  'velocity_noise': noise,
                  'ambiguous_samples': float(n_amb), 'kappa_g_over_j1': kappa,
                  'fs_breakaway_level': fs_stat[0], 'fs_breakaway_ci95_low': fs_stat[1],
                  'fs_breakaway_ci95_high': fs_stat[2]},
        notes=notes, per_direction=per_dir)


def _nonlinear_terms(fit_phi: EquationFit, fit_theta: EquationFit,
                     cat: Mapping[str, FloatArray]) -> tuple[FloatArray, FloatArray] | None:
    """Nonlinear-minus-linear accelerations (rad/s^2) of the current estimate, per sample."""
    a23, b21, c1, k1, cv1 = fit_phi.coefficients
    a43, b41 = fit_theta.coefficients[:2]
    try:
        consts = FurutaConstants.from_linear(LinearModel(a23=a23, a43=a43, b21=b21, b41=b41))
    except ParameterError:
        return None
    # torque u - F with F = Fc sign + offset, as the phi equation sees it (in V)
    torque = cat['u'] - (c1 * cat['sign'] + k1 * cat['slide'] + cv1 * cat['w_s']) / b21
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


def _joint_covariance(xs: Sequence[FloatArray], resids: Sequence[FloatArray],
                      lengths: Sequence[int], lag: int) -> FloatArray:
    """Newey-West covariance of the OLS coefficients of several regressions on the same
    samples, jointly (cross-equation terms included); no lags across stretches."""
    z = np.column_stack([x * r[:, None] for x, r in zip(xs, resids, strict=True)])
    dims = [x.shape[1] for x in xs]
    a = np.zeros((sum(dims), sum(dims)))
    at = 0
    for x, d in zip(xs, dims, strict=True):
        a[at:at + d, at:at + d] = np.linalg.pinv(x.T @ x)
        at += d
    s = np.zeros_like(a)
    start = 0
    for length in lengths:
        zz = z[start:start + length]
        start += length
        s += zz.T @ zz
        for j in range(1, min(lag, length - 1) + 1):
            g = zz[j:].T @ zz[:-j]
            s += (1.0 - j / (lag + 1.0)) * (g + g.T)
    cov: FloatArray = a @ s @ a
    return cov


def _direction_levels(p: FloatArray, w_phi: float) -> FloatArray:
    """(Fc+, Fc-, Fc+ - Fc-) in V from the 11 coefficients of both regressions.

    Fc is the w_phi-weighted mean of the two equations' c / b; dF (half the asymmetry)
    and th0 solve k1 = a23 th0 + b21 dF, k2 = a43 th0 + b41 dF.
    """
    a23, b21, c1, k1 = p[0], p[1], p[2], p[3]
    a43, b41, c2, k2 = p[5], p[6], p[7], p[8]
    fc = w_phi * c1 / b21 + (1.0 - w_phi) * c2 / b41
    det = a23 * b41 - a43 * b21
    d_f = (a23 * k2 - a43 * k1) / det if abs(det) > 1e-12 else math.nan
    return np.array([fc + d_f, fc - d_f, 2.0 * d_f])


def _delta_method(func: Any, p: FloatArray, cov: FloatArray) -> tuple[FloatArray, FloatArray]:
    """func(p) and its covariance J cov J^T (central-difference Jacobian J)."""
    value = np.asarray(func(p), dtype=np.float64)
    jac = np.zeros((value.size, p.size))
    for j in range(p.size):
        step = 1e-6 * max(abs(float(p[j])), 1e-3)
        hi, lo = p.copy(), p.copy()
        hi[j] += step
        lo[j] -= step
        jac[:, j] = (np.asarray(func(hi)) - np.asarray(func(lo))) / (2.0 * step)
    out: FloatArray = jac @ cov @ jac.T
    return value, out


def _holding_maxima(w: FloatArray, theta: FloatArray, u: FloatArray, usable: BoolArray,
                    a23: float, b21: float, stick_velocity: float, min_len: int = 20,
                    tail: int = 10) -> tuple[FloatArray, FloatArray]:
    """Largest holding torque |u + (a23 / b21) theta| (V) of each stuck stretch, and its sign.

    Stuck stretches: at least ``min_len`` samples (20 ms) with |w| < stick_velocity / 2
    (w: the 100 Hz velocity, rad/s). The last ``tail`` samples (10 ms) of each are dropped
    (the arm may already be breaking loose below the velocity noise). The sign (+1, -1) of
    the torque at the maximum is the direction the arm would break away to.
    """
    stuck = (np.abs(w) < 0.5 * stick_velocity) & usable & np.isfinite(w)
    maxima: list[float] = []
    signs: list[float] = []
    for a, b in _segments(stuck, min_len):
        if b - tail <= a:
            continue
        torque = u[a:b - tail] + a23 / b21 * theta[a:b - tail]
        i = int(np.argmax(np.abs(torque)))
        maxima.append(float(abs(torque[i])))
        signs.append(1.0 if torque[i] >= 0.0 else -1.0)
    return np.asarray(maxima, dtype=np.float64), np.asarray(signs, dtype=np.float64)


def _breakaway(maxima: FloatArray, rng: np.random.Generator, resamples: int
               ) -> tuple[float, float, float]:
    """(upper quartile of ``maxima``, 95 % percentile-bootstrap interval); NaN if empty.

    With a PRBS input most stretches end by a jump of u well past Fs, so their maxima
    scatter below Fs: the upper quartile, not the median.
    """
    if maxima.size == 0:
        return math.nan, math.nan, math.nan
    level = float(np.percentile(maxima, 75.0))
    draws = rng.choice(maxima, size=(resamples, maxima.size), replace=True)
    boot = np.percentile(draws, 75.0, axis=1)
    return level, float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))


def _decide_fs(stat: tuple[float, float, float], stretches: int, fc: float,
               min_breakaways: int, where: str) -> tuple[float, str]:
    """(Fs to write, note or ''): the breakaway level when its interval is above
    STICTION_MARGIN x fc, else fc (see the module docstring for why it usually is not)."""
    level, lo, hi = stat
    if stretches < min_breakaways:
        return fc, (f'{where}{stretches} stuck stretches (< {min_breakaways}): Fs not '
                    f'identified, Fs = Fc written{" for this direction" if where else ""}')
    if lo > STICTION_MARGIN * fc:
        return level, ''
    text = (f'{where}breakaway level {level:.3g} V (95 % bootstrap interval {lo:.3g} to '
            f'{hi:.3g} V, {stretches} stretches) is not resolved above {STICTION_MARGIN:g} '
            f'x Fc = {STICTION_MARGIN * fc:.3g} V: Fs = Fc (and lugre.alpha1 = 0) written')
    if not where:
        text += ('. From a PRBS excitation the stretches end by u steps past Fs and u '
                 'carries the tachometer noise, so Fs - Fc below ~20 % of Fc is within the '
                 'scatter; a slow torque ramp through breakaway from rest would show it '
                 '(furuta_core.identify, docs/observer.md)')
    return fc, text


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
        '(the symmetric levels below are their mean; furuta identify --dir-out writes '
        'the *_dir values)',
    ]
    lines += [f'# note: {n}' for n in ident.notes]
    lines += _tree_lines(ident.parameters())
    return '\n'.join(lines) + '\n'


def direction_params_yaml(ident: Identification, source: str = '') -> str:
    """A parameter file fragment with the ``*_dir`` values, to load after params_yaml's.

    E.g. ``furuta run --params identified.yaml --params identified_dir.yaml``.
    """
    d = ident.per_direction

    def ci(name: str, key: str) -> str:
        lo, hi = d[name][key]['ci95']
        return f'{d[name][key]["value"]:.4g} V [{lo:.4g}, {hi:.4g}]'

    asym = d['fc_asymmetry']
    lines = [
        '# Per-direction friction levels [towards +phi, towards -phi] identified by '
        '`furuta identify`' + (f' from {source}' if source else ''),
        f'# Fc+ {ci("fc", "pos")}, Fc- {ci("fc", "neg")} (95 %, {d["method"]["fc"]})',
        f'# Fc+ - Fc- = {asym["value"]:.4g} V [{asym["ci95"][0]:.4g}, {asym["ci95"][1]:.4g}]'
        + (': significant' if asym['significant'] else ': not significant (0 inside)'),
    ]
    for key, word in (('pos', '+'), ('neg', '-')):
        f = d['fs'][key]
        lo, hi = f['breakaway_ci95']
        lines.append(f'# Fs{word}: breakaway level {f["breakaway_level"]:.4g} V [{lo:.4g}, '
                     f'{hi:.4g}] ({d["method"]["fs"]}), '
                     + ('written' if f['resolved'] else 'not resolved: Fs = Fc written'))
    lines += _tree_lines(ident.direction_parameters())
    return '\n'.join(lines) + '\n'


def _tree_lines(tree: Mapping[str, Mapping[str, float | Sequence[float]]]) -> list[str]:
    """{node: {dotted name: value}} as ROS 2 parameter file lines."""
    lines: list[str] = []
    for node, values in tree.items():
        lines.append(f'{node}:')
        lines.append('  ros__parameters:')
        groups: dict[str, list[tuple[str, float | Sequence[float]]]] = {}
        for name, v in values.items():
            group, leaf = name.split('.', 1)
            groups.setdefault(group, []).append((leaf, v))
        for group, items in groups.items():
            lines.append(f'    {group}:')
            lines += [f'      {leaf}: {_yaml_value(v)}' for leaf, v in items]
    return lines


def _yaml_value(v: float | Sequence[float]) -> str:
    if isinstance(v, (int, float)):
        return _yaml_float(float(v))
    return '[' + ', '.join(_yaml_float(float(x)) for x in v) + ']'


def _yaml_float(v: float) -> str:
    if not math.isfinite(v):
        raise InputError(f'cannot write a non-finite parameter value {v}')
    text = repr(float(v))
    return text if ('.' in text or 'e' in text) else text + '.0'
