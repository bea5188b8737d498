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

Serial I/O runs in one reader thread (select + read, never inside a ROS callback); the
command callback writes its frame without blocking.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from furuta_control.node_support import (
    CONTROL_QOS,
    ERROR,
    OK,
    WARN,
    CallbackGuard,
    Diagnostics,
    JointSample,
    ParameterBinding,
    StampCounter,
    apply_realtime_options,
    as_sample,
    joint_state_subscription,
    on_launcher_death,
    run_nodes,
)
from furuta_core.errors import InputError, ParameterError
from furuta_core.loop import period_ns
from furuta_core.params import ParamValue, get_bool, get_float, get_int, get_str
from furuta_core.timing import Histogram

from .calibration import Calibration, Limits
from .link import BoardLink, BoardRefused, DriverError, HandshakeError, LinkLost, PortError
from .protocol import (
    DAC_LSB_V,
    SEQ_MODULUS,
    Command,
    Hello,
    HelloAck,
    ProtocolError,
    Sample,
    SampleFlag,
    check_hello_ack,
)
from .sample_clock import SampleClock

JOINTS = ['arm', 'pendulum']
BALANCING = 'balancing'
#: Samples kept for ~/zero (averaged potentiometer codes) and stamp -> index lookups.
ZERO_WINDOW = 100
STAMP_MEMORY = 256
#: ~/zero refuses when the pot codes spread more than this over the window (codes).
ZERO_MAX_SPREAD = 20
#: Samples of the SampleClock window (1 s at 1 kHz).
CLOCK_WINDOW = 1000
#: the launcher died: at most this long (s) to get the 0 V frame written and sent
LAUNCHER_DEATH_FLUSH_S = 0.02


@dataclass(frozen=True)
class DriverConfig:
    """The driver's frozen parameter snapshot (units in the names: s, ns, ms, bit/s)."""

    port: str
    baud: int
    period_ns: int
    board_watchdog_ms: int
    command_timeout_ns: int
    connect_timeout: float
    reconnect: bool
    retry_interval: float
    sample_timeout: float
    calibration: Calibration
    limits: Limits

    @property
    def sample_period_us(self) -> int:
        """Sample period requested in HELLO (us)."""
        return self.period_ns // 1000

    @classmethod
    def from_params(cls, values: Mapping[str, ParamValue]) -> DriverConfig:
        """Build and validate from the driver's parameters (ParameterError says why)."""
        ns = period_ns(get_float(values, 'period'))
        if ns % 1000 or not 1 <= ns // 1000 <= 0xFFFF:
            raise ParameterError(f'parameter period={ns * 1e-9:g} s is not allowed: a whole '
                                 'number of us up to 65535 us (the board runs 0.001 s)')
        port = get_str(values, 'port')
        if not port:
            raise ParameterError('parameter port is empty: name the serial device, e.g. '
                                 '-p port:=/dev/ttyACM0')
        board_ms = get_int(values, 'board_watchdog_ms')
        timeout = get_float(values, 'command_timeout')
        if not timeout * 1e3 < board_ms:
            raise ParameterError(f'parameter command_timeout={timeout:g} s is not allowed with '
                                 f'board_watchdog_ms={board_ms}: the PC watchdog must send 0 '
                                 'before the board watchdog trips, so command_timeout < '
                                 'board_watchdog_ms / 1000')
        return cls(port=port, baud=get_int(values, 'baud'), period_ns=ns,
                   board_watchdog_ms=board_ms, command_timeout_ns=round(timeout * 1e9),
                   connect_timeout=get_float(values, 'connect_timeout'),
                   reconnect=get_bool(values, 'reconnect'),
                   retry_interval=get_float(values, 'retry_interval'),
                   sample_timeout=get_float(values, 'sample_timeout'),
                   calibration=Calibration.from_params(values),
                   limits=Limits.from_params(values))


