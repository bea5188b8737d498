"""Tests of the plant friction laws (furuta_core.friction): (6), (8), (10), asymmetry, drift."""

from __future__ import annotations

import math
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from furuta_core.errors import ParameterError
from furuta_core.friction import (
    NO_FRICTION,
    Directional,
    Drift,
    LuGreFriction,
    NoFriction,
    StaticFriction,
    friction_from_params,
)

PAPER_LUGRE: dict[str, Any] = {'alpha0': Directional(0.21, 0.21),
                               'alpha1': Directional(0.022, 0.022),
                               'sigma0': 80.0, 'sigma1': 1.5}


def settle_z(law: LuGreFriction, v: float, t: float, duration: float = 0.5,
             n: int = 50000) -> float:
    """z after ``duration`` s at constant velocity v, from z = 0 (fine RK4, test's own)."""
    h = duration / n
    z = 0.0
    for _ in range(n):
        k1 = law.z_dot(v, z, t)
        k2 = law.z_dot(v, z + 0.5 * h * k1, t)
        k3 = law.z_dot(v, z + 0.5 * h * k2, t)
        k4 = law.z_dot(v, z + h * k3, t)
        z += h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return z


# --- drift and directional values ------------------------------------------------------

def test_drift_scale_follows_the_sine() -> None:
    d = Drift(amplitude=0.3, period=8.0, phase=0.0)
    assert d.scale(0.0) == pytest.approx(1.0)
    assert d.scale(2.0) == pytest.approx(1.3)     # quarter period
    assert d.scale(6.0) == pytest.approx(0.7)
    assert d.scale(8.0) == pytest.approx(1.0, abs=1e-12)
    assert Drift(0.3, 8.0, math.pi / 2).scale(0.0) == pytest.approx(1.3)
    assert Drift().scale(123.4) == 1.0


def test_directional_picks_by_sign() -> None:
    d = Directional(1.0, 2.0)
    assert d.at(0.3) == 1.0
    assert d.at(-1e-300) == 2.0
    assert Directional.of(0.5) == Directional(0.5, 0.5)
    assert Directional.of(d) is d


# --- static laws ---------------------------------------------------------------------

def test_coulomb_is_sign_times_level() -> None:
    law = StaticFriction.coulomb(0.21)
    for v in (1e-9, 1e-3, 0.5, 30.0):
        assert law.sliding_force(v, 0.0) == pytest.approx(0.21)
        assert law.sliding_force(-v, 0.0) == pytest.approx(-0.21)
    assert law.sliding_force(0.0, 0.0) == 0.0
    assert law.breakaway(1.0, 0.0) == pytest.approx(0.21)   # fs = fc


def test_stiction_stribeck_curve_runs_from_fs_to_fc() -> None:
    law = StaticFriction.stiction(0.21, 0.25, stribeck_velocity=0.01)
    assert law.sliding_force(1e-8, 0.0) == pytest.approx(0.25, rel=1e-9)
    assert law.sliding_force(1.0, 0.0) == pytest.approx(0.21, rel=1e-12)
    # exactly one Stribeck velocity: fc + (fs - fc)/e
    assert law.sliding_force(-0.01, 0.0) == pytest.approx(-(0.21 + 0.04 / math.e))
    mags = [law.sliding_force(v, 0.0) for v in (1e-4, 3e-3, 1e-2, 2e-2, 5e-2)]
    assert all(a > b for a, b in zip(mags, mags[1:], strict=False))   # decreasing


@settings(max_examples=200, deadline=None)
@given(fc=st.floats(0.0, 2.0), extra=st.floats(0.0, 2.0), fv=st.floats(0.0, 1.0),
       vs=st.floats(1e-4, 1.0), v=st.floats(-50.0, 50.0).filter(lambda x: x != 0.0))
def test_sliding_force_opposes_motion_within_levels(fc: float, extra: float, fv: float,
                                                    vs: float, v: float) -> None:
    law = StaticFriction.stiction(fc, fc + extra, viscous=fv, stribeck_velocity=vs)
    f = law.sliding_force(v, 0.0)
    assert f * v >= 0.0                         # dissipative
    mag = abs(f) - fv * abs(v)
    assert fc - 1e-12 <= mag <= fc + extra + 1e-12


def test_asymmetric_static_levels_depend_on_direction() -> None:
    law = StaticFriction.stiction(Directional(0.15, 0.30), Directional(0.20, 0.40),
                                  viscous=Directional(0.01, 0.05))
    assert law.sliding_force(2.0, 0.0) == pytest.approx(0.15 + 0.01 * 2.0)
    assert law.sliding_force(-2.0, 0.0) == pytest.approx(-(0.30 + 0.05 * 2.0))
    assert law.breakaway(+1.0, 0.0) == pytest.approx(0.20)
    assert law.breakaway(-1.0, 0.0) == pytest.approx(0.40)


