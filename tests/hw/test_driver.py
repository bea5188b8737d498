"""The driver against the board emulator over a real pty; the emulator itself; stamps.

Every process a test starts is stopped by that test (``Proc`` context managers, SIGINT,
then SIGKILL of its process group), also when the test fails. The whole-graph tests are
marked ``graph``. The loop and every fault path (watchdogs, corruption, drops, deaf board,
stall, unplug, board fault) run on the lockstep board emulator, which waits for the PC's
answer to each sample: what they assert is counted in samples and board ticks, so a busy
machine (2 shared cores, processes stalled for tens of ms now and then) changes how long
they take, not what they see. Only the stall and the unplug take wall time (the board's
timer while the PC cannot answer), with 1 s of margin to the driver's timeouts.
"""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from furuta_core.sensors import Dac
from furuta_hw import protocol as p
from furuta_hw.link import BoardLink, BoardRefused
from furuta_hw.sample_clock import SampleClock

REPO = Path(__file__).resolve().parents[2]
PAPER = REPO / 'furuta_bringup' / 'config' / 'paper.yaml'
GRAPH_MODULES = {
    'theta_filter': 'furuta_control.theta_filter_node',
    'controller': 'furuta_control.controller_node',
    'friction_compensator': 'furuta_friction.compensator_node',
}
EVENT = re.compile(r'board-emulator \[t=\s*(?P<t>-?[\d.]+) s\] (?P<text>.*)')


# --- processes -------------------------------------------------------------------------


class Proc:
    """One child process with its output in a log file; stop() always leaves it dead."""

    def __init__(self, name: str, cmd: list[str], log_dir: Path) -> None:
        self.name = name
        self.log = log_dir / f'{name}.log'
        self.err = log_dir / f'{name}.err'
        with open(self.log, 'wb') as out, open(self.err, 'wb') as err:
            self.popen = subprocess.Popen(cmd, stdout=out, stderr=err, cwd=REPO,
                                          start_new_session=True)

    def stop(self, sig: int = signal.SIGINT, grace: float = 5.0) -> int:
        """Signal, wait up to ``grace`` s, then SIGKILL the group; the exit code."""
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
            try:
                self.popen.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                os.killpg(self.popen.pid, signal.SIGKILL)
                self.popen.wait()
        return self.popen.returncode

    def output(self) -> str:
        """stdout and stderr so far."""
        return self.log.read_text(errors='replace') + self.err.read_text(errors='replace')


@contextmanager
def processes() -> Iterator[list[Proc]]:
    """A list to put started processes in; all are stopped at the end, in reverse order."""
    procs: list[Proc] = []
    try:
        yield procs
    finally:
        for proc in reversed(procs):
            proc.stop()


def start_emulator(procs: list[Proc], tmp: Path, *args: str) -> Path:
    """Start the board emulator with a link in ``tmp``; wait until the link is there."""
    link = tmp / 'board'
    proc = Proc('emulator', [sys.executable, '-m', 'furuta_hw.board_emulator', '--link',
                             str(link), *args], tmp)
    procs.append(proc)
    deadline = time.monotonic() + 20.0
    while not link.exists():
        assert proc.popen.poll() is None, proc.output()
        assert time.monotonic() < deadline, 'the emulator did not create its link'
        time.sleep(0.05)
    return link


def emulator_events(tmp: Path) -> list[tuple[float, str]]:
    """(board time s, text) of each timed event the emulator logged."""
    text = (tmp / 'emulator.err').read_text(errors='replace')
    return [(float(m['t']), m['text']) for m in map(EVENT.match, text.splitlines()) if m]


def write_overrides(tmp: Path, nodes: dict[str, dict[str, Any]]) -> Path:
    path = tmp / 'overrides.yaml'
    path.write_text(yaml.safe_dump({n: {'ros__parameters': v} for n, v in nodes.items()}))
    return path


def ros_node(procs: list[Proc], tmp: Path, name: str, module: str, overrides: Path) -> Proc:
    proc = Proc(name, [sys.executable, '-m', module, '--ros-args', '--params-file', str(PAPER),
                       '--params-file', str(overrides)], tmp)
    procs.append(proc)
    return proc


# --- an rclpy observer in the test process --------------------------------------------


