"""``furuta run`` stopped by a signal, or killed: no node outlives it.

Real processes: the ``furuta`` command of this venv, its node processes, a board emulator.
SIGTERM and SIGHUP stop the graph as Ctrl-C does (bag closed, exit 128 + signal); SIGKILL
of the launcher stops every node through PR_SET_PDEATHSIG and the launcher pipe, and the
driver commands 0 V with the amplifier off before it exits. Bounds are generous (a busy
machine); the measured figures are printed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor

from furuta_bench.measure import BoardEmulator
from furuta_bringup.bagio import load_run
from furuta_bringup.graph import TRANSPORTS_ENV
from furuta_ros.cdr import JointSample
from furuta_ros.joint_state import joint_state_subscription
from furuta_ros.launcher_tie import LAUNCHER_FD_ENV, dds_segments, remove_dds_segments
from furuta_ros.qos import CONTROL_QOS

pytestmark = pytest.mark.graph

FURUTA = Path(sys.executable).with_name('furuta')
#: every node process has stopped within this after the launcher's death (busy machine)
GONE_WITHIN_S = 3.0
STARTUP_S = 120.0


# --- processes, found through /proc -------------------------------------------------------

def _stat(pid: int) -> list[str] | None:
    """Fields of /proc/<pid>/stat after the command name (state first); None if gone."""
    try:
        return Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return None


@dataclass(frozen=True)
class Proc:
    """A process by pid and start time (so a reused pid is not taken for it)."""

    pid: int
    start: str

    @classmethod
    def of(cls, pid: int) -> Proc | None:
        fields = _stat(pid)
        return None if fields is None else cls(pid, fields[19])

    def alive(self) -> bool:
        fields = _stat(self.pid)
        return fields is not None and fields[19] == self.start and fields[0] != 'Z'

    def ready(self) -> bool:
        """The node has run stop_with_launcher (it catches SIGHUP: rclpy is up)."""
        try:
            status = Path(f'/proc/{self.pid}/status').read_text()
        except OSError:
            return False
        caught = int(next(ln for ln in status.splitlines() if ln.startswith('SigCgt:'))
                     .split()[1], 16)
        return bool(caught & (1 << (signal.SIGHUP - 1)))

    def command(self) -> str:
        try:
            return Path(f'/proc/{self.pid}/cmdline').read_text().replace('\0', ' ')
        except OSError:
            return ''

    def kill(self) -> None:
        if self.alive():
            os.kill(self.pid, signal.SIGKILL)


def children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f'/proc/{pid}/task').glob('*'):
        try:
            out += [int(c) for c in (task / 'children').read_text().split()]
        except OSError:
            pass
    return out


def wait_for(condition: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f'timed out waiting for {what}'
        time.sleep(0.05)


def wait_gone(procs: list[Proc], timeout: float) -> float:
    """Seconds until every one of ``procs`` has stopped (polled every 0.5 ms)."""
    t0 = time.monotonic()
    while any(p.alive() for p in procs):
        if time.monotonic() - t0 > timeout:
            break
        time.sleep(0.0005)
    return time.monotonic() - t0


@dataclass
class Launch:
    """One ``furuta run`` in its own session, and the node processes it started."""

    popen: subprocess.Popen[bytes]
    out: Path
    nodes: list[Proc] = field(default_factory=list)

    @property
    def launcher(self) -> Proc:
        proc = Proc.of(self.popen.pid)
        assert proc is not None
        return proc

    def wait_nodes(self, count: int) -> list[Proc]:
        """Wait until ``count`` node processes run and are ready; record them."""
        def started() -> bool:
            assert self.popen.poll() is None, self.output()
            self.nodes = [p for p in map(Proc.of, children(self.popen.pid)) if p is not None]
            return len(self.nodes) >= count and all(p.ready() for p in self.nodes)
        wait_for(started, STARTUP_S, f'{count} ready node processes')
        return self.nodes

    def output(self) -> str:
        return self.out.read_text(errors='replace')

    def stop(self) -> None:
        """Whatever the test did: nothing of this run is left running."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(timeout=15.0)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        wait_gone(self.nodes, 5.0)
        for p in self.nodes:
            p.kill()