def test_drift_scales_static_levels() -> None:
    drift = Drift(amplitude=0.5, period=4.0)
    law = StaticFriction.stiction(0.21, 0.25, viscous=0.1, drift=drift)
    base = StaticFriction.stiction(0.21, 0.25, viscous=0.1)
    for t in (0.0, 0.7, 1.0, 3.0, 10.1):
        k = 1.0 + 0.5 * math.sin(2 * math.pi * t / 4.0)
        for v in (-0.3, 0.004, 2.0):
            assert law.sliding_force(v, t) == pytest.approx(k * base.sliding_force(v, t))
        assert law.breakaway(-1.0, t) == pytest.approx(k * 0.25)
    assert law.breakaway(1.0, 1.0) / law.breakaway(1.0, 3.0) == pytest.approx(3.0)


def test_viscous_only_never_sticks() -> None:
    law = StaticFriction.viscous_only(Directional(0.2, 0.4))
    assert not law.stick
    assert law.sliding_force(0.5, 0.0) == pytest.approx(0.1)
    assert law.sliding_force(-0.5, 0.0) == pytest.approx(-0.2)


def test_no_friction() -> None:
    assert isinstance(NO_FRICTION, NoFriction)
    assert NO_FRICTION.kind == 'none'
    assert NO_FRICTION.sliding_force(3.0, 1.0) == 0.0


# --- LuGre (10) ----------------------------------------------------------------------

@pytest.mark.parametrize('v', [0.5, -0.5, 0.02, -0.004, 3.0])
def test_lugre_settles_on_the_stribeck_curve(v: float) -> None:
    law = LuGreFriction(alpha0=Directional(0.21, 0.30), alpha1=Directional(0.04, 0.07),
                        sigma0=80.0, sigma1=1.5, viscous=Directional(0.02, 0.05),
                        stribeck_velocity=0.05)
    # z relaxes at the rate sigma0 |v| / g(v): give it 30 time constants
    z = settle_z(law, v, 0.0, duration=30.0 * 0.4 / (80.0 * abs(v)))
    a0, a1, fv = (0.21, 0.04, 0.02) if v > 0 else (0.30, 0.07, 0.05)
    expected = math.copysign(a0 + a1 * math.exp(-(v / 0.05) ** 2), v) + fv * v
    assert law.force(v, z, 0.0) == pytest.approx(expected, rel=1e-9)
    assert law.steady_state_force(v, 0.0) == pytest.approx(expected, rel=1e-12)
    assert law.z_dot(v, z, 0.0) == pytest.approx(0.0, abs=1e-9)


def test_lugre_at_rest_has_no_damping_term() -> None:
    law = LuGreFriction(**PAPER_LUGRE)
    stiff = LuGreFriction(**{**PAPER_LUGRE, 'sigma1': 500.0})
    for z in (-2e-3, 0.0, 1e-3, 5e-3):
        assert law.z_dot(0.0, z, 0.0) == 0.0
        assert law.force(0.0, z, 0.0) == 80.0 * z
        assert stiff.force(0.0, z, 0.0) == 80.0 * z
    assert law.steady_state_force(0.0, 0.0) == 0.0


def test_lugre_drift_scales_g() -> None:
    drift = Drift(0.4, 10.0)
    law = LuGreFriction(**PAPER_LUGRE, drift=drift)
    base = LuGreFriction(**PAPER_LUGRE)
    t = 2.5      # scale 1.4
    assert law.g(0.1, t) == pytest.approx(1.4 * base.g(0.1, t))
    z = settle_z(law, 0.3, t)
    assert law.force(0.3, z, t) == pytest.approx(1.4 * base.steady_state_force(0.3, t),
                                                 rel=1e-9)


# --- validation ----------------------------------------------------------------------