class Observer:
    """/diagnostics by node, joint_states counts, and optionally a stand-in controller.

    The stand-in answers every joint_states sample with ``u`` V and ``frame_id = mode``,
    as the compensator does, until it has sent ``answer_limit`` commands (None: no limit):
    a lockstep board then waits for it (one sample per lockstep timeout).

    ``services``: std_srvs/Trigger services to call (call_trigger), one client each for the
    whole test, created here, before any can answer. A client created just before its call
    can lose the answer: rmw_fastrtps (Jazzy) enables a client's data_available listener
    only when the EventsExecutor sets the client's response callback, and counts the
    responses already there just before, so a response landing in between is never
    announced nor taken (seen here: the driver ran the callback, the response sat in the
    client's reader, no future completed; 2 of 3000 fresh clients, 0 of 3000 calls on one
    kept client).
    """

    def __init__(self, fake_controller: bool = False, u: float = 0.0,
                 services: Sequence[str] = ()) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.node import Node
        from sensor_msgs.msg import JointState
        from std_srvs.srv import Trigger

        from furuta_ros.main import make_executor
        from furuta_ros.qos import CONTROL_QOS

        self.context = rclpy.Context()
        rclpy.init(context=self.context, args=['test_driver'])
        self.node = Node('test_observer', context=self.context)
        self.executor = make_executor('events', self.context)
        self.executor.add_node(self.node)
        self.diags: list[tuple[float, str, str, dict[str, str]]] = []
        self.samples = 0
        self.mode = 'waiting'
        self.u = u
        self.answer_limit: int | None = None
        self.modes: list[tuple[float, str]] = []   # (time, mode) when the stand-in's changed
        self.sent: dict[str, int] = {}             # commands the stand-in sent, per mode
        self.phi_max = 0.0        # largest abs(phi), abs(theta) seen on joint_states (rad)
        self.theta_max = 0.0
        self._js = JointState
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)
        self.node.create_subscription(JointState, 'joint_states', self._on_joint_states,
                                      CONTROL_QOS)
        self._pub = (self.node.create_publisher(JointState, 'command', CONTROL_QOS)
                     if fake_controller else None)
        self.clients = {name: self.node.create_client(Trigger, name) for name in services}

    def _on_diag(self, msg: Any) -> None:
        for s in msg.status:
            values = {kv.key: kv.value for kv in s.values}
            self.diags.append((time.monotonic(), s.name, s.message, values))

    def _on_joint_states(self, msg: Any) -> None:
        self.samples += 1
        self.phi_max = max(self.phi_max, abs(msg.position[0]))
        self.theta_max = max(self.theta_max, abs(msg.position[1]))
        if self._pub is not None and (self.answer_limit is None
                                      or sum(self.sent.values()) < self.answer_limit):
            out = self._js()
            out.header.stamp = msg.header.stamp
            out.header.frame_id = self.mode
            if not self.modes or self.modes[-1][1] != self.mode:
                self.modes.append((time.monotonic(), self.mode))
            out.name = ['arm']
            out.effort = [self.u if self.mode == 'balancing' else 0.0]
            self._pub.publish(out)
            self.sent[self.mode] = self.sent.get(self.mode, 0) + 1

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def spin_until(self, condition: Callable[[], bool], timeout: float, what: str,
                   procs: list[Proc] | None = None) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            if procs:
                dead = [f'{q.name} exited {q.popen.returncode}:\n{q.output()[-3000:]}'
                        for q in procs if q.popen.poll() is not None]
                assert not dead, '\n'.join(dead)
            if time.monotonic() > deadline:
                logs = '\n'.join(f'--- {q.name}\n{q.output()[-2000:]}' for q in procs or [])
                raise AssertionError(f'timed out after {timeout:g} s waiting for {what}\n{logs}')
            self.executor.spin_once(timeout_sec=0.01)

    def report_after(self, name: str, after: float, procs: list[Proc] | None = None,
                     timeout: float = 20.0) -> dict[str, str]:
        """The first report of node ``name`` received after monotonic time ``after``."""
        self.spin_until(lambda: any(t > after for t, _, _ in self.of(name)), timeout,
                        f'a report of {name}', procs)
        return next(v for t, _, v in self.of(name) if t > after)

    def of(self, name: str) -> list[tuple[float, str, dict[str, str]]]:
        """(time, message, values) of the reports of node ``name`` (e.g. '/driver')."""
        return [(t, m, v) for t, n, m, v in self.diags if n == name]

    def last(self, name: str) -> dict[str, str]:
        reports = self.of(name)
        return reports[-1][2] if reports else {}

    def close(self) -> None:
        import rclpy
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@contextmanager
def observer(**kwargs: Any) -> Iterator[Observer]:
    obs = Observer(**kwargs)
    try:
        yield obs
    finally:
        obs.close()


# --- stamps (no processes) --------------------------------------------------------------


def test_sample_clock_late_reads_do_not_shift_the_stamps() -> None:
    h = 1_000_000
    clock = SampleClock(h, window=1000)
    t0 = 5_000_000_000
    stamps, delays = [], []
    for k in range(3000):
        # 200 us transport floor plus jitter; samples 100 j .. 100 j + 6 are read late,
        # all at once when sample 100 j + 7 arrives (a 7 ms burst)
        late = k % 100 < 7
        delay = (7 - k % 100) * h + 200_000 if late else 200_000 + (k * 7919) % 150_000
        idx = clock.advance(k)
        assert idx == k
        stamps.append(clock.stamp(idx, t0 + k * h + delay))
        delays.append(delay)
    errors = [s - (t0 + k * h) for k, s in enumerate(stamps)]
    assert all(s2 > s1 for s1, s2 in zip(stamps, stamps[1:], strict=False))
    # never after arrival (but for 1 ns steps that keep the very first burst increasing)
    assert all(e <= d + 10 for e, d in zip(errors, delays, strict=True))
    # once a window has passed, every stamp is t_k + the transport floor: bursts and
    # jitter do not move it
    assert 200_000 <= min(errors[1000:]) and max(errors[1000:]) < 210_000
    assert clock.lost == 0


def test_sample_clock_counts_gaps_and_wraps() -> None:
    clock = SampleClock(1_000_000)
    seqs = [p.SEQ_MODULUS - 2, p.SEQ_MODULUS - 1, 1, 2, 2, 1, 5]
    idx = [clock.advance(s) for s in seqs]
    assert idx == [p.SEQ_MODULUS - 2, p.SEQ_MODULUS - 1, p.SEQ_MODULUS + 1,
                   p.SEQ_MODULUS + 2, None, None, p.SEQ_MODULUS + 5]
    assert clock.lost == 1 + 2
    assert clock.out_of_order == 2


# --- the emulator at the protocol level (no ROS) -----------------------------------------


