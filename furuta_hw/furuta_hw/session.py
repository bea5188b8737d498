"""The driver's session with one board, without ROS: states, watchdogs, stamps, commands.

:class:`BoardSession` is everything the driver node does between the serial link and its
topics: it connects (HELLO / HELLO_ACK), reads SAMPLE frames in a thread of its own,
stamps them (:class:`~furuta_hw.sample_clock.SampleClock`), converts them to SI
(:class:`~furuta_hw.calibration.Calibration`) and hands them to a ``publish`` callback;
it turns the commands that answer those samples into COMMAND frames, and keeps the safety
policy and the counters. The node (``driver_node``) only maps parameters, messages,
services and ``/diagnostics`` onto it. docs/driver.md has the states and the threads.

Link states (``state``): ``connecting`` -> ``handshake`` -> ``running``; ``running`` <->
``stalled`` (no sample for ``sample_timeout``; after twice that a new HELLO, a new session);
``disconnected`` when the port fails (then a reconnect every ``retry_interval`` with
``reconnect``, or the session ends: ``fatal``). Output gate, on top of the link state: the
output follows a command only when the link runs and nothing inhibits it: an estop or a
board fault (until :meth:`BoardSession.reset`), a re-arm wait (after a reconnect, a new
board session, a board watchdog trip or a reset: until a command with another authority
than ``balancing`` arrives), the position limits. Every other case sends 0 V with the
amplifier disabled, and so do :meth:`BoardSession.stop_now` and :meth:`BoardSession.close`.

Stamps: a command is applied only for a sample this session issued (its stamp is in the
table of the last ``STAMP_MEMORY`` samples), not older than ``command_timeout`` and not
older than the command in force; anything else is refused and counted. The PC watchdog
sends 0 when no fresh command has arrived for ``command_timeout`` (counted per sample).

Threads: the reader thread (:meth:`BoardSession.start`) and any caller thread (the ROS
executor: :meth:`command`, :meth:`estop`, :meth:`reset`, :meth:`zero_offsets`,
:meth:`report`, :meth:`configure`, :meth:`stop_now`, :meth:`close`) share one lock,
``_lock``; every mutable field below is read and written with it held. A frame is chosen
and written to the board in one locked step (``BoardLink.send`` never blocks), so once
:meth:`estop` or :meth:`close` has returned no enabled frame can follow. What may block
runs without the lock: the serial read (``select``, 20 ms) and the handshake (reader
thread only), and ``publish`` (called from the reader thread between two locked steps:
the stamp is in the table before the sample is out, so its answer is never refused).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Protocol

from furuta_core.contract import authorises
from furuta_core.errors import InputError, ParameterError
from furuta_core.loop import period_ns
from furuta_core.params import ParamValue, get_bool, get_float, get_int, get_str
from furuta_core.timing import Histogram, StampCounter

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

#: the launcher died: at most this long (s) to get the 0 V frame written and sent
LAUNCHER_DEATH_FLUSH_S = 0.02
#: Samples kept for zeroing (averaged potentiometer codes) and stamp -> index lookups.
ZERO_WINDOW = 100
STAMP_MEMORY = 256
#: Zeroing is refused when the pot codes spread more than this over the window (codes).
ZERO_MAX_SPREAD = 20
#: Samples of the SampleClock window (1 s at 1 kHz).
CLOCK_WINDOW = 1000
#: Zeroing is refused this long after the last enabled frame (s).
ZERO_AFTER_DRIVE = 0.2
#: Levels of :meth:`BoardSession.report` (those of diagnostic_msgs/DiagnosticStatus).
OK, WARN, ERROR = 0, 1, 2


class LinkState(StrEnum):
    """The link's state, as ``/diagnostics`` reports it."""

    CONNECTING = 'connecting'
    HANDSHAKE = 'handshake'
    RUNNING = 'running'
    STALLED = 'stalled'
    DISCONNECTED = 'disconnected'


class ZeroRefused(DriverError):
    """Zeroing is not possible now; the message says why and what to do."""


