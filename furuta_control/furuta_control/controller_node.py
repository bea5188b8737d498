"""controller node: u_bar = -L x (4) with the supervisor that decides who may drive the arm.

With ``excitation.amplitude`` > 0 a PRBS is added to u_bar while balancing (for
``furuta identify``).

Publishes ``linear_control`` (JointState, joint ``arm``, effort = u_bar in V) stamped with
the state's t_k; header.frame_id carries the supervisor state (``disarmed``, ``waiting``,
``balancing``, ``fault``), which the compensator forwards with the command and the
driver/simulator obeys. ``~/arm`` and ``~/disarm`` (std_srvs/Trigger) re-arm and stop.

A state stamped more than a few periods ahead of this node's own clock is refused and
counted (``rejected_future_stamps``): it would otherwise be the newest state, answered
with a future-stamped command, and would hide staleness (its age is negative).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from furuta_core.contract import RepeatRule
from furuta_core.design import gain_from_params
from furuta_core.excitation import Prbs, PrbsConfig
from furuta_core.loop import linear_control, period_ns, stamp_ahead, stamp_seconds
from furuta_core.params import ParamValue, get_float
from furuta_core.supervisor import Supervisor, SupervisorConfig, SupervisorState
from furuta_core.timing import StampCounter
from furuta_ros.cdr import JointSample
from furuta_ros.clock import now_ns_reader
from furuta_ros.diagnostics import ERROR, OK, WARN, Diagnostics
from furuta_ros.guard import CallbackGuard
from furuta_ros.joint_state import JointStateWriter, joint_state_subscription
from furuta_ros.main import run_nodes
from furuta_ros.parameters import ParameterBinding
from furuta_ros.qos import CONTROL_QOS
from furuta_ros.realtime import apply_realtime_options
from furuta_ros.throttle import throttled_logger


@dataclass(frozen=True)
class ControllerConfig:
    """The controller's frozen snapshot: the gain L and the supervisor's limits."""

    gain: tuple[float, float, float, float]
    supervisor: SupervisorConfig
    excitation: PrbsConfig

    @classmethod
    def from_params(cls, values: Mapping[str, ParamValue]) -> ControllerConfig:
        """Build (and validate) from the controller's parameter values."""
        g = [float(v) for v in gain_from_params(values)]
        return cls(gain=(g[0], g[1], g[2], g[3]), supervisor=SupervisorConfig.from_params(values),
                   excitation=PrbsConfig.from_params(values))


