"""The ROS-free closed loop: rig + theta filter + controller + supervisor + compensator.

It performs, sample by sample, exactly the arithmetic the node graph performs in lockstep
(same objects, same order, same stamps), so it is the graph's reference and the engine
for parameter sweeps. Per sample k:

1. the rig measures (phi, phi_dot, theta) at t_k            (simulator node)
2. the filter turns theta into (theta_f, theta_f_dot)       (theta_filter node)
3. the supervisor updates; u_bar = -L x when balancing       (controller node)
4. F_hat = compensator(x, u_bar); u = clamp(u_bar + F_hat)  (friction_compensator node)
5. the rig applies u over [t_k, t_k + h]                    (simulator node)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .compensators import Compensator, ContainedCompensator, compensator_from_params
from .design import gain_from_params
from .excitation import Prbs, PrbsConfig
from .filters import ThetaFilter
from .loop import actuator_command, linear_control, stamp_seconds
from .params import ParamValue, resolve
from .rig import RigSimulation
from .supervisor import Supervisor, SupervisorConfig, SupervisorState

NODES = ('simulator', 'theta_filter', 'controller', 'friction_compensator')

#: Integer codes of the supervisor states in trajectories and bags.
STATE_CODES = {s: i for i, s in enumerate(SupervisorState)}


def resolve_all(overrides: Mapping[str, Mapping[str, Any]] | None = None
                ) -> dict[str, dict[str, ParamValue]]:
    """The declared defaults of every node with per-node ``overrides`` applied and validated."""
    overrides = overrides or {}
    unknown = set(overrides) - set(NODES)
    if unknown:
        from .errors import ParameterError
        raise ParameterError(f'unknown node(s) {sorted(unknown)}; nodes are {list(NODES)}')
    return {node: resolve(node, overrides.get(node)) for node in NODES}


@dataclass
class Trajectory:
    """One run, one row per sample. Angles rad, rates rad/s, signals V, time s."""

    t: NDArray[np.float64]                 # sample time t_k - t_0
    x: NDArray[np.float64]                 # (N, 4) state the controller saw
    u_bar: NDArray[np.float64]
    f_hat: NDArray[np.float64]
    u: NDArray[np.float64]                 # command sent (after clamp and gating)
    truth: NDArray[np.float64]             # (N, 4) true plant state at t_k
    friction: NDArray[np.float64]          # true friction torque during [t_k, t_k+1]
    supervisor: NDArray[np.int64]          # STATE_CODES
    meta: dict[str, Any] = field(default_factory=dict)


class ClosedLoop:
    """The whole loop in one object; ``step()`` advances one sample."""

    def __init__(self, params: Mapping[str, Mapping[str, ParamValue]]) -> None:
        self.params = {k: dict(v) for k, v in params.items()}
        self.rig = RigSimulation(params['simulator'])
        self.filter = ThetaFilter.from_params(params['theta_filter'])
        self.gain = [float(v) for v in gain_from_params(params['controller'])]
        self.supervisor = Supervisor(SupervisorConfig.from_params(params['controller']))
        self.excitation = Prbs(PrbsConfig.from_params(params['controller']))
        self.compensator: Compensator = compensator_from_params(
            params['friction_compensator'], np.asarray(self.gain))

    def step(self) -> tuple[float, list[float], float, float, float, SupervisorState]:
        """One sample: (t_k, x_k, u_bar_k, F_hat_k, u_k, supervisor state)."""
        m = self.rig.measure()
        theta_f, theta_f_dot = self.filter.step(m.theta)
        x = [m.phi, m.phi_dot, theta_f, theta_f_dot]
        t = stamp_seconds(m.stamp_ns)
        state = self.supervisor.update(x, t)
        enabled = state is SupervisorState.BALANCING
        u_bar = linear_control(self.gain, x) + self.excitation.value(t) if enabled else 0.0
        f_hat = self.compensator.step(x, u_bar)
        u = actuator_command(u_bar, f_hat, enabled)
        self.rig.advance(u)
        return t, x, u_bar, f_hat, u, state

    def run(self, duration: float) -> Trajectory:
        """Run ``duration`` s of sim time and return the trajectory."""
        n = int(round(duration / self.rig.period))
        cols = {name: np.empty(n) for name in ('t', 'u_bar', 'f_hat', 'u', 'friction')}
        x = np.empty((n, 4))
        truth = np.empty((n, 4))
        sup = np.empty(n, dtype=np.int64)
        t0 = stamp_seconds(self.rig.stamp_ns)
        for k in range(n):
            s = self.rig.truth
            truth[k] = (s.phi, s.phi_dot, s.theta, s.theta_dot)
            t, xk, u_bar, f_hat, u, state = self.step()
            cols['t'][k] = t - t0
            x[k] = xk
            cols['u_bar'][k] = u_bar
            cols['f_hat'][k] = f_hat
            cols['u'][k] = u
            cols['friction'][k] = self.rig.plant.friction_force
            sup[k] = STATE_CODES[state]
        meta: dict[str, Any] = {'compensator': self.compensator.name}
        comp = self.compensator
        if isinstance(comp, ContainedCompensator):   # a plugin: what it did is counted
            meta['plugin'] = {'version': comp.version, 'errors': comp.errors,
                              'non_finite': comp.non_finite, 'last_error': comp.last_error}
        return Trajectory(t=cols['t'], x=x, u_bar=cols['u_bar'], f_hat=cols['f_hat'],
                          u=cols['u'], truth=truth, friction=cols['friction'], supervisor=sup,
                          meta=meta)


def simulate(duration: float, overrides: Mapping[str, Mapping[str, Any]] | None = None
             ) -> Trajectory:
    """The declared defaults + ``overrides``, run in the closed loop for ``duration`` s."""
    return ClosedLoop(resolve_all(overrides)).run(duration)
