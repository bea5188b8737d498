"""The driver's BoardSession without ROS: stamps, watchdogs, gate, faults, counters, threads.

A scripted link stands in for the serial port: the test hands it frame bytes (through the
real StreamDecoder, so corrupted frames are counted as on the wire) and reads back every
frame the session wrote. Time is the test's own (``now_ns``, ``monotonic``), so nothing
here depends on how fast this machine runs, but for the thread tests, which assert
invariants and orderings, never durations.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from collections.abc import Iterator
from typing import Any

import pytest

from furuta_core.contract import DRIVE
from furuta_core.params import resolve
from furuta_hw import protocol as p
from furuta_hw.link import LinkLost
from furuta_hw.session import OK, BoardSession, DriverConfig, LinkState, ZeroRefused

H = 1_000_000            # ns, the sample period
T0 = 1_000_000_000_000   # ns, board sample 0 on the test's clock


class ScriptedLink:
    """The part of BoardLink the session uses, scripted by the test (thread-safe)."""

    def __init__(self, cfg: DriverConfig) -> None:
        self._lock = threading.Lock()
        self.ack = p.HelloAck(status=p.AckStatus.OK, sample_period_us=cfg.sample_period_us,
                              watchdog_ms=cfg.board_watchdog_ms,
                              counts_per_rev=cfg.calibration.counts_per_rev, adc_bits=12,
                              dac_bits=12, firmware='scripted')
        self.is_open = False
        self.decoder = p.StreamDecoder()
        self.inbox: deque[tuple[bytes, int]] = deque()   # (bytes, arrival ns) per read
        self.sent: list[p.Command] = []
        self.frames_sent = 0
        self.send_overruns = 0
        self.handshakes = 0
        self.lose_link = False
        self.refuse_handshake = False

    def open(self) -> None:
        self.is_open = True

    def close(self) -> None:
        self.is_open = False

    def handshake(self, hello: p.Hello, *, counts_per_rev: int | None,
                  should_stop: Any = None) -> p.HelloAck:
        self.handshakes += 1
        if self.refuse_handshake:
            from furuta_hw.link import HandshakeError
            raise HandshakeError('no HELLO_ACK (scripted)')
        return self.ack

    def read(self, timeout: float) -> tuple[list[p.Frame], int]:
        if self.lose_link:
            raise LinkLost('serial port scripted was disconnected (hang-up)')
        with self._lock:
            if not self.inbox:
                return [], 0
            data, arrival = self.inbox.popleft()
            return self.decoder.feed(data), arrival

    def send(self, frame: p.Command) -> bool:
        if not self.is_open:
            raise LinkLost('serial port scripted is closed')
        with self._lock:
            self.sent.append(frame)
            self.frames_sent += 1
        return True

    def stats(self) -> p.DecoderStats:
        with self._lock:
            return self.decoder.stats()


class Log:
    """Records what the session logs: (level, text)."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def _add(self, level: str, message: str) -> None:
        self.lines.append((level, message))

    def debug(self, message: str, **_: Any) -> None:
        self._add('debug', message)

    def info(self, message: str, **_: Any) -> None:
        self._add('info', message)

    def warn(self, message: str, **_: Any) -> None:
        self._add('warn', message)

    def error(self, message: str, **_: Any) -> None:
        self._add('error', message)

    def text(self) -> str:
        return '\n'.join(m for _, m in self.lines)


