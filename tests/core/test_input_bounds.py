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
    PAPER_BOUNDS,
    PHI_MARGIN,
    POT_ZERO_SLACK,
    Encoder,
    Potentiometer,
    Tachometer,
    bounds_from_params,
    reading_bounds,
    reading_violation,
)

THETA_READING_MAX = PAPER_BOUNDS.theta_max
PHI_DOT_READING_MAX = PAPER_BOUNDS.phi_dot_max
PHI_READING_MAX = PAPER_BOUNDS.phi_max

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


def test_the_paper_rigs_bounds_are_the_issues_ranges() -> None:
    # potentiometer +-pi/4 (and the slack for a zero set by ~/zero), tachometer +-10 V at
    # 1 V per rad/s, the arm one turn beyond the driver's cut-off (3.5 rad)
    assert THETA_READING_MAX == pytest.approx(math.pi / 4 + POT_ZERO_SLACK)
    assert PHI_DOT_READING_MAX == pytest.approx(10.0)
    assert PHI_READING_MAX == pytest.approx(3.5 + PHI_MARGIN)


@pytest.mark.parametrize('pot_gain, pot_offset, tach_gain, tach_offset', [
    (1.0, 0.0, 1.0, 0.0),          # the paper's rig
    (1.0, 0.1, 1.0, 0.0),          # zeroed to the slack
    (-1.0, -0.1, -1.0, 0.0),       # both sensors wired the other way round
    (0.5, 0.3, 0.2, 1.0),          # a pot geared down, a zero beyond the slack, a weak tach
    (2.0, -0.05, 5.0, -1.0),
])
def test_every_reading_a_rig_calibrated_so_produces_is_accepted(
        pot_gain: float, pot_offset: float, tach_gain: float, tach_offset: float) -> None:
    bounds = reading_bounds(pot_gain, pot_offset, tach_gain, tach_offset, phi_limit=3.0)
    # the end codes of the calibrated sensors: a falling pendulum up to the pot's range
    pot = Potentiometer(offset=pot_offset, gain=pot_gain)
    for code in (0, 1, pot.max_code - 1, pot.max_code):
        assert bounds.violation(0.0, 0.0, pot.to_si(code)) == '', code
    tach = Tachometer(gain=abs(tach_gain), offset=tach_offset)
    for code in (tach.min_code, tach.max_code):
        phi_dot = math.copysign(1.0, tach_gain) * tach.to_si(code)
        assert bounds.violation(0.0, phi_dot, 0.0) == '', code
    enc = Encoder()
    for phi in (3.0 + PHI_MARGIN - 0.01, -(3.0 + PHI_MARGIN - 0.01)):
        assert bounds.violation(enc.to_si(enc.to_raw(phi)), 0.0, 0.0) == ''


@pytest.mark.parametrize('pot_offset', [0.0, 0.1, -0.3])
def test_just_beyond_each_sensors_range_is_refused(pot_offset: float) -> None:
    bounds = reading_bounds(pot_offset=pot_offset, phi_limit=3.0)
    pot = Potentiometer(offset=pot_offset)
    widest = math.pi / 4 + max(abs(pot_offset), POT_ZERO_SLACK)
    assert max(abs(pot.to_si(0)), abs(pot.to_si(pot.max_code))) <= widest
    assert bounds.violation(0.0, 0.0, widest - 1e-6) == ''
    assert bounds.violation(0.0, 0.0, widest + 1e-6).startswith('theta=')
    assert bounds.violation(0.0, 0.0, -(widest + 1e-6)).startswith('theta=')
    tach = Tachometer()
    assert bounds.violation(0.0, 10.0 + tach.lsb, 0.0).startswith('phi_dot=')
    assert bounds.violation(0.0, -(10.0 + tach.lsb), 0.0).startswith('phi_dot=')
    assert bounds.violation(3.0 + PHI_MARGIN + 1e-6, 0.0, 0.0).startswith('phi=')
    assert bounds.violation(-(3.0 + PHI_MARGIN + 1e-6), 0.0, 0.0).startswith('phi=')


def test_the_bounds_follow_the_run_configuration() -> None:
    controller = resolve('controller')
    sim = bounds_from_params('simulator', resolve('simulator', {'sensors.tach_gain': 0.5}),
                             controller)
    assert sim.phi_dot_max == pytest.approx(20.0)
    assert sim.phi_max == pytest.approx(3.0 + PHI_MARGIN)     # phi_limit of the controller
    driver = bounds_from_params('driver', resolve('driver', {
        'calibration.pot_gain': -2.0, 'calibration.pot_offset': 0.2,
        'calibration.tach_offset': 0.5, 'limits.phi_max': 20.0}), controller)
    assert driver.theta_max == pytest.approx(2.0 * (math.pi / 4 + 0.2))
    assert driver.phi_dot_max == pytest.approx(10.5)
    assert driver.phi_max == pytest.approx(20.0 + PHI_MARGIN)  # the driver's cut-off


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
    assert stamp_ahead(2_000_000_000 * 10**9, now, h)       # the issue's 2e9 s


def test_a_clock_without_time_yet_judges_no_stamp() -> None:
    # use_sim_time before the first /clock: now is 0, and every real stamp would be 'ahead'
    assert not stamp_ahead(1_797_408_365 * 10**9, 0, 1_000_000)
    assert stamp_ahead(1_797_408_365 * 10**9, 1, 1_000_000)    # any time at all: judged
