"""The controller's supervisor: who may drive the actuator, and when.

States: DISARMED (output 0, does nothing until arm()), WAITING (output 0 until the
operator holds the pendulum up and still), BALANCING (the only state in which the
controller may drive the actuator, :attr:`Supervisor.enabled`), FAULT (output 0,
latched until arm()).

Units: angles rad, rates rad/s, times s. ``x`` is (phi, phi_dot, theta, theta_dot),
theta = 0 upright; ``t`` is the sample time of x (its header stamp).

Rules of :meth:`Supervisor.update`, evaluated per sample:

* WAITING -> BALANCING once |theta| < arm_theta and |theta_dot| < arm_theta_dot (and
  |phi| <= phi_limit, so balancing never starts in a state that faults at once) have
  held on every sample from t0 to t with t - t0 >= arm_hold (1 ns tolerance); with
  h = 1 ms and arm_hold = 0.05 s that is 51 consecutive calm samples. A sample that is
  not calm restarts the count, so does a sample time that goes backwards. While
  WAITING, theta beyond the limits is not a fault (the pendulum is not up yet).
* BALANCING -> FAULT when |theta| > theta_limit or |phi| > phi_limit.
* WAITING or BALANCING -> FAULT when x or t is not finite.
* :meth:`Supervisor.stale`, for a newest state older than stale_after (a NaN age counts as
  stale): BALANCING -> FAULT; WAITING stays WAITING, its calm count restarts and the event
  is counted (``stale_while_waiting``). The output is 0 while waiting anyway, and a start
  transient (the first samples of a realtime source come out late, once) must not latch a
  fault before anyone balances; a stale sample is no evidence that the pendulum is held
  still. Call it only once a state has arrived, and do not pass a stale sample to update().

FAULT is latched: update() and stale() leave it; arm() goes to WAITING, disarm() to
DISARMED. ``fault_reason`` is '' except in FAULT.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from .errors import InputError, ParameterError, check_range
from .params import SUPERVISOR

_SPECS = {s.name: s for s in SUPERVISOR}
_TIME_TOL = 1e-9


class SupervisorState(StrEnum):
    """Supervisor states (a str enum: str(state) is the name published in diagnostics)."""

    DISARMED = 'disarmed'
    WAITING = 'waiting'
    BALANCING = 'balancing'
    FAULT = 'fault'


@dataclass(frozen=True)
class SupervisorConfig:
    """Arming and fault thresholds (rad, rad/s, s), ranges as the controller parameters."""

    auto_arm: bool = True
    arm_theta: float = 0.05
    arm_theta_dot: float = 0.5
    arm_hold: float = 0.05
    theta_limit: float = 0.7
    phi_limit: float = 3.0
    stale_after: float = 0.02

    def __post_init__(self) -> None:
        if not isinstance(self.auto_arm, bool):
            raise ParameterError(f'auto_arm must be true or false, got {self.auto_arm!r}')
        for name in ('arm_theta', 'arm_theta_dot', 'arm_hold', 'theta_limit', 'phi_limit',
                     'stale_after'):
            spec = _SPECS[name]
            object.__setattr__(self, name,
                               check_range(name, getattr(self, name), spec.low, spec.high))
        if self.arm_theta >= self.theta_limit:
            raise ParameterError(
                f'arm_theta={self.arm_theta:g} must be below theta_limit={self.theta_limit:g}')

    @classmethod
    def from_params(cls, values: Mapping[str, Any]) -> SupervisorConfig:
        """From the controller node's parameter dict (its supervisor parameters)."""
        kwargs: dict[str, Any] = {}
        for name in _SPECS:
            try:
                kwargs[name] = values[name]
            except KeyError:
                raise ParameterError(f'parameter {name!r} is missing') from None
        return cls(**kwargs)


class Supervisor:
    """State machine gating the controller output; per-sample calls use plain floats."""

    def __init__(self, config: SupervisorConfig) -> None:
        self.config = config
        self.state = SupervisorState.WAITING if config.auto_arm else SupervisorState.DISARMED
        self.fault_reason = ''
        self.transitions = 0
        #: stale states (or silences) while WAITING: each restarted the calm count
        self.stale_while_waiting = 0
        self._calm_since: float | None = None

    @property
    def enabled(self) -> bool:
        """True when the controller may drive the actuator (BALANCING)."""
        return self.state is SupervisorState.BALANCING

    def _go(self, state: SupervisorState, reason: str = '') -> None:
        if state is not self.state:
            self.state = state
            self.transitions += 1
        self.fault_reason = reason
        self._calm_since = None

    def update(self, x: Sequence[float], t: float) -> SupervisorState:
        """Advance with state x (rad, rad/s) of sample time t (s); returns the new state."""
        st = self.state
        if st is SupervisorState.FAULT or st is SupervisorState.DISARMED:
            return st
        if len(x) != 4:
            raise InputError(f'state must have 4 values (phi, phi_dot, theta, theta_dot), '
                             f'got {len(x)}')
        phi, phi_dot, theta, theta_dot = float(x[0]), float(x[1]), float(x[2]), float(x[3])
        t = float(t)
        if not (math.isfinite(phi) and math.isfinite(phi_dot) and math.isfinite(theta)
                and math.isfinite(theta_dot)):
            self._go(SupervisorState.FAULT,
                     f'state not finite: ({phi}, {phi_dot}, {theta}, {theta_dot})')
            return self.state
        if not math.isfinite(t):
            self._go(SupervisorState.FAULT, f'sample time not finite: {t}')
            return self.state
        c = self.config
        if st is SupervisorState.BALANCING:
            if abs(theta) > c.theta_limit:
                self._go(SupervisorState.FAULT,
                         f'theta {theta:.4f} rad beyond limit +-{c.theta_limit:g} rad')
            elif abs(phi) > c.phi_limit:
                self._go(SupervisorState.FAULT,
                         f'phi {phi:.4f} rad beyond limit +-{c.phi_limit:g} rad')
            return self.state
        # WAITING
        if abs(theta) < c.arm_theta and abs(theta_dot) < c.arm_theta_dot \
                and abs(phi) <= c.phi_limit:
            since = self._calm_since
            if since is None or t < since:
                self._calm_since = since = t
            if t - since >= c.arm_hold - _TIME_TOL:
                self._go(SupervisorState.BALANCING)
        else:
            self._calm_since = None
        return self.state

    def stale(self, age: float) -> SupervisorState:
        """The newest state is ``age`` s old: past stale_after, BALANCING faults and WAITING
        restarts its calm count."""
        a = float(age)
        if a <= self.config.stale_after:     # NaN is stale: the comparison is False
            return self.state
        if self.state is SupervisorState.BALANCING:
            self._go(SupervisorState.FAULT,
                     f'state stale: newest state is {a * 1e3:.3f} ms old, limit '
                     f'{self.config.stale_after * 1e3:g} ms')
        elif self.state is SupervisorState.WAITING:
            self._calm_since = None
            self.stale_while_waiting += 1
        return self.state

    def arm(self) -> bool:
        """DISARMED or FAULT -> WAITING (clears the fault); True if the state changed."""
        if self.state is SupervisorState.DISARMED or self.state is SupervisorState.FAULT:
            self._go(SupervisorState.WAITING)
            return True
        return False

    def disarm(self) -> bool:
        """Any state -> DISARMED (clears the fault); True if the state changed."""
        if self.state is SupervisorState.DISARMED:
            return False
        self._go(SupervisorState.DISARMED)
        return True
