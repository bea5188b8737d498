"""driver node: the real rig through its board (PROTOCOL.md), a drop-in for the simulator.

Same topics, types, units, QoS and stamps as ``furuta_sim``'s simulator node:

* publishes ``joint_states`` (sensor_msgs/JointState, CONTROL_QOS): names [arm, pendulum],
  position [phi, theta] (rad), velocity [phi_dot (rad/s, tachometer), nan], stamped t_k,
  the instant the board took sample k (``SampleClock``: arrival corrected by the board's
  sequence number, so a late read does not shift time);
* subscribes ``command`` (JointState, CONTROL_QOS): effort[0] = u (V), header.stamp = the
  t_k it answers, header.frame_id = the supervisor state; the command goes to the board at
  once (COMMAND frame for sample k) and only when frame_id is ``balancing``; otherwise the
  board is told 0 with the amplifier disabled;
* ``/diagnostics`` at about 1 Hz, with the simulator's timing keys: ``latency_*_us`` (t_k
  -> the command frame for sample k written to the board), ``misses`` (written after
  t_k + h, or not before sample k + 1 was read) and ``period_*_us`` (intervals between
  sample arrivals at the PC); services ``~/estop``, ``~/reset``, ``~/zero``
  (std_srvs/Trigger).

Safety: commands are clamped to +-limits.u_max (and +-10 V by the DAC), NaN/inf are refused;
no fresh command for ``command_timeout`` -> the driver sends 0 (PC watchdog, counted); the
board zeroes its output by itself after ``board_watchdog_ms`` without a valid command.
After a link loss, a board watchdog trip, an estop or a board fault the output stays 0
until the controller has left ``balancing`` (re-armed): the motor never restarts by itself.

All of that is :class:`~furuta_hw.session.BoardSession` (no ROS, its own serial reader
thread; docs/driver.md): this node maps parameters, messages, services and diagnostics
onto it.
"""

from __future__ import annotations

import math
import signal
import sys
from collections.abc import Sequence
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from furuta_core.contract import JOINTS
from furuta_ros.cdr import JointSample, as_sample
from furuta_ros.clock import now_ns_reader
from furuta_ros.diagnostics import Diagnostics
from furuta_ros.gil import prefer_short_switch_interval
from furuta_ros.guard import CallbackGuard
from furuta_ros.joint_state import JointStateWriter, joint_state_subscription
from furuta_ros.launcher_tie import on_launcher_death
from furuta_ros.main import run_nodes
from furuta_ros.parameters import ParameterBinding
from furuta_ros.qos import CONTROL_QOS
from furuta_ros.realtime import apply_realtime_options
from furuta_ros.throttle import throttled_logger

from .link import BoardLink
from .session import BoardSession, DriverConfig, ZeroRefused


class _SessionView:
    """A read-only attribute of the node that is the session's (tests read them here)."""

    def __init__(self, name: str) -> None:
        self._name = name

    def __get__(self, node: DriverNode | None, owner: type) -> Any:
        if node is None:
            return self
        return getattr(node.session, self._name)


