"""The simulated rig: plant + arm friction + sensors + DAC, sample by sample.

The simulator node and the ROS-free closed loop both drive one of these, so the node graph
in lockstep and the reference simulation are the same system. Per sample k:
``measure()`` (draws the sensor noise of sample k) then ``advance(u_k)`` (DAC, then the
plant over [t_k, t_k + h] with u_k held).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .friction import friction_from_params
from .loop import U_MAX, period_ns
from .model import FurutaConstants, LinearModel
from .params import ParamValue, get_float, get_floats, get_int
from .plant import Plant, PlantState
from .sensors import Dac, RawSample, sensors_from_params

#: Sim time of sample 0 (ns). Not 0: a zero stamp reads as 'unset' in ROS tools.
EPOCH_NS = 1_000_000_000
#: The largest arm torque pulse (V) a disturbance may apply: as strong as the motor.
ARM_TORQUE_MAX = U_MAX
#: The fastest the pendulum (rad/s) or the arm may move for a disturbance to be accepted:
#: twice what a fall from upright reaches with the paper's a43 = 33 (2 sqrt(a43) = 11.5
#: rad/s), beyond the tachometer's 10 rad/s. Bounds what repeated disturbances can build up.
RATE_MAX = 25.0


@dataclass(frozen=True)
class Measurement:
    """What the driver would publish for one sample: raw codes and SI values."""

    stamp_ns: int
    raw: RawSample
    phi: float          # rad, encoder
    phi_dot: float      # rad/s, tachometer
    theta: float        # rad, potentiometer


def plant_model(values: Mapping[str, ParamValue]) -> LinearModel:
    """The true plant's linear coefficients from the simulator's 'plant.*' parameters."""
    return LinearModel(a23=get_float(values, 'plant.a23'), a43=get_float(values, 'plant.a43'),
                       b21=get_float(values, 'plant.b21'), b41=get_float(values, 'plant.b41'))


class RigSimulation:
    """Plant, friction, sensors and DAC of the paper's rig, seeded and deterministic."""

    def __init__(self, values: Mapping[str, ParamValue]) -> None:
        self.period = get_float(values, 'period')
        self.period_ns = period_ns(self.period)
        self.consts = FurutaConstants.from_linear(plant_model(values))
        self.friction = friction_from_params(values)
        x0 = get_floats(values, 'initial_state') or [0.0] * 4
        self.plant = Plant(self.consts, self.friction, period=self.period,
                           substeps=get_int(values, 'substeps'),
                           initial=PlantState(phi=x0[0], phi_dot=x0[1], theta=x0[2],
                                              theta_dot=x0[3]))
        self.rng = np.random.default_rng(get_int(values, 'seed'))
        self.sensors = sensors_from_params(values, self.rng)
        self.dac = Dac()
        self.k = 0
        self.applied_u = 0.0
        self._arm_torque = 0.0
        self._arm_torque_samples = 0

    @property
    def stamp_ns(self) -> int:
        """Sim time of the current sample k (ns)."""
        return EPOCH_NS + self.k * self.period_ns

    def measure(self) -> Measurement:
        """Sensor readings of the current sample (draws this sample's noise)."""
        s = self.plant.state
        raw = self.sensors.measure(s.phi, s.phi_dot, s.theta)
        phi, phi_dot, theta = self.sensors.to_si(raw)
        return Measurement(self.stamp_ns, raw, phi, phi_dot, theta)

    def advance(self, u: float) -> None:
        """Apply command u (V) through the DAC and integrate the plant to sample k + 1."""
        self.applied_u = self.dac.to_si(self.dac.to_raw(u)) if math.isfinite(u) else 0.0
        torque = 0.0
        if self._arm_torque_samples > 0:
            torque = self._arm_torque
            self._arm_torque_samples -= 1
        self.plant.step(self.applied_u, arm_torque=torque)
        self.k += 1

    def disturb_arm(self, torque: float, duration: float) -> None:
        """A torque pulse (V) on the arm for ``duration`` s from the next sample on.

        InputError (nothing applied) beyond +-ARM_TORQUE_MAX, or while the arm moves faster
        than RATE_MAX.
        """
        t = float(torque)
        if not abs(t) <= ARM_TORQUE_MAX:
            raise InputError(f'arm torque {t:g} V is outside the allowed range '
                             f'+-{ARM_TORQUE_MAX:g} V')
        rate = self.plant.state.phi_dot
        if not abs(rate) <= RATE_MAX:
            raise InputError(f'the arm already moves at {rate:g} rad/s (a disturbance is '
                             f'accepted up to +-{RATE_MAX:g} rad/s)')
        self._arm_torque = t
        self._arm_torque_samples = max(1, round(duration / self.period))

    def push_pendulum(self, delta_theta_dot: float) -> None:
        """An impulsive push on the pendulum: theta_dot jumps by ``delta_theta_dot`` rad/s.

        InputError (nothing applied) if theta_dot would leave +-RATE_MAX.
        """
        delta = float(delta_theta_dot)
        after = self.plant.state.theta_dot + delta
        if not abs(after) <= RATE_MAX:
            raise InputError(f'a push of {delta:g} rad/s would take theta_dot to {after:g} '
                             f'rad/s, outside the allowed range +-{RATE_MAX:g} rad/s')
        self.plant.push_pendulum(delta)

    @property
    def truth(self) -> PlantState:
        """The true plant state at the current sample."""
        return self.plant.state
