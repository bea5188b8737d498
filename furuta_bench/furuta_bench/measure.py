"""Running ``furuta bench``'s configurations: realtime with its floors, and lockstep.

Each configuration runs the graph (:class:`furuta_bringup.graph.GraphRun`) on the
simulator, or with ``--driver hw`` on a board emulator (:class:`BoardEmulator`), beside
its timer floor, then the bare relay chain; :class:`RssSampler` traces memory.
furuta_bringup is imported where it is used, so ``furuta bench --help`` stays light.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from furuta_bench.floors import PERIOD_S, Floor, floor_seconds
from furuta_bench.summary import CHAIN_KEYS, number, ratio, summarise

STALE_AFTER = 0.1                    # s, controller.stale_after for the benchmark
#: driver settings for the benchmark (--driver hw): ride out this VM's stalls, as the tests do
DRIVER_SETS = {'command_timeout': 0.1, 'board_watchdog_ms': 500, 'sample_timeout': 1.0}

_LOG_LINE = re.compile(r'\[(\d+\.\d+)\] \[[\w./]*simulator\]: (sampling started|finished after)')


# --- memory trace ---------------------------------------------------------------------

class RssSampler:
    """Samples the RSS of every process of a GraphRun (and of this one) every ``every`` s."""

    def __init__(self, procs: Callable[[], Mapping[str, Any]], every: float) -> None:
        self._procs = procs
        self.every = every
        self.trace: dict[str, list[tuple[float, float]]] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name='rss-sampler', daemon=True)
        self._t0 = time.monotonic()

    def start(self) -> None:
        """Start sampling (the first sample at once)."""
        self._t0 = time.monotonic()
        self._thread.start()

    def stop(self) -> None:
        """Stop and wait for the sampling thread."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=self.every + 5.0)

    def _loop(self) -> None:
        from furuta_bringup.graph import process_rss_mb

        while True:
            t = time.monotonic() - self._t0
            for name, proc in list(self._procs().items()):
                if proc.poll() is None:
                    mb = process_rss_mb(proc.pid)
                    if math.isfinite(mb):
                        self.trace.setdefault(name, []).append((t, mb))
            self.trace.setdefault('bench (monitor)', []).append((t, process_rss_mb(os.getpid())))
            if self._stop.wait(self.every):
                return

    def summary(self, warmup_fraction: float = 0.2) -> dict[str, dict[str, float]]:
        """Per process: first/min/max/last MiB and the slope (MiB/min) after the warm-up.

        The slope is a least-squares fit over the samples after the first
        ``warmup_fraction`` of the trace (imports, discovery, buffers filling).
        """
        out: dict[str, dict[str, float]] = {}
        for name, points in self.trace.items():
            if not points:
                continue
            t_end = points[-1][0]
            later = [p for p in points if p[0] >= warmup_fraction * t_end] or points
            values = [mb for _, mb in later]
            out[name] = {'samples': len(points), 'first_mb': points[0][1],
                         'min_mb': min(values), 'max_mb': max(values), 'last_mb': points[-1][1],
                         'span_s': t_end, 'slope_mb_per_min': _slope(later) * 60.0}
        return out


def _slope(points: Sequence[tuple[float, float]]) -> float:
    """Least-squares slope (units per s) of (t, value) points; 0 for fewer than two."""
    n = len(points)
    if n < 2:
        return 0.0
    mt = sum(t for t, _ in points) / n
    mv = sum(v for _, v in points) / n
    stt = sum((t - mt) ** 2 for t, _ in points)
    return 0.0 if stt == 0.0 else sum((t - mt) * (v - mv) for t, v in points) / stt


# --- the board emulator (--driver hw) ---------------------------------------------------

