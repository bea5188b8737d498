"""Calibration maths of the driver: raw codes <-> SI both ways, both directions, limits.

Everything goes through ``DriverConfig.from_params`` (the driver's own path from its
parameters to the Calibration it converts every sample and command with).
"""

from __future__ import annotations

import math
from typing import Any

import pytest

from furuta_core.errors import InputError, ParameterError
from furuta_core.params import resolve
from furuta_hw.calibration import Calibration, Limits, wrap_i32
from furuta_hw.driver_node import DriverConfig

RES = 2 * math.pi / 1000          # encoder, rad per count
STEP = (math.pi / 2) / 4096       # potentiometer, rad per code
LSB = 10.0 / 2048                 # tachometer ADC and DAC, V per code


def config(**overrides: Any) -> DriverConfig:
    return DriverConfig.from_params(resolve('driver', {k.replace('__', '.'): v
                                                       for k, v in overrides.items()}))


def cal(**overrides: Any) -> Calibration:
    return config(**{f'calibration__{k}': v for k, v in overrides.items()}).calibration


def test_defaults_are_the_papers_rig() -> None:
    c = config()
    assert c.port == '/dev/ttyACM0' and c.baud == 921_600
    assert c.sample_period_us == 1000 and c.board_watchdog_ms == 50
    assert c.command_timeout_ns == 5_000_000
    k = c.calibration
    assert k.counts_per_rev == 1000 and k.encoder.resolution == pytest.approx(RES)
    assert k.to_si(0, 0, 2048) == (0.0, 0.0, 0.0)
    assert k.pot.step == pytest.approx(STEP) and k.tach.lsb == pytest.approx(LSB)


# --- arm encoder ------------------------------------------------------------------------


@pytest.mark.parametrize('direction', [1, -1])
def test_encoder_both_directions(direction: int) -> None:
    k = cal(encoder_direction=direction)
    assert k.phi(250) == pytest.approx(direction * math.pi / 2)
    assert k.phi(-1000) == pytest.approx(-direction * 2 * math.pi)
    for phi in (-7.3, -0.5, -RES / 3, 0.0, RES / 3, 0.25, 12.0):
        count, _, _ = k.to_raw(phi, 0.0, 0.0)
        assert math.copysign(1, count) == math.copysign(1, direction * phi) or count in (0, -1)
        # the reading lies within one count of the true angle, on the side of the edge
        assert abs(k.phi(count) - phi) < RES
    for count in (-2**31, -12345, -1, 0, 1, 999, 2**31 - 1):
        assert k.to_raw(k.phi(count), 0.0, 0.0)[0] == count


def test_encoder_zero_and_counter_wrap() -> None:
    k = cal(encoder_zero=100)
    assert k.phi(100) == 0.0 and k.phi(350) == pytest.approx(math.pi / 2)
    # the board's signed 32-bit counter wraps; the difference to the zero wraps with it
    k = cal(encoder_zero=2**31 - 10)
    assert k.phi(-2**31 + 5) == pytest.approx(15 * RES)
    assert k.to_raw(15 * RES + RES / 2, 0.0, 0.0)[0] == -2**31 + 5
    assert wrap_i32(2**31) == -2**31 and wrap_i32(-2**31 - 1) == 2**31 - 1


def test_counts_per_rev_sets_the_resolution() -> None:
    k = cal(counts_per_rev=4096)
    assert k.phi(1024) == pytest.approx(math.pi / 2)


# --- tachometer -------------------------------------------------------------------------


@pytest.mark.parametrize('gain', [1.0, -1.0, 2.5])
def test_tachometer_gain_offset_and_both_directions(gain: float) -> None:
    k = cal(tach_gain=gain, tach_offset=0.1)
    assert k.phi_dot(0) == pytest.approx(-0.1 / gain)
    assert k.phi_dot(round(0.1 / LSB)) == pytest.approx((round(0.1 / LSB) * LSB - 0.1) / gain)
    # a negative gain (leads reversed) turns the same voltage into the opposite velocity
    assert math.copysign(1, k.phi_dot(500)) == math.copysign(1, gain)
    for v in (-3.0, -0.01, 0.0, 0.01, 3.0):
        code = k.to_raw(0.0, v, 0.0)[1]
        assert k.phi_dot(code) == pytest.approx(v, abs=LSB / abs(gain) / 2 + 1e-12)
    for code in range(-2048, 2048, 7):
        assert k.to_raw(0.0, k.phi_dot(code), 0.0)[1] == code


def test_tachometer_limits() -> None:
    k = cal()
    assert k.to_raw(0.0, 50.0, 0.0)[1] == 2047 and k.to_raw(0.0, -50.0, 0.0)[1] == -2048
    assert k.tach.is_saturated(2047) and k.tach.is_saturated(-2048)
    assert not k.tach.is_saturated(2046)
    assert k.phi_dot(2047) == pytest.approx(2047 * LSB)
    with pytest.raises(InputError, match='tachometer code=2048'):
        k.phi_dot(2048)


# --- potentiometer ----------------------------------------------------------------------


