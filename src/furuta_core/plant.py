"""The simulated plant: nonlinear Furuta dynamics + arm friction, integrated over one sample.

:class:`Plant` advances the nonlinear model of model.py (state x = (phi, phi_dot, theta,
theta_dot) in rad, rad/s) by one sample ``period`` (s) with the input u (V) held (ZOH),
in ``substeps`` fixed-step RK4 sub-steps. The arm torque is u + arm_torque - F (V, input
scale 1, see model.py); pendulum_torque (V) acts on the pendulum joint.

Friction F (V) on the arm joint:

* StaticFriction with stick-slip: while stuck the arm is held (phi_dot = 0, F = F_bar,
  the holding torque) as long as |F_bar| <= breakaway(sign F_bar); checked at the start
  of every sub-step. F_bar is ``consts.holding_torque(theta, theta_dot, u + arm_torque)``
  plus the reaction of pendulum_torque, -c cos(theta) pendulum_torque / J1. Above it the
  arm breaks away in the direction of F_bar and the sliding law applies, with the
  direction fixed over the sub-step (so the sub-step is smooth). A sliding arm whose
  velocity crosses zero inside a sub-step is stopped there: the sub-step is redone up to
  the (linearly interpolated) crossing, the arm is held for the rest of it (phi_dot = 0,
  stuck) and re-checked at the next sub-step.
* LuGre: the bristle state z is integrated with the other states; no stick logic (the
  bristles do it). A sub-step is split where sigma0 |v| / g(v) exceeds 1 / h (fast arm).
* Viscous-only and no friction: smooth laws, no stick logic.

The inner loop uses plain floats and ``math`` (one step() of 10 sub-steps well under
200 us in CPython).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError, ParameterError, check_range
from .friction import FrictionLaw, LuGreFriction, NoFriction, StaticFriction
from .model import FloatArray, FurutaConstants

__all__ = ['Plant', 'PlantState']

_sin = math.sin
_cos = math.cos
_exp = math.exp
_isfinite = math.isfinite
_TWO_PI = 2.0 * math.pi
#: Largest |lambda| h of the fastest linear friction mode accepted (RK4 is stable to ~2.8).
_RK4_LIMIT = 2.5


@dataclass
class PlantState:
    """Plant state: angles (rad), rates (rad/s), LuGre bristle z (rad), stuck flag, t (s)."""

    phi: float
    phi_dot: float
    theta: float
    theta_dot: float
    z: float = 0.0
    stuck: bool = False
    t: float = 0.0

    def as_array(self) -> FloatArray:
        """(phi, phi_dot, theta, theta_dot) as a numpy array."""
        return np.array([self.phi, self.phi_dot, self.theta, self.theta_dot])


def _finite(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f'{name} must be a finite number, got {value!r}') from None
    if not _isfinite(v):
        raise InputError(f'{name} must be finite, got {v}')
    return v


def _slide(j0: float, j1: float, c: float, g: float, uu: float, tp: float, h: float,
           phi: float, w: float, th: float, thd: float, fcd: float, fsd: float, ivs2: float,
           fvp: float, fvn: float) -> tuple[float, float, float, float, float]:
    """One RK4 step of length h (s) of the sliding arm.

    Friction F(w) = fcd + fsd exp(-w^2 ivs2) + fv w with fv = fvp for w > 0 else fvn
    (fcd, fsd already signed with the sliding direction and drift-scaled).
    Returns (phi, phi_dot, theta, theta_dot, RK4-weighted mean friction over the step).
    """
    h2 = 0.5 * h
    # stage 1
    f1 = fcd + fsd * _exp(-w * w * ivs2) + (fvp if w > 0.0 else fvn) * w
    s = _sin(th)
    co = _cos(th)
    m11 = j0 + j1 * s * s
    m12 = c * co
    r1 = uu - f1 - 2.0 * j1 * s * co * w * thd + c * s * thd * thd
    r2 = j1 * s * co * w * w + g * s + tp
    idet = 1.0 / (m11 * j1 - m12 * m12)
    a1 = (j1 * r1 - m12 * r2) * idet
    b1 = (m11 * r2 - m12 * r1) * idet
    # stage 2
    w2 = w + h2 * a1
    th2 = th + h2 * thd
    thd2 = thd + h2 * b1
    f2 = fcd + fsd * _exp(-w2 * w2 * ivs2) + (fvp if w2 > 0.0 else fvn) * w2
    s = _sin(th2)
    co = _cos(th2)
    m11 = j0 + j1 * s * s
    m12 = c * co
    r1 = uu - f2 - 2.0 * j1 * s * co * w2 * thd2 + c * s * thd2 * thd2
    r2 = j1 * s * co * w2 * w2 + g * s + tp
    idet = 1.0 / (m11 * j1 - m12 * m12)
    a2 = (j1 * r1 - m12 * r2) * idet
    b2 = (m11 * r2 - m12 * r1) * idet
    # stage 3
    w3 = w + h2 * a2
    th3 = th + h2 * thd2
    thd3 = thd + h2 * b2
    f3 = fcd + fsd * _exp(-w3 * w3 * ivs2) + (fvp if w3 > 0.0 else fvn) * w3
    s = _sin(th3)
    co = _cos(th3)
    m11 = j0 + j1 * s * s
    m12 = c * co
    r1 = uu - f3 - 2.0 * j1 * s * co * w3 * thd3 + c * s * thd3 * thd3
    r2 = j1 * s * co * w3 * w3 + g * s + tp
    idet = 1.0 / (m11 * j1 - m12 * m12)
    a3 = (j1 * r1 - m12 * r2) * idet
    b3 = (m11 * r2 - m12 * r1) * idet
    # stage 4
    w4 = w + h * a3
    th4 = th + h * thd3
    thd4 = thd + h * b3
    f4 = fcd + fsd * _exp(-w4 * w4 * ivs2) + (fvp if w4 > 0.0 else fvn) * w4
    s = _sin(th4)
    co = _cos(th4)
    m11 = j0 + j1 * s * s
    m12 = c * co
    r1 = uu - f4 - 2.0 * j1 * s * co * w4 * thd4 + c * s * thd4 * thd4
    r2 = j1 * s * co * w4 * w4 + g * s + tp
    idet = 1.0 / (m11 * j1 - m12 * m12)
    a4 = (j1 * r1 - m12 * r2) * idet
    b4 = (m11 * r2 - m12 * r1) * idet
    h6 = h / 6.0
    return (phi + h6 * (w + 2.0 * (w2 + w3) + w4),
            w + h6 * (a1 + 2.0 * (a2 + a3) + a4),
            th + h6 * (thd + 2.0 * (thd2 + thd3) + thd4),
            thd + h6 * (b1 + 2.0 * (b2 + b3) + b4),
            (f1 + 2.0 * (f2 + f3) + f4) / 6.0)


def _hold(j1: float, c: float, g: float, uu: float, tp: float, h: float, th: float,
          thd: float) -> tuple[float, float, float]:
    """One RK4 step of length h (s) with the arm held (phi' = phi'' = 0).

    The pendulum is then a plain inverted pendulum, J1 th'' = G sin th + tp, and the
    friction is the holding torque F_bar. Returns (theta, theta_dot, mean F_bar).
    """
    h2 = 0.5 * h
    ij1 = 1.0 / j1
    s = _sin(th)
    b1 = (g * s + tp) * ij1
    f1 = uu + c * s * thd * thd - c * _cos(th) * b1
    th2 = th + h2 * thd
    thd2 = thd + h2 * b1
    s = _sin(th2)
    b2 = (g * s + tp) * ij1
    f2 = uu + c * s * thd2 * thd2 - c * _cos(th2) * b2
    th3 = th + h2 * thd2
    thd3 = thd + h2 * b2
    s = _sin(th3)
    b3 = (g * s + tp) * ij1
    f3 = uu + c * s * thd3 * thd3 - c * _cos(th3) * b3
    th4 = th + h * thd3
    thd4 = thd + h * b3
    s = _sin(th4)
    b4 = (g * s + tp) * ij1
    f4 = uu + c * s * thd4 * thd4 - c * _cos(th4) * b4
    h6 = h / 6.0
    return (th + h6 * (thd + 2.0 * (thd2 + thd3) + thd4),
            thd + h6 * (b1 + 2.0 * (b2 + b3) + b4),
            (f1 + 2.0 * (f2 + f3) + f4) / 6.0)


def _lugre(j0: float, j1: float, c: float, g: float, uu: float, tp: float, h: float,
           phi: float, w: float, th: float, thd: float, z: float, s0: float, s1: float,
           a0p: float, a0n: float, a1p: float, a1n: float, fvp: float, fvn: float,
           ivs2: float, sc: float) -> tuple[float, float, float, float, float, float]:
    """One RK4 step of length h (s) of the arm with LuGre friction (10), z included.

    Returns (phi, phi_dot, theta, theta_dot, z, RK4-weighted mean friction over the step).
    """
    h2 = 0.5 * h
    # stage 1
    if w >= 0.0:
        gv = (a0p + a1p * _exp(-w * w * ivs2)) * sc
        zd1 = w - s0 * w * z / gv
        f1 = s0 * z + s1 * zd1 + fvp * sc * w
    else:
        gv = (a0n + a1n * _exp(-w * w * ivs2)) * sc
        zd1 = w + s0 * w * z / gv
        f1 = s0 * z + s1 * zd1 + fvn * sc * w
    s = _sin(th)
    co = _cos(th)
    m11 = j0 + j1 * s * s
    m12 = c * co
    r1 = uu - f1 - 2.0 * j1 * s * co * w * thd + c * s * thd * thd
    r2 = j1 * s * co * w * w + g * s + tp
    idet = 1.0 / (m11 * j1 - m12 * m12)
    a1 = (j1 * r1 - m12 * r2) * idet
    b1 = (m11 * r2 - m12 * r1) * idet
    # stage 2
    w2 = w + h2 * a1
    th2 = th + h2 * thd
    thd2 = thd + h2 * b1
    z2 = z + h2 * zd1
    if w2 >= 0.0:
        gv = (a0p + a1p * _exp(-w2 * w2 * ivs2)) * sc
        zd2 = w2 - s0 * w2 * z2 / gv
        f2 = s0 * z2 + s1 * zd2 + fvp * sc * w2
    else:
        gv = (a0n + a1n * _exp(-w2 * w2 * ivs2)) * sc
        zd2 = w2 + s0 * w2 * z2 / gv
        f2 = s0 * z2 + s1 * zd2 + fvn * sc * w2
    s = _sin(th2)
    co = _cos(th2)
    m11 = j0 + j1 * s * s
    m12 = c * co
    r1 = uu - f2 - 2.0 * j1 * s * co * w2 * thd2 + c * s * thd2 * thd2
    r2 = j1 * s * co * w2 * w2 + g * s + tp
    idet = 1.0 / (m11 * j1 - m12 * m12)
    a2 = (j1 * r1 - m12 * r2) * idet
    b2 = (m11 * r2 - m12 * r1) * idet
    # stage 3
    w3 = w + h2 * a2
    th3 = th + h2 * thd2
    thd3 = thd + h2 * b2
    z3 = z + h2 * zd2
    if w3 >= 0.0:
        gv = (a0p + a1p * _exp(-w3 * w3 * ivs2)) * sc
        zd3 = w3 - s0 * w3 * z3 / gv
        f3 = s0 * z3 + s1 * zd3 + fvp * sc * w3
    else:
        gv = (a0n + a1n * _exp(-w3 * w3 * ivs2)) * sc
        zd3 = w3 + s0 * w3 * z3 / gv
        f3 = s0 * z3 + s1 * zd3 + fvn * sc * w3
    s = _sin(th3)
    co = _cos(th3)
    m11 = j0 + j1 * s * s
    m12 = c * co
    r1 = uu - f3 - 2.0 * j1 * s * co * w3 * thd3 + c * s * thd3 * thd3
    r2 = j1 * s * co * w3 * w3 + g * s + tp
    idet = 1.0 / (m11 * j1 - m12 * m12)
    a3 = (j1 * r1 - m12 * r2) * idet
    b3 = (m11 * r2 - m12 * r1) * idet
    # stage 4
    w4 = w + h * a3
    th4 = th + h * thd3
    thd4 = thd + h * b3
    z4 = z + h * zd3
    if w4 >= 0.0:
        gv = (a0p + a1p * _exp(-w4 * w4 * ivs2)) * sc
        zd4 = w4 - s0 * w4 * z4 / gv
        f4 = s0 * z4 + s1 * zd4 + fvp * sc * w4
    else:
        gv = (a0n + a1n * _exp(-w4 * w4 * ivs2)) * sc
        zd4 = w4 + s0 * w4 * z4 / gv
        f4 = s0 * z4 + s1 * zd4 + fvn * sc * w4
    s = _sin(th4)
    co = _cos(th4)
    m11 = j0 + j1 * s * s
    m12 = c * co
    r1 = uu - f4 - 2.0 * j1 * s * co * w4 * thd4 + c * s * thd4 * thd4
    r2 = j1 * s * co * w4 * w4 + g * s + tp
    idet = 1.0 / (m11 * j1 - m12 * m12)
    a4 = (j1 * r1 - m12 * r2) * idet
    b4 = (m11 * r2 - m12 * r1) * idet
    h6 = h / 6.0
    return (phi + h6 * (w + 2.0 * (w2 + w3) + w4),
            w + h6 * (a1 + 2.0 * (a2 + a3) + a4),
            th + h6 * (thd + 2.0 * (thd2 + thd3) + thd4),
            thd + h6 * (b1 + 2.0 * (b2 + b3) + b4),
            z + h6 * (zd1 + 2.0 * (zd2 + zd3) + zd4),
            (f1 + 2.0 * (f2 + f3) + f4) / 6.0)


class Plant:
    """Nonlinear Furuta pendulum with arm friction, one ``step`` per sample (ZOH input).

    ``state``: snapshot of the current :class:`PlantState`. ``friction_force``: the
    friction torque F (V) acting during the last sub-step (its RK4-weighted mean; the
    holding torque F_bar while stuck). Bad construction arguments raise ParameterError,
    non-finite run-time inputs InputError (the state is then left unchanged).
    """

    def __init__(self, consts: FurutaConstants, friction: FrictionLaw, period: float = 1e-3,
                 substeps: int = 10, initial: PlantState | None = None) -> None:
        if not isinstance(friction, (StaticFriction, LuGreFriction, NoFriction)):
            raise ParameterError(f'friction must be a friction law, got {friction!r}')
        self.period = check_range('period', period, 0.0, low_open=True)
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ParameterError(f'substeps={substeps!r} must be an integer in [1, inf)')
        j0 = check_range('j0', consts.j0, 0.0, low_open=True)
        j1 = check_range('j1', consts.j1, 0.0, low_open=True)
        c = check_range('c', consts.c)
        g = check_range('g', consts.g)
        if j0 * j1 - c * c <= 0.0:
            raise ParameterError(f'j0*j1 - c^2 = {j0 * j1 - c * c:g} must be > 0 '
                                 '(positive-definite inertia matrix)')
        self.consts = consts
        self.friction = friction
        self.substeps = substeps
        self._h = self.period / substeps
        self._c = (j0, j1, c, g)
        drift = friction.drift if not isinstance(friction, NoFriction) else None
        self._drift_amp = drift.amplitude if drift is not None else 0.0
        self._drift_w = _TWO_PI / drift.period if drift is not None else 0.0
        self._drift_phase = drift.phase if drift is not None else 0.0
        self._lugre = isinstance(friction, LuGreFriction)
        self._stick = isinstance(friction, StaticFriction) and friction.stick
        if isinstance(friction, StaticFriction):
            self._fc = (friction.fc.pos, friction.fc.neg)
            self._fs = (friction.fs.pos, friction.fs.neg)
            self._fv = (friction.viscous.pos, friction.viscous.neg)
            self._ivs2 = 1.0 / friction.stribeck_velocity ** 2
        elif isinstance(friction, LuGreFriction):
            self._fc = (friction.alpha0.pos, friction.alpha0.neg)
            self._fs = (friction.alpha1.pos, friction.alpha1.neg)   # alpha1 here
            self._fv = (friction.viscous.pos, friction.viscous.neg)
            self._ivs2 = 1.0 / friction.stribeck_velocity ** 2
        else:
            self._fc = self._fs = self._fv = (0.0, 0.0)
            self._ivs2 = 0.0
        self._check_step_size(j1 / (j0 * j1 - c * c))
        self.friction_force = 0.0
        self._phi = self._w = self._th = self._thd = self._z = 0.0
        self._stuck = False
        self._t0 = 0.0
        self._k = 0
        self.reset(initial if initial is not None else PlantState(0.0, 0.0, 0.0, 0.0))

    def _check_step_size(self, b_arm: float) -> None:
        """Refuse sub-steps too long for the fastest linear friction mode at rest."""
        law = self.friction
        fv = max(self._fv) * (1.0 + self._drift_amp)
        if isinstance(law, LuGreFriction):
            stiff, damp = law.sigma0 * b_arm, (law.sigma1 + fv) * b_arm
        else:
            stiff, damp = 0.0, fv * b_arm
        disc = damp * damp - 4.0 * stiff
        lam = 0.5 * (damp + math.sqrt(disc)) if disc >= 0.0 else math.sqrt(stiff)
        if lam * self._h > _RK4_LIMIT:
            need = math.ceil(lam * self.period / _RK4_LIMIT)
            raise ParameterError(
                f'substeps={self.substeps} is too few for this friction law: its fastest mode '
                f'has |lambda|*h = {lam * self._h:.3g} (allowed (0, {_RK4_LIMIT:g}]); '
                f'use substeps >= {need}')

    # --- state ----------------------------------------------------------------------

    @property
    def state(self) -> PlantState:
        """A snapshot of the current state (a new object; mutating it changes nothing)."""
        return PlantState(self._phi, self._w, self._th, self._thd, self._z, self._stuck,
                          self._t0 + self._k * self.period)

    def reset(self, state: PlantState) -> None:
        """Set the state. For a sticking law an arm at rest (phi_dot = 0) starts stuck."""
        phi = _finite('phi', state.phi)
        w = _finite('phi_dot', state.phi_dot)
        th = _finite('theta', state.theta)
        thd = _finite('theta_dot', state.theta_dot)
        z = _finite('z', state.z)
        t = _finite('t', state.t)
        if state.stuck and w != 0.0:
            raise InputError(f'stuck=True needs phi_dot == 0, got phi_dot={w}')
        self._phi, self._w, self._th, self._thd, self._z = phi, w, th, thd, z
        self._stuck = self._stick and w == 0.0
        self._t0, self._k = t, 0
        law = self.friction
        if isinstance(law, LuGreFriction):
            self.friction_force = law.force(w, z, t)
        else:
            self.friction_force = law.sliding_force(w, t)

    def push_pendulum(self, delta_theta_dot: float) -> None:
        """Impulsive disturbance: add ``delta_theta_dot`` (rad/s) to theta_dot."""
        self._thd += _finite('delta_theta_dot', delta_theta_dot)

    # --- integration ----------------------------------------------------------------

    def step(self, u: float, arm_torque: float = 0.0, pendulum_torque: float = 0.0
             ) -> PlantState:
        """Advance one sample with u (V) and the disturbance torques (V) held; new state."""
        uu = _finite('u', u) + _finite('arm_torque', arm_torque)
        tp = _finite('pendulum_torque', pendulum_torque)
        t = self._t0 + self._k * self.period
        if self._lugre:
            self._run_lugre(uu, tp, t)
        else:
            self._run_static(uu, tp, t)
        self._k += 1
        return self.state

    def _scale(self, t: float) -> float:
        if self._drift_amp == 0.0:
            return 1.0
        return 1.0 + self._drift_amp * _sin(self._drift_w * t + self._drift_phase)

    def _run_static(self, uu: float, tp: float, t: float) -> None:
        """Sub-steps for StaticFriction (with or without stick) and NoFriction."""
        j0, j1, c, g = self._c
        h = self._h
        stick = self._stick
        fcp, fcn = self._fc
        fsp, fsn = self._fs
        fvp, fvn = self._fv
        ivs2 = self._ivs2
        phi, w, th, thd = self._phi, self._w, self._th, self._thd
        stuck = self._stuck
        force = self.friction_force
        for i in range(self.substeps):
            sc = self._scale(t + i * h)
            if not stick:
                phi, w, th, thd, force = _slide(j0, j1, c, g, uu, tp, h, phi, w, th, thd,
                                                0.0, 0.0, 0.0, fvp * sc, fvn * sc)
                continue
            if stuck or w == 0.0:
                # holding torque F_bar: the friction that keeps phi'' = 0 while phi' = 0
                s = _sin(th)
                f_bar = uu + c * s * thd * thd - c * _cos(th) * (g * s + tp) / j1
                if f_bar >= 0.0:
                    d, fc, fs, fv = 1.0, fcp * sc, fsp * sc, fvp * sc
                else:
                    d, fc, fs, fv = -1.0, fcn * sc, fsn * sc, fvn * sc
                if abs(f_bar) <= fs:
                    th, thd, force = _hold(j1, c, g, uu, tp, h, th, thd)
                    w = 0.0
                    stuck = True
                    continue
                stuck = False            # breaks away towards d, from w = 0
                w = 0.0
            elif w > 0.0:
                d, fc, fs, fv = 1.0, fcp * sc, fsp * sc, fvp * sc
            else:
                d, fc, fs, fv = -1.0, fcn * sc, fsn * sc, fvn * sc
            fsd = d * (fs - fc)
            fcd = d * fc
            n_phi, n_w, n_th, n_thd, n_force = _slide(j0, j1, c, g, uu, tp, h, phi, w, th, thd,
                                                      fcd, fsd, ivs2, fv, fv)
            if n_w * d > 0.0:
                phi, w, th, thd, force = n_phi, n_w, n_th, n_thd, n_force
                continue
            # the velocity reached zero inside the sub-step: slide up to the (linearly
            # interpolated) crossing, stop there, hold the arm for the rest of the sub-step
            frac = w / (w - n_w) if w != 0.0 else 0.0
            if frac > 0.0:
                phi, w, th, thd, force = _slide(j0, j1, c, g, uu, tp, frac * h, phi, w, th,
                                                thd, fcd, fsd, ivs2, fv, fv)
            if frac < 1.0:
                th, thd, force = _hold(j1, c, g, uu, tp, (1.0 - frac) * h, th, thd)
            w = 0.0
            stuck = True
        self._phi, self._w, self._th, self._thd = phi, w, th, thd
        self._stuck = stuck
        self.friction_force = force

    def _run_lugre(self, uu: float, tp: float, t: float) -> None:
        """Sub-steps for LuGreFriction: z integrated with the mechanical states.

        The bristle relaxation rate sigma0 |v| / g(v) grows with speed; a sub-step where it
        exceeds 1 / h is split so that RK4 stays accurate and stable at any arm speed.
        """
        law = self.friction
        assert isinstance(law, LuGreFriction)
        j0, j1, c, g = self._c
        h = self._h
        s0 = law.sigma0
        s1 = law.sigma1
        a0p, a0n = self._fc
        a1p, a1n = self._fs
        fvp, fvn = self._fv
        ivs2 = self._ivs2
        phi, w, th, thd, z = self._phi, self._w, self._th, self._thd, self._z
        force = self.friction_force
        for i in range(self.substeps):
            sc = self._scale(t + i * h)
            if w >= 0.0:
                rate = s0 * w / ((a0p + a1p * _exp(-w * w * ivs2)) * sc)
            else:
                rate = -s0 * w / ((a0n + a1n * _exp(-w * w * ivs2)) * sc)
            if rate * h <= 1.0:
                phi, w, th, thd, z, force = _lugre(j0, j1, c, g, uu, tp, h, phi, w, th, thd, z,
                                                   s0, s1, a0p, a0n, a1p, a1n, fvp, fvn, ivs2,
                                                   sc)
                continue
            m = math.ceil(rate * h)
            hm = h / m
            for _ in range(m):
                phi, w, th, thd, z, force = _lugre(j0, j1, c, g, uu, tp, hm, phi, w, th, thd,
                                                   z, s0, s1, a0p, a0n, a1p, a1n, fvp, fvn,
                                                   ivs2, sc)
        self._phi, self._w, self._th, self._thd, self._z = phi, w, th, thd, z
        self.friction_force = force