def test_emulator_speaks_the_protocol_and_its_watchdog_trips(tmp_path: Path) -> None:
    """In lockstep (a sample per answer, or after 20 ms without one), so what this test
    process does when is not raced against the board's timer; the watchdog counts samples."""
    with processes() as procs:
        link_path = start_emulator(procs, tmp_path, '--seed', '3', '--lockstep',
                                   '--lockstep-timeout', '0.02')
        link = BoardLink(str(link_path), p.DEFAULT_BAUD)
        link.open()
        try:
            ack = link.handshake(p.Hello(1000, 100), counts_per_rev=1000)
            assert ack.watchdog_ms == 100 and ack.firmware.startswith('furuta-emu')
            seen: list[p.Sample] = []
            deadline = time.monotonic() + 60.0
            phase = 'drive'
            last_cmd = -1
            while time.monotonic() < deadline and phase != 'done':
                frames, _ = link.read(0.05)
                for f in frames:
                    if not isinstance(f, p.Sample):
                        continue
                    seen.append(f)
                    if phase == 'drive':           # 50 samples with 0.98 V, enabled
                        link.send(p.Command(f.seq, 200, True))
                        last_cmd = f.seq
                        if f.seq >= 50:
                            phase = 'silent'
                    elif phase == 'silent' and f.watchdog_tripped:
                        trip = f
                        link.send(p.Command(f.seq, 300, True))   # ignored: latched
                        phase = 'ignored'
                    elif phase == 'ignored' and f.seq >= trip.seq + 5:
                        assert f.watchdog_tripped and f.dac_out == 0 and not f.amp_enabled
                        link.send(p.Command.stop(f.seq))        # ENABLE clear: unlatch
                        phase = 'cleared'
                    elif phase == 'cleared' and f.seq >= trip.seq + 10:
                        assert not f.watchdog_tripped
                        link.send(p.Command(f.seq, 300, True))
                        phase = 'again'
                    elif phase == 'again' and f.seq >= trip.seq + 15:
                        assert f.amp_enabled and f.dac_out == 300
                        phase = 'done'
            assert phase == 'done', f'stuck in phase {phase}'
        finally:
            link.close()
    assert seen[0].seq == 0 or seen[0].tx_overrun   # (the host may stall the emulator)
    # from the first applied command on, the output is held at the commanded code
    first = next(s.seq for s in seen if s.amp_enabled)
    assert first <= 45
    assert all(s.amp_enabled and s.dac_out == 200 for s in seen if first <= s.seq <= 45)
    # the trip never comes early; its board time is exact (below)
    assert trip.seq - last_cmd >= 100, (trip, last_cmd)
    assert trip.dac_out == 0 and not trip.amp_enabled
    text = (tmp_path / 'emulator.err').read_text()
    assert 'operator lets go of the pendulum' in text
    t, event = next((t, e) for t, e in emulator_events(tmp_path)
                    if e.startswith('WATCHDOG_TRIPPED: no valid command for 100 ms'))
    last = float(re.search(r'last at t=([\d.]+)', event).group(1))  # type: ignore[union-attr]
    assert t - last == pytest.approx(0.100, abs=1e-6)


def test_emulator_as_a_mismatched_board_is_refused(tmp_path: Path) -> None:
    with processes() as procs:
        link_path = start_emulator(procs, tmp_path, '--protocol-version', '2')
        link = BoardLink(str(link_path), p.DEFAULT_BAUD)
        link.open()
        try:
            with pytest.raises(BoardRefused, match='version mismatch.*v2.*v1'):
                link.handshake(p.Hello(), counts_per_rev=1000)
        finally:
            link.close()


