"""friction_compensator node: F_hat from the chosen method, u = clamp(u_bar + F_hat) (3).

Pairs ``state`` and ``linear_control`` of the same stamp t_k, publishes ``command``
(JointState, joint ``arm``, effort = u in V, frame_id = the supervisor state forwarded
from u_bar) and ``friction_estimate`` (effort = F_hat in V). The observer runs in every
supervisor state; the command is 0 unless the supervisor is balancing.

Changing ``method`` or any compensator parameter at run time is allowed, also while
balancing: a new compensator is built from the new values and starts from its reset
state (z_hat = 0), which is logged. A refused value changes nothing.

``method`` may name any registered compensator (entry-point group ``furuta.compensators``:
the five built-ins and the installed plugins, docs/compensators.md); a plugin's parameters
are declared here as ``<name>.<param>``. A plugin's compensator is contained: a sample on
which it raises or returns no finite number gets F_hat = 0 (u = u_bar), counted in the
diagnostics (``plugin_errors``, ``plugin_non_finite``, ``last_plugin_error``). Plugins that
failed to load are logged once at start, one line each.

A state or u_bar stamped more than a few periods ahead of this node's own clock is refused
and counted (``rejected_future_stamps``): it is never paired, answered or kept pending.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState

from furuta_core.compensators import Compensator, ContainedCompensator, compensator_from_params
from furuta_core.contract import RepeatRule, authorises
from furuta_core.design import gain_from_params
from furuta_core.errors import InputError
from furuta_core.loop import actuator_command, period_ns, stamp_ahead
from furuta_core.params import ParamValue, get_float
from furuta_core.plugins import registry
from furuta_core.timing import StampCounter
from furuta_ros.cdr import JointSample
from furuta_ros.clock import now_ns_reader
from furuta_ros.diagnostics import OK, WARN, Diagnostics
from furuta_ros.guard import CallbackGuard
from furuta_ros.joint_state import JointStateWriter, joint_state_subscription
from furuta_ros.main import run_nodes
from furuta_ros.parameters import ParameterBinding
from furuta_ros.qos import CONTROL_QOS
from furuta_ros.realtime import apply_realtime_options
from furuta_ros.throttle import throttled_logger

_PAIRING_DEPTH = 16


def build_compensator(values: Mapping[str, ParamValue]) -> Compensator:
    """The compensator for the node's parameters (L designed from the shared design.*)."""
    return compensator_from_params(values, np.asarray(gain_from_params(values), dtype=float))


