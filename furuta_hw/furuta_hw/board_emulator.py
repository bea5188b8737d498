"""furuta board-emulator: a Furuta rig's board on a pseudo-terminal, for the driver without a rig.

It opens a pseudo-terminal, prints the path of its slave end on stdout (again after every
emulated re-plug) and, with ``--link PATH``, keeps PATH a symlink to it, so the driver can
be started with ``-p port:=PATH``. Behind the board protocol of ``furuta_hw/PROTOCOL.md``
(HELLO/HELLO_ACK, one SAMPLE per 1 ms timer tick, COMMAND applied at once and held, the
board watchdog that outputs 0 and latches WATCHDOG_TRIPPED) it runs the simulator's rig
model ``furuta_core.rig.RigSimulation``: nonlinear plant, arm friction, encoder,
tachometer, potentiometer and DAC, with the simulator's parameters (paper.yaml, ``--params``,
``--set``).

Timing: the board timer runs on CLOCK_MONOTONIC with absolute deadlines (sleeping in
``select`` until the next tick, reading commands meanwhile). If the process falls behind,
what the PC sent meanwhile is read first and the missed ticks are run at once (their
samples go out as a burst, as from a late USB read). More than 20 ticks behind means the
host stalled the emulator: those ticks are skipped (their samples are missing, a seq gap
with TX_OVERRUN; the plant pauses; the watchdog does not count them while the link is up),
so the board's time stays on the wall clock.
The plant integrates each period with the DAC output in force at its end, like the
simulator node in realtime mode.

The operator holds the pendulum at its initial state (``--initial-theta``) until the first
COMMAND that enables the amplifier (``--no-hold``: the plant runs from the first handshake).

``--lockstep``: no wall-clock timer while a session streams. Sample k + 1 is taken (the plant
advanced over [t_k, t_k + h] with the output in force, the watchdog ticked) when the COMMAND
for sample k has arrived, or ``--lockstep-timeout`` s of wall time after sample k was sent
(counted as a lockstep miss), so a run does not depend on how fast the PC answers. A sample
the emulator itself dropped or corrupted cannot be answered: the next follows one period
later. While the link is down (stalled, unplugged) the timer runs the board as in realtime.
While the operator holds the pendulum the board samples at most once per period and repeats
the measurement it took first (noise included), so however long the PC's start-up takes, the
run from the release on is the simulator's lockstep run from its sample 0 (same seed, same
noise). The driver needs ``sample_timeout`` above the lockstep timeout (else it takes a slow
answer for a stalled board and sends a new HELLO). ``--trace FILE`` writes, per sample after
the release, the applied output and the true plant state (CSV), to compare with the simulator.

Fault injection (times in s of board time since the first HELLO_ACK): ``--corrupt`` and
``--drop`` a fraction of the SAMPLE frames on the wire, ``--stall-at/--stall-for`` (the link
stops both ways, the board's timer and watchdog keep running), ``--disconnect-at/
--disconnect-for`` (the pty is closed and the link removed, then a new pty appears at the
same link: an unplug and re-plug of a self-powered board), ``--fault-at/--fault-for``
(BOARD_FAULT, latched), ``--deaf-at/--deaf-for`` (the board hears nothing the PC sends, a
PC that stopped sending or a broken RX line: samples go on, the watchdog trips); SIGUSR1
unplugs at once (for ``--disconnect-for``). Events go to stderr, one line each, with the
board time. ``--faults-after-release``: the fault times count from the release (the first
enabled command) instead; with ``--lockstep`` a fault then comes at a given sample of the
run, ``--fault-at 0.3`` at sample 300 after the release (trace row k = 300), whatever the
PC's start-up took. While the link is stalled, unplugged or deaf, the lockstep board runs on
its timer (the PC cannot answer), so the durations are board time at the wall clock's pace
and the watchdog trips at an exact tick.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import random
import select
import signal
import sys
import time
import tty
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import yaml

from furuta_core.errors import FurutaError
from furuta_core.params import NODE_SPECS, read_params_file, resolve
from furuta_core.realtime import PRESET_TIMER_SLACK_NS, RealtimeSettings, apply_realtime
from furuta_core.rig import RigSimulation
from furuta_core.sensors import RawSample

from .protocol import (
    ADC_BITS,
    DAC_BITS,
    DAC_LSB_V,
    DEFAULT_WATCHDOG_MS,
    MAGIC,
    NO_COMMAND,
    PROTOCOL_VERSION,
    SEQ_MODULUS,
    AckStatus,
    Command,
    ForeignHandshake,
    FrameType,
    Hello,
    HelloAck,
    Sample,
    SampleFlag,
    StreamDecoder,
    encode,
)

#: Ticks the emulator may fall behind and still run them all (samples sent as a burst);
#: beyond that the host stalled it and the ticks are skipped.
MAX_BURST = 20
#: Firmware id in HELLO_ACK.
FIRMWARE = 'furuta-emu 1.0'
#: Board watchdogs v1 firmware accepts (ms).
WATCHDOG_RANGE = (2, 1000)
#: --lockstep: wall time (s) to wait for the command of a sample before going on (a miss).
LOCKSTEP_TIMEOUT = 1.0
#: --realtime: SCHED_FIFO priority, above every loop node's (furuta_core.realtime.preset)
BOARD_PRIORITY = 90
#: --trace: the CSV header (sample index since the release; u in V over the sample before,
#: applied through the DAC; the true state at the sample: rad, rad/s).
TRACE_HEADER = 'k,u,phi,phi_dot,theta,theta_dot'


@dataclass
class FaultPlan:
    """What to break and when (fractions in [0, 1]; times in s since the first HELLO_ACK)."""

    corrupt: float = 0.0
    drop: float = 0.0
    stall_at: float | None = None
    stall_for: float = 0.0
    disconnect_at: float | None = None
    disconnect_for: float = 0.0
    fault_at: float | None = None
    fault_for: float = 0.5
    deaf_at: float | None = None
    deaf_for: float = 0.0
    #: the times count from the release (first enabled command), not the first HELLO_ACK
    after_release: bool = False


class Pty:
    """A pseudo-terminal in raw mode: our master end, the slave path for the driver."""

    def __init__(self, link: Path | None) -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)      # no echo, no CR/LF translation: a binary link
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self._slave)
        self.link = link
        if link is not None:
            tmp = link.with_name(f'.{link.name}.{os.getpid()}.tmp')
            try:
                tmp.unlink()
            except FileNotFoundError:
                pass
            os.symlink(self.path, tmp)
            os.replace(tmp, link)     # atomic: the link never dangles while we run

    def close(self) -> None:
        """Close both ends (the driver sees a hang-up) and remove the link if it is ours."""
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        if self.link is not None:
            try:
                if os.readlink(self.link) == self.path:
                    self.link.unlink()
            except OSError:
                pass


@dataclass
class Session:
    """Board state of one HELLO_ACK'd session."""

    watchdog_ticks: int
    last_cmd_tick: int
    seq: int = 0
    cmd_seq: int = NO_COMMAND
    amp: bool = False
    dac: int = 0
    tripped: bool = False
    tx_missed: bool = False


