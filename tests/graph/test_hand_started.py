"""Graphs started by hand, as a user does, and how every process stops (docs/hand-started.md).

Real processes: the console scripts of this venv (``.venv/bin/simulator`` ...), with no
parameter file and no option beyond what the docs show. The loop nodes follow the
simulator's time mode by themselves (sim time with the lockstep simulator's /clock), so the
graph balances and nothing faults 'state stale'. Stop signals at every moment of a node's
life (importing, just ready, mid-run) end it quietly: no traceback, no ``[FATAL]``, no
``context is invalid``, exit code 0 (``furuta``: 128 + the signal). Every process a test
starts is stopped by that test (SIGINT, then SIGKILL of its session), also when it fails.
Waits are polls with deadlines (a busy machine); no fixed sleeps.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.graph

BIN = Path(sys.executable).parent
LOOP = ('simulator', 'theta_filter', 'controller', 'friction_compensator')
STARTUP_S = 180.0          # a busy 2-core machine: imports alone take seconds per process
STOP_S = 20.0
#: what a quiet stop never prints
NOISE = re.compile(r"Traceback|\[FATAL\]|context is invalid|KeyboardInterrupt|Exception in '")


class Proc:
    """A console script in its own session, its stderr+stdout in a file; stop() kills."""

    def __init__(self, name: str, args: list[str], log_dir: Path) -> None:
        self.name = name
        self.log = log_dir / f'{name}.log'
        with open(self.log, 'wb') as out:
            self.popen = subprocess.Popen([str(BIN / name), *args], stdout=out,
                                          stderr=subprocess.STDOUT, start_new_session=True)

    def stop(self, sig: int = signal.SIGINT, grace: float = STOP_S) -> int:
        """Send ``sig`` (if still running), wait up to ``grace`` s, else SIGKILL; the code."""
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
            try:
                self.popen.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                os.killpg(self.popen.pid, signal.SIGKILL)
                self.popen.wait()
        return self.popen.returncode

    def output(self) -> str:
        return self.log.read_text(errors='replace')

    def catches(self, signum: int) -> bool:
        """Whether the process has a handler for ``signum`` now (/proc/PID/status)."""
        try:
            status = Path(f'/proc/{self.popen.pid}/status').read_text()
        except OSError:
            return False
        mask = next(ln for ln in status.splitlines() if ln.startswith('SigCgt:'))
        return bool(int(mask.split()[1], 16) & (1 << (signum - 1)))

    def has_loaded(self, fragment: str) -> bool:
        """Whether a shared object whose path contains ``fragment`` is mapped."""
        try:
            return fragment in Path(f'/proc/{self.popen.pid}/maps').read_text()
        except OSError:
            return False


@contextmanager
def processes() -> Iterator[list[Proc]]:
    """A list to put started processes in; all are stopped at the end, in reverse order."""
    procs: list[Proc] = []
    try:
        yield procs
    finally:
        for proc in reversed(procs):
            proc.stop(signal.SIGKILL if proc.popen.poll() is None else signal.SIGINT, 5.0)


def wait_for(condition: Callable[[], bool], timeout: float, what: str,
             procs: Sequence[Proc] = ()) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        dead = [f'{p.name} exited {p.popen.returncode}:\n{p.output()[-3000:]}'
                for p in procs if p.popen.poll() is not None]
        assert not dead, '\n'.join(dead)
        if time.monotonic() > deadline:
            logs = '\n'.join(f'--- {p.name}\n{p.output()[-2000:]}' for p in procs)
            raise AssertionError(f'timed out after {timeout:g} s waiting for {what}\n{logs}')
        time.sleep(0.02)


def assert_quiet(proc: Proc, code: int, expected: int = 0) -> None:
    text = proc.output()
    noise = NOISE.findall(text)
    assert not noise, f'{proc.name} printed {noise}:\n{text[-4000:]}'
    assert code == expected, f'{proc.name} exited {code}, not {expected}:\n{text[-4000:]}'


class Diagnostics:
    """/diagnostics by node name, read by a plain rclpy node in the test process."""

    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.context = rclpy.Context()
        rclpy.init(context=self.context, args=['test_hand_started'])
        self.node = Node('test_hand_started', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.reports: dict[str, list[tuple[str, dict[str, str]]]] = {}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)

    def _on_diag(self, msg: Any) -> None:
        for s in msg.status:
            values = {kv.key: kv.value for kv in s.values}
            self.reports.setdefault(s.name, []).append((s.message, values))

    def last(self, name: str) -> dict[str, str]:
        reports = self.reports.get(name)
        return reports[-1][1] if reports else {}

    def messages(self, name: str) -> list[str]:
        return [m for m, _ in self.reports.get(name, [])]

    def spin_until(self, condition: Callable[[], bool], timeout: float, what: str,
                   procs: list[Proc]) -> None:
        def spun() -> bool:
            self.executor.spin_once(timeout_sec=0.05)
            return condition()
        wait_for(spun, timeout, what, procs)

    def close(self) -> None:
        import rclpy
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@contextmanager
def diagnostics() -> Iterator[Diagnostics]:
    diag = Diagnostics()
    try:
        yield diag
    finally:
        diag.close()


def balances(diag: Diagnostics, procs: list[Proc], samples: int = 3000) -> None:
    """Wait until the controller balances and the simulator took ``samples`` samples."""
    def balancing() -> bool:
        sim = diag.last('/simulator')
        return (diag.last('/controller').get('state') == 'balancing'
                and int(sim.get('samples', '0')) >= samples)
    diag.spin_until(balancing, STARTUP_S, f'balancing and {samples} samples', procs)
    sim = diag.last('/simulator')
    print(f"simulator: samples={sim.get('samples')} misses={sim.get('misses')} "
          f"watchdog_zeroed={sim.get('watchdog_zeroed')}")
    assert sim.get('mode') == 'lockstep'
    assert 'fault' not in diag.messages('/controller'), diag.reports['/controller']
    assert diag.last('/controller').get('fault_reason') == ''


def test_hand_started_processes_balance_on_the_simulators_clock(tmp_path: Path) -> None:
    """The four executables with no argument: lockstep (the simulator's default), the loop
    nodes on sim time by themselves; Ctrl-C mid-run stops each quietly with 0."""
    with processes() as procs, diagnostics() as diag:
        for name in LOOP:
            procs.append(Proc(name, [], tmp_path))
        balances(diag, procs)
        controller = next(p for p in procs if p.name == 'controller')
        assert 'on sim time' in controller.output()
        codes = {p.name: p.stop(signal.SIGINT) for p in procs}   # mid-run, lockstep
        for p in procs:
            assert 'state stale' not in p.output(), p.output()
            assert_quiet(p, codes[p.name])


def test_composed_alone_balances(tmp_path: Path) -> None:
    """``composed`` with no argument balances in lockstep; Ctrl-C mid-run: quiet, 0."""
    with processes() as procs, diagnostics() as diag:
        composed = Proc('composed', [], tmp_path)
        procs.append(composed)
        balances(diag, procs)
        assert 'state stale' not in composed.output()
        assert_quiet(composed, composed.stop(signal.SIGINT))


def test_realtime_simulator_keeps_the_loop_nodes_on_wall_time(tmp_path: Path) -> None:
    """A realtime simulator publishes no /clock: the loop nodes stay on wall time, the
    stale check judges wall-clock ages (what the rig needs), and a use_sim_time given as a
    parameter is never overridden."""
    realtime = ['--ros-args', '-p', 'mode:=realtime']
    with processes() as procs, diagnostics() as diag:
        procs.append(Proc('simulator', realtime, tmp_path))
        procs.append(Proc('theta_filter', [], tmp_path))
        procs.append(Proc('controller', [], tmp_path))
        procs.append(Proc('friction_compensator',
                          ['--ros-args', '-p', 'use_sim_time:=false'], tmp_path))
        # both: a node's status also goes out when its matches change, so the controller's
        # can come before the simulator's first one
        diag.spin_until(lambda: int(diag.last('/controller').get('received', '0')) > 500
                        and bool(diag.last('/simulator')),
                        STARTUP_S, 'the controller receiving states, a simulator status', procs)
        assert diag.last('/simulator').get('mode') == 'realtime'
        by_name = {p.name: p for p in procs}
        assert 'on wall time' in by_name['controller'].output()
        assert 'on wall time' in by_name['theta_filter'].output()
        compensator = by_name['friction_compensator'].output()
        assert 'on sim time' not in compensator and 'on wall time' not in compensator
        for p in procs:
            assert_quiet(p, p.stop(signal.SIGINT))


# --- a stop signal at every moment of a node's life --------------------------------------

def _entered(proc: Proc) -> bool:
    """The entry point's handlers are in: SIGTERM is caught (Python itself catches only
    SIGINT, from its start: a Ctrl-C during the interpreter's site imports is Python's)."""
    return proc.catches(signal.SIGTERM)


#: a library each executable maps late in its imports (after rclpy): numpy for the
#: controller, scipy (theta_filter's matrix exponential) for the composed process
LATE_IMPORT = {'controller': '/numpy/', 'composed': '/scipy/'}


def _importing(proc: Proc) -> bool:
    """Entered, and its late import (LATE_IMPORT) not loaded yet."""
    return _entered(proc) and not proc.has_loaded(LATE_IMPORT[proc.name])


@pytest.mark.parametrize('name', ['controller', 'composed'])
def test_stop_while_importing_is_quiet(tmp_path: Path, name: str) -> None:
    with processes() as procs:
        proc = Proc(name, [], tmp_path)
        procs.append(proc)
        wait_for(lambda: _entered(proc), STARTUP_S, 'the entry handler', procs)
        assert _importing(proc), f'{LATE_IMPORT[name]} was loaded already: this test no ' \
                                 'longer stops the process while it imports'
        assert_quiet(proc, proc.stop(signal.SIGINT))


@pytest.mark.parametrize(('name', 'sig'), [('controller', signal.SIGINT),
                                           ('controller', signal.SIGHUP),
                                           ('simulator', signal.SIGINT),
                                           ('composed', signal.SIGHUP)])
def test_stop_right_after_ready_is_quiet(tmp_path: Path, name: str, sig: int) -> None:
    """Ready: rclpy is up (stop_with_launcher catches SIGHUP); the nodes are being built."""
    with processes() as procs:
        proc = Proc(name, [], tmp_path)
        procs.append(proc)
        wait_for(lambda: proc.catches(signal.SIGHUP), STARTUP_S, 'ready (SIGHUP caught)',
                 procs)
        assert_quiet(proc, proc.stop(sig))


def test_furuta_run_stopped_at_once_exits_130_quietly(tmp_path: Path) -> None:
    """``furuta run`` Ctrl-C'd as soon as it can take a signal: 130, no traceback."""
    with processes() as procs:
        proc = Proc('furuta', ['run', '--duration', '5'], tmp_path)
        procs.append(proc)
        wait_for(lambda: _entered(proc), STARTUP_S, 'the entry handler', procs)
        assert_quiet(proc, proc.stop(signal.SIGINT), 128 + signal.SIGINT)


