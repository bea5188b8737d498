"""Sensor and actuator models of the paper's rig (5.1), both ways: SI <-> raw codes.

Units: angles in rad, rates in rad/s, voltages in V. Every ``to_raw`` models the device
(true SI value -> the integer the board reports); every ``to_si`` is what the driver does
with that integer. All per-sample methods use plain floats and ``math`` only.

* :class:`Encoder` - incremental arm encoder, 250 pulses/rev counted x4 (both edges of
  both quadrature channels), so 1000 counts/rev and a resolution of 2 pi/1000 rad.
  The count is ``floor(phi / resolution)`` (an edge is counted once it has been passed);
  ``to_si(n) = n * resolution``, so the reading lies in (phi - resolution, phi] and 0 rad
  reads 0 exactly. The counter is a signed 32-bit integer and wraps like one.
* :class:`Potentiometer` - pendulum angle through a 12-bit ADC over [-pi/4, pi/4): a
  mid-tread quantiser, code c is centred at ``low + c * step`` (step = (pi/2)/4096 =
  3.835e-4 rad), so code 2048 is theta = 0 exactly and the error is at most half a step.
  Codes 0 and 4095 are flagged as saturated (the angle may be beyond the range).
  Calibration: ``theta = gain * (ideal - offset)`` where ``ideal`` is the angle the ADC
  code stands for; ``to_raw`` applies the inverse (it simulates the uncalibrated pot).
* :class:`Tachometer` - arm velocity as a voltage ``gain * phi_dot + offset + noise``
  read by a bipolar 12-bit ADC over +-10 V (signed codes -2048..2047, lsb 10/2048 V,
  0 V is code 0 exactly, round to nearest).
* :class:`Dac` - the actuator command: signed codes -2048..2047, lsb 10/2048 V, 0 V
  exact; inputs are clamped to +-10 V (+10 V becomes the top code, 10 - lsb V).
  NaN or inf is refused with InputError (it must never reach the actuator).

Rounding to nearest is ``floor(x + 0.5)`` (halves round up), so raw -> SI -> raw is the
identity for every valid code.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import InputError, ParameterError, check_range

_TWO_PI = 2.0 * math.pi
_I32 = 1 << 32
_I32_HALF = 1 << 31


def _finite(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f'{name} must be finite, got {v}')
    return v


def _bits(name: str, bits: int) -> int:
    if isinstance(bits, bool) or not isinstance(bits, int) or not 1 <= bits <= 24:
        raise ParameterError(f'{name}={bits!r} is outside the allowed range: integer in [1, 24]')
    return bits


def _code(name: str, code: int, low: int, high: int) -> int:
    if isinstance(code, bool) or not isinstance(code, (int, np.integer)):
        raise InputError(f'{name} must be an integer code, got {code!r}')
    c = int(code)
    if not low <= c <= high:
        raise InputError(f'{name}={c} is outside the valid codes [{low}, {high}]')
    return c


class Encoder:
    """Incremental arm encoder: phi (rad) <-> signed 32-bit count, x4 quadrature."""

    def __init__(self, pulses_per_rev: int = 250, quadrature: int = 4,
                 direction: int = 1) -> None:
        if isinstance(pulses_per_rev, bool) or not isinstance(pulses_per_rev, int) \
                or pulses_per_rev < 1:
            raise ParameterError(
                f'pulses_per_rev={pulses_per_rev!r} is outside the allowed range: integer >= 1')
        if quadrature not in (1, 2, 4):
            raise ParameterError(f'quadrature={quadrature!r} is not allowed: one of 1, 2, 4')
        if direction not in (1, -1):
            raise ParameterError(f'direction={direction!r} is not allowed: one of 1, -1')
        self.pulses_per_rev = pulses_per_rev
        self.quadrature = quadrature
        self.direction = direction
        self.counts_per_rev = pulses_per_rev * quadrature
        #: rad per count (2 pi / 1000 for the paper's encoder)
        self.resolution = _TWO_PI / self.counts_per_rev

    def to_raw(self, phi: float) -> int:
        """Count for arm angle ``phi`` (rad): floor, then wrapped to signed 32 bits."""
        v = _finite('phi', phi) * self.direction
        res = self.resolution
        n = math.floor(v / res)
        # make the count exactly consistent with to_si: largest n with n * res <= v
        if n * res > v:
            n -= 1
        elif (n + 1) * res <= v:
            n += 1
        return (n + _I32_HALF) % _I32 - _I32_HALF

    def to_si(self, count: int) -> float:
        """Arm angle (rad) of a signed 32-bit ``count``."""
        c = _code('encoder count', count, -_I32_HALF, _I32_HALF - 1)
        return self.direction * (c * self.resolution)


class Potentiometer:
    """Pendulum potentiometer: theta (rad) <-> ADC code 0..2^bits - 1 (mid-tread)."""

    def __init__(self, bits: int = 12, low: float = -math.pi / 4, high: float = math.pi / 4,
                 offset: float = 0.0, gain: float = 1.0) -> None:
        self.bits = _bits('bits', bits)
        self.low = check_range('low', low)
        self.high = check_range('high', high, low=self.low, low_open=True)
        span = self.high - self.low
        self.offset = check_range('offset', offset, -span, span)
        g = check_range('gain', gain, -100.0, 100.0)
        if abs(g) < 1e-3:
            raise ParameterError(f'gain={g:g} is outside the allowed range: 1e-3 <= |gain| <= 100')
        self.gain = g
        self.max_code = (1 << self.bits) - 1
        #: ideal step of the ADC (rad); (pi/2)/4096 = 3.835e-4 rad for the paper's rig
        self.step = span / (1 << self.bits)
        #: resolution in calibrated theta (rad per code) = |gain| * step
        self.resolution = abs(g) * self.step

    def to_raw(self, theta: float) -> int:
        """ADC code for pendulum angle ``theta`` (rad), clamped to 0..2^bits - 1."""
        ideal = _finite('theta', theta) / self.gain + self.offset
        c = math.floor((ideal - self.low) / self.step + 0.5)
        return 0 if c < 0 else self.max_code if c > self.max_code else c

    def to_si(self, code: int) -> float:
        """Calibrated pendulum angle (rad) at the centre of ``code``'s step."""
        c = _code('potentiometer code', code, 0, self.max_code)
        return self.gain * (self.low + c * self.step - self.offset)

    def is_saturated(self, code: int) -> bool:
        """True for the end codes, where the true angle may lie beyond the range."""
        return code <= 0 or code >= self.max_code