class BoardEmulator:
    """The board: protocol, timer, watchdog and faults around a RigSimulation."""

    def __init__(self, rig: RigSimulation, plan: FaultPlan, *, link: Path | None = None,
                 watchdog_ms: int = DEFAULT_WATCHDOG_MS, firmware: str = FIRMWARE,
                 protocol_version: int = PROTOCOL_VERSION, hold: bool = True,
                 seed: int = 0, out: TextIO = sys.stdout, log: TextIO | None = sys.stderr,
                 lockstep: bool = False, lockstep_timeout: float = LOCKSTEP_TIMEOUT,
                 trace: TextIO | None = None) -> None:
        self.rig = rig
        self.plan = plan
        self.link = link
        self.period_ns = rig.period_ns
        self.period_us = round(rig.period_ns / 1000)
        self.default_watchdog_ms = watchdog_ms
        self.firmware = firmware
        self.protocol_version = protocol_version
        self.held = hold
        self._rng = random.Random(seed)
        self._out = out
        self._log = log
        self._stop = False
        self.pty: Pty | None = None
        self.decoder = StreamDecoder()
        self._rx_errors_seen = 0
        self._rx_error = False
        self.session: Session | None = None
        self.tick = 0
        self.t0_tick: int | None = None
        self.stalled = False
        self._stall_done = False
        self._disconnect_state = 0    # 0 before, 1 unplugged, 2 re-plugged
        self._unplug_requested = False
        self._fault_state = 0         # 0 before, 1 cause present, 2 cause gone
        self.deaf = False
        self._deaf_done = False
        self.release_tick: int | None = None
        self.fault_latched = False
        # counters (printed at exit)
        self.sessions = 0
        self.samples_sent = 0
        self.samples_unsent = 0
        self.dropped = 0
        self.corrupted = 0
        self.commands = 0
        self.enable_ignored = 0
        self.watchdog_trips = 0
        self.late_ticks = 0
        self.skipped_ticks = 0
        self.unheard = 0
        self._late_logged = 0
        # lockstep (see the module docstring)
        self.lockstep = lockstep
        self.lockstep_timeout_ns = round(lockstep_timeout * 1e9)
        self.lockstep_misses = 0
        self._sent_ns = 0             # wall time the last sample was taken
        self._await_seq = -1          # seq of that sample, while its command is awaited
        self._answered = True
        self._unanswerable = False    # that sample never reached the PC intact
        self._held_raw: RawSample | None = None
        self._trace = trace
        self._released_k = 0          # samples since the release (--trace)

    # --- log ------------------------------------------------------------------------

    def board_time(self) -> float | None:
        """Seconds since the first HELLO_ACK (None before it)."""
        if self.t0_tick is None:
            return None
        return (self.tick - self.t0_tick) * self.period_ns * 1e-9

    def event(self, text: str) -> None:
        """One line on the event log: the board time and what happened."""
        if self._log is None:
            return
        t = self.board_time()
        when = 't=idle   ' if t is None else f't={t:8.3f} s'
        print(f'board-emulator [{when}] {text}', file=self._log, flush=True)

    # --- main loop ------------------------------------------------------------------

    def stop(self, *_: Any) -> None:
        """Ask the loop to end (signal handler)."""
        self._stop = True

    def unplug_now(self, *_: Any) -> None:
        """Unplug at the next tick for ``disconnect_for`` s (SIGUSR1 handler)."""
        self._unplug_requested = True

    def run(self) -> int:
        """Run until stop(); returns the exit code (0)."""
        self._plug()
        period = self.period_ns
        next_ns = time.monotonic_ns() + period
        try:
            while not self._stop:
                now = time.monotonic_ns()
                if self.lockstep and self._streaming():
                    wait_ns = self._lockstep_wait_ns(now)
                    if wait_ns <= 0:
                        self._lockstep_tick()
                        next_ns = time.monotonic_ns() + period   # the timer takes over here
                    else:
                        self._wait(min(wait_ns * 1e-9, 0.1))
                    continue
                if now >= next_ns:
                    due = (now - next_ns) // period + 1
                    next_ns += due * period
                    if due > 1:
                        # late (CPU load): what the PC sent meanwhile came in time on a
                        # real board, so handle it before the ticks that are due
                        self._wait(0.0)
                        self.late_ticks += due - 1
                    if due > MAX_BURST:
                        self._skip(due - 1)
                        due = 1
                    for _ in range(due):
                        self._tick()
                    continue
                self._wait(min((next_ns - now) * 1e-9, 0.1))
        finally:
            if self.pty is not None:
                self.pty.close()
                self.pty = None
            self.event(f'exit: {self.sessions} sessions, {self.samples_sent} samples sent, '
                       f'{self.samples_unsent} not sent, {self.dropped} dropped, '
                       f'{self.corrupted} corrupted, {self.commands} commands, '
                       f'{self.decoder.stats().errors} bad frames received, '
                       f'{self.watchdog_trips} watchdog trips, {self.late_ticks} late ticks, '
                       f'{self.skipped_ticks} skipped, {self.unheard} frames unheard'
                       + (f', {self.lockstep_misses} lockstep misses' if self.lockstep else ''))
        return 0

    def _streaming(self) -> bool:
        """A session is on and the link is up: the PC can answer samples."""
        return (self.session is not None and self.pty is not None and not self.stalled
                and not self.deaf)

    def _lockstep_wait_ns(self, now: int) -> int:
        """ns until the next lockstep sample is due (<= 0: now)."""
        if self._unanswerable or (self.held and self._answered):
            return self._sent_ns + self.period_ns - now
        if self._answered:
            return 0
        return self._sent_ns + self.lockstep_timeout_ns - now

    def _lockstep_tick(self) -> None:
        if not (self._answered or self._unanswerable):
            self.lockstep_misses += 1
            now = time.monotonic_ns()
            if now - self._late_logged > 1_000_000_000:
                self._late_logged = now
                self.event(f'lockstep: no command for seq {self._await_seq} within '
                           f'{self.lockstep_timeout_ns * 1e-9:g} s: going on with the output '
                           f'held ({self.lockstep_misses} misses)')
        self._tick()

    def _plug(self) -> None:
        self.pty = Pty(self.link)
        self.decoder = StreamDecoder()
        self._rx_errors_seen = 0
        print(self.pty.path, file=self._out, flush=True)
        where = f' (link {self.link} -> {self.pty.path})' if self.link else ''
        self.event(f'pty {self.pty.path}{where}')

    def _unplug(self) -> None:
        if self.pty is not None:
            self.pty.close()
            self.pty = None

    def _wait(self, timeout: float) -> None:
        """Sleep up to ``timeout`` s, handling whatever the PC sends meanwhile."""
        pty = self.pty
        if pty is None or self.stalled:
            time.sleep(timeout)
            return
        try:
            ready, _, _ = select.select([pty.master], [], [], timeout)
        except InterruptedError:
            return
        if not ready:
            return
        while True:
            try:
                data = os.read(pty.master, 4096)
            except BlockingIOError:
                break
            except OSError:      # EIO: no slave end open right now
                time.sleep(timeout)
                break
            if not data:
                break
            for frame in self.decoder.feed(data):
                self._on_frame(frame)
            if len(data) < 4096:
                break
        errors = self.decoder.stats().errors
        if errors != self._rx_errors_seen:
            self._rx_errors_seen = errors
            self._rx_error = True

    def _write(self, data: bytes) -> bool:
        pty = self.pty
        if pty is None or self.stalled:
            return False
        try:
            return os.write(pty.master, data) == len(data)
        except OSError:           # buffer full (nobody reads) or no slave end
            return False

    # --- received frames ------------------------------------------------------------

    def _on_frame(self, frame: object) -> None:
        if self.deaf:
            self.unheard += 1          # --deaf-at: nothing the PC sends reaches the board
            return
        if isinstance(frame, Hello):
            self._on_hello(frame)
        elif isinstance(frame, ForeignHandshake) and frame.frame_type == FrameType.HELLO \
                and frame.magic == MAGIC:
            self._set_output(False, 0)
            self.session = None
            self._write(encode(self._ack(AckStatus.VERSION_UNSUPPORTED, 0)))
            self.event(f'HELLO for protocol v{frame.protocol_version} refused: '
                       f'VERSION_UNSUPPORTED (board speaks v{PROTOCOL_VERSION})')
        elif isinstance(frame, Command):
            self._on_command(frame)
        else:
            self._rx_error = True   # a frame the board does not expect

    def _ack(self, status: int, watchdog_ms: int) -> HelloAck:
        return HelloAck(status=status, sample_period_us=self.period_us,
                        watchdog_ms=watchdog_ms,
                        counts_per_rev=self.rig.sensors.encoder.counts_per_rev,
                        adc_bits=ADC_BITS, dac_bits=DAC_BITS, firmware=self.firmware)

    def _on_hello(self, hello: Hello) -> None:
        self._set_output(False, 0)   # any state: stop output and streaming
        self.session = None
        if self.protocol_version != PROTOCOL_VERSION:
            rest = self._ack(AckStatus.OK, self.default_watchdog_ms).payload()[5:]
            self._write(encode(ForeignHandshake(FrameType.HELLO_ACK, MAGIC,
                                                self.protocol_version, rest)))
            self.event(f'HELLO answered as a protocol v{self.protocol_version} board')
            return
        wd = hello.watchdog_ms or self.default_watchdog_ms
        if hello.sample_period_us not in (0, self.period_us) \
                or not WATCHDOG_RANGE[0] <= wd <= WATCHDOG_RANGE[1]:
            self._write(encode(self._ack(AckStatus.SETTINGS_REJECTED, wd)))
            self.event(f'HELLO refused: SETTINGS_REJECTED (asked {hello.sample_period_us} us, '
                       f'{hello.watchdog_ms} ms; runs {self.period_us} us, watchdog '
                       f'{WATCHDOG_RANGE[0]}..{WATCHDOG_RANGE[1]} ms)')
            return
        if self._fault_state == 1:
            self._write(encode(self._ack(AckStatus.BOARD_FAULT, wd)))
            self.event('HELLO refused: BOARD_FAULT (self-test fails while the fault lasts)')
            return
        self.fault_latched = False
        if not self._write(encode(self._ack(AckStatus.OK, wd))):
            self.event('HELLO_ACK could not be sent')
            return
        self.session = Session(watchdog_ticks=max(1, round(wd * 1e6 / self.period_ns)),
                               last_cmd_tick=self.tick)
        self._answered, self._unanswerable = True, False   # lockstep: sample 0 is due
        self._sent_ns = time.monotonic_ns()
        self.sessions += 1
        if self.t0_tick is None:
            self.t0_tick = self.tick
        self.event(f'session {self.sessions} started: {self.period_us} us, watchdog {wd} ms'
                   + (', lockstep' if self.lockstep else ''))

    def _on_command(self, cmd: Command) -> None:
        s = self.session
        if s is None:
            return                   # an idle board ignores commands
        self.commands += 1
        s.last_cmd_tick = self.tick
        s.cmd_seq = cmd.seq
        if cmd.seq == self._await_seq:
            self._answered = True     # lockstep: the next sample may be taken
        if not cmd.enable:
            self._set_output(False, 0)
            if s.tripped:
                s.tripped = False
                self.event('WATCHDOG_TRIPPED cleared (command with ENABLE clear)')
            if self.fault_latched and self._fault_state != 1:
                self.fault_latched = False
                self.event('BOARD_FAULT cleared (command with ENABLE clear)')
            return
        if s.tripped or self.fault_latched:
            self.enable_ignored += 1   # latched: output stays 0 until ENABLE clear
            return
        self._set_output(True, cmd.dac)
        if self.held:
            self.held = False
            self.release_tick = self.tick
            self.event('first enabled command: the operator lets go of the pendulum')

    def _set_output(self, amp: bool, dac: int) -> None:
        s = self.session
        if s is None:
            return                   # no session: the output is 0 already
        if amp != s.amp:
            self.event('amplifier enabled' if amp else 'amplifier disabled, output 0')
        s.amp, s.dac = amp, dac if amp else 0

    # --- timer tick -----------------------------------------------------------------

    def _skip(self, ticks: int) -> None:
        """The host stalled this process for ``ticks`` periods: skip them, pause the plant.

        The board time and ``seq`` go on (the samples are missing, TX_OVERRUN), so stamps
        stay on the wall clock, and the fault schedule runs. While the link is up, the
        watchdog does not count the skipped ticks (the PC could not be heard); while it is
        unplugged or stalled it does, at the right tick.
        """
        self.skipped_ticks += ticks
        for _ in range(ticks):
            self.tick += 1
            self._faults()
            s = self.session
            if s is None:
                continue
            if self.pty is not None and not self.stalled:
                s.last_cmd_tick += 1
            self._watchdog(s)
            s.seq = (s.seq + 1) % SEQ_MODULUS
            s.tx_missed = True
            self.samples_unsent += 1
        now = time.monotonic_ns()
        if now - self._late_logged > 1_000_000_000:
            self._late_logged = now
            self.event(f'the host stalled the emulator for {ticks} ms: samples skipped '
                       '(TX_OVERRUN), plant paused')

    def _watchdog(self, s: Session) -> None:
        if not s.tripped and self.tick - s.last_cmd_tick >= s.watchdog_ticks:
            s.tripped = True
            self.watchdog_trips += 1
            last = (s.last_cmd_tick - (self.t0_tick or 0)) * self.period_ns * 1e-9
            self._set_output(False, 0)
            self.event(f'WATCHDOG_TRIPPED: no valid command for {s.watchdog_ticks} ms '
                       f'(last at t={last:.3f} s); output 0, amplifier disabled')

    def _tick(self) -> None:
        self.tick += 1
        self._faults()
        s = self.session
        if s is not None:
            self._watchdog(s)
        u = s.dac * DAC_LSB_V if s is not None and s.amp else 0.0
        if not self.held:
            self.rig.advance(u)
            if self._trace is not None:
                self._released_k += 1
                x = self.rig.truth
                self._trace.write(f'{self._released_k},{self.rig.applied_u!r},{x.phi!r},'
                                  f'{x.phi_dot!r},{x.theta!r},{x.theta_dot!r}\n')
        if s is None:
            return
        if self.lockstep and self.held:
            if self._held_raw is None:       # the one measurement of the held pendulum
                self._held_raw = self.rig.measure().raw
            raw = self._held_raw
        else:
            raw = self.rig.measure().raw
        flags = 0
        if s.amp:
            flags |= SampleFlag.AMP_ENABLED
        if s.tripped:
            flags |= SampleFlag.WATCHDOG_TRIPPED
        if self.rig.sensors.saturated(raw):
            flags |= SampleFlag.ADC_SATURATED
        if self.fault_latched:
            flags |= SampleFlag.BOARD_FAULT
        if self._rx_error:
            flags |= SampleFlag.RX_ERROR
        if s.tx_missed:
            flags |= SampleFlag.TX_OVERRUN
        sample = Sample(seq=s.seq, encoder=raw.encoder, tach=raw.tach, pot=raw.pot,
                        flags=int(flags), dac_out=s.dac if s.amp else 0, cmd_seq=s.cmd_seq)
        s.seq = (s.seq + 1) % SEQ_MODULUS
        data = encode(sample)
        self._sent_ns = time.monotonic_ns()
        self._await_seq, self._answered, self._unanswerable = sample.seq, False, True
        if self.pty is None or self.stalled:
            s.tx_missed = True
            self.samples_unsent += 1
            return
        plan = self.plan
        if plan.drop and self._rng.random() < plan.drop:
            self.dropped += 1          # lost on the wire: the board does not know
            self._rx_error = False
            return
        self._unanswerable = False
        if plan.corrupt and self._rng.random() < plan.corrupt:
            buf = bytearray(data)
            i = self._rng.randrange(len(buf) - 1)      # never the delimiter
            buf[i] ^= 1 << self._rng.randrange(8)
            data = bytes(buf)
            self.corrupted += 1
            self._unanswerable = True
        if self._write(data):
            self.samples_sent += 1
            s.tx_missed = False
            self._rx_error = False
        else:
            s.tx_missed = True
            self.samples_unsent += 1
            self._unanswerable = True

    def _faults(self) -> None:
        p = self.plan
        start = self.release_tick if p.after_release else self.t0_tick
        if start is None:
            return
        t = (self.tick - start) * self.period_ns * 1e-9
        if self._unplug_requested and self._disconnect_state != 1:
            self._unplug_requested = False
            p.disconnect_at = t            # SIGUSR1: unplug now
            self._disconnect_state = 0
        if p.stall_at is not None and not self._stall_done:
            if not self.stalled and t >= p.stall_at:
                self.stalled = True
                self.event(f'link stalled for {p.stall_for:g} s (nothing sent or read)')
            elif self.stalled and t >= p.stall_at + p.stall_for:
                self.stalled = False
                self._stall_done = True
                self.event('link resumed')
        if p.disconnect_at is not None:
            if self._disconnect_state == 0 and t >= p.disconnect_at:
                self._disconnect_state = 1
                self._unplug()
                self.event(f'unplugged for {p.disconnect_for:g} s (pty closed, link removed)')
            elif self._disconnect_state == 1 and t >= p.disconnect_at + p.disconnect_for:
                self._disconnect_state = 2
                self._plug()
                self.event('plugged in again')
        if p.deaf_at is not None and not self._deaf_done:
            if not self.deaf and t >= p.deaf_at:
                self.deaf = True
                self.event(f'deaf for {p.deaf_for:g} s (the board hears no frame; samples go '
                           'on)')
            elif self.deaf and t >= p.deaf_at + p.deaf_for:
                self.deaf = False
                self._deaf_done = True
                self.event(f'hearing again ({self.unheard} frames unheard)')
        if p.fault_at is not None:
            if self._fault_state == 0 and t >= p.fault_at:
                self._fault_state = 1
                self.fault_latched = True
                self._set_output(False, 0)
                self.event(f'BOARD_FAULT raised (amplifier fault for {p.fault_for:g} s); '
                           'output 0, amplifier disabled')
            elif self._fault_state == 1 and t >= p.fault_at + p.fault_for:
                self._fault_state = 2
                self.event('fault cause gone; BOARD_FAULT stays latched until a command '
                           'with ENABLE clear')