@pytest.mark.parametrize('gain', [1.0, -1.0, 1.05])
def test_potentiometer_gain_offset_both_directions(gain: float) -> None:
    k = cal(pot_gain=gain, pot_offset=0.01)
    assert k.theta(2048) == pytest.approx(-gain * 0.01)
    assert k.theta(0) == pytest.approx(gain * (-math.pi / 4 - 0.01))
    for theta in (-0.5, -0.02, 0.0, 0.02, 0.5):
        code = k.to_raw(0.0, 0.0, theta)[2]
        assert k.theta(code) == pytest.approx(theta, abs=abs(gain) * STEP / 2 + 1e-12)
    for code in range(0, 4096, 5):
        assert k.to_raw(0.0, 0.0, k.theta(code))[2] == code


def test_potentiometer_limits() -> None:
    k = cal()
    assert k.to_raw(0.0, 0.0, 1.0)[2] == 4095 and k.to_raw(0.0, 0.0, -1.0)[2] == 0
    assert k.pot.is_saturated(0) and k.pot.is_saturated(4095) and not k.pot.is_saturated(1)
    assert k.theta(4095) == pytest.approx(math.pi / 4 - STEP)
    with pytest.raises(InputError, match='potentiometer code=4096'):
        k.theta(4096)


# --- actuator -------------------------------------------------------------------------


def test_dac_clamps_to_10_volts_and_refuses_nan() -> None:
    k = cal()
    assert k.command_code(0.0) == 0
    assert k.command_code(1.0) == round(1.0 / LSB)
    assert k.command_code(10.0) == 2047 and k.command_code(25.0) == 2047
    assert k.command_code(-10.0) == -2048 and k.command_code(-1e9) == -2048
    assert k.dac_volts(2047) == pytest.approx(10.0 - LSB)
    for u in (math.nan, math.inf, -math.inf):
        with pytest.raises(InputError, match='finite'):
            k.command_code(u)
    for code in range(-2048, 2048, 13):
        assert k.command_code(k.command_of_code(code)) == code


@pytest.mark.parametrize('scale', [1.0, -1.0, 0.5])
def test_dac_scale_both_directions(scale: float) -> None:
    k = cal(dac_scale=scale)
    assert k.command_code(4.0) == round(scale * 4.0 / LSB)
    assert k.command_of_code(k.command_code(4.0)) == pytest.approx(4.0, abs=LSB / abs(scale))
    # the DAC's own +-10 V clamp holds whatever the scale
    assert abs(k.command_code(10.0)) <= 2048


def test_u_max_clamps_the_command() -> None:
    k = config(limits__u_max=5.0).calibration
    assert k.command_code(7.0) == k.command_code(5.0) == round(5.0 / LSB)
    assert k.command_code(-7.0) == -round(5.0 / LSB)
    assert config(limits__u_max=0.0).calibration.command_code(3.0) == 0


def test_position_limits() -> None:
    lim = config(limits__phi_max=1.0, limits__theta_max=0.3).limits
    assert lim == Limits(10.0, 1.0, 0.3)
    assert lim.exceeded(0.99, -0.29) == ''
    assert 'phi_max' in lim.exceeded(-1.01, 0.0)
    assert 'theta_max' in lim.exceeded(0.0, 0.31)
    assert lim.exceeded(math.nan, 0.0) != ''      # NaN is never within limits


# --- zeroing ------------------------------------------------------------------------------


def test_zero_offsets_make_the_current_position_read_zero() -> None:
    k = cal(encoder_direction=-1, pot_gain=-1.0)
    codes = [2100, 2101, 2099, 2102, 2100]
    zero, offset = k.zero_offsets(-1234, codes)
    assert zero == -1234
    z = cal(encoder_direction=-1, pot_gain=-1.0, encoder_zero=zero, pot_offset=offset)
    assert z.phi(-1234) == 0.0
    assert z.phi(-1234 + 250) == pytest.approx(-math.pi / 2)
    assert sum(z.theta(c) for c in codes) / len(codes) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(InputError, match='end of its range'):
        k.zero_offsets(0, [2048, 4095])
    with pytest.raises(InputError, match='no potentiometer samples'):
        k.zero_offsets(0, [])


# --- bad parameters: refused with the reason --------------------------------------------


@pytest.mark.parametrize('name, value, reason', [
    ('calibration.encoder_direction', 0, 'encoder_direction=0 is not allowed: 1 or -1'),
    ('calibration.pot_gain', 0.0, 'pot_gain=0 is not allowed'),
    ('calibration.dac_scale', 0.0, 'dac_scale=0 is not allowed'),
    ('calibration.tach_gain', 0.0, 'tach_gain=0 is not allowed'),
    ('calibration.tach_gain', 101.0, 'outside the allowed range'),
    ('calibration.counts_per_rev', 2, 'outside the allowed range'),
    ('limits.u_max', 11.0, 'outside the allowed range'),
    ('period', 0.0010005, 'whole number of us'),
    ('port', '', 'port is empty'),
    ('command_timeout', 0.06, 'command_timeout < board_watchdog_ms / 1000'),
])
def test_bad_parameters_are_refused_with_the_reason(name: str, value: Any, reason: str) -> None:
    with pytest.raises(ParameterError, match=reason.replace('(', r'\(')):
        DriverConfig.from_params(resolve('driver', {name: value}))