class _BipolarConverter:
    """Signed codes -2^(bits-1) .. 2^(bits-1) - 1 over +-full_scale V, 0 V exact."""

    def __init__(self, bits: int, full_scale: float) -> None:
        self.bits = _bits('bits', bits)
        self.full_scale = check_range('full_scale', full_scale, 0.0, 1e3, low_open=True)
        self.min_code = -(1 << (self.bits - 1))
        self.max_code = (1 << (self.bits - 1)) - 1
        #: V per code (10/2048 V for 12 bits over +-10 V)
        self.lsb = self.full_scale / (1 << (self.bits - 1))

    def _quantise(self, volts: float) -> int:
        c = math.floor(volts / self.lsb + 0.5)
        return self.min_code if c < self.min_code else self.max_code if c > self.max_code else c

    def is_saturated(self, code: int) -> bool:
        """True for the end codes (input at or beyond full scale)."""
        return code <= self.min_code or code >= self.max_code


class Tachometer(_BipolarConverter):
    """Tachometer + ADC: phi_dot (rad/s) <-> signed code of gain * phi_dot + offset (V)."""

    def __init__(self, gain: float = 1.0, offset: float = 0.0, bits: int = 12,
                 full_scale: float = 10.0) -> None:
        super().__init__(bits, full_scale)
        self.gain = check_range('tach_gain', gain, 1e-3, 100.0)
        self.offset = check_range('tach_offset', offset, -1.0, 1.0)
        #: rad/s per code
        self.resolution = self.lsb / self.gain

    def to_raw(self, phi_dot: float, noise: float = 0.0) -> int:
        """ADC code of the voltage ``gain * phi_dot + offset + noise`` (noise in V)."""
        v = self.gain * _finite('phi_dot', phi_dot) + self.offset + _finite('noise', noise)
        return self._quantise(v)

    def to_si(self, code: int) -> float:
        """Arm velocity (rad/s) for an ADC ``code`` (offset and gain removed)."""
        c = _code('tachometer code', code, self.min_code, self.max_code)
        return (c * self.lsb - self.offset) / self.gain