# --- furuta run's node logs -----------------------------------------------------------

def _logs_line(text: str) -> Path | None:
    match = re.search(r'node logs in (\S+)', text)
    return Path(match.group(1)) if match else None


def test_furuta_run_keeps_the_logs_only_when_a_node_failed(tmp_path: Path) -> None:
    """A clean run names no log directory (it is gone); a run whose controller is killed
    keeps its logs and says where."""
    clean = subprocess.run([str(BIN / 'furuta'), 'run', '--duration', '1'],
                           capture_output=True, text=True, timeout=600)
    assert clean.returncode == 0, clean.stdout + clean.stderr
    assert _logs_line(clean.stdout + clean.stderr) is None, clean.stdout + clean.stderr

    with processes() as procs:
        run = Proc('furuta', ['run', '--deploy', 'processes', '--duration', '600'], tmp_path)
        procs.append(run)

        def controller_pid() -> int | None:
            for task in Path(f'/proc/{run.popen.pid}/task').glob('*'):
                for pid in (task / 'children').read_text().split():
                    try:
                        cmd = Path(f'/proc/{pid}/cmdline').read_text()
                    except OSError:
                        continue
                    if 'furuta_control.controller_node' in cmd:
                        return int(pid)
            return None

        wait_for(lambda: controller_pid() is not None, STARTUP_S, 'the controller process',
                 procs)
        pid = controller_pid()
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        code = run.popen.wait(timeout=STARTUP_S)
        text = run.output()
        assert code == 1, text
        kept = _logs_line(text)
        assert kept is not None, text
        try:
            assert 'a node failed' in text
            assert (kept / 'controller.log').exists(), sorted(kept.iterdir())
        finally:
            shutil.rmtree(kept, ignore_errors=True)
