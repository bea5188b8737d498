"""Hostile input at the core: overflowing filter inputs, implausible readings, huge
disturbances and future stamps are refused or survived, never a NaN for good."""

from __future__ import annotations

import math

import pytest

from furuta_core.errors import InputError
from furuta_core.filters import ThetaFilter
from furuta_core.loop import MAX_AHEAD_PERIODS, stamp_ahead
from furuta_core.params import resolve
from furuta_core.rig import ARM_TORQUE_MAX, RATE_MAX, RigSimulation
from furuta_core.sensors import (
    PHI_DOT_READING_MAX,
    PHI_READING_MAX,
    THETA_READING_MAX,
    Encoder,
    Potentiometer,
    Tachometer,
    reading_violation,
)

# --- theta filter ------------------------------------------------------------------------


@pytest.mark.parametrize('hold', ['zoh', 'foh'])
def test_filter_survives_inputs_that_overflow_its_state(hold: str) -> None:
    f = ThetaFilter(cutoff=100.0, damping=0.7, period=1e-3, hold=hold)
    for theta in (0.01, 1.7e308, -1.7e308, 1e300, 0.01, -1.7e308):
        out = f.step(theta)
        assert all(math.isfinite(v) for v in out), (theta, out)
        assert all(math.isfinite(v) for v in f.state)
    assert f.resets >= 1
    # and it is a working filter again: a constant input settles at (theta, 0)
    for _ in range(2000):
        theta_f, theta_f_dot = f.step(0.02)
    assert theta_f == pytest.approx(0.02, abs=1e-9)
    assert theta_f_dot == pytest.approx(0.0, abs=1e-6)


def test_filter_never_resets_on_inputs_in_the_sensor_range() -> None:
    f = ThetaFilter(cutoff=2000.0, damping=0.1, period=1e-3)
    for k in range(5000):
        f.step(THETA_READING_MAX * (1 if k % 2 else -1))
    assert f.resets == 0


# --- readings ------------------------------------------------------------------------------


def test_every_reading_a_valid_rig_produces_is_accepted() -> None:
    # potentiometer end codes with the zero anywhere inside the pot's range (what ~/zero
    # sets) and |gain| = 1
    for offset in (-math.pi / 4, 0.0, math.pi / 4 - 1e-6):
        pot = Potentiometer(offset=offset)
        for code in (0, pot.max_code):
            assert reading_violation(0.0, 0.0, pot.to_si(code)) == ''
    # tachometer full scale at the smallest gain and the largest offsets allowed
    for offset in (-1.0, 1.0):
        tach = Tachometer(gain=1e-3, offset=offset)
        for code in (tach.min_code, tach.max_code):
            assert reading_violation(0.0, tach.to_si(code), 0.0) == ''
    # the arm far beyond any phi_limit the controller accepts (100 rad)
    enc = Encoder()
    assert reading_violation(enc.to_si(enc.to_raw(999.0)), 0.0, 0.0) == ''


@pytest.mark.parametrize('phi, phi_dot, theta, names', [
    (0.0, 0.0, 1.7e308, 'theta'),
    (0.0, 0.0, -(THETA_READING_MAX + 1e-3), 'theta'),
    (0.0, 0.0, math.nan, 'theta'),
    (0.0, PHI_DOT_READING_MAX * 1.01, 0.0, 'phi_dot'),
    (0.0, -math.inf, 0.0, 'phi_dot'),
    (PHI_READING_MAX + 1.0, 0.0, 0.0, 'phi'),
    (1e300, 0.0, 0.0, 'phi'),
])
def test_implausible_readings_are_refused_with_the_quantity_named(
        phi: float, phi_dot: float, theta: float, names: str) -> None:
    reason = reading_violation(phi, phi_dot, theta)
    assert reason.startswith(f'{names}=')


# --- disturbances ---------------------------------------------------------------------------


def rig() -> RigSimulation:
    return RigSimulation(resolve('simulator'))


def rig_after(samples: int) -> RigSimulation:
    r = rig()
    for _ in range(samples):
        r.measure()
        r.advance(0.0)
    return r


def run(r: RigSimulation, samples: int) -> None:
    for _ in range(samples):
        r.measure()
        r.advance(0.0)
        assert all(math.isfinite(v) for v in r.truth.as_array())


@pytest.mark.parametrize('push', [1e300, -1e300, RATE_MAX + 0.1, math.nan, math.inf])
def test_a_huge_pendulum_push_is_refused_and_the_plant_runs_on(push: float) -> None:
    r = rig()
    before = r.truth
    with pytest.raises(InputError, match='rad/s'):
        r.push_pendulum(push)
    assert r.truth == before
    run(r, 200)


@pytest.mark.parametrize('torque', [1e300, -(ARM_TORQUE_MAX + 0.1), math.nan])
def test_a_huge_arm_torque_is_refused(torque: float) -> None:
    r = rig()
    with pytest.raises(InputError, match='arm torque'):
        r.disturb_arm(torque, 0.05)
    run(r, 200)
    assert r.truth.phi_dot == rig_after(200).truth.phi_dot   # as if nothing was sent


def test_repeated_pushes_cannot_build_up_beyond_the_bound() -> None:
    r = rig()
    refused = 0
    for _ in range(200):
        try:
            r.push_pendulum(RATE_MAX / 2)
        except InputError:
            refused += 1
        r.measure()
        r.advance(0.0)
        assert abs(r.truth.theta_dot) <= 2 * RATE_MAX   # dynamics add little in 1 ms
    assert refused > 0
    for _ in range(200):
        try:
            r.disturb_arm(ARM_TORQUE_MAX, 0.05)
        except InputError:
            refused += 1
        r.measure()
        r.advance(10.0)
    assert all(math.isfinite(v) for v in r.truth.as_array())


def test_ordinary_disturbances_are_accepted() -> None:
    r = rig()
    r.push_pendulum(6.0)                       # the fault test's push
    assert r.truth.theta_dot == pytest.approx(6.0)
    r.disturb_arm(ARM_TORQUE_MAX, 0.05)
    run(r, 100)


# --- stamps ---------------------------------------------------------------------------------


def test_a_stamp_is_ahead_only_beyond_a_few_periods_of_the_receivers_clock() -> None:
    h = 1_000_000
    now = 5_000_000_000
    assert not stamp_ahead(now - 10 * h, now, h)            # late: never 'ahead'
    assert not stamp_ahead(now + h, now, h)                 # /clock one sample behind
    assert not stamp_ahead(now + MAX_AHEAD_PERIODS * h, now, h)
    assert stamp_ahead(now + MAX_AHEAD_PERIODS * h + 1, now, h)
    assert stamp_ahead(2_000_000_000 * 10**9, now, h)       # the 2e9 s


def test_a_clock_without_time_yet_judges_no_stamp() -> None:
    # use_sim_time before the first /clock: now is 0, and every real stamp would be 'ahead'
    assert not stamp_ahead(1_797_408_365 * 10**9, 0, 1_000_000)
    assert stamp_ahead(1_797_408_365 * 10**9, 1, 1_000_000)    # any time at all: judged