class Rig:
    """A session on a scripted link with the test's clock; samples and commands by hand."""

    def __init__(self, **params: Any) -> None:
        values = {'port': 'scripted', **{k.replace('__', '.'): v for k, v in params.items()}}
        self.cfg = DriverConfig.from_params(resolve('driver', values))
        self.link = ScriptedLink(self.cfg)
        self.log = Log()
        self.t_ns = T0
        self.published: list[tuple[int, float, float, float]] = []
        self.session = BoardSession(self.cfg, self.link, self._publish, self.log,  # type: ignore[arg-type]
                                    now_ns=lambda: self.t_ns,
                                    monotonic=lambda: self.t_ns * 1e-9)
        self.seq = 0
        self.session.connect()

    def _publish(self, stamp: int, phi: float, theta: float, phi_dot: float) -> None:
        self.published.append((stamp, phi, theta, phi_dot))

    def frame(self, flags: int = 0, pot: int = 2048, dac: int = 0,
              cmd_seq: int = p.NO_COMMAND) -> bytes:
        """The next SAMPLE's bytes (seq advances)."""
        s = p.Sample(seq=self.seq, encoder=0, tach=0, pot=pot, flags=flags, dac_out=dac,
                     cmd_seq=cmd_seq)
        self.seq += 1
        return p.encode(s)

    def sample(self, n: int = 1, **fields: Any) -> int:
        """n samples, one per period, each read on its own; the newest stamp (ns)."""
        for _ in range(n):
            self.t_ns += H
            self.link.inbox.append((self.frame(**fields), self.t_ns))
            self.session.step()
        return self.session.latest_stamp_ns

    def command(self, u: float | None, authority: str = DRIVE,
                stamp: int | None = None) -> list[p.Command]:
        """What the session wrote for this command."""
        n = len(self.link.sent)
        self.session.command(self.session.latest_stamp_ns if stamp is None else stamp,
                             [] if u is None else [u], authority)
        return self.link.sent[n:]

    def report(self) -> dict[str, object]:
        return self.session.report()[2]


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    yield r
    r.session.close()


def is_stop(frame: p.Command) -> bool:
    return not frame.enable and frame.dac == 0


# --- stamps: commands only for samples this session issued and still current -----------


def test_a_command_for_the_newest_sample_drives_the_arm(rig: Rig) -> None:
    stamp = rig.sample(10)
    assert rig.published[-1][0] == stamp and len(rig.published) == 10
    (frame,) = rig.command(2.0)
    assert frame.enable and frame.seq == 9 and frame.dac == round(2.0 / p.DAC_LSB_V)
    report = rig.report()
    assert report['commands'] == 1 and report['latency_count'] == 1
    assert report['state'] == 'running' and rig.session.report()[0] == OK


def test_unknown_future_and_stale_stamps_are_refused_and_counted(rig: Rig) -> None:
    stamp = rig.sample(20)
    assert rig.command(1.0, stamp=stamp + 12345) == []             # never issued
    assert rig.command(1.0, stamp=stamp + H) == []                 # the next, not yet issued
    assert rig.session.unknown_stamp == 2
    # command_timeout is 5 ms: a sample 6 periods old is stale, 5 is not
    stamps = [s for s, *_ in rig.published]
    assert rig.command(1.0, stamp=stamps[-7]) == []
    assert rig.session.stale_commands == 1
    assert rig.command(1.0, stamp=stamps[-6])[0].enable
    # older than the command in force: stale too
    assert rig.command(1.0, stamp=stamps[-2])[0].enable
    assert rig.command(1.0, stamp=stamps[-3]) == []
    assert rig.session.stale_commands == 2
    # a sample older than the stamp table's memory is unknown
    rig.sample(300)
    assert rig.command(1.0, stamp=stamps[0]) == []
    assert rig.session.unknown_stamp == 3
    r = rig.report()
    assert r['unknown_stamp'] == 3 and r['stale_commands'] == 2 and r['commands'] == 2


def test_stamps_of_an_earlier_board_session_are_unknown(rig: Rig) -> None:
    old = rig.sample(10)
    rig.link.inbox.append((p.encode(rig.link.ack), rig.t_ns))     # the board restarts
    rig.seq = 0
    rig.session.step()
    assert rig.session.sessions == 2 and rig.session.rehandshakes == 1
    rig.sample(3)
    assert rig.command(1.0, stamp=old) == []
    assert rig.session.unknown_stamp == 1
    # and the output waits for a re-arm
    assert is_stop(rig.command(1.0)[0])
    assert 'new board session' in rig.session.inhibit()


def test_non_finite_or_missing_effort_is_refused(rig: Rig) -> None:
    rig.sample(3)
    for bad in (float('nan'), float('inf'), -float('inf'), None):
        assert rig.command(bad) == []
    assert rig.session.rejected == 4 and rig.report()['rejected_non_finite'] == 4


def test_clamp_limits_and_authority(rig: Rig) -> None:
    rig.sample(3)
    assert rig.command(25.0)[0].dac == 2047 and rig.session.clamped == 1
    (frame,) = rig.command(3.0, authority='waiting')
    assert is_stop(frame) and rig.session.disabled_commands == 1
    rig.sample(1, pot=4095)                         # theta ~ +pi/4 > limits.theta_max
    assert is_stop(rig.command(1.0)[0]) and rig.session.limit_zeroed == 1
    rig.sample(1)
    assert rig.command(1.0)[0].enable