class Dac(_BipolarConverter):
    """Actuator DAC: u (V, clamped to +-full_scale) <-> signed code, 0 V exact."""

    def __init__(self, bits: int = 12, full_scale: float = 10.0) -> None:
        super().__init__(bits, full_scale)

    def to_raw(self, u: float) -> int:
        """Code for command ``u`` (V); clamps to +-full_scale, refuses NaN/inf (InputError)."""
        v = _finite('u', u)
        fs = self.full_scale
        return self._quantise(fs if v > fs else -fs if v < -fs else v)

    def to_si(self, code: int) -> float:
        """Output voltage (V) of ``code``."""
        return _code('DAC code', code, self.min_code, self.max_code) * self.lsb


@dataclass(frozen=True)
class RawSample:
    """One sample of raw board readings: encoder count, tachometer and pot ADC codes."""

    encoder: int
    tach: int
    pot: int


class SensorSuite:
    """The rig's three sensors with seeded noise: true state -> RawSample -> SI.

    Noise: the potentiometer gets ``theta_noise * z0`` rad added to theta before
    quantisation, the tachometer ``tach_noise * z1`` rad/s (i.e. ``tach.gain`` times that
    in V) added to its voltage. Every ``measure`` consumes exactly two standard normals
    of ``rng``, theta's first, even when a noise level is 0. They are drawn in blocks of
    ``2 * block`` for speed; numpy's Generator yields the same stream in blocks as one
    by one, so sample k always uses normals 2k and 2k + 1 of the seed's stream (the rng
    is read ahead by up to one block: give the suite its own generator).
    """

    def __init__(self, encoder: Encoder, pot: Potentiometer, tach: Tachometer,
                 theta_noise: float, tach_noise: float, rng: np.random.Generator,
                 block: int = 512) -> None:
        self.encoder = encoder
        self.pot = pot
        self.tach = tach
        self.theta_noise = check_range('sensors.theta_noise', theta_noise, 0.0, 0.1)
        self.tach_noise = check_range('sensors.tach_noise', tach_noise, 0.0, 10.0)
        if not isinstance(rng, np.random.Generator):
            raise ParameterError(f'rng must be a numpy.random.Generator, got {type(rng)!r}')
        if isinstance(block, bool) or not isinstance(block, int) or not 1 <= block <= 1 << 20:
            raise ParameterError(f'block={block!r} is outside the allowed range [1, 1048576]')
        self.rng = rng
        self._block = block
        self._tach_noise_v = self.tach_noise * tach.gain
        self._buf: list[float] = []
        self._i = 0

    def _normals(self) -> tuple[float, float]:
        i = self._i
        if i >= len(self._buf):
            self._buf = self.rng.standard_normal(2 * self._block).tolist()
            i = 0
        self._i = i + 2
        buf = self._buf
        return buf[i], buf[i + 1]

    def measure(self, phi: float, phi_dot: float, theta: float) -> RawSample:
        """Raw readings of the true (phi rad, phi_dot rad/s, theta rad); InputError if NaN."""
        if not (math.isfinite(phi) and math.isfinite(phi_dot) and math.isfinite(theta)):
            raise InputError(f'sensor input must be finite, got phi={phi}, phi_dot={phi_dot}, '
                             f'theta={theta}')
        z0, z1 = self._normals()
        return RawSample(encoder=self.encoder.to_raw(phi),
                         tach=self.tach.to_raw(phi_dot, self._tach_noise_v * z1),
                         pot=self.pot.to_raw(theta + self.theta_noise * z0))

    def to_si(self, raw: RawSample) -> tuple[float, float, float]:
        """(phi rad, phi_dot rad/s, theta rad) of a raw sample."""
        return (self.encoder.to_si(raw.encoder), self.tach.to_si(raw.tach),
                self.pot.to_si(raw.pot))

    def saturated(self, raw: RawSample) -> bool:
        """True when the potentiometer or the tachometer reading is at an end code."""
        return self.pot.is_saturated(raw.pot) or self.tach.is_saturated(raw.tach)