# --- command line -------------------------------------------------------------------


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f'{v:g} is outside [0, 1]')
    return v


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not (math.isfinite(v) and v >= 0.0):
        raise argparse.ArgumentTypeError(f'{v:g} s must be >= 0')
    return v


def build_parser() -> argparse.ArgumentParser:
    """The board-emulator's command line."""
    parser = argparse.ArgumentParser(
        prog='furuta board-emulator',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Emulate the Furuta rig's board on a pseudo-terminal: the board\n"
                    'protocol (furuta_hw/PROTOCOL.md) in front of the simulated rig (plant,\n'
                    'friction, sensors, DAC) at 1 kHz. Prints the pty path on stdout (again\n'
                    'after each emulated re-plug); events go to stderr, one line each.\n'
                    'Stop with Ctrl-C or SIGTERM.',
        epilog='example:\n'
               '  furuta board-emulator --link /tmp/furuta-board --initial-theta 0.02 &\n'
               '  python -m furuta_hw.driver_node --ros-args -p port:=/tmp/furuta-board\n'
               '\nFault times are seconds of board time since the first HELLO_ACK (the\n'
               'driver connecting), or since the release with --faults-after-release;\n'
               '`kill -USR1 PID` unplugs at once. The pendulum is\n'
               'held at its initial state until the first command that enables the\n'
               'amplifier, unless --no-hold.')
    parser.add_argument('--link', type=Path, metavar='PATH',
                        help='keep PATH a symlink to the pty (replaced atomically, removed '
                             'at exit)')
    rig = parser.add_argument_group('the simulated rig (simulator parameters)')
    rig.add_argument('--params', type=Path, metavar='FILE',
                     help='ROS parameter file; its simulator section is used (default: '
                          'furuta_bringup/config/paper.yaml)')
    rig.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                     help='one simulator parameter, YAML value, e.g. friction.law=lugre '
                          '(repeatable)')
    rig.add_argument('--seed', type=int, default=None,
                     help='seed of the sensor noise and of the fault injection')
    rig.add_argument('--initial-theta', type=float, default=None, metavar='RAD',
                     help='initial pendulum angle (rad, 0 = upright); the default is the '
                          "simulator's initial_state")
    rig.add_argument('--no-hold', action='store_true',
                     help='let the plant run from the first handshake instead of holding '
                          'the pendulum until the first enabled command')
    board = parser.add_argument_group('the board')
    board.add_argument('--lockstep', action='store_true',
                       help='take sample k + 1 when the command for sample k has arrived, not '
                            'on the 1 kHz timer (deterministic tests; run the driver with '
                            'sample_timeout above --lockstep-timeout)')
    board.add_argument('--lockstep-timeout', type=_seconds, default=LOCKSTEP_TIMEOUT,
                       metavar='S',
                       help='--lockstep: wall time to wait for a command before going on '
                            'without it, a lockstep miss (default: %(default)s s)')
    board.add_argument('--realtime', action='store_true',
                       help=f'SCHED_FIFO {BOARD_PRIORITY} (above every loop node of furuta run '
                            "--realtime: a real board does not share the PC's CPUs), mlockall, "
                            '1 us timer slack; what is not permitted is skipped with one line '
                            'saying why')
    board.add_argument('--trace', type=Path, metavar='FILE',
                       help='write the applied output and the true plant state of every '
                            f'sample after the release to FILE (CSV: {TRACE_HEADER})')
    board.add_argument('--watchdog-ms', type=int, default=DEFAULT_WATCHDOG_MS, metavar='MS',
                       help='board watchdog when the HELLO asks for the default '
                            '(default: %(default)s)')
    board.add_argument('--firmware', default=FIRMWARE,
                       help='firmware id reported in HELLO_ACK (default: %(default)r)')
    board.add_argument('--protocol-version', type=int, default=PROTOCOL_VERSION, metavar='N',
                       help='answer HELLO as a board of protocol version N (a mismatched '
                            'board; default: %(default)s)')
    faults = parser.add_argument_group('fault injection (board time since the first '
                                       'HELLO_ACK)')
    faults.add_argument('--corrupt', type=_fraction, default=0.0, metavar='FRACTION',
                        help='flip one bit in this fraction of the SAMPLE frames')
    faults.add_argument('--drop', type=_fraction, default=0.0, metavar='FRACTION',
                        help='lose this fraction of the SAMPLE frames on the wire')
    faults.add_argument('--stall-at', type=_seconds, metavar='S',
                        help='the link stops both ways at S (timer and watchdog go on)')
    faults.add_argument('--stall-for', type=_seconds, default=0.2, metavar='S',
                        help='length of the stall (default: %(default)s s)')
    faults.add_argument('--disconnect-at', type=_seconds, metavar='S',
                        help='unplug at S: close the pty and remove the link')
    faults.add_argument('--disconnect-for', type=_seconds, default=1.0, metavar='S',
                        help='then a new pty appears at the same link after S s (default: '
                             '%(default)s); SIGUSR1 unplugs at once for as long')
    faults.add_argument('--fault-at', type=_seconds, metavar='S',
                        help='raise BOARD_FAULT (latched) at S')
    faults.add_argument('--fault-for', type=_seconds, default=0.5, metavar='S',
                        help="how long the fault's cause lasts (default: %(default)s s)")
    faults.add_argument('--deaf-at', type=_seconds, metavar='S',
                        help='from S the board hears nothing the PC sends (samples go on; '
                             'the watchdog trips)')
    faults.add_argument('--deaf-for', type=_seconds, default=0.2, metavar='S',
                        help='how long the board is deaf (default: %(default)s s)')
    faults.add_argument('--faults-after-release', action='store_true',
                        help='count the fault times from the release (the first enabled '
                             'command) instead of the first HELLO_ACK: with --lockstep, '
                             'S s is sample S/h of the run')
    parser.add_argument('--quiet', action='store_true', help='no event log on stderr')
    return parser