# --- watchdogs ------------------------------------------------------------------------


def test_pc_watchdog_sends_0_once_the_command_is_older_than_command_timeout(rig: Rig) -> None:
    rig.sample(5)
    assert rig.command(1.0)[0].enable
    n = len(rig.link.sent)
    rig.sample(5)                     # 5 periods: still fresh (command_timeout 5 ms)
    assert len(rig.link.sent) == n and rig.session.watchdog_zeroed == 0
    rig.sample(3)
    stops = rig.link.sent[n:]
    assert len(stops) == 3 and all(is_stop(f) for f in stops)
    assert [f.seq for f in stops] == [10, 11, 12]
    r = rig.report()
    assert r['watchdog_zeroed'] == 3 and r['watchdog_events'] == 1
    assert 'PC watchdog' in rig.log.text()
    # a fresh command ends the event; the next silence is a second event
    assert rig.command(1.0)[0].enable
    rig.sample(7)
    assert rig.report()['watchdog_events'] == 2


def test_board_watchdog_trip_inhibits_until_the_controller_rearms(rig: Rig) -> None:
    rig.sample(3)
    assert rig.command(1.0)[0].enable
    rig.sample(1, flags=p.SampleFlag.WATCHDOG_TRIPPED)
    assert rig.session.board_watchdog_trips == 1
    assert 'board watchdog tripped' in rig.session.inhibit()
    assert is_stop(rig.command(1.0)[0]) and rig.session.inhibited == 1
    # leaving balancing while the board still shows the trip does not re-arm ...
    assert is_stop(rig.command(0.0, authority='waiting')[0])
    assert 'board watchdog tripped' in rig.session.inhibit()
    # ... once the trip is cleared (the stop frames unlatch it), it does
    rig.sample(1)
    assert is_stop(rig.command(0.0, authority='waiting')[0])
    assert rig.session.inhibit() == ''
    assert rig.command(1.0)[0].enable
    assert rig.report()['board_watchdog_trips'] == 1


def test_stall_then_a_new_hello_and_a_rearm() -> None:
    rig = Rig(sample_timeout=0.1)
    try:
        rig.sample(5)
        assert rig.command(1.0)[0].enable
        rig.t_ns += 150_000_000                        # 150 ms without a sample
        rig.session.step()
        assert rig.session.state == LinkState.STALLED
        assert rig.session.report()[0] == 1           # WARN
        rig.t_ns += 100_000_000                        # 250 ms: > 2 sample_timeout
        rig.session.step()
        assert rig.link.handshakes == 2 and rig.session.sessions == 2
        assert rig.session.state == LinkState.RUNNING and rig.session.rehandshakes == 1
        rig.seq = 0
        rig.sample(2)
        assert is_stop(rig.command(1.0)[0])
        assert 'new board session' in rig.session.inhibit()
    finally:
        rig.session.close()


def test_link_loss_disconnects_reconnects_and_waits_for_a_rearm() -> None:
    rig = Rig(retry_interval=0.05)
    try:
        rig.sample(5)
        assert rig.command(1.0)[0].enable
        rig.link.lose_link = True
        rig.session.step()
        assert rig.session.state == LinkState.DISCONNECTED and not rig.link.is_open
        level, state, r = rig.session.report()
        assert level == 2 and state == 'disconnected' and r['disconnects'] == 1
        assert rig.command(1.0) == []              # nothing can be written: closed
        rig.link.lose_link = False
        rig.session.step()                         # retry_interval, then open + HELLO
        assert rig.session.state == LinkState.RUNNING and rig.session.reconnects == 1
        rig.seq = 0
        rig.sample(2)
        assert is_stop(rig.command(1.0)[0])
        assert 'link restored' in rig.session.inhibit()
        assert is_stop(rig.command(0.0, authority='waiting')[0])
        assert rig.command(1.0)[0].enable
    finally:
        rig.session.close()


def test_link_loss_without_reconnect_ends_the_session() -> None:
    rig = Rig(reconnect=False)
    rig.sample(2)
    rig.link.lose_link = True
    rig.session.step()
    assert 'reconnect is false' in rig.session.fatal
    rig.session.close()