class FrictionCompensatorNode(Node):
    """Adds the friction estimate to the linear control."""

    def __init__(self, make_compensator: Callable[[Mapping[str, ParamValue]], Compensator]
                 = build_compensator, **kwargs: object) -> None:
        super().__init__('friction_compensator', **kwargs)  # type: ignore[arg-type]
        self._now_ns = now_ns_reader(self)
        for reason in registry().broken.values():
            self.get_logger().warn(reason)
        self._params = ParameterBinding(self, 'friction_compensator', make_compensator,
                                        self._on_params)
        self.compensator: Compensator = self._params.config
        self._plugin_failures = 0
        self.period_ns = period_ns(get_float(self._params.values, 'period'))
        self.states = StampCounter(self.period_ns)
        self.controls = StampCounter(self.period_ns)
        self.rejected = 0
        self.rejected_future = 0
        self._repeat_rule = RepeatRule()
        self.unpaired = 0
        self.clamped = 0
        self.overruns = 0
        self._states: dict[int, list[float]] = {}
        self._controls: dict[int, tuple[float, str]] = {}
        self._cmd_pub = self.create_publisher(JointState, 'command', self._params.publisher_qos())
        self._est_pub = self.create_publisher(JointState, 'friction_estimate',
                                              self._params.publisher_qos())
        self._cmd = JointStateWriter(self._params.tapped(self._cmd_pub, 'command'),
                                     ['arm'], 0, 0, 1)
        self._est = JointStateWriter(
            self._params.tapped(self._est_pub, 'friction_estimate'), ['arm'], 0, 0, 1)
        self._guard = guard = CallbackGuard(self)
        joint_state_subscription(self, 'state', guard(self._on_state), CONTROL_QOS)
        joint_state_subscription(self, 'linear_control', guard(self._on_control), CONTROL_QOS)
        self._diag = Diagnostics(
            self, guard.report(self._report),
            realtime=apply_realtime_options(self, self._params.values), tap=self._params.tap)

    def _on_params(self, compensator: Compensator, _values: Mapping[str, ParamValue]) -> None:
        self.compensator = compensator
        self._plugin_failures = 0
        version = getattr(compensator, 'version', '')
        self.get_logger().info(f'compensator now {compensator.name!r}'
                               f'{f" (plugin {version})" if version else ""} (observer reset)')

    def _repeat(self, stamp_ns: int) -> bool:
        """Lockstep resent a sample already answered: repeat the last outputs, no step."""
        if not self._repeat_rule.is_repeat(stamp_ns):
            return False
        self._cmd.republish()
        self._est.republish()
        return True

    def _future(self, stamp_ns: int) -> bool:
        """A stamp ahead of this node's clock: counted, never paired or answered."""
        if not stamp_ahead(stamp_ns, self._now_ns(), self.period_ns):
            return False
        self.rejected_future += 1
        throttled_logger(self).warn('message stamped in the future dropped',
                                    throttle_duration_sec=1.0)
        return True

    def _on_state(self, msg: JointSample) -> None:
        stamp_ns = msg.stamp_ns
        if self._repeat(stamp_ns):
            return
        try:
            x = [msg.position[0], msg.velocity[0], msg.position[1], msg.velocity[1]]
        except IndexError:
            self.rejected += 1
            return
        # the first of a pair is judged against the clock; the second matches its stamp
        control = self._controls.pop(stamp_ns, None)
        if control is None and self._future(stamp_ns):
            return
        self.states.add(stamp_ns)
        if control is not None:
            self._compute(stamp_ns, msg, x, *control)
            return
        self._states[stamp_ns] = x
        self._trim(self._states)

    def _on_control(self, msg: JointSample) -> None:
        stamp_ns = msg.stamp_ns
        if self._repeat(stamp_ns):
            return
        try:
            u_bar = msg.effort[0]
        except IndexError:
            self.rejected += 1
            return
        x = self._states.pop(stamp_ns, None)
        if x is None and self._future(stamp_ns):
            return
        self.controls.add(stamp_ns)
        if x is None:
            self._controls[stamp_ns] = (u_bar, msg.frame_id)
            self._trim(self._controls)
            return
        self._compute(stamp_ns, msg, x, u_bar, msg.frame_id)

    def _trim(self, pending: dict[int, Any]) -> None:
        while len(pending) > _PAIRING_DEPTH:
            del pending[min(pending)]
            self.unpaired += 1

    def _compute(self, stamp_ns: int, msg: JointSample, x: list[float], u_bar: float,
                 supervisor_state: str) -> None:
        started = time.perf_counter()
        enabled = authorises(supervisor_state)
        try:
            if not math.isfinite(u_bar):
                raise InputError(f'u_bar is not finite: {u_bar}')
            f_hat = self.compensator.step(x, u_bar)
        except InputError:
            self.rejected += 1
            throttled_logger(self).warn('non-finite input: command 0', throttle_duration_sec=1.0)
            f_hat, enabled = 0.0, False
        u = actuator_command(u_bar, f_hat, enabled)
        if enabled and u != u_bar + f_hat:
            self.clamped += 1
        compensator = self.compensator
        if type(compensator) is ContainedCompensator \
                and compensator.failures != self._plugin_failures:
            self._plugin_failures = compensator.failures
            throttled_logger(self).error(f'{compensator.last_error}: F_hat = 0 for this sample '
                                         '(counted: plugin_errors, plugin_non_finite)',
                                         throttle_duration_sec=1.0)
        self._publish(msg, supervisor_state, u, f_hat)
        if time.perf_counter() - started > self.period_ns * 1e-9:
            self.overruns += 1

    def _publish(self, msg: JointSample, supervisor_state: str, u: float, f_hat: float
                 ) -> None:
        self._repeat_rule.answer(msg.stamp_ns)
        self._cmd.publish(msg.sec, msg.nanosec, supervisor_state, effort=(u,))
        estimate = f_hat if math.isfinite(f_hat) else 0.0
        self._est.publish(msg.sec, msg.nanosec, '', effort=(estimate,))

    def _report(self) -> tuple[int, str, dict[str, object]]:
        compensator = self.compensator
        plugin = compensator if isinstance(compensator, ContainedCompensator) else None
        level = WARN if (self.rejected or self.rejected_future or self.unpaired
                         or (plugin is not None and plugin.failures)) else OK
        return level, compensator.name, {
            'method': compensator.name,
            'compensator_version': plugin.version if plugin is not None else 'built-in',
            'plugin_errors': plugin.errors if plugin is not None else 0,
            'plugin_non_finite': plugin.non_finite if plugin is not None else 0,
            'last_plugin_error': plugin.last_error if plugin is not None else '',
            'state_rate_hz': self.states.rate(),
            'states': self.states.received, 'dropped_states': self.states.dropped,
            'controls': self.controls.received, 'dropped_controls': self.controls.dropped,
            'unpaired': self.unpaired, 'rejected_non_finite': self.rejected,
            'rejected_future_stamps': self.rejected_future,
            'clamped': self.clamped, 'overruns': self.overruns,
            'repeats': self._repeat_rule.repeats,
            'observer_state': self.compensator.observer_state,
        }


def main(args: Sequence[str] | None = None) -> int:
    """Run the friction_compensator node."""
    return run_nodes(lambda: [FrictionCompensatorNode()], args, 'friction compensator node')


if __name__ == '__main__':
    raise SystemExit(main())