class BoardEmulator:
    """``furuta board-emulator`` in its own process, on a pty behind the symlink ``link``."""

    def __init__(self, link: Path, params: Sequence[str], extra: Sequence[str] = ()) -> None:
        """``extra``: more emulator options, e.g. ``('--lockstep',)``."""
        from furuta_bringup.graph import BringupError
        from furuta_bringup.launcher import LauncherTie

        self.link = link
        self._log = open(link.with_suffix('.log'), 'wb')  # noqa: SIM115 - closed in stop()
        cmd = [sys.executable, '-m', 'furuta_hw.board_emulator', '--link', str(link),
               '--initial-theta', '0.02', '--seed', '1', *extra]
        if params:           # the emulator reads one file's simulator section: the last
            cmd += ['--params', str(params[-1])]
        self._tie = LauncherTie()      # PR_SET_PDEATHSIG: it stops if the bench is killed
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=self._log,
                                     start_new_session=True, preexec_fn=self._tie.preexec())
        deadline = time.monotonic() + 20.0
        while not link.exists():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise BringupError('the board emulator did not start: '
                                   + link.with_suffix('.log').read_text(errors='replace')[-500:])
            time.sleep(0.05)

    def cpu_seconds(self) -> float:
        """CPU time (s) the emulator has used so far."""
        from furuta_bringup.graph import process_cpu_seconds

        return process_cpu_seconds(self.proc.pid)

    def stop(self) -> None:
        """SIGTERM, then SIGKILL after 5 s."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        self._tie.close()


# --- one configuration ----------------------------------------------------------------

def _sets(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """The --set overrides with the benchmark's controller (and driver) limits beneath."""
    from furuta_bringup.graph import parse_sets

    sets = parse_sets(args.set or [])
    sets.setdefault('controller', {}).setdefault('stale_after', STALE_AFTER)
    if args.driver == 'hw':
        driver = sets.setdefault('driver', {})
        for key, value in DRIVER_SETS.items():
            driver.setdefault(key, value)
    return sets


def bench_config(deploy: str, executor: str, args: argparse.Namespace, work: Path,
                 viewer: bool = False, tag: str = '') -> dict[str, Any]:
    """Run one configuration in realtime and return its figures.

    ``viewer``: with the viewer node serving Foxglove on a free port (``tag`` tells the
    repeated runs' logs apart).
    """
    from furuta_bench.relay_chain import run_chain
    from furuta_bringup.graph import GraphRun, RunOptions
    from furuta_bringup.launcher import Interrupted

    name = f'{deploy}-{executor}{tag}'
    record = not args.no_record
    floor_before = Floor(floor_seconds(args)).result() if args.floor == 'before' else {}
    concurrent: list[Floor] = []

    def progress(_sim_time: float) -> None:
        if args.floor == 'concurrent' and not concurrent:
            concurrent.append(Floor(floor_seconds(args)))

    hardware = args.driver == 'hw'
    # --realtime: the emulated board above the loop, as a real board is off the PC's CPUs
    emulator = (BoardEmulator(work / f'{name}-board', args.params or (),
                              ('--realtime',) if args.realtime else ())
                if hardware else None)
    try:
        opts = RunOptions(compensator=args.compensator, mode='realtime', deploy=deploy,
                          executor=executor, duration=args.duration,
                          params=args.params or (), sets=_sets(args), log_dir=str(work / name),
                          timeout=args.duration + 120.0, watch_loop=False, progress=progress,
                          bag=str(work / f'{name}.bag') if record else None,
                          record_via=args.record_via,
                          driver=args.driver, port=str(emulator.link) if emulator else '',
                          realtime=args.realtime, foxglove=viewer, foxglove_port=0)
        run = GraphRun(opts)
        sampler = (RssSampler(lambda: run.procs, args.memory_trace) if args.memory_trace
                   else None)
        cpu0, wall0 = time.process_time(), time.monotonic()
        emulator_cpu0 = emulator.cpu_seconds() if emulator else 0.0
        try:
            with run:
                if sampler is not None:
                    sampler.start()
                result = run.run()
            if result.interrupted:        # stopped like Ctrl-C: no further configuration
                raise Interrupted(result.interrupted)
        finally:
            if sampler is not None:
                sampler.stop()
            floor = concurrent[0].result() if concurrent else floor_before
            for f in concurrent:
                f.stop()
        wall = max(time.monotonic() - wall0, 1e-9)
        emulator_cpu = (100.0 * (emulator.cpu_seconds() - emulator_cpu0) / wall if emulator
                        else math.nan)
    finally:
        if emulator is not None:
            emulator.stop()
    monitor_cpu = 100.0 * (time.process_time() - cpu0) / wall
    row = summarise(deploy, executor, record, result, floor, monitor_cpu, args.driver)
    if hardware:
        row['emulator_cpu_percent'] = emulator_cpu
    chain = run_chain(deploy, executor, args.duration, realtime=args.realtime,
                      record=record, driver=args.driver, tapped=args.record_via == 'tap')
    row['chain'] = {k: float(chain.get(k, math.nan)) for k in CHAIN_KEYS}
    if 'problem' in chain:
        row['problems'].append(f'bare chain: {chain["problem"]}')
    row['cpu_ratio_to_chain'] = ratio(row['cpu_us_per_sample'],
                                      row['chain']['cpu_us_per_sample'])
    row['floor_mode'] = args.floor
    row['viewer'] = viewer
    row['compensator'] = args.compensator
    row['duration_s'] = args.duration
    bag = work / f'{name}.bag'
    if bag.exists():
        row['bag_mb'] = sum(f.stat().st_size for f in bag.rglob('*') if f.is_file()) / 2**20
        shutil.rmtree(bag, ignore_errors=True)
    if sampler is not None:
        row['memory_trace'] = sampler.summary()
        row['memory_trace_every_s'] = args.memory_trace
    return row


