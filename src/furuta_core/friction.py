"""Friction laws of the *plant* (the arm joint), as the simulator applies them.

Every level is in V (the units of u), velocities in rad/s. Every law can be asymmetric
(its own levels for motion towards +phi and -phi) and can drift slowly: all force levels
(Coulomb, static, viscous; LuGre alpha0, alpha1, viscous) are multiplied by
``drift.scale(t) = 1 + amplitude * sin(2 pi t / period + phase)``. The bristle stiffness
sigma0 and damping sigma1 of LuGre are not levels and do not drift.

* :class:`StaticFriction`: memoryless laws with true stick-slip, Coulomb (6) and
  Coulomb + stiction (8) with a Stribeck curve between them, plus viscous friction.
  The stick logic itself (``F = F_bar`` while stuck) lives in :class:`plant.Plant`.
* :class:`LuGreFriction`: the dynamic law (10) with an optional viscous term.
* :class:`NoFriction` / :data:`NO_FRICTION`: a frictionless joint.

These are not the compensators (see compensators.py): the compensators keep the paper's
parameters while the plant may differ, which is the point of the experiment.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import ClassVar, TypeAlias

from .errors import ParameterError, check_range
from .params import ParamValue

__all__ = [
    'LAWS', 'NO_FRICTION', 'Directional', 'Drift', 'FrictionLaw', 'LuGreFriction',
    'NoFriction', 'StaticFriction', 'friction_from_params',
]

#: The values of the simulator parameter ``friction.law``.
LAWS = ('none', 'coulomb', 'stiction', 'viscous', 'lugre')

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Drift:
    """Slow multiplicative drift of the friction levels.

    amplitude: relative amplitude in [0, 0.9]; period: s, > 0; phase: rad.
    """

    amplitude: float = 0.0
    period: float = 60.0
    phase: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, 'amplitude',
                           check_range('drift_amplitude', self.amplitude, 0.0, 0.9))
        object.__setattr__(self, 'period',
                           check_range('drift_period', self.period, 0.0, low_open=True))
        object.__setattr__(self, 'phase', check_range('drift_phase', self.phase))

    def scale(self, t: float) -> float:
        """Factor multiplying every friction level at time ``t`` (s); in [0.1, 1.9]."""
        if self.amplitude == 0.0:
            return 1.0
        return 1.0 + self.amplitude * math.sin(_TWO_PI * t / self.period + self.phase)


@dataclass(frozen=True)
class Directional:
    """A value with one setting per direction of motion: ``pos`` towards +phi, ``neg`` -phi."""

    pos: float
    neg: float

    @classmethod
    def of(cls, value: float | Directional) -> Directional:
        """``value`` itself if Directional, else the symmetric Directional(value, value)."""
        if isinstance(value, Directional):
            return value
        return cls(value, value)

    def at(self, direction: float) -> float:
        """``pos`` for direction > 0, ``neg`` for direction < 0 (and ``pos`` for 0)."""
        return self.neg if direction < 0.0 else self.pos


def _levels(name: str, value: Directional, low: float | Directional = 0.0,
            low_open: bool = False) -> Directional:
    """``value`` checked per direction against ``low``; errors name ``<name>_pos/_neg``."""
    lo = Directional.of(low)
    return Directional(
        check_range(f'{name}_pos', value.pos, lo.pos, low_open=low_open),
        check_range(f'{name}_neg', value.neg, lo.neg, low_open=low_open))


@dataclass(frozen=True)
class StaticFriction:
    """Memoryless friction with true stick-slip (the plant applies the stick logic).

    Sliding at velocity v (rad/s) the force (V) opposing the motion has the magnitude
    ``F_kin(|v|) = fc + (fs - fc) exp(-(v/vs)^2) + fv |v|`` with the levels of the
    direction of v; at rest the arm sticks while the holding torque is at most ``fs``.

    fc: Coulomb level per direction (V), >= 0. fs: breakaway level (V), >= fc.
    viscous: fv (V s/rad), >= 0. stribeck_velocity: vs (rad/s), > 0.
    stick: False only for a purely viscous law (fc = fs = 0), which never sticks.
    Constructors: :meth:`coulomb`, :meth:`stiction`, :meth:`viscous_only` (not
    ``viscous``: that name is the field).
    """

    kind: ClassVar[str] = 'static'

    fc: Directional
    fs: Directional
    viscous: Directional = field(default_factory=lambda: Directional(0.0, 0.0))
    stribeck_velocity: float = 0.01
    drift: Drift = field(default_factory=Drift)
    stick: bool = True

    def __post_init__(self) -> None:
        fc = _levels('fc', self.fc)
        object.__setattr__(self, 'fc', fc)
        object.__setattr__(self, 'fs', _levels('fs', self.fs, fc))
        object.__setattr__(self, 'viscous', _levels('viscous', self.viscous))
        object.__setattr__(self, 'stribeck_velocity', check_range(
            'stribeck_velocity', self.stribeck_velocity, 0.0, low_open=True))
        if not isinstance(self.drift, Drift):
            raise ParameterError(f'drift must be a Drift, got {self.drift!r}')
        if not self.stick and max(fc.pos, fc.neg, self.fs.pos, self.fs.neg) > 0.0:
            raise ParameterError(
                'stick=False is only for a purely viscous law: fc_pos, fc_neg, fs_pos and '
                f'fs_neg must all be 0, got fc={fc}, fs={self.fs}')

    @classmethod
    def coulomb(cls, fc_pos: float, fc_neg: float | None = None, *,
                viscous: float | Directional = 0.0, drift: Drift | None = None
                ) -> StaticFriction:
        """Coulomb friction (6) with sticking below the same level (fs = fc), V."""
        fc = Directional(fc_pos, fc_pos if fc_neg is None else fc_neg)
        return cls(fc, fc, Directional.of(viscous), drift=drift or Drift())

    @classmethod
    def stiction(cls, fc: float | Directional, fs: float | Directional, *,
                 viscous: float | Directional = 0.0, stribeck_velocity: float = 0.01,
                 drift: Drift | None = None) -> StaticFriction:
        """Coulomb + stiction (8): sticks below fs, slides at fc (Stribeck curve vs), V."""
        return cls(Directional.of(fc), Directional.of(fs), Directional.of(viscous),
                   stribeck_velocity, drift or Drift())

    @classmethod
    def viscous_only(cls, b: float | Directional, *, drift: Drift | None = None
                     ) -> StaticFriction:
        """Purely viscous friction F = b v (b in V s/rad); never sticks."""
        zero = Directional(0.0, 0.0)
        return cls(zero, zero, Directional.of(b), drift=drift or Drift(), stick=False)

    def sliding_force(self, v: float, t: float) -> float:
        """Friction (V) on an arm sliding at ``v`` (rad/s) at time ``t`` (s); 0 at v == 0."""
        if v == 0.0:
            return 0.0
        fc = self.fc.at(v)
        fs = self.fs.at(v)
        x = v / self.stribeck_velocity
        mag = fc + (fs - fc) * math.exp(-x * x) + self.viscous.at(v) * abs(v)
        return math.copysign(mag * self.drift.scale(t), v)

    def breakaway(self, direction: float, t: float) -> float:
        """Static level fs (V) towards ``direction`` (sign) at time ``t`` (s), with drift."""
        return self.fs.at(direction) * self.drift.scale(t)


@dataclass(frozen=True)
class LuGreFriction:
    """The LuGre law (10): z' = v - sigma0 |v| z / g(v), F = sigma0 z + sigma1 z' + fv v.

    g(v) = alpha0 + alpha1 exp(-(v/vs)^2) with the levels of the direction of v (V).
    alpha0 > 0, alpha1 >= 0 (V); sigma0 > 0 (V/rad); sigma1 >= 0 (V s/rad);
    viscous fv >= 0 (V s/rad); stribeck_velocity vs > 0 (rad/s). z is in rad.
    """

    kind: ClassVar[str] = 'lugre'

    alpha0: Directional
    alpha1: Directional
    sigma0: float
    sigma1: float
    viscous: Directional = field(default_factory=lambda: Directional(0.0, 0.0))
    stribeck_velocity: float = 0.01
    drift: Drift = field(default_factory=Drift)

    def __post_init__(self) -> None:
        object.__setattr__(self, 'alpha0', _levels('alpha0', self.alpha0, low_open=True))
        object.__setattr__(self, 'alpha1', _levels('alpha1', self.alpha1))
        object.__setattr__(self, 'sigma0', check_range('sigma0', self.sigma0, 0.0,
                                                       low_open=True))
        object.__setattr__(self, 'sigma1', check_range('sigma1', self.sigma1, 0.0))
        object.__setattr__(self, 'viscous', _levels('viscous', self.viscous))
        object.__setattr__(self, 'stribeck_velocity', check_range(
            'stribeck_velocity', self.stribeck_velocity, 0.0, low_open=True))
        if not isinstance(self.drift, Drift):
            raise ParameterError(f'drift must be a Drift, got {self.drift!r}')

    def g(self, v: float, t: float) -> float:
        """Stribeck curve g(v) (V) at velocity ``v`` (rad/s) and time ``t`` (s); > 0."""
        x = v / self.stribeck_velocity
        return (self.alpha0.at(v) + self.alpha1.at(v) * math.exp(-x * x)) * self.drift.scale(t)

    def z_dot(self, v: float, z: float, t: float) -> float:
        """Bristle rate dz/dt (rad/s) of (10)."""
        return v - self.sigma0 * abs(v) * z / self.g(v, t)

    def force(self, v: float, z: float, t: float) -> float:
        """Friction (V): sigma0 z + sigma1 z' + fv v."""
        return (self.sigma0 * z + self.sigma1 * self.z_dot(v, z, t)
                + self.viscous.at(v) * self.drift.scale(t) * v)

    def steady_state_force(self, v: float, t: float) -> float:
        """The force (V) once z has settled at constant ``v``: g(v) sign(v) + fv v."""
        if v == 0.0:
            return 0.0
        return math.copysign(self.g(v, t), v) + self.viscous.at(v) * self.drift.scale(t) * v