class DriverNode(Node):
    """Board samples -> joint_states; command -> board; watchdogs, estop, zeroing, faults."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__('driver', **kwargs)  # type: ignore[arg-type]
        self._params = ParameterBinding(self, 'driver', DriverConfig.from_params)
        cfg: DriverConfig = self._params.config
        # the reader thread and the executor share the GIL: hand it over quickly (1 kHz loop)
        sys.setswitchinterval(min(sys.getswitchinterval(), 0.0005))
        # before the reader thread starts: it inherits the policy, affinity and slack
        self._realtime = apply_realtime_options(self, self._params.values)
        self.period_ns = cfg.period_ns
        self.clock = SampleClock(cfg.period_ns, CLOCK_WINDOW)
        self.link = BoardLink(cfg.port, cfg.baud, clock_ns=self._now_ns)
        on_launcher_death(self.zero_on_launcher_death, first=True)
        self.fatal = ''
        self.state = 'connecting'
        self.firmware = ''
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # session (written by the reader thread)
        self._latest_idx = -1
        self._latest_flags = 0
        self._latest_dac = 0
        self._latest_encoder = 0
        self._latest_arrival_ns = 0
        self._latest_stamp_ns = 0
        self._last_sample_mono = time.monotonic()
        self._idx_of_stamp: dict[int, int] = {}
        self._stamps: deque[int] = deque()
        self._pot_codes: deque[int] = deque(maxlen=ZERO_WINDOW)
        self._held_idx: int | None = None
        self._sent_idx = -1
        self._limit_reason = ''
        self._stale = False
        self._last_enabled_mono = 0.0
        # output inhibits (see _inhibit)
        self._estop = False
        self._fault = ''
        self._rearm = ''
        self._lost_mono = 0.0
        # counters
        self.samples = 0
        self.sessions = 0
        self.reconnects = 0
        self.disconnects = 0
        self.rehandshakes = 0
        self.late_commands = 0
        self.commands = StampCounter(cfg.period_ns)
        self.rejected = 0
        self.stale_commands = 0
        self.unknown_stamp = 0
        self.disabled_commands = 0
        self.watchdog_zeroed = 0
        self.watchdog_events = 0
        self.inhibited = 0
        self.clamped = 0
        self.limit_zeroed = 0
        self.board_watchdog_trips = 0
        self.board_faults = 0
        self.rx_errors = 0
        self.tx_overruns = 0
        self.adc_saturated = 0
        self.stamp_lag_max_ns = 0
        # timing health, the simulator's keys: t_k -> the command frame for sample k written
        # to the board, commands for k written after t_k + h or not before sample k + 1 was
        # read, and the interval between sample arrivals (the PC's view of the board timer)
        self.latency = Histogram()
        self.arrival_period = Histogram()
        self.misses = 0
        self.batched_samples = 0
        self._answered_idx = -1
        self._prev_arrival_ns = 0
        self._rate_samples = 0
        self._rate_t = time.monotonic()

        # built once and filled in place per sample (no per-sample allocation)
        self._joint_msg = JointState(name=list(JOINTS), position=[0.0, 0.0],
                                     velocity=[0.0, math.nan])
        self._joint_pub = self.create_publisher(JointState, 'joint_states',
                                                self._params.publisher_qos())
        # an exception in any callback: counted, and the board is told 0 V, amplifier off
        self._guard = guard = CallbackGuard(self, self._stop_now)
        # raw + the loop nodes' CDR decoder: no Python JointState per command
        joint_state_subscription(self, 'command', guard(self._on_command), CONTROL_QOS)
        self.create_service(Trigger, '~/estop', guard(self._on_estop))
        self.create_service(Trigger, '~/reset', guard(self._on_reset))
        self.create_service(Trigger, '~/zero', guard(self._on_zero))
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.1, guard(self._housekeeping), clock=steady)
        self._diag = Diagnostics(self, guard.report(self._report))
        try:
            self._connect_at_start(cfg)
        except BaseException:
            self.link.close()        # the caller reports the reason; leave the port free
            raise
        self._thread = threading.Thread(target=self._reader, name='furuta-driver-serial',
                                        daemon=True)
        self._thread.start()

    @property
    def config(self) -> DriverConfig:
        """The current parameter snapshot."""
        cfg: DriverConfig = self._params.config
        return cfg

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    # --- connecting -----------------------------------------------------------------

    def _hello(self) -> Hello:
        cfg = self.config
        return Hello(sample_period_us=cfg.sample_period_us, watchdog_ms=cfg.board_watchdog_ms)

    def _open_and_handshake(self) -> HelloAck:
        """Open the port and start a session; DriverError subclasses on failure."""
        cfg = self.config
        if not self.link.is_open:
            self.link.open()
        self.state = 'handshake'
        try:
            return self.link.handshake(self._hello(),
                                       counts_per_rev=cfg.calibration.counts_per_rev,
                                       should_stop=self._stop.is_set)
        except DriverError:
            self.link.close()
            raise

    def _connect_at_start(self, cfg: DriverConfig) -> None:
        deadline = time.monotonic() + cfg.connect_timeout
        log = self.get_logger()
        while True:
            try:
                ack = self._open_and_handshake()
                break
            except BoardRefused:
                raise
            except (PortError, HandshakeError, LinkLost) as exc:
                if not self.context.ok():
                    raise KeyboardInterrupt from None    # SIGINT/SIGTERM while waiting
                left = deadline - time.monotonic()
                if left <= 0:
                    if cfg.connect_timeout > 0:
                        raise type(exc)(f'{exc} (gave up after connect_timeout = '
                                        f'{cfg.connect_timeout:g} s)') from None
                    raise
                log.warn(f'{exc}; retrying for {left:.0f} s more', throttle_duration_sec=5.0)
                time.sleep(min(cfg.retry_interval, max(left, 0.0)))
        self._start_session(ack)
        log.info(f'connected to {cfg.port} at {cfg.baud} bit/s: firmware {ack.firmware!r}, '
                 f'sample period {ack.sample_period_us} us, board watchdog '
                 f'{ack.watchdog_ms} ms, {ack.counts_per_rev} counts/rev')

    def _start_session(self, ack: HelloAck) -> None:
        self.clock.reset()
        self._idx_of_stamp.clear()
        self._stamps.clear()
        self._pot_codes.clear()
        self._held_idx = None
        self._sent_idx = -1
        self._latest_idx = -1
        self._latest_flags = 0
        self._stale = False
        self._answered_idx = -1
        self._prev_arrival_ns = 0
        self._last_sample_mono = time.monotonic()
        self.firmware = ack.firmware
        self.sessions += 1
        self.state = 'running'

    # --- reader thread --------------------------------------------------------------

    def _reader(self) -> None:
        while not self._stop.is_set():
            try:
                if not self.link.is_open:
                    self._reconnect_step()
                    continue
                try:
                    frames, arrival = self.link.read(0.02)
                except LinkLost as exc:
                    self._lost(str(exc))
                    continue
                in_read = 0
                for frame in frames:
                    if type(frame) is Sample:
                        self._on_sample(frame, arrival)
                        in_read += 1
                    elif type(frame) is HelloAck:
                        self._on_late_ack(frame)
                if in_read > 1:
                    # all but the newest came late together (a stalled read, a USB latency
                    # timer): none of them can be answered before its successor exists
                    self.batched_samples += in_read - 1
                self._check_silence()
            except BoardRefused as exc:
                self._die(str(exc))
            except Exception as exc:  # noqa: BLE001 - a clear line, not a dead thread
                if self._stop.is_set() or not self.context.ok():
                    return       # shutting down: the publisher has gone
                self._die(f'internal error in the serial thread: {exc!r}')

    def _die(self, reason: str) -> None:
        self.fatal = reason
        self.get_logger().error(reason)
        self._stop.set()
        self.link.close()

    def _on_sample(self, s: Sample, arrival_ns: int) -> None:
        idx = self.clock.advance(s.seq)
        if idx is None:
            return
        cfg = self.config
        stamp = self.clock.stamp(idx, arrival_ns)
        try:
            phi, phi_dot, theta = cfg.calibration.to_si(s.encoder, s.tach, s.pot)
        except InputError:   # cannot happen for a decoded frame; never publish garbage
            return
        msg = self._joint_msg
        header_stamp = msg.header.stamp
        header_stamp.sec, header_stamp.nanosec = divmod(stamp, 1_000_000_000)
        position = msg.position
        position[0], position[1] = phi, theta
        msg.velocity[0] = phi_dot              # [1] stays NaN: the pendulum rate is not measured
        # the stamp is known before the sample is out: the command that answers it may be
        # handled (executor thread) before this thread runs again; it was refused as an
        # unknown stamp under load, a lockstep board then waited in vain
        self._idx_of_stamp[stamp] = idx
        self._stamps.append(stamp)
        if len(self._stamps) > STAMP_MEMORY:
            self._idx_of_stamp.pop(self._stamps.popleft(), None)
        self._joint_pub.publish(msg)

        prev_idx = self._latest_idx
        self._latest_idx = idx
        self._latest_stamp_ns = stamp
        self._latest_arrival_ns = arrival_ns
        self._latest_encoder = s.encoder
        self._latest_dac = s.dac_out
        self._pot_codes.append(s.pot)
        self._last_sample_mono = time.monotonic()
        if self.state == 'stalled':
            self.state = 'running'
            self.get_logger().info('samples flow again')
        self.samples += 1
        self._rate_samples += 1
        if self._prev_arrival_ns:
            self.arrival_period.add((arrival_ns - self._prev_arrival_ns) * 1e-3)
        self._prev_arrival_ns = arrival_ns
        if 0 <= prev_idx and self._held_idx is not None and self._answered_idx < prev_idx:
            self.misses += 1             # sample k + 1 is here and k got no command
        lag = arrival_ns - stamp
        if lag > self.stamp_lag_max_ns and self.samples > CLOCK_WINDOW:
            self.stamp_lag_max_ns = lag
        if prev_idx == idx - 1 and self._sent_idx == prev_idx \
                and s.cmd_seq != (s.seq - 1) % SEQ_MODULUS:
            self.late_commands += 1
        self._on_flags(s.flags)
        self._limit_reason = cfg.limits.exceeded(phi, theta)
        # PC watchdog: no fresh command for command_timeout -> 0 (feeds the board's watchdog)
        held = self._held_idx
        if held is None or (idx - held) * self.period_ns > cfg.command_timeout_ns:
            if held is not None:
                self.watchdog_zeroed += 1
                if not self._stale:
                    self.watchdog_events += 1
                    self.get_logger().warn(
                        f'no fresh command for {cfg.command_timeout_ns * 1e-6:g} ms: sending 0 '
                        '(PC watchdog)', throttle_duration_sec=1.0)
            self._stale = True
            self._send(Command.stop(s.seq))

    def _on_flags(self, flags: int) -> None:
        prev = self._latest_flags
        self._latest_flags = flags
        rising = flags & ~prev
        log = self.get_logger()
        if flags & SampleFlag.RX_ERROR:
            self.rx_errors += 1
        if flags & SampleFlag.TX_OVERRUN:
            self.tx_overruns += 1
        if flags & SampleFlag.ADC_SATURATED:
            self.adc_saturated += 1
        if rising & SampleFlag.WATCHDOG_TRIPPED:
            self.board_watchdog_trips += 1
            self._rearm = self._rearm or 'board watchdog tripped'
            log.error(f'board watchdog tripped: no valid command reached the board for '
                      f'{self.config.board_watchdog_ms} ms; output 0 until the controller '
                      're-arms', throttle_duration_sec=1.0)
        if rising & SampleFlag.BOARD_FAULT:
            self.board_faults += 1
            self._fault = 'the board reports BOARD_FAULT (amplifier or board fault)'
            log.error(f'{self._fault}: output 0; check the amplifier and the supply, then call '
                      '~/reset', throttle_duration_sec=1.0)

    def _on_late_ack(self, ack: HelloAck) -> None:
        """A HELLO_ACK while streaming: the board answered a resent HELLO, a new session."""
        cfg = self.config
        try:
            check_hello_ack(ack, sample_period_us=cfg.sample_period_us,
                            watchdog_ms=cfg.board_watchdog_ms,
                            counts_per_rev=cfg.calibration.counts_per_rev)
        except ProtocolError as exc:
            raise BoardRefused(f'board on {cfg.port} refused: {exc}') from None
        self._start_session(ack)
        self.rehandshakes += 1
        self._rearm = self._rearm or 'new board session'
        self.get_logger().warn('the board started a new session (it answered a HELLO late); '
                               'output 0 until the controller re-arms',
                               throttle_duration_sec=1.0)

    def _check_silence(self) -> None:
        if self.state not in ('running', 'stalled'):
            return
        cfg = self.config
        quiet = time.monotonic() - self._last_sample_mono
        if quiet > cfg.sample_timeout and self.state == 'running':
            self.state = 'stalled'
            self.get_logger().warn(f'no sample from the board for {quiet * 1e3:.0f} ms '
                                   '(stalled link or board)', throttle_duration_sec=1.0)
        if quiet > 2 * cfg.sample_timeout:
            self.rehandshakes += 1
            self.get_logger().warn(f'no sample for {quiet:.2f} s: sending a new HELLO',
                                   throttle_duration_sec=1.0)
            try:
                ack = self.link.handshake(self._hello(),
                                          counts_per_rev=cfg.calibration.counts_per_rev,
                                          should_stop=self._stop.is_set)
            except (HandshakeError, LinkLost) as exc:
                self._lost(str(exc))
                return
            self._start_session(ack)
            self._rearm = self._rearm or 'new board session'
            self.get_logger().info('board session restarted')

    def _lost(self, reason: str) -> None:
        self.link.close()
        self.state = 'disconnected'
        self.disconnects += 1
        self._held_idx = None
        self._lost_mono = time.monotonic()
        cfg = self.config
        if self._stop.is_set():
            return
        if not cfg.reconnect:
            self._die(f'{reason}; reconnect is false: exiting (the board zeroes its output '
                      f'within {cfg.board_watchdog_ms} ms)')
            return
        self.get_logger().error(f'{reason}: output 0 (the board zeroes it within '
                                f'{cfg.board_watchdog_ms} ms); reconnecting every '
                                f'{cfg.retry_interval:g} s')

    def _reconnect_step(self) -> None:
        if self._stop.wait(self.config.retry_interval):
            return
        try:
            ack = self._open_and_handshake()
        except (PortError, HandshakeError, LinkLost) as exc:
            self.state = 'disconnected'
            self.get_logger().debug(f'reconnect: {exc}')
            self.get_logger().warn(f'still waiting for the board: {exc}',
                                   throttle_duration_sec=5.0)
            return
        self._start_session(ack)
        self.reconnects += 1
        self._rearm = self._rearm or 'link restored'
        self.get_logger().info(
            f'reconnected to {self.config.port} after {time.monotonic() - self._lost_mono:.2f}'
            f' s (firmware {ack.firmware!r}); output 0 until the controller re-arms')

    # --- commands -------------------------------------------------------------------

    def _send(self, cmd: Command) -> None:
        try:
            self.link.send(cmd)
        except LinkLost:
            return               # the reader thread notices and reconnects
        if cmd.enable:
            self._last_enabled_mono = time.monotonic()
        idx = self._latest_idx
        if idx >= 0 and cmd.seq == idx % SEQ_MODULUS:
            self._sent_idx = idx

    def _inhibit(self) -> str:
        """Why the output must be 0 now ('' if it may follow the command)."""
        if self._estop:
            return 'estop (call ~/reset)'
        if self._fault:
            return self._fault + ' (call ~/reset)'
        if self._rearm:
            return self._rearm + ': waiting for the controller to re-arm'
        return self._limit_reason

    def _on_command(self, msg: JointSample | JointState) -> None:
        msg = as_sample(msg)          # the subscription delivers JointSample; tests call it too
        try:
            u = float(msg.effort[0])
        except IndexError:
            self.rejected += 1
            return
        if not math.isfinite(u):
            self.rejected += 1
            self.get_logger().warn('non-finite command refused', throttle_duration_sec=1.0)
            return
        stamp_ns = msg.stamp_ns
        idx = self._idx_of_stamp.get(stamp_ns)
        if idx is None:
            self.unknown_stamp += 1     # not a sample of this session (or long gone)
            return
        cfg = self.config
        if (self._latest_idx - idx) * self.period_ns > cfg.command_timeout_ns:
            self.stale_commands += 1
            return
        if self._held_idx is not None and idx < self._held_idx:
            self.stale_commands += 1
            return
        self.commands.add(stamp_ns)
        self._held_idx = idx
        self._stale = False
        self._send(self._command_frame(idx % SEQ_MODULUS, u, msg.frame_id))
        if idx > self._answered_idx:
            # every first answer to a sample, also a late one: late ones are the tail
            late_ns = self._now_ns() - stamp_ns
            self.latency.add(late_ns * 1e-3)
            if late_ns > self.period_ns and idx == self._latest_idx:
                self.misses += 1         # (once sample k + 1 is read, _on_sample counts it)
            self._answered_idx = idx

    def _command_frame(self, seq: int, u: float, supervisor_state: str) -> Command:
        """The frame that answers sample ``seq`` with u (V): 0 unless the output may follow."""
        if supervisor_state != BALANCING:
            if u != 0.0:
                self.disabled_commands += 1
            if self._rearm and not self._latest_flags & SampleFlag.WATCHDOG_TRIPPED:
                self.get_logger().info(f'controller left balancing ({supervisor_state!r}):'
                                       f' output may follow it again ({self._rearm})')
                self._rearm = ''
            return Command.stop(seq)
        if self._estop or self._fault or self._rearm:
            self.inhibited += 1
            return Command.stop(seq)
        if self._limit_reason:
            self.limit_zeroed += 1
            self.get_logger().warn(f'output 0: {self._limit_reason}', throttle_duration_sec=1.0)
            return Command.stop(seq)
        calibration = self.config.calibration
        if abs(u) > calibration.u_max:
            self.clamped += 1
        return Command(seq, calibration.command_code(u), True)

    # --- services -------------------------------------------------------------------

    def _stop_now(self) -> None:
        if self.link.is_open and self._latest_idx >= 0:
            self._send(Command.stop(self._latest_idx % SEQ_MODULUS))

    def _on_estop(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        self._estop = True
        self._stop_now()
        self.get_logger().warn('ESTOP: output 0, amplifier disabled until ~/reset')
        resp.success = True
        resp.message = 'estopped: output 0 until ~/reset'
        return resp

    def _on_reset(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        if self._fault and self._latest_flags & SampleFlag.BOARD_FAULT:
            resp.success = False
            resp.message = 'the board still reports BOARD_FAULT: remove its cause first'
            return resp
        if not (self._estop or self._fault):
            resp.success = True
            resp.message = 'nothing to reset'
            return resp
        what = 'estop' if self._estop else 'fault'
        self._estop = False
        self._fault = ''
        self._rearm = f'reset after {what}'
        resp.success = True
        resp.message = f'{what} reset: output stays 0 until the controller re-arms'
        self.get_logger().info(resp.message)
        return resp

    def _on_zero(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        resp.success = False
        codes = list(self._pot_codes)
        if self.state != 'running' or len(codes) < ZERO_WINDOW // 2:
            resp.message = f'cannot zero: no samples from the board (state {self.state})'
            return resp
        if time.monotonic() - self._last_enabled_mono < 0.2:
            resp.message = ('cannot zero while the arm is driven: disarm the controller '
                            '(controller/disarm) first')
            return resp
        spread = max(codes) - min(codes)
        cal = self.config.calibration
        if spread > ZERO_MAX_SPREAD:
            resp.message = (f'cannot zero: the pendulum is not still (potentiometer spread '
                            f'{spread} codes = {spread * cal.pot.step:.4f} rad over the last '
                            f'{len(codes)} samples); hold it still upright')
            return resp
        try:
            zero, offset = cal.zero_offsets(self._latest_encoder, codes)
        except InputError as exc:
            resp.message = f'cannot zero: {exc}'
            return resp
        result = self.set_parameters_atomically([
            Parameter('calibration.encoder_zero', value=zero),
            Parameter('calibration.pot_offset', value=offset)])
        if not result.successful:
            resp.message = f'cannot zero: {result.reason}'
            return resp
        resp.success = True
        resp.message = (f'zeroed: calibration.encoder_zero={zero} counts, '
                        f'calibration.pot_offset={offset:.6f} rad (mean of {len(codes)} '
                        'samples); put them in the parameter file to keep them')
        self.get_logger().info(resp.message)
        return resp

    # --- housekeeping and diagnostics ------------------------------------------------

    def _housekeeping(self) -> None:
        if self.fatal:
            self.context.try_shutdown()

    def _report(self) -> tuple[int, str, dict[str, object]]:
        state = self.state
        inhibit = self._inhibit()
        if state == 'running' and (self._estop or self._fault):
            state = 'estopped' if self._estop else 'fault'
        level = OK
        if state in ('disconnected', 'fault') or self.fatal:
            level = ERROR
        elif state != 'running' or inhibit:
            level = WARN
        now = time.monotonic()
        rate = self._rate_samples / max(now - self._rate_t, 1e-9)
        self._rate_samples, self._rate_t = 0, now
        st = self.link.stats()
        cfg = self.config
        flags = self._latest_flags
        return level, state, {
            'state': state, 'port': cfg.port, 'baud': cfg.baud, 'firmware': self.firmware,
            'output_inhibited': inhibit,
            'sessions': self.sessions, 'reconnects': self.reconnects,
            'disconnects': self.disconnects, 'rehandshakes': self.rehandshakes,
            'samples': self.samples, 'rate_hz': rate,
            'lost_samples': self.clock.lost, 'out_of_order': self.clock.out_of_order,
            'corrupted_frames': st.errors, 'framing_errors': st.framing_errors,
            'crc_errors': st.crc_errors, 'malformed': st.malformed,
            'bytes_discarded': st.bytes_discarded,
            'commands': self.commands.received, 'command_rate_hz': self.commands.rate(),
            'dropped_commands': self.commands.dropped,
            'frames_sent': self.link.frames_sent, 'send_overruns': self.link.send_overruns,
            'late_commands': self.late_commands, 'stale_commands': self.stale_commands,
            'unknown_stamp': self.unknown_stamp, 'rejected_non_finite': self.rejected,
            'ignored_not_enabled': self.disabled_commands,
            'watchdog_zeroed': self.watchdog_zeroed, 'watchdog_events': self.watchdog_events,
            'inhibited': self.inhibited, 'clamped': self.clamped,
            'limit_zeroed': self.limit_zeroed,
            'board_watchdog_trips': self.board_watchdog_trips,
            'board_faults': self.board_faults, 'rx_errors': self.rx_errors,
            'tx_overruns': self.tx_overruns, 'adc_saturated': self.adc_saturated,
            'amp_enabled': bool(flags & SampleFlag.AMP_ENABLED),
            'output_v': self._latest_dac * DAC_LSB_V,
            'estopped': self._estop,
            'stamp_lag_us': (self._latest_arrival_ns - self._latest_stamp_ns) * 1e-3,
            'stamp_lag_max_us': self.stamp_lag_max_ns * 1e-3,
            'misses': self.misses, 'batched_samples': self.batched_samples,
            **self.latency.summary('latency'),
            **self.arrival_period.spread('period'),
            **self._realtime.diagnostics(),
        }

    def zero_on_launcher_death(self) -> None:
        """The launcher died: 0 V with the amplifier off, on the wire, before the process
        leaves at once (node_support.on_launcher_death: no destroy_node follows).

        A full write buffer is retried, and the kernel's output queue drained, for at most
        LAUNCHER_DEATH_FLUSH_S; the board watchdog covers a port that takes longer.
        """
        if not self.link.is_open or self._latest_idx < 0:
            return
        deadline = time.monotonic() + LAUNCHER_DEATH_FLUSH_S
        stop = Command.stop(self._latest_idx % SEQ_MODULUS)
        try:
            while not self.link.send(stop) and time.monotonic() < deadline:
                time.sleep(0.0005)
            self.link.wait_sent(deadline)
        except LinkLost:
            pass

    def destroy_node(self) -> None:
        """Tell the board 0 (amplifier off), stop the reader thread, close the port.

        Every clean way out of the process runs this (SIGINT, SIGTERM, SIGHUP), and the
        0 V frame goes first: the reader thread may take a read timeout to stop. The
        launcher's death runs zero_on_launcher_death instead.
        """
        sent = False
        if self.link.is_open and self._latest_idx >= 0:
            try:
                sent = self.link.send(Command.stop(self._latest_idx % SEQ_MODULUS))
            except LinkLost:
                pass
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        if not sent and self.link.is_open and self._latest_idx >= 0:
            try:             # the write buffer was full: once more, now that nothing reads
                self.link.send(Command.stop(self._latest_idx % SEQ_MODULUS))
            except LinkLost:
                pass
        self.link.close()
        super().destroy_node()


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
