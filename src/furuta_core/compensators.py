"""Friction compensators: the estimate F_hat added to the linear control, u = u_bar + F_hat.

Each compensator maps the state x = (phi, phi_dot, theta, theta_dot) of sample k (rad,
rad/s) and the linear control u_bar of sample k (V) to F_hat_k (V), and advances its own
state to sample k + 1. ``step`` is called at 1 kHz inside ROS callbacks: it uses plain
floats and ``math`` only (no numpy, no python-control).

The interface every compensator implements, the five built-in ones and any plugin, is in
:mod:`furuta_core.compensator_api` (re-exported here); discovery in
:mod:`furuta_core.plugins` (docs/compensators.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from .compensator_api import (
    Compensator,
    CompensatorContext,
    CompensatorFactory,
    CompensatorParameter,
    ContainedCompensator,
    StateLike,
    _isfinite,
    _param,
    _state,
)
from .design import cancel_pair, designed_observer_gain, spr_check
from .errors import InputError, ParameterError, SPRError, check_range
from .model import LinearModel
from .params import ParamValue

__all__ = [
    'Compensator', 'CompensatorContext', 'CompensatorFactory', 'CompensatorParameter',
    'ContainedCompensator', 'CoulombCompensator', 'LuGreFeedbackObserver', 'LuGreObserver',
    'NoCompensator', 'StateLike', 'StictionCompensator', 'compensator_from_params',
]

class _BuiltIn:
    """The factory side of the five built-in methods: no parameters of their own prefix
    (theirs are the node's coulomb.*, stiction.*, lugre.*), built by compensator_from_params'
    arithmetic of the paper's (7), (9), (11), (12)."""

    name: str
    parameters: ClassVar[tuple[CompensatorParameter, ...]] = ()

    @classmethod
    def from_params(cls, params: Mapping[str, ParamValue], context: CompensatorContext
                    ) -> Compensator:
        """The built-in ``cls.name`` from the node's shared parameters (``params`` is empty)."""
        return _builtin(cls.name, context.values, context.gain_L)


class NoCompensator(_BuiltIn):
    """No compensation: F_hat = 0 V (inputs still checked)."""

    name: str = 'none'

    def step(self, x: StateLike, u_bar: float) -> float:
        """Return 0.0 V after checking x and u_bar."""
        _state(x, u_bar)
        return 0.0

    def reset(self) -> None:
        """Nothing to reset."""

    @property
    def observer_state(self) -> float | None:
        """None: memoryless."""
        return None


class CoulombCompensator(_BuiltIn):
    """Coulomb compensation (7): Fc sign(phi_dot), linear Fc phi_dot / delta_v inside delta_v.

    fc in V (>= 0) for phi_dot > 0, fc_neg for phi_dot < 0 (default: fc, the paper's
    symmetric (7)); delta_v in rad/s (> 0).
    """

    name: str = 'coulomb'

    def __init__(self, fc: float, delta_v: float, fc_neg: float | None = None) -> None:
        self.fc = check_range('fc', fc, low=0.0)
        self.fc_neg = self.fc if fc_neg is None else check_range('fc_neg', fc_neg, low=0.0)
        self.delta_v = check_range('delta_v', delta_v, low=0.0, low_open=True)

    def step(self, x: StateLike, u_bar: float) -> float:
        """F_hat (V) of (7) at v = phi_dot."""
        v = _state(x, u_bar)[1]
        if v > self.delta_v:
            return self.fc
        if v < -self.delta_v:
            return -self.fc_neg
        return (self.fc if v >= 0.0 else self.fc_neg) * v / self.delta_v

    def reset(self) -> None:
        """Nothing to reset."""

    @property
    def observer_state(self) -> float | None:
        """None: memoryless."""
        return None


class StictionCompensator(_BuiltIn):
    """Coulomb + stiction compensation (9).

    |phi_dot| <= velocity_threshold (rad/s) counts as phi_dot = 0: F_hat = Fs sign(F_bar)
    with F_bar = a23 theta + b21 u_bar (0 when F_bar == 0); otherwise Fc sign(phi_dot).
    fc, fs in V with fs >= fc >= 0 towards +phi, fc_neg, fs_neg towards -phi (default:
    fc, fs, the paper's symmetric (9)); a23 < 0 (1/s^2), b21 > 0 (rad/(V s^2)).
    """

    name: str = 'stiction'

    def __init__(self, fc: float, fs: float, velocity_threshold: float, a23: float,
                 b21: float, fc_neg: float | None = None, fs_neg: float | None = None
                 ) -> None:
        self.fc = check_range('fc', fc, low=0.0)
        self.fs = check_range('fs', fs, low=0.0)
        self.fc_neg = self.fc if fc_neg is None else check_range('fc_neg', fc_neg, low=0.0)
        self.fs_neg = self.fs if fs_neg is None else check_range('fs_neg', fs_neg, low=0.0)
        for name, fs_, fc_ in (('fs', self.fs, self.fc), ('fs_neg', self.fs_neg, self.fc_neg)):
            if fs_ < fc_:
                raise ParameterError(f'{name}={fs_:g} is outside the allowed range [fc, inf) '
                                     f'= [{fc_:g}, inf): stiction needs fs >= fc per direction')
        self.velocity_threshold = check_range('velocity_threshold', velocity_threshold,
                                              low=0.0)
        self.a23 = check_range('a23', a23, high=0.0, high_open=True)
        self.b21 = check_range('b21', b21, low=0.0, low_open=True)

    def resultant(self, theta: float, u_bar: float) -> float:
        """F_bar = a23 theta + b21 u_bar (rad/s^2): the arm acceleration if friction were 0."""
        return self.a23 * theta + self.b21 * u_bar

    def step(self, x: StateLike, u_bar: float) -> float:
        """F_hat (V) of (9)."""
        _, v, theta, _ = _state(x, u_bar)
        if v > self.velocity_threshold:
            return self.fc
        if v < -self.velocity_threshold:
            return -self.fc_neg
        f_bar = self.a23 * theta + self.b21 * float(u_bar)
        if f_bar > 0.0:
            return self.fs
        if f_bar < 0.0:
            return -self.fs_neg
        return 0.0

    def reset(self) -> None:
        """Nothing to reset."""

    @property
    def observer_state(self) -> float | None:
        """None: memoryless."""
        return None


class LuGreObserver(_BuiltIn):
    """Open-loop LuGre observer (11), discretised exactly for v = phi_dot held over a period.

    dz/dt = v - (epsilon + sigma0 |v| / g(v)) z,  g(v) = alpha0 + alpha1 exp(-(v/vs)^2),
    F_hat = sigma0 z + sigma1 dz/dt. Units: alpha0, alpha1 in V (for v > 0; alpha0_neg,
    alpha1_neg for v < 0, default alpha0, alpha1: the paper's symmetric g); sigma0 in V/rad;
    sigma1 in V s/rad; stribeck_velocity vs in rad/s; epsilon in 1/s; period in s; z in rad.
    """

    name: str = 'lugre'

    def __init__(self, alpha0: float, alpha1: float, sigma0: float, sigma1: float,
                 stribeck_velocity: float, epsilon: float = 0.0,
                 period: float = 1e-3, alpha0_neg: float | None = None,
                 alpha1_neg: float | None = None) -> None:
        self.alpha0 = check_range('alpha0', alpha0, low=0.0, low_open=True)
        self.alpha1 = check_range('alpha1', alpha1, low=0.0)
        self.alpha0_neg = self.alpha0 if alpha0_neg is None else check_range(
            'alpha0_neg', alpha0_neg, low=0.0, low_open=True)
        self.alpha1_neg = self.alpha1 if alpha1_neg is None else check_range(
            'alpha1_neg', alpha1_neg, low=0.0)
        self.sigma0 = check_range('sigma0', sigma0, low=0.0, low_open=True)
        self.sigma1 = check_range('sigma1', sigma1, low=0.0)
        self.stribeck_velocity = check_range('stribeck_velocity', stribeck_velocity, low=0.0,
                                             low_open=True)
        self.epsilon = check_range('epsilon', epsilon, low=0.0)
        self.period = check_range('period', period, low=0.0, low_open=True)
        self._z = 0.0

    @property
    def observer_state(self) -> float:
        """z_hat (rad) for the next sample."""
        return self._z

    def reset(self) -> None:
        """z_hat = 0."""
        self._z = 0.0

    def g(self, v: float) -> float:
        """g(v) = alpha0 + alpha1 exp(-(v/vs)^2) (V)."""
        r = v / self.stribeck_velocity
        if v < 0.0:
            return self.alpha0_neg + self.alpha1_neg * math.exp(-r * r)
        return self.alpha0 + self.alpha1 * math.exp(-r * r)

    def _advance(self, v: float, w: float) -> float:
        """F_hat_k for dz/dt = v + w - a(v) z; then z_hat advances exactly over one period."""
        r = v / self.stribeck_velocity
        if v < 0.0:
            g = self.alpha0_neg + self.alpha1_neg * math.exp(-r * r)
        else:
            g = self.alpha0 + self.alpha1 * math.exp(-r * r)
        a = self.epsilon + self.sigma0 * abs(v) / g
        z = self._z
        drive = v + w
        f_hat = self.sigma0 * z + self.sigma1 * (drive - a * z)
        if a > 0.0:
            ah = a * self.period
            z_next = z * math.exp(-ah) - drive * math.expm1(-ah) / a
        else:
            z_next = z + drive * self.period
        if not _isfinite(z_next) or not _isfinite(f_hat):
            raise InputError(f'LuGre observer diverged (z_hat={z_next}, F_hat={f_hat}); '
                             'state kept')
        self._z = z_next
        return f_hat

    def step(self, x: StateLike, u_bar: float) -> float:
        """F_hat_k (V) from z_hat_k and v = phi_dot_k; advances z_hat to sample k + 1."""
        return self._advance(_state(x, u_bar)[1], 0.0)


class LuGreFeedbackObserver(LuGreObserver):
    """LuGre observer with state feedback (12), e = K x.

    dz/dt = v - (epsilon + sigma0 |v| / g(v)) z - k K x; F_hat = sigma0 z + sigma1 dz/dt.
    epsilon = 0 is the paper's (12); k = 0 or K = 0 is the open-loop observer (11).
    K should make G(s) of (14) SPR (design.robust_observer_gain); it is not checked here.
    """

    name: str = 'lugre_feedback'

    def __init__(self, alpha0: float, alpha1: float, sigma0: float, sigma1: float,
                 stribeck_velocity: float, epsilon: float = 0.0, k: float = 1.0,
                 K: Sequence[float] | NDArray[np.float64] = (0.0, 0.0, 0.0, 0.0),
                 period: float = 1e-3, alpha0_neg: float | None = None,
                 alpha1_neg: float | None = None) -> None:
        super().__init__(alpha0, alpha1, sigma0, sigma1, stribeck_velocity, epsilon, period,
                         alpha0_neg, alpha1_neg)
        self.k = check_range('k', k, low=0.0)
        if isinstance(K, (str, bytes)) or not hasattr(K, '__len__') or len(K) != 4:
            raise ParameterError(f'K must have 4 values, got {K!r}')
        gains = tuple(check_range(f'K[{i}]', value) for i, value in enumerate(K))
        self.K = gains
        self._kk = tuple(self.k * g for g in gains)

    def step(self, x: StateLike, u_bar: float) -> float:
        """F_hat_k (V) from z_hat_k, v = phi_dot_k and e_k = K x_k; advances z_hat."""
        phi, v, theta, theta_dot = _state(x, u_bar)
        k0, k1, k2, k3 = self._kk
        return self._advance(v, -(k0 * phi + k1 * v + k2 * theta + k3 * theta_dot))


def _directional(values: Mapping[str, Any], name: str) -> tuple[float, float | None]:
    """(level towards +phi, level towards -phi or None) from ``name`` and ``name_dir``.

    A non-empty ``<name>_dir`` [pos, neg] replaces ``name``; empty means symmetric (None).
    """
    per_direction = values.get(f'{name}_dir', [])
    if isinstance(per_direction, Sequence) and len(per_direction) == 2:
        return float(per_direction[0]), float(per_direction[1])
    if isinstance(per_direction, Sequence) and len(per_direction) not in (0, 2):
        raise ParameterError(f'{name}_dir must be empty or [towards +phi, towards -phi], got '
                             f'{list(per_direction)}')
    return float(_param(values, name)), None


def compensator_from_params(values: Mapping[str, Any],
                            gain_L: Sequence[float] | NDArray[np.float64]) -> Compensator:
    """Build the compensator chosen by ``method``: a built-in or a registered plugin.

    ``values`` holds the dotted names of the friction_compensator parameters (e.g. from
    params.resolve); ``gain_L`` is the controller's L. ``method`` may be any name of the
    entry-point group ``furuta.compensators`` (furuta_core.plugins); a plugin's
    compensator comes wrapped in a ContainedCompensator. For 'lugre_feedback' an empty
    ``lugre.K`` is designed by design.designed_observer_gain (lugre.spr_design: robust or
    cancel); an explicit K must make G(s) of (14) SPR, else SPRError.
    """
    from .plugins import registry

    return registry().get(str(_param(values, 'method'))).build(values, gain_L)


def _builtin(method: str, values: Mapping[str, Any],
             gain_L: Sequence[float] | NDArray[np.float64]) -> Compensator:
    """One of the five built-in methods from the node's shared parameters."""
    if method == 'none':
        return NoCompensator()
    fc, fc_neg = _directional(values, 'coulomb.fc')
    if method == 'coulomb':
        return CoulombCompensator(fc, _param(values, 'coulomb.delta_v'), fc_neg)
    if method == 'stiction':
        fs, fs_neg = _directional(values, 'stiction.fs')
        return StictionCompensator(fc, fs, _param(values, 'stiction.velocity_threshold'),
                                   _param(values, 'model.a23'), _param(values, 'model.b21'),
                                   fc_neg, fs_neg)
    if method not in ('lugre', 'lugre_feedback'):
        raise ParameterError(f'{method!r} is not a built-in compensator')
    alpha0, alpha0_neg = _directional(values, 'lugre.alpha0')
    alpha1, alpha1_neg = _directional(values, 'lugre.alpha1')
    common = dict(alpha0=alpha0, alpha1=alpha1,
                  sigma0=_param(values, 'lugre.sigma0'), sigma1=_param(values, 'lugre.sigma1'),
                  stribeck_velocity=_param(values, 'lugre.stribeck_velocity'),
                  epsilon=_param(values, 'lugre.epsilon'), period=_param(values, 'period'),
                  alpha0_neg=alpha0_neg, alpha1_neg=alpha1_neg)
    if method == 'lugre':
        return LuGreObserver(**common)
    model = LinearModel(a23=_param(values, 'model.a23'), a43=_param(values, 'model.a43'),
                        b21=_param(values, 'model.b21'), b41=_param(values, 'model.b41'))
    explicit = _param(values, 'lugre.K')
    sigma0 = check_range('lugre.sigma0', common['sigma0'], low=0.0, low_open=True)
    sigma1 = check_range('lugre.sigma1', common['sigma1'], low=0.0)
    if len(explicit) > 0:
        gains = [float(v) for v in explicit]
        report = spr_check(model, gain_L, gains, sigma0, sigma1)
        if not report.is_spr:
            raise SPRError(f'lugre.K = {gains} does not make G(s) of (14) strictly positive '
                           f'real: {report.reason}')
    else:
        cancel = None
        if 'design.omega1' in values and 'design.zeta1' in values:
            cancel = cancel_pair(model, gain_L, values['design.omega1'], values['design.zeta1'])
        gains = [float(v) for v in designed_observer_gain(values, model, gain_L, cancel)]
    return LuGreFeedbackObserver(**common, k=_param(values, 'lugre.k'), K=gains)


#: The five built-ins implement the interface (mypy checks the class objects against it).
BUILTIN_FACTORIES: tuple[CompensatorFactory, ...] = (
    NoCompensator, CoulombCompensator, StictionCompensator, LuGreObserver,
    LuGreFeedbackObserver)