@pytest.mark.parametrize(('build', 'name', 'allowed'), [
    (lambda: StaticFriction.coulomb(-0.1), 'fc_pos', '[0, inf)'),
    (lambda: StaticFriction.coulomb(0.2, -0.1), 'fc_neg', '[0, inf)'),
    (lambda: StaticFriction.stiction(0.21, 0.2), 'fs_pos', '[0.21, inf)'),
    (lambda: StaticFriction.stiction(Directional(0.2, 0.3), Directional(0.3, 0.25)),
     'fs_neg', '[0.3, inf)'),
    (lambda: StaticFriction.stiction(0.2, 0.3, viscous=-1.0), 'viscous_pos', '[0, inf)'),
    (lambda: StaticFriction.stiction(0.2, 0.3, stribeck_velocity=0.0), 'stribeck_velocity',
     '(0, inf)'),
    (lambda: StaticFriction.stiction(0.2, float('nan')), 'fs_pos', 'finite'),
    (lambda: LuGreFriction(**{**PAPER_LUGRE, 'sigma0': 0.0}), 'sigma0', '(0, inf)'),
    (lambda: LuGreFriction(**{**PAPER_LUGRE, 'sigma0': -80.0}), 'sigma0', '(0, inf)'),
    (lambda: LuGreFriction(**{**PAPER_LUGRE, 'sigma1': -1.0}), 'sigma1', '[0, inf)'),
    (lambda: LuGreFriction(**{**PAPER_LUGRE, 'alpha0': Directional(0.2, 0.0)}), 'alpha0_neg',
     '(0, inf)'),
    (lambda: LuGreFriction(**{**PAPER_LUGRE, 'alpha1': Directional(-0.01, 0.0)}),
     'alpha1_pos', '[0, inf)'),
    (lambda: LuGreFriction(**PAPER_LUGRE, stribeck_velocity=-1.0), 'stribeck_velocity',
     '(0, inf)'),
    (lambda: Drift(amplitude=0.95), 'drift_amplitude', '[0, 0.9]'),
    (lambda: Drift(amplitude=-0.1), 'drift_amplitude', '[0, 0.9]'),
    (lambda: Drift(period=0.0), 'drift_period', '(0, inf)'),
])
def test_bad_parameters_are_refused_with_name_and_range(build: Any, name: str,
                                                        allowed: str) -> None:
    with pytest.raises(ParameterError) as info:
        build()
    assert name in str(info.value)
    assert allowed in str(info.value)


def test_stick_false_only_for_viscous() -> None:
    with pytest.raises(ParameterError, match='purely viscous'):
        StaticFriction(Directional(0.2, 0.2), Directional(0.2, 0.2), stick=False)


# --- from parameters -----------------------------------------------------------------

def sim_params(**over: Any) -> dict[str, Any]:
    values: dict[str, Any] = {
        'friction.law': 'stiction', 'friction.fc_pos': 0.21, 'friction.fc_neg': 0.25,
        'friction.fs_pos': 0.25, 'friction.fs_neg': 0.30, 'friction.viscous_pos': 0.01,
        'friction.viscous_neg': 0.02, 'friction.stribeck_velocity': 0.02,
        'friction.sigma0': 80.0, 'friction.sigma1': 1.5, 'friction.drift_amplitude': 0.1,
        'friction.drift_period': 30.0,
    }
    values.update({f'friction.{k}': v for k, v in over.items()})
    return values


def test_from_params_builds_each_law() -> None:
    stiction = friction_from_params(sim_params())
    assert isinstance(stiction, StaticFriction) and stiction.stick
    assert stiction.fs == Directional(0.25, 0.30)
    assert stiction.stribeck_velocity == 0.02
    assert stiction.drift == Drift(0.1, 30.0)

    coulomb = friction_from_params(sim_params(law='coulomb'))
    assert isinstance(coulomb, StaticFriction)
    assert coulomb.fs == coulomb.fc == Directional(0.21, 0.25)

    viscous = friction_from_params(sim_params(law='viscous'))
    assert isinstance(viscous, StaticFriction) and not viscous.stick
    assert viscous.fc == Directional(0.0, 0.0) and viscous.viscous == Directional(0.01, 0.02)

    lugre = friction_from_params(sim_params(law='lugre'))
    assert isinstance(lugre, LuGreFriction)
    assert lugre.alpha0 == Directional(0.21, 0.25)
    assert lugre.alpha1.pos == pytest.approx(0.04) and lugre.alpha1.neg == pytest.approx(0.05)
    assert (lugre.sigma0, lugre.sigma1) == (80.0, 1.5)

    assert friction_from_params(sim_params(law='none')) is NO_FRICTION


def test_from_params_paper_defaults() -> None:
    from furuta_core.params import resolve

    law = friction_from_params(resolve('simulator'))
    assert isinstance(law, StaticFriction)
    assert law.fc == Directional(0.21, 0.21) and law.fs == Directional(0.25, 0.25)


@pytest.mark.parametrize(('over', 'words'), [
    ({'law': 'dahl'}, ('friction.law', "'lugre'")),
    ({'law': 'lugre', 'fs_neg': 0.2}, ('friction.fs_neg', '[0.25, inf)')),
    ({'law': 'lugre', 'fc_pos': 0.0}, ('friction.fc_pos', '(0, inf)')),
    ({'fs_pos': 0.1}, ('friction.fs_pos', '[0.21, inf)')),
    ({'sigma0': 'x', 'law': 'lugre'}, ('friction.sigma0', 'number')),
    ({'drift_amplitude': 2.0}, ('friction.drift_amplitude', '[0, 0.9]')),
])
def test_from_params_refuses_bad_values(over: dict[str, Any], words: tuple[str, ...]) -> None:
    with pytest.raises(ParameterError) as info:
        friction_from_params(sim_params(**over))
    for word in words:
        assert word in str(info.value)


def test_from_params_missing_key() -> None:
    values = sim_params()
    del values['friction.fs_neg']
    with pytest.raises(ParameterError, match='friction.fs_neg'):
        friction_from_params(values)