class DriverNode(Node):
    """Board samples -> joint_states; command -> board; services; diagnostics."""

    link = _SessionView('link')
    samples = _SessionView('samples')
    rejected = _SessionView('rejected')
    unknown_stamp = _SessionView('unknown_stamp')
    disabled_commands = _SessionView('disabled_commands')
    clamped = _SessionView('clamped')
    limit_zeroed = _SessionView('limit_zeroed')
    fatal = _SessionView('fatal')
    _latest_stamp_ns = _SessionView('latest_stamp_ns')
    _latest_dac = _SessionView('latest_dac')
    _idx_of_stamp = _SessionView('idx_of_stamp')
    _pot_codes = _SessionView('pot_codes')

    def __init__(self, **kwargs: object) -> None:
        super().__init__('driver', **kwargs)  # type: ignore[arg-type]
        self._now_ns = now_ns_reader(self)
        self._params = ParameterBinding(self, 'driver', DriverConfig.from_params,
                                        self._on_params)
        cfg: DriverConfig = self._params.config
        # before the reader thread starts: it inherits the policy, affinity and slack
        self._realtime = apply_realtime_options(self, self._params.values)
        pub = self.create_publisher(JointState, 'joint_states', self._params.publisher_qos())
        # the other loop nodes' writer: CDR bytes, no Python JointState per sample
        self._joints = JointStateWriter(self._params.tapped(pub, 'joint_states'), JOINTS, 2, 2, 0)
        self.session = BoardSession(
            cfg, BoardLink(cfg.port, cfg.baud, clock_ns=self._now_ns), self._publish,
            throttled_logger(self), now_ns=self._now_ns, host_ok=self.context.ok)
        on_launcher_death(self.session.zero_on_launcher_death, first=True)
        # an exception in any callback: counted, and the board is told 0 V, amplifier off
        self._guard = guard = CallbackGuard(self, self.session.stop_now)
        # raw + the loop nodes' CDR decoder: no Python JointState per command
        joint_state_subscription(self, 'command', guard(self._on_command), CONTROL_QOS)
        self.create_service(Trigger, '~/estop', guard(self._on_estop))
        self.create_service(Trigger, '~/reset', guard(self._on_reset))
        self.create_service(Trigger, '~/zero', guard(self._on_zero))
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.1, guard(self._housekeeping), clock=steady)
        self._diag = Diagnostics(self, guard.report(self._report), tap=self._params.tap)
        self.session.start()     # connects (connect_timeout), then reads in its thread

    @property
    def config(self) -> DriverConfig:
        """The current parameter snapshot."""
        cfg: DriverConfig = self._params.config
        return cfg

    def _on_params(self, config: DriverConfig, _values: object) -> None:
        self.session.configure(config)

    def _publish(self, stamp_ns: int, phi: float, theta: float, phi_dot: float) -> None:
        """One sample on joint_states (the session's reader thread)."""
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        # velocity[1] is NaN: the pendulum rate is not measured
        self._joints.publish(sec, nanosec, '', (phi, theta), (phi_dot, math.nan))

    def _on_command(self, msg: JointSample | JointState) -> None:
        msg = as_sample(msg)          # the subscription delivers JointSample; tests call it too
        self.session.command(msg.stamp_ns, msg.effort, msg.frame_id)

    # --- services -------------------------------------------------------------------

    def _on_estop(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        resp.message = self.session.estop()
        resp.success = True
        return resp

    def _on_reset(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        resp.success, resp.message = self.session.reset()
        return resp

    def _on_zero(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        resp.success = False
        try:
            zero, offset, n = self.session.zero_offsets()
        except ZeroRefused as exc:
            resp.message = str(exc)
            return resp
        result = self.set_parameters_atomically([
            Parameter('calibration.encoder_zero', value=zero),
            Parameter('calibration.pot_offset', value=offset)])
        if not result.successful:
            resp.message = f'cannot zero: {result.reason}'
            return resp
        resp.success = True
        resp.message = (f'zeroed: calibration.encoder_zero={zero} counts, '
                        f'calibration.pot_offset={offset:.6f} rad (mean of {n} '
                        'samples); put them in the parameter file to keep them')
        self.get_logger().info(resp.message)
        return resp

    # --- housekeeping and diagnostics ------------------------------------------------

    def _housekeeping(self) -> None:
        if self.session.fatal:
            self.context.try_shutdown()

    def _report(self) -> tuple[int, str, dict[str, object]]:
        level, state, values = self.session.report()
        return level, state, {**values, **self._realtime.diagnostics()}

    def destroy_node(self) -> None:
        """Tell the board 0 (amplifier off), stop the reader thread, close the port.

        Every clean way out of the process runs this (SIGINT, SIGTERM, SIGHUP), and the
        0 V frame goes first: the reader thread may take a read timeout to stop. The
        launcher's death runs zero_on_launcher_death instead.
        """
        self.session.close()
        super().destroy_node()  # type: ignore[no-untyped-call]


def _quiet_signal(_signum: int, _frame: object) -> None:
    """SIGINT/SIGTERM: rclpy's own handler shuts the context down and the spin loop ends.

    Without this, Python's SIGINT handler raises KeyboardInterrupt wherever the main
    thread is, often inside the 1 kHz command callback, where the executor logs it as a
    FATAL callback error with a stack.
    """


def main(args: Sequence[str] | None = None) -> int:
    """Run the driver node; 2 with one line on stderr when it cannot (or can no longer) run."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _quiet_signal)   # before rclpy.init, which chains to it
    prefer_short_switch_interval()
    nodes: list[DriverNode] = []

    def factory() -> list[DriverNode]:
        nodes.append(DriverNode())
        return nodes

    code = run_nodes(factory, args, 'Furuta pendulum hardware driver node (board protocol '
                     'over a serial port)')
    if nodes and nodes[0].fatal:
        print(f'error: {nodes[0].fatal}', file=sys.stderr)
        return 2
    return code


if __name__ == '__main__':
    raise SystemExit(main())