def rig_values(params: Path | None, sets: Sequence[str], seed: int | None,
               initial_theta: float | None) -> dict[str, Any]:
    """Simulator parameter values for the rig (raises FurutaError naming the bad one)."""
    known = {s.name for s in NODE_SPECS['simulator']}
    overrides: dict[str, Any] = {}
    if params is not None:
        tree = read_params_file(params)
        section: Mapping[str, Any] = tree.get('simulator', tree.get('/**', {}))
        overrides.update({k: v for k, v in section.items() if k in known})
    for item in sets:
        name, sep, text = item.partition('=')
        if not sep or not name:
            raise FurutaError(f'--set {item!r}: expected NAME=VALUE, e.g. friction.law=lugre')
        if name.startswith('simulator.'):
            name = name[len('simulator.'):]
        if name not in known:
            raise FurutaError(f'--set {item!r}: the simulator has no parameter {name!r}; '
                              f'it has {", ".join(sorted(known))}')
        try:
            overrides[name] = yaml.safe_load(text)
        except yaml.YAMLError:
            raise FurutaError(f'--set {item!r}: the value is not valid YAML') from None
    if seed is not None:
        overrides['seed'] = seed
    values = resolve('simulator', overrides)
    if initial_theta is not None:
        x0 = list(values['initial_state']) or [0.0] * 4  # type: ignore[arg-type]
        x0[2] = initial_theta
        values = resolve('simulator', {**overrides, 'initial_state': x0})
    return values


