"""theta_filter node: joint_states (phi, phi_dot, theta raw) -> state x (section 5.1).

Refused and counted, never filtered: a sample with a non-finite value, one outside the
rig's sensor ranges (the ``limits.*_reading`` parameters, furuta_core.sensors.ReadingBounds:
furuta run derives them from the rig's calibration), and one stamped more than a
few periods ahead of this node's own clock (furuta_core.loop.stamp_ahead: it must never
become the newest sample, nor travel on as a future-stamped state).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

from rclpy.node import Node
from sensor_msgs.msg import JointState

from furuta_core.contract import JOINTS, RepeatRule
from furuta_core.filters import ThetaFilter
from furuta_core.loop import period_ns, stamp_ahead
from furuta_core.params import ParamValue, get_float
from furuta_core.sensors import ReadingBounds
from furuta_core.timing import StampCounter
from furuta_ros.cdr import JointSample
from furuta_ros.clock import now_ns_reader
from furuta_ros.diagnostics import ERROR, OK, Diagnostics
from furuta_ros.guard import CallbackGuard
from furuta_ros.joint_state import JointStateWriter, joint_state_subscription
from furuta_ros.main import run_nodes
from furuta_ros.parameters import ParameterBinding
from furuta_ros.qos import CONTROL_QOS
from furuta_ros.realtime import apply_realtime_options
from furuta_ros.throttle import throttled_logger


class ThetaFilterNode(Node):
    """Low-pass/differentiates theta; passes phi and the tachometer's phi_dot through."""

    def __init__(self, make_filter: Callable[[Mapping[str, ParamValue]], ThetaFilter]
                 = ThetaFilter.from_params, **kwargs: object) -> None:
        super().__init__('theta_filter', **kwargs)  # type: ignore[arg-type]
        self._now_ns = now_ns_reader(self)
        self._params = ParameterBinding(self, 'theta_filter', make_filter)
        self.filter: ThetaFilter = self._params.config
        values = self._params.values
        self.period_ns = period_ns(get_float(values, 'period'))
        # read-only parameters: fixed for the node's life
        self.bounds = ReadingBounds(theta_max=get_float(values, 'limits.theta_reading'),
                                    phi_dot_max=get_float(values, 'limits.phi_dot_reading'),
                                    phi_max=get_float(values, 'limits.phi_reading'))
        self.counter = StampCounter(self.period_ns)
        self.rejected = 0
        self.rejected_range = 0
        self.rejected_future = 0
        self._repeat = RepeatRule()
        # reused every sample, arrays filled in place
        self._pub = self.create_publisher(JointState, 'state', self._params.publisher_qos())
        self._out = JointStateWriter(self._params.tapped(self._pub, 'state'), JOINTS, 2, 2, 0)
        # a step that raised leaves the filter state unknown: restart at the next input
        self._guard = CallbackGuard(self, lambda: self.filter.reset())
        joint_state_subscription(self, 'joint_states', self._guard(self._on_joint_states),
                                 CONTROL_QOS)
        self._diag = Diagnostics(
            self, self._guard.report(self._report),
            realtime=apply_realtime_options(self, self._params.values), tap=self._params.tap)

    def _on_joint_states(self, msg: JointSample) -> None:
        try:
            phi, theta = msg.position[0], msg.position[1]
            phi_dot = msg.velocity[0]
        except IndexError:
            self.rejected += 1
            return
        if not (math.isfinite(phi) and math.isfinite(theta) and math.isfinite(phi_dot)):
            self.rejected += 1
            throttled_logger(self).warn('non-finite joint state dropped',
                                        throttle_duration_sec=1.0)
            return
        violation = self.bounds.violation(phi, phi_dot, theta)
        if violation:
            self.rejected_range += 1
            throttled_logger(self).warn(f'joint state dropped: {violation}',
                                        throttle_duration_sec=1.0)
            return
        if self._repeat.is_repeat(msg.stamp_ns):
            self._out.republish()
            return
        if stamp_ahead(msg.stamp_ns, self._now_ns(), self.period_ns):
            self.rejected_future += 1
            throttled_logger(self).warn('joint state stamped in the future dropped',
                                        throttle_duration_sec=1.0)
            return
        self._repeat.answer(msg.stamp_ns)
        self.counter.add(msg.stamp_ns)
        theta_f, theta_f_dot = self.filter.step(theta)
        self._out.publish(msg.sec, msg.nanosec, '', (phi, theta_f), (phi_dot, theta_f_dot))

    def _report(self) -> tuple[int, str, dict[str, object]]:
        c = self.counter
        level = ERROR if self.rejected or self.rejected_range or self.rejected_future else OK
        return level, 'filtering', {'rate_hz': c.rate(), 'received': c.received,
                                    'dropped': c.dropped, 'out_of_order': c.out_of_order,
                                    'rejected_non_finite': self.rejected,
                                    'rejected_out_of_range': self.rejected_range,
                                    'rejected_future_stamps': self.rejected_future,
                                    'filter_resets': self.filter.resets,
                                    'repeats': self._repeat.repeats}


def main(args: Sequence[str] | None = None) -> int:
    """Run the theta_filter node."""
    return run_nodes(lambda: [ThetaFilterNode()], args, 'theta low-pass/differentiator node')


if __name__ == '__main__':
    raise SystemExit(main())