class ControllerNode(Node):
    """State feedback plus supervisor; one message in, one message out per sample."""

    def __init__(self, supervisor: Supervisor | None = None, **kwargs: object) -> None:
        super().__init__('controller', **kwargs)  # type: ignore[arg-type]
        self._now_ns = now_ns_reader(self)
        self._params = ParameterBinding(self, 'controller', ControllerConfig.from_params,
                                        self._on_params)
        config: ControllerConfig = self._params.config
        self.gain = config.gain
        self.supervisor = supervisor or Supervisor(config.supervisor)
        self.excitation = Prbs(config.excitation)
        self.period_ns = period_ns(get_float(self._params.values, 'period'))
        self._stale_ns = round(config.supervisor.stale_after * 1e9)
        self.counter = StampCounter(self.period_ns)
        self.rejected = 0
        self.rejected_future = 0
        self._repeat = RepeatRule()
        self.overruns = 0
        self.latency_max_us = 0.0
        self._last_state_ns: int | None = None
        self._last_transition: tuple[SupervisorState, str] | None = None
        self._pub = self.create_publisher(JointState, 'linear_control',
                                          self._params.publisher_qos())
        self._out = JointStateWriter(self._params.tapped(self._pub, 'linear_control'),
                                     ['arm'], 0, 0, 1)
        self._guard = guard = CallbackGuard(self)
        joint_state_subscription(self, 'state', guard(self._on_state), CONTROL_QOS)
        self.create_service(Trigger, '~/arm', guard(self._on_arm))
        self.create_service(Trigger, '~/disarm', guard(self._on_disarm))
        self.create_timer(config.supervisor.stale_after, guard(self._check_stale))
        self._diag = Diagnostics(
            self, guard.report(self._report),
            realtime=apply_realtime_options(self, self._params.values), tap=self._params.tap)

    def _on_params(self, config: ControllerConfig, values: Mapping[str, ParamValue]) -> None:
        self.supervisor.config = config.supervisor
        self.excitation = Prbs(config.excitation)
        self._stale_ns = round(config.supervisor.stale_after * 1e9)

    def _on_state(self, msg: JointSample) -> None:
        started = time.perf_counter()
        stamp_ns = msg.stamp_ns
        try:
            x = [msg.position[0], msg.velocity[0], msg.position[1], msg.velocity[1]]
        except IndexError:
            self.rejected += 1
            return
        if self._repeat.is_repeat(stamp_ns):
            self._out.republish()
            return
        now_ns = self._now_ns()
        if stamp_ahead(stamp_ns, now_ns, self.period_ns):
            self.rejected_future += 1
            throttled_logger(self).warn('state stamped in the future dropped',
                                        throttle_duration_sec=1.0)
            return
        self._repeat.answer(stamp_ns)
        if not all(math.isfinite(v) for v in x):
            self.rejected += 1
        self.counter.add(stamp_ns)
        self._last_state_ns = stamp_ns
        age_ns = now_ns - stamp_ns
        t = stamp_seconds(stamp_ns)
        # a stale state is judged by its age alone: not a calm sample, nor one to balance on
        state = (self.supervisor.stale(age_ns * 1e-9) if age_ns > self._stale_ns
                 else self.supervisor.update(x, t))
        u_bar = (linear_control(self.gain, x) + self.excitation.value(t)
                 if state is SupervisorState.BALANCING else 0.0)
        self._out.publish(msg.sec, msg.nanosec, state, effort=(u_bar,))   # a str enum
        self._log_transition()
        elapsed = time.perf_counter() - started
        if elapsed > self.period_ns * 1e-9:
            self.overruns += 1
        self.latency_max_us = max(self.latency_max_us, age_ns * 1e-3)

    def _check_stale(self) -> None:
        if self._last_state_ns is None:
            return
        age_ns = self._now_ns() - self._last_state_ns
        if age_ns > self._stale_ns:
            self.supervisor.stale(age_ns * 1e-9)
            self._log_transition()

    def _log_transition(self) -> None:
        # every sample: compare the parts, build no string (the enum's .value is a property)
        supervisor = self.supervisor
        transition = (supervisor.state, supervisor.fault_reason)
        if transition != self._last_transition:
            self._last_transition = transition
            if supervisor.state is SupervisorState.FAULT:
                self.get_logger().error(f'fault: {supervisor.fault_reason}')
            else:
                self.get_logger().info(f'supervisor: {supervisor.state.value}')
            # at once, not at the next 1 Hz status: a fault is news (furuta run's last
            # report after a death waits 1.5 s, and a status just before the fault came
            # first at load 4)
            self._diag.publish()

    def _on_arm(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        resp.success = self.supervisor.arm()
        resp.message = self.supervisor.state.value
        self._log_transition()
        return resp

    def _on_disarm(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        resp.success = self.supervisor.disarm()
        resp.message = self.supervisor.state.value
        self._log_transition()
        return resp

    def _report(self) -> tuple[int, str, dict[str, object]]:
        state = self.supervisor.state
        level = {SupervisorState.BALANCING: OK, SupervisorState.FAULT: ERROR}.get(state, WARN)
        c = self.counter
        return level, state.value, {
            'state': state.value, 'fault_reason': self.supervisor.fault_reason,
            'rate_hz': c.rate(), 'received': c.received, 'dropped': c.dropped,
            'out_of_order': c.out_of_order, 'rejected_non_finite': self.rejected,
            'rejected_future_stamps': self.rejected_future,
            'overruns': self.overruns, 'state_age_max_us': self.latency_max_us,
            'transitions': self.supervisor.transitions, 'repeats': self._repeat.repeats,
            'stale_while_waiting': self.supervisor.stale_while_waiting,
        }


def main(args: Sequence[str] | None = None) -> int:
    """Run the controller node."""
    return run_nodes(lambda: [ControllerNode()], args, 'state-feedback controller node')


if __name__ == '__main__':
    raise SystemExit(main())