def main(argv: Sequence[str] | None = None) -> int:
    """Run the board emulator until SIGINT/SIGTERM; 0 on a clean exit, 2 on a bad option."""
    parser = build_parser()
    opts = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    if opts.link is not None and opts.link.exists() and not opts.link.is_symlink():
        parser.error(f'--link {opts.link} exists and is not a symlink; choose another path')
    if not 0 <= opts.protocol_version <= 255:
        parser.error(f'--protocol-version {opts.protocol_version} is outside 0..255')
    if not WATCHDOG_RANGE[0] <= opts.watchdog_ms <= WATCHDOG_RANGE[1]:
        parser.error(f'--watchdog-ms {opts.watchdog_ms} is outside {WATCHDOG_RANGE[0]}..'
                     f'{WATCHDOG_RANGE[1]}')
    try:
        HelloAck(0, 1000, 50, 1000, 12, 12, opts.firmware)
    except ValueError as exc:
        parser.error(f'--firmware: {exc}')
    try:
        rig = RigSimulation(rig_values(opts.params, opts.set, opts.seed, opts.initial_theta))
    except FurutaError as exc:
        print(f'furuta board-emulator: error: {exc}', file=sys.stderr)
        return 2
    plan = FaultPlan(corrupt=opts.corrupt, drop=opts.drop, stall_at=opts.stall_at,
                     stall_for=opts.stall_for, disconnect_at=opts.disconnect_at,
                     disconnect_for=opts.disconnect_for, fault_at=opts.fault_at,
                     fault_for=opts.fault_for, deaf_at=opts.deaf_at, deaf_for=opts.deaf_for,
                     after_release=opts.faults_after_release)
    if opts.lockstep_timeout <= 0.0:
        parser.error('--lockstep-timeout must be > 0 s')
    seed = opts.seed if opts.seed is not None else 0
    try:
        trace = None if opts.trace is None else open(opts.trace, 'w')  # noqa: SIM115
    except OSError as exc:
        print(f'furuta board-emulator: error: --trace {opts.trace}: {exc}', file=sys.stderr)
        return 2
    emulator = BoardEmulator(rig, plan, link=opts.link, watchdog_ms=opts.watchdog_ms,
                             firmware=opts.firmware, protocol_version=opts.protocol_version,
                             hold=not opts.no_hold, seed=seed + 1,
                             log=None if opts.quiet else sys.stderr, lockstep=opts.lockstep,
                             lockstep_timeout=opts.lockstep_timeout, trace=trace)
    if opts.realtime:
        report = apply_realtime(RealtimeSettings(BOARD_PRIORITY, frozenset(),
                                                 PRESET_TIMER_SLACK_NS, True))
        for warning in report.warnings:
            print(f'furuta board-emulator: realtime: {warning}', file=sys.stderr)
        if report.applied and not opts.quiet:
            print(f'furuta board-emulator: realtime: {report.applied_text()}', file=sys.stderr)
    # the imports' objects out of the collector's sight: a full collection is a stall of
    # the board's 1 kHz timer (3.5-6 ms here, idle)
    gc.collect()
    gc.freeze()
    signal.signal(signal.SIGINT, emulator.stop)
    signal.signal(signal.SIGTERM, emulator.stop)
    signal.signal(signal.SIGUSR1, emulator.unplug_now)
    try:
        if trace is not None:
            print(TRACE_HEADER, file=trace)
        return emulator.run()
    except OSError as exc:
        print(f'furuta board-emulator: error: {exc}', file=sys.stderr)
        return 1
    finally:
        if trace is not None:
            trace.close()


if __name__ == '__main__':
    raise SystemExit(main())