@dataclass(frozen=True)
class NoFriction:
    """A frictionless joint (law 'none')."""

    kind: ClassVar[str] = 'none'

    def sliding_force(self, v: float, t: float) -> float:
        """Always 0 V."""
        return 0.0

    def steady_state_force(self, v: float, t: float) -> float:
        """Always 0 V."""
        return 0.0


#: The frictionless joint.
NO_FRICTION = NoFriction()

FrictionLaw: TypeAlias = StaticFriction | LuGreFriction | NoFriction


def friction_from_params(values: Mapping[str, ParamValue]) -> FrictionLaw:
    """The plant law from the simulator's ``friction.*`` parameters (see params.SIMULATOR).

    'coulomb': fs = fc; 'stiction': fc and fs; 'viscous': viscous_* only (never sticks);
    'lugre': alpha0 = fc_*, alpha1 = fs_* - fc_*; 'none': no friction. Keys may be given
    with or without the ``friction.`` prefix.
    """
    def get(name: str) -> ParamValue:
        for key in (f'friction.{name}', name):
            if key in values:
                return values[key]
        raise ParameterError(f'missing parameter friction.{name}')

    def num(name: str) -> float:
        value = get(name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f'friction.{name} must be a number, got {value!r}')
        return float(value)

    def pair(name: str) -> Directional:
        return Directional(num(f'{name}_pos'), num(f'{name}_neg'))

    law = get('law')
    if law not in LAWS:
        raise ParameterError(f'friction.law={law!r} is not allowed: one of '
                             + ', '.join(repr(x) for x in LAWS))
    if law == 'none':
        return NO_FRICTION
    try:
        drift = Drift(num('drift_amplitude'), num('drift_period'))
        viscous = pair('viscous')
        if law == 'viscous':
            return StaticFriction.viscous_only(viscous, drift=drift)
        fc = pair('fc')
        if law == 'coulomb':
            return StaticFriction(fc, fc, viscous, drift=drift)
        fs = pair('fs')
        if law == 'stiction':
            return StaticFriction(fc, fs, viscous, num('stribeck_velocity'), drift)
        # lugre: alpha0 = fc > 0, alpha1 = fs - fc >= 0
        for side in ('pos', 'neg'):
            level = getattr(fc, side)
            check_range(f'fc_{side} (LuGre alpha0)', level, 0.0, low_open=True)
            check_range(f'fs_{side} (LuGre alpha0 + alpha1)', getattr(fs, side), level)
        return LuGreFriction(fc, Directional(fs.pos - fc.pos, fs.neg - fc.neg),
                             num('sigma0'), num('sigma1'), viscous, num('stribeck_velocity'),
                             drift)
    except ParameterError as exc:
        message = str(exc)
        if message.startswith('friction.'):
            raise
        raise ParameterError(f'friction.{message}') from None