class Log(Protocol):
    """What the session logs to (furuta_ros.throttle.ThrottledLogger fits: rclpy's own
    throttle costs 0.7-0.8 ms per call; tests pass a recorder)."""

    def debug(self, message: str, throttle_duration_sec: float | None = None) -> Any: ...
    def info(self, message: str, throttle_duration_sec: float | None = None) -> Any: ...
    def warn(self, message: str, throttle_duration_sec: float | None = None) -> Any: ...
    def error(self, message: str, throttle_duration_sec: float | None = None) -> Any: ...


#: publish(stamp_ns, phi (rad), theta (rad), phi_dot (rad/s)): one sample out.
Publish = Callable[[int, float, float, float], None]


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


class BoardSession:
    """One board through one link: samples out, commands in, watchdogs, gate, counters.

    ``now_ns`` is the stamp clock (the node's clock: latency is measured on it);
    ``monotonic`` (s) times the silence, the reconnects and the zeroing rule; ``host_ok``
    is False once the host shuts down (the connect loop then stops, a failing publish is
    not an error). Without :meth:`start`, :meth:`connect` and :meth:`step` run the same
    code in the caller's thread (the unit tests do).
    """

    def __init__(self, config: DriverConfig, link: BoardLink, publish: Publish, log: Log, *,
                 now_ns: Callable[[], int] = time.time_ns,
                 monotonic: Callable[[], float] = time.monotonic,
                 host_ok: Callable[[], bool] = lambda: True) -> None:
        self._lock = threading.Lock()
        self._config = config
        self.period_ns = config.period_ns       # fixed: the board runs one period a session
        self.link = link
        self._publish = publish
        self._log = log
        self._now_ns = now_ns
        self._monotonic = monotonic
        self._host_ok = host_ok
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # --- everything below: with _lock held ---
        self.clock = SampleClock(config.period_ns, CLOCK_WINDOW)
        self.fatal = ''
        self.state = LinkState.CONNECTING
        self.firmware = ''
        self._closed = False
        # the current board session (reset by each HELLO_ACK)
        self.latest_idx = -1
        self.latest_flags = 0
        self.latest_dac = 0
        self.latest_encoder = 0
        self.latest_arrival_ns = 0
        self.latest_stamp_ns = 0
        self._last_sample_mono = monotonic()
        #: stamp (ns) -> session index of the last STAMP_MEMORY samples issued
        self.idx_of_stamp: dict[int, int] = {}
        self._stamps: deque[int] = deque()
        self.pot_codes: deque[int] = deque(maxlen=ZERO_WINDOW)
        self._held_idx: int | None = None
        self._sent_idx = -1
        self._answered_idx = -1
        self._prev_arrival_ns = 0
        self._limit_reason = ''
        self._stale = False
        self._last_enabled_mono = -1e9
        self._lost_mono = 0.0
        # output inhibits (see inhibit())
        self.estopped = False
        self._fault = ''
        self._rearm = ''
        # counters
        self.samples = 0
        self.sessions = 0
        self.reconnects = 0
        self.disconnects = 0
        self.rehandshakes = 0
        self.late_commands = 0
        self.commands = StampCounter(config.period_ns)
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
        self._rate_samples = 0
        self._rate_t = monotonic()

    @property
    def config(self) -> DriverConfig:
        """The current parameter snapshot."""
        return self._config

    def configure(self, config: DriverConfig) -> None:
        """Use a changed parameter snapshot from the next sample or command on."""
        with self._lock:
            self._config = config

    # --- connecting -----------------------------------------------------------------

    def _hello(self, cfg: DriverConfig) -> Hello:
        return Hello(sample_period_us=cfg.sample_period_us, watchdog_ms=cfg.board_watchdog_ms)

    def _handshake(self, cfg: DriverConfig) -> HelloAck:
        """HELLO until HELLO_ACK on the open link (no lock: it waits up to 1 s)."""
        return self.link.handshake(self._hello(cfg),
                                   counts_per_rev=cfg.calibration.counts_per_rev,
                                   should_stop=self._stop.is_set)

    def _open_and_handshake(self) -> HelloAck:
        """Open the port and start a session; DriverError subclasses on failure."""
        cfg = self._config
        if not self.link.is_open:
            self.link.open()
        with self._lock:
            self.state = LinkState.HANDSHAKE
        try:
            return self._handshake(cfg)
        except DriverError:
            self.link.close()
            raise

    def connect(self) -> None:
        """Connect at start: retry for ``connect_timeout``, then raise the last DriverError.

        BoardRefused at once (a wrong board does not become right by waiting);
        KeyboardInterrupt when the host shuts down meanwhile (SIGINT, SIGTERM).
        """
        cfg = self._config
        deadline = self._monotonic() + cfg.connect_timeout
        while True:
            try:
                ack = self._open_and_handshake()
                break
            except BoardRefused:
                raise
            except (PortError, HandshakeError, LinkLost) as exc:
                if not self._host_ok():
                    raise KeyboardInterrupt from None
                left = deadline - self._monotonic()
                if left <= 0:
                    if cfg.connect_timeout > 0:
                        raise type(exc)(f'{exc} (gave up after connect_timeout = '
                                        f'{cfg.connect_timeout:g} s)') from None
                    raise
                self._log.warn(f'{exc}; retrying for {left:.0f} s more',
                               throttle_duration_sec=5.0)
                time.sleep(min(cfg.retry_interval, max(left, 0.0)))
        with self._lock:
            self._start_session(ack)
        self._log.info(f'connected to {cfg.port} at {cfg.baud} bit/s: firmware '
                       f'{ack.firmware!r}, sample period {ack.sample_period_us} us, board '
                       f'watchdog {ack.watchdog_ms} ms, {ack.counts_per_rev} counts/rev')

    def start(self) -> None:
        """:meth:`connect`, then read in the session's thread until :meth:`close`.

        The link is closed again when connecting fails (the port is left free).
        """
        try:
            self.connect()
        except BaseException:
            self.link.close()
            raise
        self._thread = threading.Thread(target=self._run, name='furuta-driver-serial',
                                        daemon=True)
        self._thread.start()

    def _start_session(self, ack: HelloAck) -> None:
        """A HELLO_ACK: a new board session, seq restarts at 0 (lock held)."""
        self.clock.reset()
        self.idx_of_stamp.clear()
        self._stamps.clear()
        self.pot_codes.clear()
        self._held_idx = None
        self._sent_idx = -1
        self.latest_idx = -1
        self.latest_flags = 0
        self._stale = False
        self._answered_idx = -1
        self._prev_arrival_ns = 0
        self._last_sample_mono = self._monotonic()
        self.firmware = ack.firmware
        self.sessions += 1
        self.state = LinkState.RUNNING

    # --- the reader thread ------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.step()
            except BoardRefused as exc:
                with self._lock:
                    self._die(str(exc))
            except Exception as exc:  # noqa: BLE001 - a clear line, not a dead thread
                if self._stop.is_set() or not self._host_ok():
                    return       # shutting down: the publisher has gone
                with self._lock:
                    self._die(f'internal error in the serial thread: {exc!r}')

    def step(self, timeout: float = 0.02) -> None:
        """One round of the reader: reconnect, or read what arrived (up to ``timeout`` s)
        and handle it, then check for silence. Reader thread only (or a test)."""
        if not self.link.is_open:
            self._reconnect_step()
            return
        try:
            frames, arrival = self.link.read(timeout)
        except LinkLost as exc:
            self._lost(str(exc))
            return
        in_read = 0
        for frame in frames:
            if type(frame) is Sample:
                self._on_sample(frame, arrival)
                in_read += 1
            elif type(frame) is HelloAck:
                self._on_late_ack(frame)
        if in_read > 1:
            with self._lock:
                # all but the newest came late together (a stalled read, a USB latency
                # timer): none of them can be answered before its successor exists
                self.batched_samples += in_read - 1
        self._check_silence()

    def _die(self, reason: str) -> None:
        """The session ends: the host should exit with ``fatal`` (lock held)."""
        self.fatal = reason
        self._log.error(reason)
        self._stop.set()
        self.link.close()

    def _on_sample(self, s: Sample, arrival_ns: int) -> None:
        with self._lock:
            idx = self.clock.advance(s.seq)
            if idx is None:
                return
            cfg = self._config
            stamp = self.clock.stamp(idx, arrival_ns)
            try:
                phi, phi_dot, theta = cfg.calibration.to_si(s.encoder, s.tach, s.pot)
            except InputError:   # cannot happen for a decoded frame; never publish garbage
                return
            # the stamp is known before the sample is out: the command that answers it may
            # be handled (executor thread) before this thread runs again; it was refused as
            # an unknown stamp under load, a lockstep board then waited in vain
            self.idx_of_stamp[stamp] = idx
            self._stamps.append(stamp)
            if len(self._stamps) > STAMP_MEMORY:
                self.idx_of_stamp.pop(self._stamps.popleft(), None)
        self._publish(stamp, phi, theta, phi_dot)
        with self._lock:
            self._after_publish(s, idx, stamp, arrival_ns, phi, theta, cfg)

    def _after_publish(self, s: Sample, idx: int, stamp: int, arrival_ns: int, phi: float,
                       theta: float, cfg: DriverConfig) -> None:
        """The sample's bookkeeping and the PC watchdog (lock held)."""
        prev_idx = self.latest_idx
        self.latest_idx = idx
        self.latest_stamp_ns = stamp
        self.latest_arrival_ns = arrival_ns
        self.latest_encoder = s.encoder
        self.latest_dac = s.dac_out
        self.pot_codes.append(s.pot)
        self._last_sample_mono = self._monotonic()
        if self.state == LinkState.STALLED:
            self.state = LinkState.RUNNING
            self._log.info('samples flow again')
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
                    self._log.warn(
                        f'no fresh command for {cfg.command_timeout_ns * 1e-6:g} ms: sending 0 '
                        '(PC watchdog)', throttle_duration_sec=1.0)
            self._stale = True
            self._send(Command.stop(s.seq))

    def _on_flags(self, flags: int) -> None:
        """The board's status bits: counted; the latched ones inhibit the output (lock held)."""
        prev = self.latest_flags
        self.latest_flags = flags
        rising = flags & ~prev
        if flags & SampleFlag.RX_ERROR:
            self.rx_errors += 1
        if flags & SampleFlag.TX_OVERRUN:
            self.tx_overruns += 1
        if flags & SampleFlag.ADC_SATURATED:
            self.adc_saturated += 1
        if rising & SampleFlag.WATCHDOG_TRIPPED:
            self.board_watchdog_trips += 1
            self._rearm = self._rearm or 'board watchdog tripped'
            self._log.error(f'board watchdog tripped: no valid command reached the board for '
                            f'{self._config.board_watchdog_ms} ms; output 0 until the '
                            'controller re-arms', throttle_duration_sec=1.0)
        if rising & SampleFlag.BOARD_FAULT:
            self.board_faults += 1
            self._fault = 'the board reports BOARD_FAULT (amplifier or board fault)'
            self._log.error(f'{self._fault}: output 0; check the amplifier and the supply, '
                            'then call ~/reset', throttle_duration_sec=1.0)

    def _on_late_ack(self, ack: HelloAck) -> None:
        """A HELLO_ACK while streaming: the board answered a resent HELLO, a new session."""
        cfg = self._config
        try:
            check_hello_ack(ack, sample_period_us=cfg.sample_period_us,
                            watchdog_ms=cfg.board_watchdog_ms,
                            counts_per_rev=cfg.calibration.counts_per_rev)
        except ProtocolError as exc:
            raise BoardRefused(f'board on {cfg.port} refused: {exc}') from None
        with self._lock:
            self._start_session(ack)
            self.rehandshakes += 1
            self._rearm = self._rearm or 'new board session'
        self._log.warn('the board started a new session (it answered a HELLO late); '
                       'output 0 until the controller re-arms', throttle_duration_sec=1.0)

    def _check_silence(self) -> None:
        cfg = self._config
        with self._lock:
            if self.state not in (LinkState.RUNNING, LinkState.STALLED):
                return
            quiet = self._monotonic() - self._last_sample_mono
            if quiet > cfg.sample_timeout and self.state == LinkState.RUNNING:
                self.state = LinkState.STALLED
                self._log.warn(f'no sample from the board for {quiet * 1e3:.0f} ms '
                               '(stalled link or board)', throttle_duration_sec=1.0)
            if not quiet > 2 * cfg.sample_timeout:
                return
            self.rehandshakes += 1
        self._log.warn(f'no sample for {quiet:.2f} s: sending a new HELLO',
                       throttle_duration_sec=1.0)
        try:
            ack = self._handshake(cfg)
        except (HandshakeError, LinkLost) as exc:
            self._lost(str(exc))
            return
        with self._lock:
            self._start_session(ack)
            self._rearm = self._rearm or 'new board session'
        self._log.info('board session restarted')

    def _lost(self, reason: str) -> None:
        cfg = self._config
        with self._lock:
            self.link.close()
            self.state = LinkState.DISCONNECTED
            self.disconnects += 1
            self._held_idx = None
            self._lost_mono = self._monotonic()
            if self._stop.is_set():
                return
            if not cfg.reconnect:
                self._die(f'{reason}; reconnect is false: exiting (the board zeroes its '
                          f'output within {cfg.board_watchdog_ms} ms)')
                return
        self._log.error(f'{reason}: output 0 (the board zeroes it within '
                        f'{cfg.board_watchdog_ms} ms); reconnecting every '
                        f'{cfg.retry_interval:g} s')

    def _reconnect_step(self) -> None:
        cfg = self._config
        if self._stop.wait(cfg.retry_interval):
            return
        try:
            ack = self._open_and_handshake()
        except (PortError, HandshakeError, LinkLost) as exc:
            with self._lock:
                self.state = LinkState.DISCONNECTED
            self._log.debug(f'reconnect: {exc}')
            self._log.warn(f'still waiting for the board: {exc}', throttle_duration_sec=5.0)
            return
        with self._lock:
            self._start_session(ack)
            self.reconnects += 1
            self._rearm = self._rearm or 'link restored'
            down = self._monotonic() - self._lost_mono
        self._log.info(f'reconnected to {cfg.port} after {down:.2f} s (firmware '
                       f'{ack.firmware!r}); output 0 until the controller re-arms')

    # --- commands (any thread) --------------------------------------------------------

    def _send(self, cmd: Command) -> bool:
        """Write one frame (lock held); False if it was not written."""
        try:
            sent = self.link.send(cmd)
        except LinkLost:
            return False         # the reader thread notices and reconnects
        if cmd.enable:
            self._last_enabled_mono = self._monotonic()
        idx = self.latest_idx
        if idx >= 0 and cmd.seq == idx % SEQ_MODULUS:
            self._sent_idx = idx
        return sent

    def inhibit(self) -> str:
        """Why the output must be 0 now ('' if it may follow the command)."""
        with self._lock:
            return self._inhibit()

    def _inhibit(self) -> str:
        if self.estopped:
            return 'estop (call ~/reset)'
        if self._fault:
            return self._fault + ' (call ~/reset)'
        if self._rearm:
            return self._rearm + ': waiting for the controller to re-arm'
        return self._limit_reason

    def command(self, stamp_ns: int, effort: Sequence[float], authority: str) -> None:
        """The command that answers the sample stamped ``stamp_ns``: u = effort[0] (V),
        ``authority`` the supervisor state. Written to the board at once, 0 V unless the
        output may follow it; refused (counted) without effort, non-finite, for a stamp
        this session did not issue, or stale."""
        with self._lock:
            if self._closed:
                return
            try:
                u = float(effort[0])
            except IndexError:
                self.rejected += 1
                return
            if not math.isfinite(u):
                self.rejected += 1
                self._log.warn('non-finite command refused', throttle_duration_sec=1.0)
                return
            idx = self.idx_of_stamp.get(stamp_ns)
            if idx is None:
                self.unknown_stamp += 1     # not a sample of this session (or long gone)
                return
            cfg = self._config
            if (self.latest_idx - idx) * self.period_ns > cfg.command_timeout_ns:
                self.stale_commands += 1
                return
            if self._held_idx is not None and idx < self._held_idx:
                self.stale_commands += 1
                return
            self.commands.add(stamp_ns)
            self._held_idx = idx
            self._stale = False
            self._send(self._command_frame(idx % SEQ_MODULUS, u, authority))
            if idx > self._answered_idx:
                # every first answer to a sample, also a late one: late ones are the tail
                late_ns = self._now_ns() - stamp_ns
                self.latency.add(late_ns * 1e-3)
                if late_ns > self.period_ns and idx == self.latest_idx:
                    self.misses += 1     # (once sample k + 1 is read, _after_publish counts it)
                self._answered_idx = idx

    def _command_frame(self, seq: int, u: float, authority: str) -> Command:
        """The frame that answers sample ``seq`` with u (V): 0 unless the output may follow
        (lock held)."""
        if not authorises(authority):
            if u != 0.0:
                self.disabled_commands += 1
            if self._rearm and not self.latest_flags & SampleFlag.WATCHDOG_TRIPPED:
                self._log.info(f'controller left balancing ({authority!r}): output may '
                               f'follow it again ({self._rearm})')
                self._rearm = ''
            return Command.stop(seq)
        if self.estopped or self._fault or self._rearm:
            self.inhibited += 1
            return Command.stop(seq)
        if self._limit_reason:
            self.limit_zeroed += 1
            self._log.warn(f'output 0: {self._limit_reason}', throttle_duration_sec=1.0)
            return Command.stop(seq)
        calibration = self._config.calibration
        if abs(u) > calibration.u_max:
            self.clamped += 1
        return Command(seq, calibration.command_code(u), True)

    def _stop_frame(self) -> bool:
        """0 V, amplifier off, for the newest sample (lock held); whether it was written."""
        if self.link.is_open and self.latest_idx >= 0:
            return self._send(Command.stop(self.latest_idx % SEQ_MODULUS))
        return False

    def zero_on_launcher_death(self) -> None:
        """The launcher died: 0 V with the amplifier off, on the wire, before the process
        leaves at once (no :meth:`close` follows; from now on every command is ignored).

        A full write buffer is retried, and the kernel's output queue drained, for at most
        LAUNCHER_DEATH_FLUSH_S; the board watchdog covers a port that takes longer.
        """
        deadline = time.monotonic() + LAUNCHER_DEATH_FLUSH_S
        with self._lock:
            self._closed = True
            if not (self.link.is_open and self.latest_idx >= 0):
                return
            while not self._stop_frame() and time.monotonic() < deadline:
                time.sleep(0.0005)
        self.link.wait_sent(deadline)

    def stop_now(self) -> None:
        """Tell the board 0 V with the amplifier off now (a failed callback's reaction)."""
        with self._lock:
            self._stop_frame()

    # --- operator requests (any thread) -------------------------------------------------

    def estop(self) -> str:
        """Output 0 until :meth:`reset`; the 0 V frame is written before this returns."""
        with self._lock:
            self.estopped = True
            self._stop_frame()
        self._log.warn('ESTOP: output 0, amplifier disabled until ~/reset')
        return 'estopped: output 0 until ~/reset'

    def reset(self) -> tuple[bool, str]:
        """Clear an estop or a board fault; (accepted, what happened). The output then
        waits for the controller to re-arm."""
        with self._lock:
            if self._fault and self.latest_flags & SampleFlag.BOARD_FAULT:
                return False, 'the board still reports BOARD_FAULT: remove its cause first'
            if not (self.estopped or self._fault):
                return True, 'nothing to reset'
            what = 'estop' if self.estopped else 'fault'
            self.estopped = False
            self._fault = ''
            self._rearm = f'reset after {what}'
        message = f'{what} reset: output stays 0 until the controller re-arms'
        self._log.info(message)
        return True, message

    def zero_offsets(self) -> tuple[int, float, int]:
        """(calibration.encoder_zero (counts), calibration.pot_offset (rad), samples used)
        that make the pendulum's current position 0; ZeroRefused says why not."""
        with self._lock:
            codes = list(self.pot_codes)
            state = self.state
            driven = self._monotonic() - self._last_enabled_mono < ZERO_AFTER_DRIVE
            encoder = self.latest_encoder
            cal = self._config.calibration
        if state != LinkState.RUNNING or len(codes) < ZERO_WINDOW // 2:
            raise ZeroRefused(f'cannot zero: no samples from the board (state {state})')
        if driven:
            raise ZeroRefused('cannot zero while the arm is driven: disarm the controller '
                              '(controller/disarm) first')
        spread = max(codes) - min(codes)
        if spread > ZERO_MAX_SPREAD:
            raise ZeroRefused(f'cannot zero: the pendulum is not still (potentiometer spread '
                              f'{spread} codes = {spread * cal.pot.step:.4f} rad over the last '
                              f'{len(codes)} samples); hold it still upright')
        try:
            zero, offset = cal.zero_offsets(encoder, codes)
        except InputError as exc:
            raise ZeroRefused(f'cannot zero: {exc}') from None
        return zero, offset, len(codes)

    # --- diagnostics -------------------------------------------------------------------

    def report(self) -> tuple[int, str, dict[str, object]]:
        """(level OK/WARN/ERROR, state, values): the ``/diagnostics`` status, its keys.

        The rates are per wall second since the previous call.
        """
        st = self.link.stats()
        with self._lock:
            state = str(self.state)
            inhibit = self._inhibit()
            if state == LinkState.RUNNING and (self.estopped or self._fault):
                state = 'estopped' if self.estopped else 'fault'
            level = OK
            if state in (LinkState.DISCONNECTED, 'fault') or self.fatal:
                level = ERROR
            elif state != LinkState.RUNNING or inhibit:
                level = WARN
            now = self._monotonic()
            rate = self._rate_samples / max(now - self._rate_t, 1e-9)
            self._rate_samples, self._rate_t = 0, now
            cfg = self._config
            flags = self.latest_flags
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
                'frames_sent': self.link.frames_sent,
                'send_overruns': self.link.send_overruns,
                'late_commands': self.late_commands, 'stale_commands': self.stale_commands,
                'unknown_stamp': self.unknown_stamp, 'rejected_non_finite': self.rejected,
                'ignored_not_enabled': self.disabled_commands,
                'watchdog_zeroed': self.watchdog_zeroed,
                'watchdog_events': self.watchdog_events,
                'inhibited': self.inhibited, 'clamped': self.clamped,
                'limit_zeroed': self.limit_zeroed,
                'board_watchdog_trips': self.board_watchdog_trips,
                'board_faults': self.board_faults, 'rx_errors': self.rx_errors,
                'tx_overruns': self.tx_overruns, 'adc_saturated': self.adc_saturated,
                'amp_enabled': bool(flags & SampleFlag.AMP_ENABLED),
                'output_v': self.latest_dac * DAC_LSB_V,
                'estopped': self.estopped,
                'stamp_lag_us': (self.latest_arrival_ns - self.latest_stamp_ns) * 1e-3,
                'stamp_lag_max_us': self.stamp_lag_max_ns * 1e-3,
                'misses': self.misses, 'batched_samples': self.batched_samples,
                **self.latency.summary('latency'),
                **self.arrival_period.spread('period'),
            }

    # --- the end -----------------------------------------------------------------------

    def close(self) -> None:
        """Tell the board 0 (amplifier off), stop the reader thread, close the port.

        The 0 V frame goes first (the reader thread may take a read timeout to stop), and
        from then on every command is ignored. Idempotent.
        """
        with self._lock:
            self._closed = True
            sent = self._stop_frame()
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=2.0)
        with self._lock:
            if not sent:
                self._stop_frame()   # the write buffer was full: once more, nothing reads now
            self.link.close()
