"""Raw board codes <-> SI values with the driver's calibration (no ROS import).

The driver converts every SAMPLE with :class:`Calibration` and every command with
:meth:`Calibration.command_code`; the tests check the same path both ways. Units: rad,
rad/s, V. The sensor models are ``furuta_core.sensors``:

* arm: ``phi = direction * (count - encoder_zero) * 2 pi / counts_per_rev`` (the count
  difference wraps like the board's signed 32-bit counter);
* arm velocity: ``phi_dot = (code * 10/2048 V - tach_offset) / tach_gain`` (a negative
  gain is a tachometer wired the other way round);
* pendulum: ``theta = pot_gain * (angle(code) - pot_offset)``, ``angle(code) = -pi/4 +
  code * (pi/2)/4096`` (code 2048 is 0 rad before calibration);
* command: ``u`` (V, normalised) is clamped to +-u_max, scaled by ``dac_scale`` and
  quantised by the 12-bit DAC (clamped again to +-10 V); NaN/inf raise InputError.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from furuta_core.errors import InputError, ParameterError
from furuta_core.params import ParamValue, get_float, get_int
from furuta_core.sensors import Dac, Encoder, Potentiometer, Tachometer

_I32 = 1 << 32
_I32_HALF = 1 << 31


def wrap_i32(n: int) -> int:
    """``n`` wrapped to a signed 32-bit integer (the board's encoder counter)."""
    return (n + _I32_HALF) % _I32 - _I32_HALF


@dataclass(frozen=True)
class Limits:
    """Driver-side limits: commands clamped to +-u_max (V); output 0 beyond phi/theta (rad)."""

    u_max: float
    phi_max: float
    theta_max: float

    @classmethod
    def from_params(cls, values: Mapping[str, ParamValue]) -> Limits:
        """From the driver's ``limits.*`` parameters."""
        return cls(u_max=get_float(values, 'limits.u_max'),
                   phi_max=get_float(values, 'limits.phi_max'),
                   theta_max=get_float(values, 'limits.theta_max'))

    def exceeded(self, phi: float, theta: float) -> str:
        """Why the output must be 0 at this (phi, theta) (rad), or '' when within limits."""
        if not abs(phi) <= self.phi_max:
            return f'|phi| = {abs(phi):.3f} rad exceeds limits.phi_max = {self.phi_max:g} rad'
        if not abs(theta) <= self.theta_max:
            return (f'|theta| = {abs(theta):.3f} rad exceeds limits.theta_max = '
                    f'{self.theta_max:g} rad')
        return ''


@dataclass(frozen=True)
class Calibration:
    """The rig's sensor and actuator calibration, both ways (raw codes <-> SI)."""

    encoder: Encoder
    encoder_zero: int
    tach: Tachometer
    tach_sign: int
    pot: Potentiometer
    dac: Dac
    dac_scale: float
    u_max: float = 10.0

    @classmethod
    def from_params(cls, values: Mapping[str, ParamValue]) -> Calibration:
        """From the driver's ``calibration.*`` and ``limits.u_max`` parameters.

        Raises ParameterError naming the parameter and what is allowed.
        """
        direction = get_int(values, 'calibration.encoder_direction')
        if direction not in (1, -1):
            raise ParameterError(f'parameter calibration.encoder_direction={direction} is not '
                                 'allowed: 1 or -1')
        pot_gain = get_float(values, 'calibration.pot_gain')
        if abs(pot_gain) < 1e-3:
            raise ParameterError(f'parameter calibration.pot_gain={pot_gain:g} is not allowed: '
                                 '1e-3 <= |gain| <= 100')
        tach_gain = get_float(values, 'calibration.tach_gain')
        if abs(tach_gain) < 1e-3:
            raise ParameterError(f'parameter calibration.tach_gain={tach_gain:g} is not '
                                 'allowed: 1e-3 <= |gain| <= 100')
        scale = get_float(values, 'calibration.dac_scale')
        if abs(scale) < 1e-3:
            raise ParameterError(f'parameter calibration.dac_scale={scale:g} is not allowed: '
                                 '1e-3 <= |scale| <= 10')
        zero = get_int(values, 'calibration.encoder_zero')
        if not -_I32_HALF <= zero < _I32_HALF:
            raise ParameterError(f'parameter calibration.encoder_zero={zero} is outside the '
                                 'signed 32-bit counter range')
        u_max = get_float(values, 'limits.u_max') if 'limits.u_max' in values else 10.0
        return cls(
            encoder=Encoder(pulses_per_rev=get_int(values, 'calibration.counts_per_rev'),
                            quadrature=1, direction=direction),
            encoder_zero=zero,
            tach=Tachometer(gain=abs(tach_gain),
                            offset=get_float(values, 'calibration.tach_offset')),
            tach_sign=1 if tach_gain > 0 else -1,
            pot=Potentiometer(offset=get_float(values, 'calibration.pot_offset'), gain=pot_gain),
            dac=Dac(), dac_scale=scale, u_max=u_max)

    @property
    def counts_per_rev(self) -> int:
        """Encoder counts per arm revolution."""
        return self.encoder.counts_per_rev

    # --- sensors: raw -> SI ---------------------------------------------------------

    def phi(self, count: int) -> float:
        """Arm angle (rad) of encoder ``count`` (signed 32-bit)."""
        return self.encoder.to_si(wrap_i32(count - self.encoder_zero))

    def phi_dot(self, tach_code: int) -> float:
        """Arm velocity (rad/s) of tachometer ADC ``tach_code`` (-2048..2047)."""
        return self.tach_sign * self.tach.to_si(tach_code)

    def theta(self, pot_code: int) -> float:
        """Pendulum angle (rad) of potentiometer ADC ``pot_code`` (0..4095)."""
        return self.pot.to_si(pot_code)

    def to_si(self, encoder: int, tach: int, pot: int) -> tuple[float, float, float]:
        """(phi rad, phi_dot rad/s, theta rad) of one sample's raw codes."""
        return self.phi(encoder), self.phi_dot(tach), self.theta(pot)

    # --- sensors: SI -> raw (what a board with this calibration reports) -------------

    def to_raw(self, phi: float, phi_dot: float, theta: float) -> tuple[int, int, int]:
        """(encoder, tach, pot) codes a board calibrated like this reports for the SI values."""
        return (wrap_i32(self.encoder.to_raw(phi) + self.encoder_zero),
                self.tach.to_raw(self.tach_sign * phi_dot), self.pot.to_raw(theta))

    def pot_angle(self, pot_code: int) -> float:
        """Uncalibrated angle (rad) ``pot_code`` stands for (offset 0, gain 1)."""
        return self.pot.low + int(pot_code) * self.pot.step

    # --- actuator -------------------------------------------------------------------

    def command_code(self, u: float) -> int:
        """DAC code for command ``u`` (V): clamp to +-u_max, scale, quantise (clamps +-10 V).

        Raises InputError for NaN or inf: such a command never reaches the actuator.
        """
        if not math.isfinite(u):
            raise InputError(f'command u must be finite, got {u}')
        m = self.u_max
        u = m if u > m else -m if u < -m else u
        return self.dac.to_raw(self.dac_scale * u)

    def dac_volts(self, code: int) -> float:
        """DAC output (V) of ``code``."""
        return self.dac.to_si(code)

    def command_of_code(self, code: int) -> float:
        """The command u (V) a DAC ``code`` stands for (the inverse of :meth:`command_code`)."""
        return self.dac.to_si(code) / self.dac_scale

    # --- zeroing --------------------------------------------------------------------

    def zero_offsets(self, encoder_count: int, pot_codes: Sequence[int]) -> tuple[int, float]:
        """(encoder_zero counts, pot_offset rad) that make this position read phi = theta = 0.

        ``encoder_count`` is the count now; ``pot_codes`` are recent potentiometer codes
        (averaged). Raises InputError if the pendulum is beyond the potentiometer's range.
        """
        if not pot_codes:
            raise InputError('no potentiometer samples to zero from')
        if any(self.pot.is_saturated(c) for c in pot_codes):
            raise InputError('the potentiometer is at the end of its range (beyond +-pi/4): '
                             'hold the pendulum upright')
        offset = sum(self.pot_angle(c) for c in pot_codes) / len(pot_codes)
        return wrap_i32(int(encoder_count)), offset