def test_emulator_help_and_bad_options() -> None:
    out = subprocess.run([sys.executable, '-m', 'furuta_hw.board_emulator', '--help'],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    for option in ('--link', '--corrupt', '--drop', '--stall-at', '--disconnect-at',
                   '--fault-at', '--deaf-at', '--faults-after-release', '--initial-theta',
                   '--seed', '--set'):
        assert option in out.stdout
    bad = subprocess.run([sys.executable, '-m', 'furuta_hw.board_emulator', '--corrupt', '2'],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and 'outside [0, 1]' in bad.stderr
    bad = subprocess.run([sys.executable, '-m', 'furuta_hw.board_emulator', '--set',
                          'friction.law=magic'], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and 'friction.law' in bad.stderr
    assert 'Traceback' not in bad.stderr


# --- (e) the driver refuses to start, with the reason ------------------------------------


def run_driver(tmp: Path, port: str, timeout: float = 60.0,
               **params: Any) -> subprocess.CompletedProcess[str]:
    overrides = write_overrides(tmp, {'driver': {'port': port, **params}})
    return subprocess.run([sys.executable, '-m', 'furuta_hw.driver_node', '--ros-args',
                           '--params-file', str(PAPER), '--params-file', str(overrides)],
                          capture_output=True, text=True, timeout=timeout, cwd=REPO)


def test_port_missing_at_start_exits_nonzero_with_the_reason(tmp_path: Path) -> None:
    missing = tmp_path / 'no-such-board'
    proc = run_driver(tmp_path, str(missing))
    assert proc.returncode != 0
    assert f'serial port {missing} does not exist' in proc.stderr
    assert 'Traceback' not in proc.stderr + proc.stdout


def test_port_busy_silent_or_mismatched_exits_nonzero(tmp_path: Path) -> None:
    import serial

    # a pty nobody answers on: no HELLO_ACK after 5 tries
    master, slave = os.openpty()
    try:
        silent = run_driver(tmp_path, os.ttyname(slave))
    finally:
        os.close(master)
        os.close(slave)
    assert silent.returncode != 0
    assert 'no HELLO_ACK' in silent.stderr and 'after 5 HELLOs' in silent.stderr
    with processes() as procs:
        link = start_emulator(procs, tmp_path)
        holder = serial.Serial(str(link), p.DEFAULT_BAUD, exclusive=True)
        try:
            busy = run_driver(tmp_path, str(link))
        finally:
            holder.close()
    assert busy.returncode != 0 and f'serial port {link} is busy' in busy.stderr
    other = tmp_path / 'v3'
    other.mkdir()
    with processes() as procs:
        link = start_emulator(procs, other, '--protocol-version', '3')
        wrong = run_driver(tmp_path, str(link))
    assert wrong.returncode != 0 and 'version mismatch' in wrong.stderr
    for proc in (silent, busy, wrong):
        assert 'Traceback' not in proc.stderr + proc.stdout


# --- whole graph on the emulator -----------------------------------------------------------


#: The lockstep driver graph's parameters. The loop nodes use sim time, as in every lockstep
#: graph: nothing publishes /clock here, so their clocks stay at 0 and the stale-state check
#: (wall-clock age of a sample) never fires; in lockstep a sample has no wall-clock deadline.
#: The driver waits longer than the board's lockstep timeout (1 s) before it calls the board
#: stalled (sample_timeout 2 s, a new HELLO after 4 s), and holds a command for 0.1 s, so the
#: graph's first commands, a few samples late while the board runs free at start-up, are
#: taken (the board watchdog, 200 samples in lockstep, must be longer than that). arm_hold 0:
#: the controller balances from its first sample, as the reference does.
LOCKSTEP_NODES: dict[str, dict[str, Any]] = {
    'theta_filter': {'use_sim_time': True},
    'controller': {'use_sim_time': True, 'arm_hold': 0.0},
    'friction_compensator': {'use_sim_time': True},
    'driver': {'command_timeout': 0.1, 'board_watchdog_ms': 200, 'sample_timeout': 2.0},
}
SEED = 1
THETA0 = 0.02


def trace_rows(path: Path) -> int:
    """Samples the emulator has traced so far (lines after the header)."""
    try:
        with open(path, 'rb') as f:
            return max(0, sum(chunk.count(b'\n') for chunk in iter(lambda: f.read(65536), b''))
                       - 1)
    except FileNotFoundError:
        return 0


def run_lockstep(tmp: Path, method: str, samples: int, *emulator_args: str
                 ) -> tuple[Observer, np.ndarray, str]:
    """Lockstep emulator + driver + theta_filter, controller, friction_compensator.

    Runs until the emulator has traced ``samples`` samples after the release, stops the
    emulator first (its exit line counts everything it did), waits for the driver's report
    of the lost link, then stops the nodes. Returns the observer (closed), the trace (rows
    k, u, phi, phi_dot, theta, theta_dot) and the emulator's log; fails with the reason if
    the controller faulted.
    """
    trace = tmp / 'trace.csv'
    with processes() as procs, observer() as obs:
        link = start_emulator(procs, tmp, '--lockstep', '--initial-theta', str(THETA0),
                              '--seed', str(SEED), '--trace', str(trace), *emulator_args)
        emulator = procs[-1]
        nodes = {name: dict(values) for name, values in LOCKSTEP_NODES.items()}
        nodes['driver']['port'] = str(link)
        nodes['friction_compensator']['method'] = method
        overrides = write_overrides(tmp, nodes)
        for name, module in GRAPH_MODULES.items():
            ros_node(procs, tmp, name, module, overrides)
        ros_node(procs, tmp, 'driver', 'furuta_hw.driver_node', overrides)
        obs.spin_until(lambda: trace_rows(trace) >= samples, 120.0,
                       f'{samples} lockstep samples after the release', procs)
        assert emulator.stop() == 0
        obs.spin_until(lambda: obs.last('/driver').get('state') == 'disconnected', 20.0,
                       'the driver to report the lost link', [q for q in procs if q.popen.poll()
                                                             is None])
        for proc in procs:
            if proc is not emulator:
                assert proc.popen.poll() is None, f'{proc.name} died:\n{proc.output()[-3000:]}'
                assert proc.stop() == 0, proc.output()[-3000:]
    log = emulator.output()
    faults = [v.get('fault_reason', '') for _, m, v in obs.of('/controller') if m == 'fault']
    assert not faults, f'controller fault: {faults[0]}\n{log[-3000:]}'
    rows = np.loadtxt(trace, delimiter=',', skiprows=1, ndmin=2)
    return obs, rows, log


def reference(method: str, samples: int) -> Any:
    """The ROS-free closed loop of the simulator graph (tests/graph/test_graph.py shows the
    lockstep simulator graph equals it to 1e-12) with the lockstep driver graph's settings."""
    from furuta_core.closed_loop import ClosedLoop, resolve_all

    return ClosedLoop(resolve_all({
        'simulator': {'seed': SEED, 'initial_state': [0.0, 0.0, THETA0, 0.0]},
        'controller': {'arm_hold': 0.0},
        'friction_compensator': {'method': method}})).run(samples * 1e-3 + 1e-3)


#: The sensor model's resolution: the arm encoder (250 pulses/rev, x4 quadrature) and the
#: pendulum potentiometer (12 bits over -pi/4..pi/4).
ENCODER_STEP = 2 * math.pi / 1000
POT_STEP = (math.pi / 2) / 4095


@pytest.mark.graph
def test_lockstep_driver_graph_equals_the_simulator_graph(tmp_path: Path) -> None:
    """Board emulator (--lockstep), driver, filter, controller, compensator vs the reference.

    Every hardware step is in the loop: the board protocol over a pty, the driver's sample
    clock, calibration (codes -> SI), command path and DAC code. Coulomb compensation is
    static, so the samples the graph saw of the held pendulum leave no state behind.
    """
    samples = 3000
    obs, rows, log = run_lockstep(tmp_path, 'coulomb', samples)
    drv = obs.last('/driver')
    print(f"\n{log.splitlines()[-1]}\ndriver: unknown_stamp={drv['unknown_stamp']} "
          f"stale_commands={drv['stale_commands']}")
    traj = reference('coulomb', samples)
    n = samples
    k = rows[:n, 0].astype(int)
    assert list(k) == list(range(1, n + 1))
    # row k: the DAC output applied over [t_(k-1), t_k] and the true state at t_k
    dac = Dac()
    du = np.abs(rows[:n, 1] - [dac.to_si(dac.to_raw(u)) for u in traj.u[:n]])
    dx = np.abs(rows[:n, 2:6] - traj.truth[1:n + 1])
    print(f'\nlockstep driver graph vs the simulator graph over {n} samples: max |du| '
          f'{du.max():.3g} V ({int(np.count_nonzero(du))} samples differ), max |dphi| '
          f'{dx[:, 0].max():.3g} rad, max |dtheta| {dx[:, 2].max():.3g} rad (encoder step '
          f'{ENCODER_STEP:.3g} rad, pot step {POT_STEP:.3g} rad)')
    # within the sensor model's quantisation: the same DAC codes (the output equal), the
    # arm within one encoder count, the pendulum within one potentiometer step. All three
    # differences are 0: the driver converts the codes with the sensor model's own classes,
    # so the two graphs compute the same numbers.
    assert du.max() == 0.0
    assert dx[:, 0].max() < ENCODER_STEP and dx[:, 2].max() < POT_STEP
    assert np.std(traj.truth[n // 2:n, 0]) > 0.0        # the arm actually moved
    # the loop balanced to the end and every sample was answered: no lockstep miss,
    # nothing lost on the link
    states = [m for _, m, _ in obs.of('/controller')]
    assert 'balancing' in states and states[-1] == 'balancing', states
    assert ', 0 lockstep misses' in log, log[-800:]
    assert drv['lost_samples'] == '0', drv
    assert 'operator lets go of the pendulum' in log


@pytest.mark.graph
def test_lockstep_loop_balances_with_one_percent_corrupted_frames(tmp_path: Path) -> None:
    """Every corrupted frame is refused, counted, and is exactly one lost sample."""
    obs, rows, log = run_lockstep(tmp_path, 'lugre', 3000, '--corrupt', '0.01')
    states = [m for _, m, _ in obs.of('/controller')]
    assert states[-1] == 'balancing', states
    drv = obs.last('/driver')
    m = re.search(r'(\d+) samples sent, .* (\d+) corrupted, .* (\d+) lockstep misses', log)
    assert m is not None, log[-800:]
    sent, injected, misses = int(m.group(1)), int(m.group(2)), int(m.group(3))
    corrupted, lost = int(drv['corrupted_frames']), int(drv['lost_samples'])
    print(f'\nemulator: {injected} of {sent} samples corrupted, {misses} lockstep misses; '
          f'driver: corrupted_frames={corrupted} lost_samples={lost} of {drv["samples"]}')
    assert 0.005 < injected / sent < 0.02
    # a flipped bit may split one frame into two bad pieces; the very last corrupted
    # sample may have been sent when the emulator stopped, before a successor showed the gap
    assert injected - 1 <= lost <= injected
    assert lost <= corrupted <= 2 * injected
    assert misses == 0           # every intact sample was answered
    assert len(rows) >= 3000


#: The stand-in's command: 0.15 V is below the arm's stiction (0.25 V), so the arm and the
#: upright pendulum stay put while the output is on.
U_STILL = 0.15


def amp_at(events: list[tuple[float, str]], t: float) -> bool:
    """Whether the emulator's amplifier was on at board time ``t``."""
    on = False
    for when, text in events:
        if when > t:
            break
        if text == 'amplifier enabled':
            on = True
        elif text.startswith('amplifier disabled'):
            on = False
    return on


def test_calibration_of_joint_states_matches_the_emulated_rig(tmp_path: Path) -> None:
    """Units and stamps of the published samples: the driver's view of the emulator.

    With two of the real-time options on (those an unprivileged process may set), which the
    diagnostics must report.
    """
    with processes() as procs, observer() as obs:
        link = start_emulator(procs, tmp_path, '--initial-theta', '0.1', '--seed', '2')
        overrides = write_overrides(tmp_path, {'driver': {
            'port': str(link), 'realtime': {'timer_slack_ns': 1, 'cpu_affinity': '0'}}})
        ros_node(procs, tmp_path, 'driver', 'furuta_hw.driver_node', overrides)
        got: list[Any] = []
        received: list[int] = []       # wall time (ns) each sample arrived here
        from sensor_msgs.msg import JointState

        from furuta_ros.qos import CONTROL_QOS

        def on_sample(msg: Any) -> None:
            received.append(time.time_ns())
            got.append(msg)
        obs.node.create_subscription(JointState, 'joint_states', on_sample, CONTROL_QOS)
        obs.spin_until(lambda: len(got) > 300 and bool(obs.of('/driver')), 30.0, 'samples',
                       procs)
    report = obs.last('/driver')
    assert report['realtime_timer_slack_ns'] == '1'
    # the writer reports the subscriptions it has matched: this test's, at least
    assert int(report['/joint_states.matched']) >= 1
    assert report['realtime_cpu_affinity'] == '0'
    msg = got[-1]
    assert list(msg.name) == ['arm', 'pendulum']
    assert msg.position[1] == pytest.approx(0.1, abs=2e-3)      # held at 0.1 rad
    assert msg.position[0] == 0.0
    assert math.isnan(msg.velocity[1]) and abs(msg.velocity[0]) < 0.2
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
    # stamped on the PC's wall clock when the board took the sample: never after it arrived
    # here, and not the simulator's epoch (1 s): within a minute of the arrival however
    # late a loaded machine delivered it
    lags = [r - s for r, s in zip(received, stamps, strict=True)]
    print(f'\nstamp -> arrival here: min {min(lags) * 1e-6:.2f} ms, max {max(lags) * 1e-6:.2f} ms')
    assert 0 < min(lags) and max(lags) < 60e9


def test_command_path_clamps_refuses_gates_estops_and_zeroes(tmp_path: Path) -> None:
    """The driver node in this process against the emulator: what each command becomes."""
    import rclpy
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    from furuta_hw.driver_node import DriverNode
    from furuta_ros.stamps import ns_to_stamp

    with processes() as procs:
        link = start_emulator(procs, tmp_path, '--initial-theta', '0.05')
        context = rclpy.Context()
        rclpy.init(context=context, args=['test_driver'])
        node = None
        try:
            node = DriverNode(context=context, parameter_overrides=[
                Parameter('port', value=str(link)), Parameter('command_timeout', value=0.5),
                Parameter('board_watchdog_ms', value=1000)])   # no trip from a host stall
            sent: list[tuple[int, p.Command]] = []
            real_send = node.link.send

            def spy(frame: p.Command) -> bool:
                sent.append((threading.get_ident(), frame))
                return real_send(frame)
            node.link.send = spy  # type: ignore[method-assign]
            def samples_after(n: int) -> None:
                """Wait until the reader thread has handled n more samples."""
                target = node.samples + n
                deadline = time.monotonic() + 30.0
                while node.samples < target:
                    assert time.monotonic() < deadline, 'no samples'
                    time.sleep(0.01)
            samples_after(150)

            def command(u: float | None, state: str = 'balancing',
                        stamp: int | None = None) -> list[p.Command]:
                stamp = node._latest_stamp_ns if stamp is None else stamp
                seq = node._idx_of_stamp.get(stamp, -1) % p.SEQ_MODULUS
                msg = JointState()
                msg.header.stamp = ns_to_stamp(stamp)
                msg.header.frame_id = state
                msg.effort = [] if u is None else [u]
                n = len(sent)
                node._on_command(msg)
                me = threading.get_ident()   # not the PC watchdog's stops
                return [c for who, c in sent[n:] if who == me and c.seq == seq]

            def call(handler: Callable[..., Any]) -> Any:
                return handler(Trigger.Request(), Trigger.Response())

            # zero while the pendulum is held still at 0.05 rad: theta then reads 0
            zeroed = call(node._on_zero)
            assert zeroed.success, zeroed.message
            offset = node.get_parameter('calibration.pot_offset').value
            assert offset == pytest.approx(0.05, abs=1e-3)
            assert node.get_parameter('calibration.encoder_zero').value == 0
            assert node.config.calibration.theta(node._pot_codes[-1]) == pytest.approx(
                0.0, abs=2e-3)
            # the driver's own position limit: output 0 beyond it
            node.set_parameters([Parameter('limits.theta_max', value=0.01)])
            node.set_parameters([Parameter('calibration.pot_offset', value=0.0)])
            samples_after(2)          # a sample read with the new limit
            (c,) = command(1.0)
            assert not c.enable and node.limit_zeroed == 1
            node.set_parameters([Parameter('limits.theta_max', value=0.78)])
            samples_after(2)
            # clamped to +-10 V, quantised by the 12-bit DAC
            (c,) = command(3.0)
            assert c.enable and c.dac == round(3.0 / p.DAC_LSB_V)
            assert command(25.0)[0].dac == 2047 and command(-25.0)[0].dac == -2048
            assert node.clamped == 2
            # NaN, inf and a missing effort never reach the board
            for bad in (math.nan, math.inf, -math.inf, None):
                assert command(bad) == []
            assert node.rejected == 4
            # only 'balancing' drives the arm
            (c,) = command(3.0, state='waiting')
            assert not c.enable and c.dac == 0 and node.disabled_commands == 1
            # a stamp that is no sample of this session
            assert command(3.0, stamp=node._latest_stamp_ns + 12345) == []
            assert node.unknown_stamp == 1
            # zeroing is refused while the arm is driven
            command(1.0)
            refused = call(node._on_zero)
            assert not refused.success and 'driven' in refused.message
            # estop: 0 until reset, then 0 until the controller has re-armed
            assert call(node._on_estop).success
            assert not command(3.0)[0].enable
            assert node._report()[1] == 'estopped'
            reset = call(node._on_reset)
            assert reset.success and 're-arms' in reset.message
            assert not command(3.0)[0].enable
            assert 're-arm' in node._report()[2]['output_inhibited']
            assert not command(3.0, state='waiting')[0].enable
            assert command(3.0)[0].enable
            assert node._report()[0] == 0
        finally:
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown(context=context)


def call_trigger(obs: Observer, service: str, timeout: float = 10.0) -> Any:
    """Call a std_srvs/Trigger service (one of the observer's ``services``); the response."""
    from std_srvs.srv import Trigger
    client = obs.clients[service]
    obs.spin_until(client.service_is_ready, timeout, f'service {service}')
    future = client.call_async(Trigger.Request())
    obs.spin_until(future.done, timeout, f'the answer of {service}')
    return future.result()


#: The fault-path runs: a lockstep board (faults at a given sample after the release,
#: --faults-after-release) and a stand-in controller in this process. The driver holds a
#: command for 50 samples (command_timeout, counted in samples: in lockstep it never fires
#: while the stand-in answers), calls the board stalled after 2 s without a sample (above
#: the board's 1 s lockstep timeout) and sends a new HELLO after 4 s; the board watchdog is
#: 100 ms. Only the stall and the unplug run on wall time (the board's timer while the PC
#: cannot answer): their lengths leave 1 s either side of the driver's 2 s and 4 s.
FAULT_DRIVER = {'board_watchdog_ms': 100, 'command_timeout': 0.05, 'sample_timeout': 2.0,
                'retry_interval': 0.1}


def lockstep_board(procs: list[Proc], tmp: Path, *args: str) -> Path:
    """A lockstep board emulator, the pendulum upright, fault times after the release."""
    return start_emulator(procs, tmp, '--lockstep', '--faults-after-release',
                          '--initial-theta', '0.0', '--seed', '5', *args)


def fault_driver(procs: list[Proc], tmp: Path, link: Path, **params: Any) -> Proc:
    overrides = write_overrides(tmp, {'driver': {'port': str(link), **FAULT_DRIVER,
                                                 **params}})
    return ros_node(procs, tmp, 'driver', 'furuta_hw.driver_node', overrides)


def ms(t: float) -> int:
    """Board time (s, as the emulator logs it: 3 decimals) in whole ms."""
    return round(t * 1000)


def event_at(events: list[tuple[float, str]], prefix: str, after: float = -1.0) -> float:
    """Board time of the first event starting with ``prefix`` after ``after``."""
    found = [t for t, e in events if t > after and e.startswith(prefix)]
    assert found, f'no event {prefix!r} after t={after}: {events}'
    return found[0]


def trips(events: list[tuple[float, str]]) -> list[tuple[float, float]]:
    """(board time of the trip, of the last valid command before it) of each watchdog trip."""
    out = []
    for t, e in events:
        m = re.match(r'WATCHDOG_TRIPPED: no valid command for \d+ ms \(last at t=([\d.]+)', e)
        if m:
            out.append((t, float(m.group(1))))
    return out


def rearm(obs: Observer, procs: list[Proc]) -> None:
    """The stand-in re-arms as the controller does (50 samples 'waiting', then 'balancing')
    and the output must follow it again."""
    obs.mode = 'waiting'
    waited = obs.sent.get('waiting', 0)
    obs.spin_until(lambda: obs.sent.get('waiting', 0) > waited + 50, 30.0,
                   "50 samples answered with 'waiting'", procs)
    obs.mode = 'balancing'
    obs.spin_until(lambda: obs.last('/driver').get('amp_enabled') == 'True', 30.0,
                   'the output to follow the re-armed controller', procs)


@pytest.mark.graph
def test_lockstep_unplug_zeroes_within_the_watchdog_and_reconnects(tmp_path: Path) -> None:
    """Unplugged at sample 300 after the release, for 1 s: the board's output goes to 0
    exactly one watchdog time after the last command; after the re-plug the driver
    reconnects and keeps the output 0 until the controller has re-armed."""
    with processes() as procs, observer(fake_controller=True, u=U_STILL) as obs:
        obs.mode = 'balancing'        # from the first sample: that answer is the release
        link = lockstep_board(procs, tmp_path, '--disconnect-at', '0.3',
                              '--disconnect-for', '1.0')
        fault_driver(procs, tmp_path, link)
        obs.spin_until(lambda: int(obs.last('/driver').get('reconnects', 0)) == 1
                       and obs.of('/driver')[-1][1] == 'running', 60.0,
                       'the driver to reconnect', procs)
        # after the reconnect the output stays 0 while the controller says 'balancing'
        n = obs.sent.get('balancing', 0)
        obs.spin_until(lambda: obs.sent.get('balancing', 0) > n + 300, 30.0,
                       "300 samples after the reconnect answered with 'balancing'", procs)
        after = obs.report_after('/driver', time.monotonic(), procs)
        assert after['amp_enabled'] == 'False' and float(after['output_v']) == 0.0, after
        assert 'link restored' in after['output_inhibited'], after
        assert int(after['inhibited']) >= 300 and after['disconnects'] == '1', after
        rearm(obs, procs)
    events = emulator_events(tmp_path)
    release = event_at(events, 'first enabled command')
    unplug = event_at(events, 'unplugged')
    assert ms(unplug) - ms(release) == 300
    assert amp_at(events, unplug - 0.0005), 'the output was not on when the board was unplugged'
    (trip, last), = trips(events)
    print(f'\nreleased at {release:.3f} s, unplugged at {unplug:.3f} s, last command at '
          f'{last:.3f} s, output 0 at {trip:.3f} s')
    # the command for the sample before the unplug came (lockstep); the output goes to 0
    # 100 ticks after it, 99 ticks after the unplug
    assert (ms(unplug) - ms(last), ms(trip) - ms(last)) == (1, 100)
    assert not amp_at(events, trip)
    replug = event_at(events, 'plugged in again')
    assert ms(replug) - ms(unplug) == 1000
    second = event_at(events, 'session 2', replug - 0.0005)
    back = event_at(events, 'amplifier enabled', second)
    assert back > second, 'the output never came back after the re-arm'


@pytest.mark.graph
def test_lockstep_watchdog_stall_and_drops_are_counted_exactly(tmp_path: Path) -> None:
    """The driver waits for a missing port; then, after the release: 2 % of the samples
    lost on the wire, the board deaf to the PC at sample 300 for 0.2 s (the watchdog trips
    while samples still flow), the link stalled at sample 1500 for 3 s (the watchdog trips
    again; the stall ends in the same session, so its first sample carries TX_OVERRUN)."""
    with processes() as procs, observer(fake_controller=True, u=U_STILL) as obs:
        obs.mode = 'balancing'
        link = tmp_path / 'board'
        driver = fault_driver(procs, tmp_path, link, connect_timeout=60.0)
        obs.spin_until(lambda: 'retrying' in driver.output(), 60.0,
                       'the driver to retry the missing port', procs)
        emulator_started = len(procs)
        lockstep_board(procs, tmp_path, '--drop', '0.02', '--deaf-at', '0.3', '--deaf-for',
                       '0.2', '--stall-at', '1.5', '--stall-for', '3.0')
        emulator = procs[emulator_started]
        obs.spin_until(lambda: int(obs.last('/driver').get('board_watchdog_trips', 0)) == 2
                       and int(obs.last('/driver').get('tx_overruns', 0)) >= 1, 60.0,
                       'the second trip and the end of the stall', procs)
        n = obs.sent.get('balancing', 0)
        obs.spin_until(lambda: obs.sent.get('balancing', 0) > n + 200, 30.0,
                       '200 samples after the stall', procs)
        drv = obs.report_after('/driver', time.monotonic(), procs)
        assert drv['state'] == 'running' and drv['amp_enabled'] == 'False', drv
        assert 'board watchdog tripped' in drv['output_inhibited'], drv
        assert emulator.stop() == 0
        obs.spin_until(lambda: obs.last('/driver').get('state') == 'disconnected', 20.0,
                       'the driver to report the lost link', [driver])
        drv = obs.last('/driver')
    events = emulator_events(tmp_path)
    release = event_at(events, 'first enabled command')
    deaf = event_at(events, 'deaf for')
    stall = event_at(events, 'link stalled')
    assert (ms(deaf) - ms(release), ms(stall) - ms(release)) == (300, 1500)
    assert ms(event_at(events, 'link resumed')) - ms(stall) == 3000
    (trip1, last1), (trip2, last2) = trips(events)
    # exactly one watchdog time after the last command that reached the board; that came
    # within 3 samples of the fault (a sample lost on the wire just before is not answered)
    assert ms(trip1) - ms(last1) == 100 and 1 <= ms(deaf) - ms(last1) <= 3
    assert ms(trip2) - ms(last2) == 100 and 1 <= ms(stall) - ms(last2) <= 3
    assert amp_at(events, deaf - 0.0005) and not amp_at(events, trip1)
    summary = events[-1][1]
    m = re.search(r'(\d+) samples sent, (\d+) not sent, (\d+) dropped, (\d+) corrupted, .* '
                  r'(\d+) frames unheard', summary)
    assert m is not None, summary
    sent, unsent, dropped, corrupted, unheard = map(int, m.groups())
    print(f'\nemulator: {sent} samples sent, {unsent} not sent, {dropped} dropped, '
          f'{unheard} frames unheard; driver: samples={drv["samples"]} '
          f'lost_samples={drv["lost_samples"]} tx_overruns={drv["tx_overruns"]}')
    # the 3000 stall samples were never sent; deaf, the board heard none of the answers
    # (how many the PC sent to its 200 timer-paced samples depends on the load); every
    # sample sent arrived, every one not sent or dropped is a counted loss (the last one or
    # two may be dropped with no successor to show the gap)
    assert unsent == 3000 and corrupted == 0 and unheard > 0
    assert int(drv['samples']) == sent
    assert 0 <= unsent + dropped - int(drv['lost_samples']) <= 2
    assert 0.01 < dropped / (sent + dropped) < 0.03
    assert drv['tx_overruns'] == '1' and drv['board_watchdog_trips'] == '2'
    assert drv['sessions'] == '1' and drv['rehandshakes'] == '0', drv
    out = driver.output()
    assert 'retrying' in out and 'connected to' in out
    assert 'no sample from the board' in out and 'Traceback' not in out


@pytest.mark.graph
def test_lockstep_board_fault_latches_and_reset_waits_for_its_cause(tmp_path: Path) -> None:
    """BOARD_FAULT at sample 300 after the release, its cause lasting 2000 samples. The
    stand-in stops answering after 600 commands: the lockstep board then takes a sample per
    second, so the reset is asked while the cause is there, whatever the load."""
    with processes() as procs, observer(fake_controller=True, u=U_STILL,
                                        services=['/driver/reset']) as obs:
        obs.mode = 'balancing'
        link = lockstep_board(procs, tmp_path, '--fault-at', '0.3', '--fault-for', '2.0')
        driver = fault_driver(procs, tmp_path, link)
        obs.answer_limit = 600
        obs.spin_until(lambda: sum(obs.sent.values()) >= 600, 60.0, '600 answers', procs)
        frozen = time.monotonic()
        drv = obs.report_after('/driver', frozen, procs)
        assert drv['state'] == 'fault' and drv['board_faults'] == '1', drv
        assert drv['amp_enabled'] == 'False' and 'BOARD_FAULT' in drv['output_inhibited']
        refused = call_trigger(obs, '/driver/reset')
        assert not refused.success and 'still reports BOARD_FAULT' in refused.message
        obs.answer_limit = None
        deadline = time.monotonic() + 60.0
        while not (answer := call_trigger(obs, '/driver/reset')).success:
            assert 'still reports BOARD_FAULT' in answer.message
            assert time.monotonic() < deadline, answer.message
            obs.spin_for(0.1)
        assert 're-arms' in answer.message
        drv = obs.report_after('/driver', time.monotonic(), procs)
        assert drv['state'] == 'running' and 're-arm' in drv['output_inhibited'], drv
        assert drv['amp_enabled'] == 'False'
        rearm(obs, procs)
    events = emulator_events(tmp_path)
    release = event_at(events, 'first enabled command')
    raised = event_at(events, 'BOARD_FAULT raised')
    gone = event_at(events, 'fault cause gone')
    assert (ms(raised) - ms(release), ms(gone) - ms(raised)) == (300, 2000)
    cleared = event_at(events, 'BOARD_FAULT cleared', gone - 0.0005)
    assert ms(cleared) >= ms(gone)
    assert not amp_at(events, raised) and amp_at(events, raised - 0.0005)
    assert event_at(events, 'amplifier enabled', cleared) > cleared
    text = driver.output()
    assert 'BOARD_FAULT' in text and 'Traceback' not in text


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_driver_and_emulator_exit_cleanly_on_signals(tmp_path: Path, sig: int) -> None:
    with processes() as procs:
        link = start_emulator(procs, tmp_path)
        overrides = write_overrides(tmp_path, {'driver': {'port': str(link)}})
        driver = ros_node(procs, tmp_path, 'driver', 'furuta_hw.driver_node', overrides)
        deadline = time.monotonic() + 30.0
        while 'connected to' not in driver.output():
            assert driver.popen.poll() is None, driver.output()
            assert time.monotonic() < deadline, driver.output()
            time.sleep(0.05)
        time.sleep(0.3)
        # exits by itself (a hung executor would be killed after the grace: code -9)
        assert driver.stop(sig, grace=10.0) == 0
        emulator = procs[0]
        assert emulator.stop(sig) == 0
    assert not link.exists() and not link.is_symlink()
    for proc in procs:
        assert 'Traceback' not in proc.output()