# --- estop, faults, the way out --------------------------------------------------------


def test_estop_then_reset_then_rearm(rig: Rig) -> None:
    rig.sample(3)
    assert rig.command(1.0)[0].enable
    n = len(rig.link.sent)
    assert 'until ~/reset' in rig.session.estop()
    assert len(rig.link.sent) == n + 1 and is_stop(rig.link.sent[-1])   # at once
    assert is_stop(rig.command(1.0)[0])
    assert rig.session.report()[1] == 'estopped'
    ok, message = rig.session.reset()
    assert ok and 're-arms' in message
    assert is_stop(rig.command(1.0)[0]) and 're-arm' in rig.session.inhibit()
    assert is_stop(rig.command(1.0, authority='waiting')[0])
    assert rig.command(1.0)[0].enable
    assert rig.session.reset() == (True, 'nothing to reset')


def test_board_fault_zeroes_reports_error_and_needs_a_reset(rig: Rig) -> None:
    rig.sample(3)
    assert rig.command(1.0)[0].enable
    rig.sample(1, flags=p.SampleFlag.BOARD_FAULT)
    assert is_stop(rig.command(1.0)[0])
    level, state, r = rig.session.report()
    assert level == 2 and state == 'fault' and 'BOARD_FAULT' in str(r['output_inhibited'])
    assert r['board_faults'] == 1
    ok, message = rig.session.reset()
    assert not ok and 'still reports BOARD_FAULT' in message
    rig.sample(1)
    assert rig.session.reset()[0]
    assert is_stop(rig.command(1.0, authority='waiting')[0])
    assert rig.command(1.0)[0].enable


def test_stop_now_and_close_write_0_v_amplifier_off_then_ignore_commands(rig: Rig) -> None:
    rig.sample(3)
    assert rig.command(2.0)[0].enable
    rig.session.stop_now()
    assert is_stop(rig.link.sent[-1]) and rig.link.sent[-1].seq == 2
    assert rig.command(2.0)[0].enable            # stop_now is one frame, not a latch
    rig.session.close()
    assert is_stop(rig.link.sent[-1]) and not rig.link.is_open
    n = len(rig.link.sent)
    rig.session.command(rig.session.latest_stamp_ns, [2.0], DRIVE)
    assert len(rig.link.sent) == n
    rig.session.close()                           # idempotent


def test_zeroing_needs_samples_a_still_pendulum_and_no_drive() -> None:
    rig = Rig()
    try:
        with pytest.raises(ZeroRefused, match='no samples'):
            rig.session.zero_offsets()
        for k in range(100):
            rig.sample(1, pot=2048 + (k % 2) * 40)           # 40 codes of wobble
        with pytest.raises(ZeroRefused, match='not still'):
            rig.session.zero_offsets()
        rig.sample(100, pot=2100)
        rig.command(1.0)
        with pytest.raises(ZeroRefused, match='driven'):
            rig.session.zero_offsets()
        rig.t_ns += 300_000_000
        zero, offset, n = rig.session.zero_offsets()
        assert zero == 0 and n == 100
        assert offset == pytest.approx(rig.cfg.calibration.pot.step * 52, abs=1e-9)
    finally:
        rig.session.close()


# --- the serial line: corrupt frames, gaps, batches -------------------------------------


def test_corrupt_frames_are_refused_and_counted(rig: Rig) -> None:
    rig.sample(5)
    bad = bytearray(rig.frame())
    bad[3] ^= 0x01 if bad[3] != 0x01 else 0x02     # one flipped bit, never a delimiter
    rig.link.inbox.append((bytes(bad) + rig.frame(), rig.t_ns + H))
    rig.session.step()
    r = rig.report()
    assert r['samples'] == 6 and len(rig.published) == 6
    assert r['corrupted_frames'] == 1 and r['lost_samples'] == 1
    # two samples in one read: one batched
    rig.link.inbox.append((rig.frame() + rig.frame(), rig.t_ns + 3 * H))
    rig.session.step()
    assert rig.report()['batched_samples'] == 1 and rig.session.samples == 8