@pytest.fixture
def launch(tmp_path: Path) -> Iterator[Callable[..., Launch]]:
    """launch(*args) starts ``furuta run *args``; every run is stopped at the end.

    ``shm=True``: the nodes use Fast DDS's default transports, shared memory included (a run
    uses UDP only unless the environment says otherwise), so that they own segments.
    """
    runs: list[Launch] = []

    def start(*args: str, shm: bool = False) -> Launch:
        out = tmp_path / f'run{len(runs)}.out'
        env = {**os.environ, TRANSPORTS_ENV: 'DEFAULT'} if shm else None
        with out.open('wb') as sink:
            # one process per node: every node's own tie to the launcher is what is tested
            popen = subprocess.Popen([str(FURUTA), 'run', '--deploy', 'processes', *args],
                                     stdout=sink, env=env,
                                     stderr=subprocess.STDOUT, start_new_session=True)
        runs.append(Launch(popen, out))
        return runs[-1]
    try:
        yield start
    finally:
        for run in runs:
            run.stop()


def bag_bytes(bag: Path) -> int:
    return sum(f.stat().st_size for f in bag.glob('*.mcap')) if bag.exists() else 0


# --- SIGTERM, SIGHUP: like Ctrl-C -------------------------------------------------------

@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGHUP], ids=lambda s: s.name)
def test_stop_signal_stops_every_node_and_closes_the_bag(
        launch: Callable[..., Launch], tmp_path: Path, sig: signal.Signals) -> None:
    bag = tmp_path / 'bag'
    run: Launch = launch('--duration', '300', '--bag', str(bag),
                         '--log-dir', str(tmp_path / 'logs'))
    nodes = run.wait_nodes(5)                # simulator, 3 loop nodes, recorder
    wait_for(lambda: bag_bytes(bag) > 2**20, STARTUP_S, 'the bag to hold a chunk')
    run.popen.send_signal(sig)
    code = run.popen.wait(timeout=60.0)
    output = run.output()
    assert code == 128 + sig, output
    assert f'interrupted ({sig.name})' in output
    assert not [p.pid for p in nodes if p.alive()], 'node processes outlived furuta run'
    assert (bag / 'metadata.yaml').exists(), output
    data = load_run(bag)
    assert data.samples > 1000, 'the closed bag holds the run'


# --- SIGKILL: the ties -------------------------------------------------------------------

class GroundTruth:
    """(arrival monotonic s, applied u V) of every /ground_truth the test process receives."""

    def __init__(self) -> None:
        self.samples: list[tuple[float, float]] = []
        self._context = rclpy.Context()
        rclpy.init(context=self._context)
        self._node = rclpy.create_node('launcher_death_observer', context=self._context)
        joint_state_subscription(self._node, 'ground_truth', self._on_sample, CONTROL_QOS)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self._node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _on_sample(self, msg: JointSample) -> None:
        self.samples.append((time.monotonic(), msg.effort[1]))

    def _spin(self) -> None:
        while not self._stop.is_set():
            self._executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._executor.shutdown()
        self._node.destroy_node()
        rclpy.try_shutdown(context=self._context)