# --- lockstep ---------------------------------------------------------------------------

def lockstep_times(log: Path) -> tuple[float, float] | None:
    """Wall times (s, system clock) of 'sampling started' and 'finished' in a log."""
    if not log.exists():
        return None
    start = end = math.nan
    for m in _LOG_LINE.finditer(log.read_text(errors='replace')):
        if m.group(2) == 'sampling started':
            start = float(m.group(1))
        else:
            end = float(m.group(1))
    return (start, end) if math.isfinite(start) and math.isfinite(end) else None


def bench_lockstep(deploy: str, executor: str, args: argparse.Namespace, work: Path
                   ) -> dict[str, Any]:
    """The whole graph with recording in lockstep: sample time / wall time."""
    from furuta_bringup.graph import GraphRun, RunOptions
    from furuta_bringup.launcher import Interrupted

    name = f'lockstep-{deploy}-{executor}'
    record = not args.no_record
    opts = RunOptions(compensator=args.compensator, mode='lockstep', deploy=deploy,
                      executor=executor, duration=args.lockstep_duration,
                      params=args.params or (), sets=_sets(args),
                      timeout=60.0 + 30.0 * args.lockstep_duration, log_dir=str(work / name),
                      watch_loop=False, bag=str(work / f'{name}.bag') if record else None,
                      realtime=args.realtime)
    with GraphRun(opts) as run:
        result = run.run()
        log = work / name / ('composed.log' if deploy == 'composed' else 'simulator.log')
        times = lockstep_times(log)
    if result.interrupted:
        raise Interrupted(result.interrupted)
    sim = result.reports.get('simulator')
    samples = number(sim.values.get('samples')) if sim is not None else math.nan
    wall = times[1] - times[0] if times else math.nan
    sample_time = samples * PERIOD_S
    shutil.rmtree(work / f'{name}.bag', ignore_errors=True)
    cpu_total = sum(result.cpu_percent.values()) if result.cpu_percent else math.nan
    return {'deploy': deploy, 'executor': executor, 'record': record, 'samples': samples,
            'sample_time_s': sample_time, 'wall_time_s': wall,
            'speed': sample_time / wall if wall > 0 else math.nan,
            'misses': number(sim.values.get('misses')) if sim is not None else math.nan,
            'cpu_percent': dict(result.cpu_percent), 'cpu_total_percent': cpu_total,
            # CPU time the whole graph spends per sample (us): what bounds the speed
            'cpu_us_per_sample': (cpu_total / 100.0 * wall / samples * 1e6
                                  if samples > 0 else math.nan),
            'problems': list(result.problems)}