def _param(values: Mapping[str, Any], name: str) -> Any:
    try:
        return values[name]
    except KeyError:
        raise ParameterError(f'parameter {name!r} is missing') from None


def sensors_from_params(values: Mapping[str, Any], rng: np.random.Generator) -> SensorSuite:
    """SensorSuite of the paper's rig from the simulator's 'sensors.*' parameters."""
    tach = Tachometer(gain=check_range('sensors.tach_gain', _param(values, 'sensors.tach_gain'),
                                       1e-3, 100.0),
                      offset=check_range('sensors.tach_offset',
                                         _param(values, 'sensors.tach_offset'), -1.0, 1.0))
    return SensorSuite(Encoder(), Potentiometer(), tach,
                       theta_noise=_param(values, 'sensors.theta_noise'),
                       tach_noise=_param(values, 'sensors.tach_noise'), rng=rng)


# --- plausibility of a published sample -------------------------------------------------

#: How far (rad) ~/zero may move the potentiometer's zero from the ADC's centre before the
#: bound on theta readings narrows on one side: a zero set at run time is not in the
#: configuration the bound is derived from (put the new offset in the parameter file).
POT_ZERO_SLACK = 0.1
#: How far (rad) beyond the supervisor's phi_limit (or the driver's limits.phi_max, the
#: larger) an arm reading is still accepted: after a fault the arm coasts with 0 V (at the
#: tachometer's 10 rad/s against Fc = 0.21 V it stops within b21 Fc: about 5.3 rad).
PHI_MARGIN = 2.0 * math.pi


@dataclass(frozen=True)
class ReadingBounds:
    """The largest |phi| (rad), |phi_dot| (rad/s) and |theta| (rad) a sample of the rig can
    carry; a reading beyond any of them cannot come from the sensors (hostile or broken).
    """

    theta_max: float
    phi_dot_max: float
    phi_max: float

    def violation(self, phi: float, phi_dot: float, theta: float) -> str:
        """Why (phi rad, phi_dot rad/s, theta rad) cannot be a sample of the rig, or ''.

        NaN and inf are refused too. Cheap enough for every sample (three comparisons).
        """
        if not abs(theta) <= self.theta_max:
            return (f'theta={theta:g} rad is outside the potentiometer range '
                    f'+-{self.theta_max:.4g}')
        if not abs(phi_dot) <= self.phi_dot_max:
            return (f'phi_dot={phi_dot:g} rad/s is outside the tachometer range '
                    f'+-{self.phi_dot_max:.4g}')
        if not abs(phi) <= self.phi_max:
            return (f'phi={phi:g} rad is outside the encoder range accepted (phi limit + '
                    f'margin) +-{self.phi_max:.4g}')
        return ''


