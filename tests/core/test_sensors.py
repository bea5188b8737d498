"""Sensor and actuator models: raw <-> SI both ways, limits, noise, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from furuta_core.errors import InputError, ParameterError
from furuta_core.params import resolve
from furuta_core.sensors import (
    Dac,
    Encoder,
    Potentiometer,
    RawSample,
    SensorSuite,
    Tachometer,
    sensors_from_params,
)

RES_ENC = 2 * math.pi / 1000
STEP_POT = (math.pi / 2) / 4096
LSB = 10.0 / 2048
angles = st.floats(-50.0, 50.0, allow_nan=False)


# --- encoder -------------------------------------------------------------------------

def test_encoder_resolution_is_x4_quadrature() -> None:
    enc = Encoder()
    assert enc.counts_per_rev == 1000
    assert enc.resolution == pytest.approx(RES_ENC, rel=1e-15)
    assert enc.to_raw(0.0) == 0
    assert enc.to_si(0) == 0.0
    assert enc.to_raw(2 * math.pi) == 1000
    assert enc.to_raw(-1e-12) == -1           # floor: just below 0 is the previous count
    assert enc.to_raw(RES_ENC * 0.999) == 0
    assert Encoder(quadrature=1).counts_per_rev == 250


@given(angles, st.sampled_from([1, -1]))
def test_encoder_si_raw_si_within_one_count(phi: float, direction: int) -> None:
    enc = Encoder(direction=direction)
    back = enc.to_si(enc.to_raw(phi))
    err = (phi - back) * direction
    assert 0.0 <= err < RES_ENC * (1 + 1e-9)


@given(st.integers(-2 ** 31, 2 ** 31 - 1), st.sampled_from([1, -1]))
def test_encoder_raw_si_raw_is_identity(count: int, direction: int) -> None:
    enc = Encoder(direction=direction)
    assert enc.to_raw(enc.to_si(count)) == count


@pytest.mark.parametrize('direction', [1, -1])
def test_encoder_every_count_of_20_revolutions_round_trips(direction: int) -> None:
    # n * res / res is not always n in floating point (about 6 % of counts here)
    enc = Encoder(direction=direction)
    assert all(enc.to_raw(enc.to_si(n)) == n for n in range(-20000, 20000))
    # the largest angle below a count's edge belongs to the previous count
    below = -direction * math.inf
    assert all(enc.to_raw(math.nextafter(enc.to_si(n), below)) == n - 1
               for n in range(-20000, 20000))


def test_encoder_direction_and_wrap() -> None:
    fwd, rev = Encoder(), Encoder(direction=-1)
    assert fwd.to_raw(1.0) == 159 and rev.to_raw(1.0) == -160     # 1 rad = 159.15 counts
    assert rev.to_si(rev.to_raw(1.0)) >= 1.0 > rev.to_si(rev.to_raw(1.0)) - RES_ENC
    top = fwd.to_si(2 ** 31 - 1)
    assert fwd.to_raw(top + RES_ENC) == -2 ** 31            # signed 32-bit wrap
    with pytest.raises(InputError):
        fwd.to_si(2 ** 31)
    with pytest.raises(InputError):
        fwd.to_si(1.5)  # type: ignore[arg-type]


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_encoder_rejects_non_finite(bad: float) -> None:
    with pytest.raises(InputError):
        Encoder().to_raw(bad)


@pytest.mark.parametrize('kwargs, name', [({'pulses_per_rev': 0}, 'pulses_per_rev'),
                                          ({'quadrature': 3}, 'quadrature'),
                                          ({'direction': 0}, 'direction')])
def test_encoder_bad_config(kwargs: dict[str, int], name: str) -> None:
    with pytest.raises(ParameterError, match=name):
        Encoder(**kwargs)


# --- potentiometer -------------------------------------------------------------------

def test_pot_resolution_is_the_papers() -> None:
    pot = Potentiometer()
    assert pot.resolution == pytest.approx(STEP_POT, rel=1e-15)
    assert abs(pot.resolution - 3.8e-4) < 0.05e-4            # 'a resolution 3.8e-4 rad'
    assert pot.to_raw(0.0) == 2048
    assert pot.to_si(2048) == 0.0                            # exactly
    assert pot.to_si(0) == pytest.approx(-math.pi / 4, abs=1e-15)
    assert pot.to_si(4095) == pytest.approx(math.pi / 4 - STEP_POT, abs=1e-15)


def test_pot_saturation_flagged_at_the_range_ends() -> None:
    pot = Potentiometer()
    for theta, code in ((math.pi / 4, 4095), (1.0, 4095), (math.pi, 4095),
                        (-math.pi / 4, 0), (-1.0, 0), (-1e9, 0)):
        assert pot.to_raw(theta) == code
        assert pot.is_saturated(code)
    for code in (1, 2047, 2048, 4094):
        assert not pot.is_saturated(code)
    assert not pot.is_saturated(pot.to_raw(0.7))             # theta_limit is inside


@given(st.floats(-math.pi / 4, math.pi / 4 - STEP_POT / 2, allow_nan=False))
def test_pot_quantisation_error_at_most_half_a_step(theta: float) -> None:
    pot = Potentiometer()
    code = pot.to_raw(theta)
    assert 0 <= code <= 4095
    assert abs(pot.to_si(code) - theta) <= STEP_POT / 2 * (1 + 1e-9)


@pytest.mark.parametrize('offset, gain', [(0.0, 1.0), (0.013, 1.0), (-0.02, 1.07),
                                          (0.005, 0.93), (0.0, -1.0)])
def test_pot_every_code_round_trips(offset: float, gain: float) -> None:
    pot = Potentiometer(offset=offset, gain=gain)
    for code in range(4096):
        assert pot.to_raw(pot.to_si(code)) == code


# theta within +-0.68 rad: the mounted angle theta / gain + offset then stays inside the
# pot's +-pi/4 for every gain and offset drawn (0.68 / 0.9 + 0.02 < 0.7854); beyond it the
# ADC saturates (test_pot_saturation_flagged_at_the_range_ends). Hypothesis found theta
# -0.695, gain 0.902, offset -0.016: -0.786 rad mounted, a saturated code
@given(st.floats(-0.68, 0.68, allow_nan=False), st.floats(-0.02, 0.02), st.floats(0.9, 1.1))
def test_pot_calibration_is_the_inverse_of_the_mounting(theta: float, offset: float,
                                                        gain: float) -> None:
    cal = Potentiometer(offset=offset, gain=gain)
    ideal = Potentiometer()
    code = cal.to_raw(theta)
    # the ADC sees the uncalibrated angle theta / gain + offset ...
    assert abs(ideal.to_si(code) - (theta / gain + offset)) <= STEP_POT / 2 * (1 + 1e-9)
    # ... and the calibration gives theta back within half a calibrated step
    assert abs(cal.to_si(code) - theta) <= cal.resolution / 2 * (1 + 1e-9)


@given(st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=2, max_size=20))
def test_pot_is_monotonic(thetas: list[float]) -> None:
    pot = Potentiometer()
    codes = [pot.to_raw(t) for t in sorted(thetas)]
    assert codes == sorted(codes)


def test_pot_rejects_bad_input_and_config() -> None:
    pot = Potentiometer()
    for bad in (math.nan, math.inf):
        with pytest.raises(InputError):
            pot.to_raw(bad)
    for code in (-1, 4096):
        with pytest.raises(InputError):
            pot.to_si(code)
    with pytest.raises(ParameterError, match='gain'):
        Potentiometer(gain=0.0)
    with pytest.raises(ParameterError, match='high'):
        Potentiometer(low=0.5, high=0.5)
    with pytest.raises(ParameterError, match='bits'):
        Potentiometer(bits=0)


# --- tachometer ----------------------------------------------------------------------

def test_tach_codes_and_saturation() -> None:
    tach = Tachometer()
    assert tach.lsb == LSB and tach.resolution == LSB
    assert tach.to_raw(0.0) == 0 and tach.to_si(0) == 0.0
    assert tach.to_raw(20.0) == 2047 and tach.is_saturated(2047)
    assert tach.to_raw(-20.0) == -2048 and tach.is_saturated(-2048)
    assert tach.to_raw(0.0, noise=LSB) == 1                  # noise is in V
    assert Tachometer(gain=2.0).to_raw(0.0, noise=LSB) == 1
    with pytest.raises(InputError):
        tach.to_raw(math.nan)
    with pytest.raises(InputError):
        tach.to_raw(0.0, noise=math.inf)
    with pytest.raises(ParameterError, match='tach_gain'):
        Tachometer(gain=0.0)


@given(st.floats(-4.0, 4.0, allow_nan=False), st.floats(0.5, 2.0), st.floats(-0.5, 0.5))
def test_tach_round_trip_within_half_an_lsb(phi_dot: float, gain: float,
                                            offset: float) -> None:
    tach = Tachometer(gain=gain, offset=offset)
    assert abs(tach.to_si(tach.to_raw(phi_dot)) - phi_dot) <= LSB / gain / 2 * (1 + 1e-9)


def test_tach_every_code_round_trips() -> None:
    tach = Tachometer(gain=1.3, offset=0.2)
    for code in range(-2048, 2048):
        assert tach.to_raw(tach.to_si(code)) == code


# --- DAC -----------------------------------------------------------------------------

def test_dac_zero_exact_and_clamps_to_10_volts() -> None:
    dac = Dac()
    assert dac.lsb == LSB
    assert dac.to_raw(0.0) == 0 and dac.to_si(0) == 0.0
    assert dac.to_raw(-0.0) == 0
    assert [dac.to_raw(k * LSB / 2) for k in (1, 3, 5, -1, -3)] == [1, 2, 3, 0, -1]  # halves up
    assert dac.to_si(dac.to_raw(-10.0)) == -10.0
    assert dac.to_si(dac.to_raw(10.0)) == 10.0 - LSB
    for u in (10.0 + 1e-9, 11.0, 1e300):
        assert dac.to_raw(u) == 2047
        assert dac.to_raw(-u) == -2048
    for code in (-2049, 2048):
        with pytest.raises(InputError):
            dac.to_si(code)


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_dac_rejects_non_finite(bad: float) -> None:
    with pytest.raises(InputError):
        Dac().to_raw(bad)


@given(st.floats(allow_nan=False, allow_infinity=False))
def test_dac_output_never_beyond_10_volts(u: float) -> None:
    dac = Dac()
    v = dac.to_si(dac.to_raw(u))
    assert -10.0 <= v <= 10.0
    if -10.0 <= u <= 10.0 - LSB / 2:
        assert abs(v - u) <= LSB / 2 * (1 + 1e-9)
    if u > 0:
        assert v >= 0.0
    if u < 0:
        assert v <= 0.0


def test_dac_every_code_round_trips() -> None:
    dac = Dac()
    assert all(dac.to_raw(dac.to_si(c)) == c for c in range(-2048, 2048))


# --- sensor suite --------------------------------------------------------------------

def _trajectory(n: int) -> list[tuple[float, float, float]]:
    return [(0.3 * math.sin(0.01 * k), 0.3 * math.cos(0.01 * k), 0.05 * math.sin(0.02 * k))
            for k in range(n)]


def _suite(seed: int, block: int = 512, theta_noise: float = 2e-4,
           tach_noise: float = 5e-3) -> SensorSuite:
    return SensorSuite(Encoder(), Potentiometer(), Tachometer(gain=1.5), theta_noise,
                       tach_noise, np.random.default_rng(seed), block=block)


def test_suite_is_deterministic_per_seed_and_block_independent() -> None:
    traj = _trajectory(1500)
    s1, s2, s3, s4 = _suite(7), _suite(7), _suite(7, block=1), _suite(8)
    a = [s1.measure(*x) for x in traj]
    assert a == [s2.measure(*x) for x in traj]
    assert a == [s3.measure(*x) for x in traj]
    assert a != [s4.measure(*x) for x in traj]


def test_suite_draw_order_theta_first_two_per_sample() -> None:
    traj = _trajectory(700)
    suite = _suite(3, block=100, theta_noise=0.01, tach_noise=0.2)
    z = np.random.default_rng(3).standard_normal(2 * len(traj))
    for k, (phi, phi_dot, theta) in enumerate(traj):
        raw = suite.measure(phi, phi_dot, theta)
        assert raw.encoder == suite.encoder.to_raw(phi)
        assert raw.pot == suite.pot.to_raw(theta + 0.01 * z[2 * k])
        assert raw.tach == suite.tach.to_raw(phi_dot, 1.5 * 0.2 * z[2 * k + 1])


def test_suite_noise_free_reads_within_resolution() -> None:
    suite = _suite(0, theta_noise=0.0, tach_noise=0.0)
    for phi, phi_dot, theta in _trajectory(300):
        raw = suite.measure(phi, phi_dot, theta)
        assert isinstance(raw, RawSample)
        p, pd, th = suite.to_si(raw)
        assert 0.0 <= phi - p < RES_ENC
        assert abs(pd - phi_dot) <= LSB / 1.5 / 2 * (1 + 1e-9)
        assert abs(th - theta) <= STEP_POT / 2 * (1 + 1e-9)
        assert not suite.saturated(raw)
    assert suite.saturated(suite.measure(0.0, 0.0, 1.0))


def test_suite_noise_statistics() -> None:
    sigma = 0.004
    suite = _suite(11, theta_noise=sigma, tach_noise=0.1)
    n = 20000
    th_err = np.empty(n)
    tach_err = np.empty(n)
    for k in range(n):
        _, pd, th = suite.to_si(suite.measure(0.0, 1.0, 0.1))
        th_err[k] = th - 0.1
        tach_err[k] = pd - 1.0
    expected = math.sqrt(sigma ** 2 + STEP_POT ** 2 / 12)
    assert th_err.std() == pytest.approx(expected, rel=0.03)
    assert abs(th_err.mean()) < 4 * expected / math.sqrt(n) + STEP_POT / 2
    assert tach_err.std() == pytest.approx(math.sqrt(0.1 ** 2 + (LSB / 1.5) ** 2 / 12),
                                           rel=0.03)


@pytest.mark.parametrize('bad', [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0),
                                 (0.0, 0.0, math.nan)])
def test_suite_rejects_non_finite(bad: tuple[float, float, float]) -> None:
    with pytest.raises(InputError):
        _suite(0).measure(*bad)


def test_sensors_from_params() -> None:
    values = resolve('simulator')
    suite = sensors_from_params(values, np.random.default_rng(0))
    assert suite.theta_noise == values['sensors.theta_noise']
    assert suite.tach_noise == values['sensors.tach_noise']
    assert suite.tach.gain == values['sensors.tach_gain']
    assert suite.encoder.counts_per_rev == 1000
    assert suite.pot.resolution == pytest.approx(STEP_POT)
    with pytest.raises(ParameterError, match='sensors.tach_gain'):
        sensors_from_params({**values, 'sensors.tach_gain': 0.0}, np.random.default_rng(0))
    with pytest.raises(ParameterError, match='sensors.theta_noise'):
        sensors_from_params({**values, 'sensors.theta_noise': -1.0}, np.random.default_rng(0))
    missing = {k: v for k, v in values.items() if k != 'sensors.tach_noise'}
    with pytest.raises(ParameterError, match='sensors.tach_noise'):
        sensors_from_params(missing, np.random.default_rng(0))


@settings(max_examples=30)
@given(st.integers(0, 2 ** 31 - 1))
def test_suite_same_seed_same_samples(seed: int) -> None:
    traj = _trajectory(20)
    a, b = _suite(seed, theta_noise=0.01), _suite(seed, theta_noise=0.01)
    assert [a.measure(*x) for x in traj] == [b.measure(*x) for x in traj]
