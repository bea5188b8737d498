"""simulator node: a drop-in for the hardware driver, backed by furuta_core's rig model.

Same topics, types, units, QoS and stamps as the driver. Per sample k it publishes
``joint_states`` stamped t_k and applies the newest command it holds over [t_k, t_k + h]
(zero-order hold). A held command older than ``command_timeout`` is replaced by 0, and a
command whose header.frame_id is not ``balancing`` (the supervisor's state, carried with
every command) is applied as 0: only the controller's supervisor can enable the actuator.
Like the driver, it takes a command only for a sample it issued that is still current (at
most ``command_timeout`` older than the newest sample): a stamp it never issued (in the
future, unknown) is counted as ``rejected_stamps``, a too old one as ``stale_commands``
(its latency still counts); neither is held, nor can it shadow the commands after it.
Disturbances beyond furuta_core.rig's bounds are refused (``rejected_disturbances``); an
exception in any callback is counted (``callback_errors``), drops the held command to 0 V,
and the node goes on.

``mode=lockstep``: publishes /clock (t_0 while waiting to start, so every node's clock has
reached t_0 before sample 0 goes out), waits for the command stamped t_k before it
advances (or ``lockstep_timeout`` of wall time, counted as a miss). ``mode=realtime``:
samples on a 1 kHz wall-clock timer; a command for t_k applied after t_k + h (sample
k + 1 was due), or not at all before sample k + 1 was taken, is a deadline miss. The
plant runs over [t_k, t_k + h] as soon as the command for t_k is applied, so a tick only
measures and publishes; a tick that sleeps through whole periods runs the plant over the
skipped samples without publishing them (counted as overruns).

Diagnostics carry the timing health: latency p50/p99/p99.9/max (us, stamp t_k -> the
command for t_k applied; every applied command in realtime, late ones too), misses,
overruns, the period p1/p50/p99 of the sampling timer, and the ``realtime.*`` settings
when any is on (SCHED_FIFO, affinity, timer slack, mlockall; see furuta_core.realtime).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.timer import Timer
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from furuta_core.contract import JOINTS, authorises
from furuta_core.errors import InputError
from furuta_core.loop import period_ns
from furuta_core.params import ParamValue, get_bool, get_float, get_str
from furuta_core.rig import RigSimulation
from furuta_core.timing import Histogram, StampCounter
from furuta_ros.cdr import JointSample, as_sample
from furuta_ros.clock import now_ns_reader
from furuta_ros.diagnostics import ERROR, OK, WARN, Diagnostics
from furuta_ros.guard import CallbackGuard
from furuta_ros.joint_state import JointStateWriter, joint_state_subscription
from furuta_ros.launcher_tie import on_launcher_death
from furuta_ros.main import run_nodes
from furuta_ros.parameters import ParameterBinding
from furuta_ros.qos import CLOCK_QOS, CONTROL_QOS
from furuta_ros.realtime import apply_realtime_options
from furuta_ros.stamps import ns_to_stamp
from furuta_ros.throttle import throttled_logger

#: lockstep: resend a sample that got no command for this long (s, wall time)
RETRY_S = 0.1
#: Stamps of the newest samples published, for "did I issue this sample?" (the driver's
#: STAMP_MEMORY); a command also has to be within command_timeout of the newest sample.
ISSUED_MEMORY = 256


class SimulatorNode(Node):
    """Publishes simulated sensor samples and applies commands to the simulated plant."""

    def __init__(self, make_rig: Callable[[Mapping[str, ParamValue]], RigSimulation]
                 = RigSimulation, **kwargs: object) -> None:
        super().__init__('simulator', **kwargs)  # type: ignore[arg-type]
        self._now_ns = now_ns_reader(self)
        self._params = ParameterBinding(self, 'simulator', make_rig, self._on_params)
        values = self._params.values
        self.rig: RigSimulation = self._params.config
        self.lockstep = get_str(values, 'mode') == 'lockstep'
        self.period_ns = period_ns(get_float(values, 'period'))
        self.duration_ns = round(get_float(values, 'duration') * 1e9)
        self._apply_runtime(values)
        self._realtime = apply_realtime_options(self, values)

        self.commands = StampCounter(self.period_ns)
        self.misses = 0
        self.watchdog_zeroed = 0
        self.rejected = 0
        self.rejected_stamps = 0
        self.stale_commands = 0
        self.rejected_disturbances = 0
        self.disabled_commands = 0
        self.overruns = 0
        self.state = 'idle'
        self._held_stamp_ns: int | None = None
        self._held_u = 0.0
        self._sample_ns = 0            # stamp of the sample last published
        self._published_wall = 0.0
        self._start_ns = 0
        self._answered = True
        self._issued: set[int] = set()
        self._issued_order: deque[int] = deque()
        self._stepped = False          # realtime: the plant already ran over this sample
        self.latency = Histogram()          # t_k (stamp) -> command for t_k applied
        self.period = Histogram()           # realtime: time between samples
        self.wake = Histogram()             # realtime: tick time - the stamp it publishes
        self._last_tick_ns = 0

        loop_qos = self._params.publisher_qos()
        self._joint_pub = self.create_publisher(JointState, 'joint_states', loop_qos)
        self._truth_pub = self.create_publisher(JointState, 'ground_truth', loop_qos)
        self._clock_pub = (self.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
                           if self.lockstep else None)
        self._guard = CallbackGuard(self, self._on_callback_error)
        on_launcher_death(self.hold_zero, first=True)
        guard = self._guard
        joint_state_subscription(self, 'command', guard(self._on_command), CONTROL_QOS)
        self.create_subscription(JointState, 'disturbance', guard(self._on_disturbance), 10)
        self.create_service(Trigger, '~/start', guard(self._on_start))
        # published as CDR bytes: no Python message per sample
        self._joint_out = JointStateWriter(self._params.tapped(self._joint_pub, 'joint_states'),
                                           JOINTS, 2, 2, 0)
        self._truth_out = JointStateWriter(self._params.tapped(self._truth_pub, 'ground_truth'),
                                           JOINTS, 2, 2, 2)
        self.sample_stamp = (0, 0)     # sec, nanosec of the sample published last
        self._clock_msg = ClockMsg(clock=ns_to_stamp(self.rig.stamp_ns))
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        # realtime: the tick timer runs from the start (idle ticks return at once), because
        # the EventsExecutor neither notices a reset() nor a timer created in a callback
        # until it next wakes for another reason, tens of ms later
        self._tick_timer: Timer | None = (
            None if self.lockstep else
            self.create_timer(self.period_ns * 1e-9, guard(self._on_tick), clock=steady))
        self._first_tick = False       # realtime: sample 0 is still to be published
        self._watch_timer = (self.create_timer(min(self._lockstep_timeout / 5, RETRY_S),
                                               guard(self._on_watch), clock=steady)
                             if self.lockstep else None)
        self.retransmits = 0
        self._retried_wall = 0.0
        self._autostart_timer = (self.create_timer(0.1, guard(self._try_autostart),
                                                   clock=steady)
                                 if get_bool(values, 'autostart') else None)
        self._matched_since: float | None = None
        self._diag = Diagnostics(self, guard.report(self._report), tap=self._params.tap)

    # --- parameters -----------------------------------------------------------------

    def _apply_runtime(self, values: Mapping[str, ParamValue]) -> None:
        self._lockstep_timeout = get_float(values, 'lockstep_timeout')
        self._command_timeout_ns = round(get_float(values, 'command_timeout') * 1e9)
        self._pulse = get_float(values, 'disturbance_pulse')

    def _on_params(self, _rig: RigSimulation, values: Mapping[str, ParamValue]) -> None:
        # only the non-read-only parameters can change; the rig itself is kept
        self._apply_runtime(values)

    # --- start ----------------------------------------------------------------------

    def _try_autostart(self) -> None:
        matched = (self._joint_pub.get_subscription_count() > 0
                   and self.count_publishers(self.resolve_topic_name('command')) > 0)
        now = time.monotonic()
        if not matched:
            self._matched_since = None
            return
        if self._matched_since is None:
            self._matched_since = now
        elif now - self._matched_since > 0.5:  # let the remaining endpoints match too
            self.start()

    def _on_start(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        resp.success = self.start()
        resp.message = self.state
        return resp

    def start(self) -> bool:
        """Begin sampling; False if already started."""
        if self.state != 'idle':
            return False
        if self._autostart_timer is not None:
            self._autostart_timer.cancel()
        self.state = 'running'
        if self.lockstep:
            self._start_ns = self.rig.stamp_ns
            self._publish_sample(self.rig.stamp_ns)
        else:
            # t_0 is the timer's next due time, so every stamp t_k = t_0 + k h is the time
            # its tick was due (else every latency would carry the offset between the two
            # grids, up to a whole period); sample 0 is published by that tick. The timer
            # may be overdue already (a tick queued behind this callback): its grid is kept.
            assert self._tick_timer is not None
            until_ns = (self._tick_timer.time_until_next_call() or 0) % self.period_ns
            self._start_ns = self._now_ns() + until_ns
            self._sample_ns = self._start_ns
            self._first_tick = True
        self.get_logger().info(f'sampling started ({"lockstep" if self.lockstep else "realtime"})')
        return True

    # --- the loop -------------------------------------------------------------------

    def _publish_sample(self, stamp_ns: int) -> None:
        m = self.rig.measure()
        truth = self.rig.truth
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        if self._clock_pub is not None:
            clock = self._clock_msg.clock
            clock.sec, clock.nanosec = sec, nanosec
            self._clock_pub.publish(self._clock_msg)
        # velocity[1] is NaN: theta_dot is not measured
        self._joint_out.publish(sec, nanosec, '', (m.phi, m.theta), (m.phi_dot, math.nan))
        self._truth_out.publish(sec, nanosec, '', (truth.phi, truth.theta),
                                (truth.phi_dot, truth.theta_dot),
                                (self.rig.plant.friction_force, self.rig.applied_u))
        self.sample_stamp = (sec, nanosec)
        self._issued.add(stamp_ns)
        self._issued_order.append(stamp_ns)
        if len(self._issued_order) > ISSUED_MEMORY:
            self._issued.discard(self._issued_order.popleft())
        self._sample_ns = stamp_ns
        self._published_wall = time.monotonic()
        self._answered = False

    def _command_for(self, sample_ns: int) -> float:
        """The held command to apply over the sample starting at ``sample_ns``."""
        if self._held_stamp_ns is None:
            return 0.0
        if sample_ns - self._held_stamp_ns > self._command_timeout_ns:
            self.watchdog_zeroed += 1
            return 0.0
        return self._held_u

    def _step(self) -> None:
        """Run the plant over the current sample with the held command (unless done)."""
        if self._stepped:
            self._stepped = False
            return
        self.rig.advance(self._command_for(self._sample_ns))

    def _advance(self) -> None:
        """Apply the held command over one period and publish the next sample."""
        self._step()
        next_ns = self._sample_ns + self.period_ns
        if self.duration_ns and next_ns - self._start_ns >= self.duration_ns:
            self._finish()
            return
        self._publish_sample(next_ns)

    def _finish(self) -> None:
        self.state = 'finished'
        if self._tick_timer is not None:
            self._tick_timer.cancel()
        if self._watch_timer is not None:
            self._watch_timer.cancel()
        self.get_logger().info(f'finished after {self.rig.k} samples')
        self._diag.publish()

    def _on_command(self, msg: JointSample | JointState) -> None:
        msg = as_sample(msg)          # the subscription delivers JointSample; tests call it too
        stamp_ns = msg.stamp_ns
        try:
            u = msg.effort[0]
        except IndexError:
            self.rejected += 1
            return
        if not math.isfinite(u):
            self.rejected += 1
            throttled_logger(self).warn('non-finite command ignored', throttle_duration_sec=1.0)
            return
        if stamp_ns not in self._issued:
            self.rejected_stamps += 1
            throttled_logger(self).warn('command for a sample this simulator did not issue (a '
                                        'future or unknown stamp) ignored',
                                        throttle_duration_sec=1.0)
            return
        if self._sample_ns - stamp_ns > self._command_timeout_ns:
            # too old to apply (the watchdog holds 0 V), but an answer all the same: its
            # lateness is the tail of the latency, as the driver's stale commands
            self.stale_commands += 1
            if not self.lockstep and self.state == 'running':
                self.latency.add((self._now_ns() - stamp_ns) * 1e-3)
            return
        self.commands.add(stamp_ns)
        if not authorises(msg.frame_id):
            if u != 0.0:
                self.disabled_commands += 1
            u = 0.0
        late_ns = 0
        if self._held_stamp_ns is None or stamp_ns >= self._held_stamp_ns:
            self._held_stamp_ns, self._held_u = stamp_ns, u
            if not self.lockstep and self.state == 'running':
                # every applied command, also a late one: late ones are the tail that matters
                late_ns = self._now_ns() - stamp_ns
                self.latency.add(late_ns * 1e-3)
        if self.state != 'running' or stamp_ns != self._sample_ns or self._answered:
            return
        self._answered = True
        if self.lockstep:
            self.latency.add((time.monotonic() - self._published_wall) * 1e6)
            self._advance()
            return
        if late_ns > self.period_ns:
            # applied after t_k + h, when sample k + 1 was due: a miss, also when the tick
            # itself was held up (composed: the executor was busy) and has not run yet
            self.misses += 1
        # No newer command can arrive before the next tick (sample k + 1 is not out yet),
        # so run the plant over [t_k, t_k + h] now, in the idle time, not at the tick:
        # the tick then only measures and publishes. Same inputs, same numbers.
        self.rig.advance(self._command_for(self._sample_ns))
        self._stepped = True

    def _on_watch(self) -> None:
        if self.state == 'idle' and self._clock_pub is not None:
            # sim time is t_0 until sample 0: every node's clock reaches it before sample 0
            # is out, so none takes a legitimate sample for a future one (a new /clock
            # reader may match late; one per watch period reaches it)
            self._clock_pub.publish(self._clock_msg)
            return
        if self.state != 'running' or self._answered:
            return
        now = time.monotonic()
        if (now - self._published_wall > RETRY_S and now - self._retried_wall > RETRY_S
                and now - self._published_wall <= self._lockstep_timeout):
            # a sample (or a message downstream of it) was lost, e.g. while discovery was
            # still settling: send the very same sample again; every node answers a repeated
            # stamp by repeating its last output, so nothing is computed twice
            self.retransmits += 1
            self._retried_wall = now
            if self._clock_pub is not None:
                self._clock_pub.publish(self._clock_msg)
            self._joint_out.republish()
            self._truth_out.republish()
            return
        if now - self._published_wall > self._lockstep_timeout:
            self.misses += 1
            throttled_logger(self).warn('lockstep: no command in time, holding the last one',
                                        throttle_duration_sec=1.0)
            self._answered = True
            self._advance()

    def _on_tick(self) -> None:
        if self.state != 'running':
            return
        now_ns = self._now_ns()
        if self._first_tick:
            if now_ns < self._start_ns - self.period_ns // 2:
                return                 # the overdue tick of the grid point before t_0
            self._first_tick = False
            self._last_tick_ns = now_ns
            self.wake.add((now_ns - self._start_ns) * 1e-3)
            self._publish_sample(self._start_ns)
            return
        if self._last_tick_ns:
            self.period.add((now_ns - self._last_tick_ns) * 1e-3)
        self._last_tick_ns = now_ns
        due = (now_ns - self._start_ns) // self.period_ns - (
            (self._sample_ns - self._start_ns) // self.period_ns)
        if due <= 0:
            return
        # how late the timer woke for the sample it publishes: the node's own floor
        self.wake.add((now_ns - self._sample_ns - due * self.period_ns) * 1e-3)
        if not self._answered:
            self.misses += 1
        if due > 1:
            self.overruns += due - 1
        for _ in range(due - 1):    # samples the timer slept through: plant runs, no publish
            self._step()
            self._sample_ns += self.period_ns
            self.rig.measure()
        self._advance()

    def _on_disturbance(self, msg: JointState) -> None:
        for i, name in enumerate(msg.name):
            try:
                if name == 'arm' and i < len(msg.effort):
                    self.rig.disturb_arm(msg.effort[i], self._pulse)
                    self.get_logger().info(f'arm torque pulse {msg.effort[i]:g} V')
                elif name == 'pendulum' and i < len(msg.velocity):
                    self.rig.push_pendulum(msg.velocity[i])
                    self.get_logger().info(f'pendulum push {msg.velocity[i]:g} rad/s')
            except InputError as exc:
                self.rejected_disturbances += 1
                throttled_logger(self).warn(f'disturbance refused: {exc}',
                                            throttle_duration_sec=1.0)

    def hold_zero(self) -> None:
        """0 V from now on, whatever is held (the launcher died: the process leaves at once,
        furuta_ros.launcher_tie.on_launcher_death; like the driver, it first zeroes its output)."""
        self._held_u = 0.0
        self._held_stamp_ns = None

    def _on_callback_error(self) -> None:
        # whatever failed, the plant gets 0 V until the next valid command, and a lockstep
        # sample left half-answered is answered again (retransmit, then the timeout)
        self._held_u = 0.0
        self._answered = False

    def _report(self) -> tuple[int, str, dict[str, object]]:
        level = OK if self.state in ('running', 'finished') else WARN
        if self.rejected or self.rejected_stamps or self.misses:
            level = max(level, WARN)
        if self.watchdog_zeroed and self.state == 'running':
            level = ERROR
        return level, self.state, {
            'state': self.state, 'mode': 'lockstep' if self.lockstep else 'realtime',
            'samples': self.rig.k, 'sim_time': (self._sample_ns - self._start_ns) * 1e-9,
            'commands': self.commands.received, 'command_rate_hz': self.commands.rate(),
            'dropped_commands': self.commands.dropped, 'misses': self.misses,
            'retransmits': self.retransmits,
            'overruns': self.overruns, 'watchdog_zeroed': self.watchdog_zeroed,
            'rejected_non_finite': self.rejected, 'rejected_stamps': self.rejected_stamps,
            'stale_commands': self.stale_commands,
            'rejected_disturbances': self.rejected_disturbances,
            'ignored_not_enabled': self.disabled_commands,
            **self.latency.summary('latency'),
            **self.period.spread('period'),
            'wake_p50_us': self.wake.percentile(50.0),
            'wake_p99_us': self.wake.percentile(99.0),
            'wake_max_us': self.wake.max_us,
            **self._realtime.diagnostics(),
        }


def main(args: Sequence[str] | None = None) -> int:
    """Run the simulator node."""
    return run_nodes(lambda: [SimulatorNode()], args, 'Furuta pendulum simulator node')


if __name__ == '__main__':
    raise SystemExit(main())