def test_sigkill_of_the_launcher_stops_every_node(launch: Callable[..., Launch],
                                                  tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    truth = GroundTruth()
    try:
        # lockstep: the loop balances (u != 0) however busy the machine is
        run: Launch = launch('--duration', '300', '--bag', str(bag),
                             '--log-dir', str(tmp_path / 'logs'), shm=True)
        nodes = run.wait_nodes(5)
        wait_for(lambda: bag_bytes(bag) > 2**20, STARTUP_S, 'the bag to hold a chunk')
        wait_for(lambda: any(u != 0.0 for _, u in truth.samples[-100:]), STARTUP_S,
                 'the simulator to apply a voltage')
        simulator = next(p for p in nodes if 'furuta_sim.simulator_node' in p.command())
        segments = {p.pid: dds_segments(p.pid) for p in nodes}
        run.popen.kill()
        t0 = time.monotonic()
        simulator_gone_s = wait_gone([simulator], 10.0)
        gone_s = simulator_gone_s + wait_gone(nodes, 10.0)      # since the kill
        time.sleep(0.2)
    finally:
        truth.close()
    after = [(t - t0, u) for t, u in truth.samples if t >= t0]
    driven = [t for t, u in after if u != 0.0]
    zero = [t for t, u in after if u == 0.0]
    print(f'\nlauncher SIGKILL -> all {len(nodes)} node processes gone: {gone_s * 1e3:.0f} ms '
          f'(simulator {simulator_gone_s * 1e3:.0f} ms); /ground_truth after the kill: '
          f'{len(after)} samples, last with u != 0 at '
          f'{driven[-1] * 1e3 if driven else 0:.0f} ms, first u = 0 at '
          f'{f"{zero[0] * 1e3:.0f} ms" if zero else "- (none)"}, last at '
          f'{after[-1][0] * 1e3 if after else 0:.0f} ms (load {os.getloadavg()[0]:.1f})')
    assert not [p.pid for p in nodes if p.alive()], 'node processes outlived the launcher'
    assert gone_s < GONE_WITHIN_S
    assert not driven or driven[-1] < GONE_WITHIN_S
    # a node that leaves at once removes its own Fast DDS segments (no teardown does)
    owned = [s for pid_segments in segments.values() for s in pid_segments]
    left = [s for s in owned if Path(s).exists() or Path(s + '_el').exists()]
    print(f'Fast DDS participant segments of the nodes: {len(owned)}, left in /dev/shm: '
          f'{len(left)}')
    assert len(owned) >= len(nodes)
    assert not left
    # the recorder got SIGTERM: it closed its bag itself
    assert (bag / 'metadata.yaml').exists()
    assert load_run(bag).samples > 1000


# No rerun. The loop nodes here run on sim time with no /clock, as in the lockstep driver
# graph (tests/hw/test_driver.py): a lockstep board that a busy machine slows below 1 kHz
# drifts the driver's stamps behind the wall clock, and a realtime controller then faulted
# them as stale (the amplifier never enabled within STARTUP_S); with no clock no stamp is
# judged. arm_hold 0: the controller balances from its first sample, so the board's first
# answered sample enables the amplifier and the lockstep board keeps it enabled (no
# watchdog runs while every sample is answered) until the launcher dies.
def test_sigkill_of_the_launcher_zeroes_the_board_first(
        launch: Callable[..., Launch], tmp_path: Path) -> None:
    emulator = BoardEmulator(tmp_path / 'board', (), ('--lockstep',))
    events = tmp_path / 'board.log'
    try:
        # the board watchdog at its longest (1 s): only the driver can zero the output sooner
        sim_time = [f'--set={node}.use_sim_time=true'
                    for node in ('theta_filter', 'controller', 'friction_compensator')]
        run: Launch = launch(
            '--driver', 'hw', '--port', str(emulator.link), '--duration', '300',
            '--compensator', 'lugre', *sim_time, '--set', 'controller.arm_hold=0.0',
            '--set', 'driver.board_watchdog_ms=1000', '--set', 'driver.command_timeout=0.1',
            '--set', 'driver.sample_timeout=2.0', '--log-dir', str(tmp_path / 'logs'))
        nodes = run.wait_nodes(4)            # driver, 3 loop nodes
        wait_for(lambda: 'amplifier enabled' in events.read_text(), STARTUP_S,
                 'the controller to balance (the amplifier enabled)')
        before = events.read_text().count('amplifier disabled')
        assert before == 0, 'the output was switched off before the launcher died:\n' + (
            events.read_text()[-2000:])
        run.popen.kill()
        t0 = time.monotonic()
        while events.read_text().count('amplifier disabled') == before:
            assert time.monotonic() - t0 < GONE_WITHIN_S, (
                'the board was not told 0 V after the launcher died:\n'
                + events.read_text()[-2000:])
            time.sleep(0.0005)
        zeroed_s = time.monotonic() - t0
        gone_s = zeroed_s + wait_gone(nodes, 10.0)      # since the kill
        print(f'\nlauncher SIGKILL -> board amplifier disabled, output 0: {zeroed_s * 1e3:.0f} '
              f'ms; all nodes gone: {gone_s * 1e3:.0f} ms (load {os.getloadavg()[0]:.1f})')
        text = events.read_text()
        tail = text[text.rindex('amplifier enabled'):]
        assert 'WATCHDOG_TRIPPED' not in tail, 'the board watchdog, not the driver, zeroed it'
        assert 'amplifier disabled, output 0' in tail
        assert not [p.pid for p in nodes if p.alive()], 'node processes outlived the launcher'
        assert gone_s < GONE_WITHIN_S
    finally:
        emulator.stop()


# --- the pipe alone (a launcher that passes an fd, as ros2 run-style starts can) ---------

@pytest.mark.parametrize('how', ['pipe_eof', 'SIGHUP'])
def test_a_node_stops_cleanly_when_its_launcher_pipe_closes_or_on_sighup(
        tmp_path: Path, how: str) -> None:
    read_fd, write_fd = os.pipe()
    log = tmp_path / 'node.log'
    with log.open('wb') as sink:
        popen = subprocess.Popen(
            [sys.executable, '-m', 'furuta_control.theta_filter_node'],
            env={**os.environ, LAUNCHER_FD_ENV: str(read_fd)}, pass_fds=(read_fd,),
            stdout=sink, stderr=subprocess.STDOUT, start_new_session=True)
    os.close(read_fd)
    try:
        node = Proc.of(popen.pid)
        assert node is not None
        wait_for(lambda: popen.poll() is None and node.ready(), STARTUP_S, 'the node')
        t0 = time.monotonic()
        if how == 'pipe_eof':
            os.close(write_fd)
            write_fd = -1
        else:
            popen.send_signal(signal.SIGHUP)
        code = popen.wait(timeout=GONE_WITHIN_S + 5.0)
        print(f'\n{how}: node exited {code} after {(time.monotonic() - t0) * 1e3:.0f} ms')
        assert code == 0, log.read_text(errors='replace')   # a clean stop, not a death
        assert 'Traceback' not in log.read_text(errors='replace')
    finally:
        if write_fd >= 0:
            os.close(write_fd)
        if popen.poll() is None:
            popen.kill()
            popen.wait()


# --- Fast DDS segments ----------------------------------------------------------------------

def test_only_segments_whose_owner_has_gone_are_removed() -> None:
    import fcntl
    import secrets

    segment = f'/dev/shm/fastrtps_{secrets.token_hex(8)}'
    Path(segment).write_bytes(b'\0' * 64)
    lock = os.open(segment + '_el', os.O_CREAT | os.O_RDWR, 0o644)
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)     # as a live participant does
        assert segment in dds_segments(os.getpid())
        assert remove_dds_segments([segment]) == []
        assert Path(segment).exists()
        fcntl.flock(lock, fcntl.LOCK_UN)                     # its owner has gone
        assert remove_dds_segments([segment]) == [segment]
        assert not Path(segment).exists() and not Path(segment + '_el').exists()
    finally:
        os.close(lock)
        for path in (segment, segment + '_el'):
            Path(path).unlink(missing_ok=True)


def test_furuta_run_removes_the_segments_of_a_node_that_was_killed(
        launch: Callable[..., Launch], tmp_path: Path) -> None:
    run: Launch = launch('--duration', '300', '--log-dir', str(tmp_path / 'logs'), shm=True)
    nodes = run.wait_nodes(4)
    sim_log = tmp_path / 'logs' / 'simulator.log'
    wait_for(lambda: 'sampling started' in sim_log.read_text(errors='replace'), STARTUP_S,
             'the loop to run')
    victim = next(p for p in nodes if 'theta_filter_node' in p.command())
    segments = dds_segments(victim.pid)
    assert segments
    victim.kill()                            # no teardown: its segments stay behind
    wait_gone([victim], 10.0)
    assert all(Path(s).exists() for s in segments)
    code = run.popen.wait(timeout=120.0)     # the run ends: a node died
    assert code != 0, run.output()
    assert not [s for s in segments if Path(s).exists() or Path(s + '_el').exists()]