def reading_bounds(pot_gain: float = 1.0, pot_offset: float = 0.0, tach_gain: float = 1.0,
                   tach_offset: float = 0.0, phi_limit: float = 3.0) -> ReadingBounds:
    """The readings a rig calibrated like this can produce (the driver's ``calibration.*``,
    the simulator's ``sensors.*``), and the arm within PHI_MARGIN of ``phi_limit``.

    theta: the calibrated angle of the potentiometer's end codes (its +-pi/4), with the
    zero anywhere within POT_ZERO_SLACK of the ADC centre (or of ``pot_offset``, if that
    is farther); phi_dot: the tachometer ADC's full scale, +-10 V, through its offset and
    gain (a negative gain is the same range).
    """
    offset = max(abs(pot_offset), POT_ZERO_SLACK)
    pot = Potentiometer(gain=abs(pot_gain) if abs(pot_gain) >= 1e-3 else 1e-3)
    # the end codes' ideal angles are -pi/4 and pi/4 - step: |theta| <= |gain| (pi/4 + off)
    theta_max = pot.gain * (max(-pot.low, pot.high) + offset)
    tach = Tachometer(gain=max(abs(tach_gain), 1e-3), offset=tach_offset)
    phi_dot_max = max(abs(tach.to_si(tach.min_code)), abs(tach.to_si(tach.max_code)))
    phi = check_range('phi_limit', phi_limit, 0.0, 1e6, low_open=True)
    # a hair of slack: the bounds are computed, the readings quantised
    return ReadingBounds(theta_max=theta_max * (1 + 1e-9),
                         phi_dot_max=phi_dot_max * (1 + 1e-9), phi_max=phi + PHI_MARGIN)


#: The paper's rig (gain 1, offset 0 on both sensors; phi_limit 3.0 rad, limits.phi_max 3.5)
PAPER_BOUNDS = reading_bounds(phi_limit=3.5)


def reading_violation(phi: float, phi_dot: float, theta: float,
                      bounds: ReadingBounds = PAPER_BOUNDS) -> str:
    """Why (phi rad, phi_dot rad/s, theta rad) cannot be a sample of a rig with ``bounds``
    (the paper's rig by default), or ''."""
    return bounds.violation(phi, phi_dot, theta)


def bounds_from_params(source: str, values: Mapping[str, Any],
                       controller: Mapping[str, Any]) -> ReadingBounds:
    """The ReadingBounds of a run's sensor source from its parameters.

    ``source`` is 'driver' (``calibration.*``, ``limits.phi_max``) or 'simulator'
    (``sensors.*``: its potentiometer is uncalibrated, gain 1 and offset 0;
    ``initial_state``); ``controller`` gives the supervisor's ``phi_limit``. The arm's
    bound is PHI_MARGIN beyond the largest of phi_limit, the driver's cut-off and the
    simulator's initial angle.
    """
    phi_limit = float(_param(controller, 'phi_limit'))
    if source == 'driver':
        return reading_bounds(
            pot_gain=float(_param(values, 'calibration.pot_gain')),
            pot_offset=float(_param(values, 'calibration.pot_offset')),
            tach_gain=float(_param(values, 'calibration.tach_gain')),
            tach_offset=float(_param(values, 'calibration.tach_offset')),
            phi_limit=max(phi_limit, float(_param(values, 'limits.phi_max'))))
    if source == 'simulator':
        initial = list(_param(values, 'initial_state')) or [0.0]
        return reading_bounds(tach_gain=float(_param(values, 'sensors.tach_gain')),
                              tach_offset=float(_param(values, 'sensors.tach_offset')),
                              phi_limit=max(phi_limit, abs(float(initial[0]))))
    raise ParameterError(f'sensor source {source!r} is not one of driver, simulator')


def bounds_as_params(bounds: ReadingBounds) -> dict[str, float]:
    """The theta_filter parameters (``limits.*_reading``) that carry ``bounds``."""
    return {'limits.theta_reading': bounds.theta_max,
            'limits.phi_dot_reading': bounds.phi_dot_max,
            'limits.phi_reading': bounds.phi_max}