def test_a_parameter_change_applies_to_the_next_command(rig: Rig) -> None:
    rig.sample(3)
    values = {'port': 'scripted', 'limits.u_max': 1.0}
    rig.session.configure(DriverConfig.from_params(resolve('driver', values)))
    assert rig.command(2.0)[0].dac == round(1.0 / p.DAC_LSB_V)
    assert rig.session.clamped == 1


# --- threads ---------------------------------------------------------------------------


class GatedLink(ScriptedLink):
    """Holds the first enabled frame's write until the test opens the gate."""

    def __init__(self, cfg: DriverConfig) -> None:
        super().__init__(cfg)
        self.writing = threading.Event()
        self.gate = threading.Event()

    def send(self, frame: p.Command) -> bool:
        if frame.enable and not self.gate.is_set():
            self.writing.set()
            assert self.gate.wait(30.0)
        return super().send(frame)


def test_an_estop_cannot_slip_between_a_commands_check_and_its_write() -> None:
    """The frame is chosen and written under the session's lock: an estop that comes
    while an enabled frame is being written waits for it and its stop frame is the last
    word. Without the lock the estop would return first and the enabled frame would
    follow its stop frame to the board."""
    rig = Rig()
    link = GatedLink(rig.cfg)
    link.open()
    rig.link = link
    rig.session.link = link     # type: ignore[assignment]
    rig.sample(3)
    mark = len(link.sent)
    commander = threading.Thread(target=rig.command, args=(1.0,))
    commander.start()
    assert link.writing.wait(30.0)
    estop = threading.Thread(target=rig.session.estop)
    estop.start()
    estop.join(0.2)
    estopped_early = not estop.is_alive()
    link.gate.set()
    commander.join(30.0)
    estop.join(30.0)
    assert not estopped_early, 'the estop did not wait for the write in progress'
    assert [f.enable for f in link.sent[mark:]] == [True, False]
    assert is_stop(rig.command(1.0)[0])
    rig.session.close()


def test_reader_and_executor_threads_keep_every_invariant() -> None:
    """The reader thread streams samples while a second thread commands every newest
    sample and a third estops and resets: every command lands in exactly one count, the
    stamp table stays bounded, and after each estop no enabled frame reaches the link
    until the controller has re-armed."""
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)     # switch threads as often as the interpreter can
    rig = Rig(command_timeout=0.04, board_watchdog_ms=1000)
    session, link = rig.session, rig.link
    stop = threading.Event()
    calls = [0]
    errors: list[BaseException] = []

    def board() -> None:       # the reader thread's work, on this test's clock
        try:
            while not stop.is_set():
                with link._lock:
                    rig.t_ns = T0 + rig.seq * H
                    link.inbox.append((rig.frame(), rig.t_ns))
                session.step(0.0)
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    def controller() -> None:
        try:
            k = 0
            while not stop.is_set():
                k += 1
                session.command(session.latest_stamp_ns, [1.0],
                                'waiting' if k % 50 == 0 else DRIVE)
                calls[0] += 1
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=board), threading.Thread(target=controller)]

    def let_the_controller_run(n: int) -> None:
        target = calls[0] + n
        while calls[0] < target and not errors:
            time.sleep(1e-5)

    violations = 0
    try:
        for t in threads:
            t.start()
        for _ in range(100):
            let_the_controller_run(20)
            session.estop()
            mark = len(link.sent)
            let_the_controller_run(20)      # commanding all the while, estopped
            violations += sum(f.enable for f in link.sent[mark:])
            session.reset()
    finally:
        stop.set()
        for t in threads:
            t.join(30.0)
        sys.setswitchinterval(interval)
    assert not errors, errors
    assert violations == 0
    s = session
    buckets = (s.commands.received + s.unknown_stamp + s.stale_commands + s.rejected)
    assert buckets == calls[0], (buckets, calls[0])
    assert s.samples == len(rig.published) > 0
    assert len(s.idx_of_stamp) <= 256
    assert s.clock.lost == 0 and s.clock.out_of_order == 0
    enabled = sum(f.enable for f in link.sent)
    print(f'\n{s.samples} samples, {calls[0]} commands: {s.commands.received} applied, '
          f'{s.unknown_stamp} unknown, {s.stale_commands} stale; {enabled} enabled frames, '
          f'{s.inhibited} inhibited')
    assert enabled > 0           # the controller did drive between the estops
    session.close()
