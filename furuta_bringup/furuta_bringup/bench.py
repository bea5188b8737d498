"""``furuta bench``: the 1 kHz loop measured in realtime, side by side, against a floor.

For each configuration (deployment x executor), one after another in one run, the graph
runs in realtime mode on the simulator (with the recorder, into a temporary bag, unless
``--no-record``) and reports:

* loop latency p50/p99/p99.9/max (us): sample stamp t_k -> the simulator applies the
  command for t_k, every applied command counted, late ones too (the simulator's
  /diagnostics histogram, 10 us bins);
* deadline misses: samples whose command was not applied before sample k + 1, as a
  fraction of the samples; skipped samples (the timer slept through a whole period: the
  plant runs, nothing is published) are counted apart as overruns;
* drops per topic and node, from every node's stamp-gap counters and the recorder's gaps
  (they include the skipped samples, which no node can tell from a loss; ``drops_net``
  subtracts them);
* the sampling period p1/p50/p99 (us) of the simulator's timer;
* CPU per node process and in total, % of one core, between the start and the end of
  sampling (and the benchmark's own monitor process apart); RSS per process (MiB);
* the chain floor: the same topology, executor, QoS and deployment with nodes that do no
  work (:mod:`furuta_bringup.relay_chain`: a 1 kHz source, three relays, a sink in the
  recorder's place), run right after each configuration; its latency, misses and CPU us
  per sample stand beside the graph's (``chain`` in ``--json``), and the graph's CPU per
  sample is also given as a ratio to the chain's;
* the timer floor: the wake-up lateness (us) of a bare Python 1 kHz loop (absolute deadlines,
  ``time.sleep``) in its own process, run while each configuration runs (``--floor
  concurrent``, the default: the same load at the same moment; this machine's noise
  swings within seconds) or for 3 s right before it (``--floor before``); every latency
  figure is also given as a ratio to that floor's p99, and the fraction of the floor's
  deadlines it slept through (a whole period late) is the counterpart of the
  simulator's overruns;
* lockstep speed: the whole graph with the recorder in lockstep, sample time / wall time
  between the simulator's 'sampling started' and 'finished' log lines, per deployment.

With ``--driver hw`` the driver node stands for the simulator, on a board emulator
(``furuta board-emulator``) started for each configuration: latency is t_k -> the command
frame for sample k written to the board, the period is the interval between sample
arrivals at the PC, overruns are samples the board sent that never arrived, and the
emulator's own CPU is listed apart (it is the rig, not the graph). Lockstep does not
exist on a rig, so those runs are skipped.

The controller's stale-state fault limit is raised to 100 ms (a scheduling hiccup on a
loaded machine would latch the fault and change what the loop computes); pass
``--set controller.stale_after=0.005`` to keep the rig's limit. On the driver the PC
watchdog holds a command for 100 ms and the board's for 500 ms, for the same reason.
Budgets are checked and printed; they are benchmark results, the exit code is 0 when
every run completed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

DEPLOYS = ('composed', 'processes')
EXECUTORS = ('events', 'single')
DEFAULT_EXECUTOR = 'events'          # furuta_ros.main.DEFAULT_EXECUTOR
PERIOD_S = 1e-3
STALE_AFTER = 0.1                    # s, controller.stale_after for the benchmark
#: driver settings for the benchmark (--driver hw): ride out this VM's stalls, as the tests do
DRIVER_SETS = {'command_timeout': 0.1, 'board_watchdog_ms': 500, 'sample_timeout': 1.0}

#: (deploy, executor or None = the default, key, limit, what): key <= limit is met
BUDGETS = (
    ('composed', None, 'latency_p99_us', 500.0, 'composed, default executor: latency p99'),
    ('composed', None, 'miss_fraction', 0.001, 'composed, default executor: misses'),
    ('composed', None, 'cpu_total_percent', 60.0,
     'composed, default executor: whole graph with recorder, % of one core'),
    ('processes', None, 'latency_p99_us', 900.0, 'one process per node: latency p99'),
    ('processes', None, 'miss_fraction', 0.01, 'one process per node: misses'),
    ('composed', None, 'cpu_ratio_to_chain', 1.5,
     'composed, default executor: CPU per sample, x the bare chain'),
    ('processes', None, 'cpu_ratio_to_chain', 1.5,
     'one process per node: CPU per sample, x the bare chain'),
)
#: the chain's figures reported beside each configuration's
CHAIN_KEYS = ('latency_p50_us', 'latency_p99_us', 'miss_fraction', 'cpu_us_per_sample')
LOCKSTEP_BUDGET = 3.0                # x real time, whole graph with recording
#: --foxglove: the viewer off/on per run; 'both' alternates, twice, in one session
VIEWER_RUNS = {'off': (False,), 'on': (True,), 'both': (False, True, False, True)}

#: (node, diagnostics key, topic) of the stamp-gap counters
DROP_COUNTERS = (
    ('theta_filter', 'dropped', 'joint_states'),
    ('controller', 'dropped', 'state'),
    ('friction_compensator', 'dropped_states', 'state'),
    ('friction_compensator', 'dropped_controls', 'linear_control'),
    ('simulator', 'dropped_commands', 'command'),
    ('driver', 'dropped_commands', 'command'),
)

_LOG_LINE = re.compile(r'\[(\d+\.\d+)\] \[[\w./]*simulator\]: (sampling started|finished after)')


# --- the floor ------------------------------------------------------------------------

def floor_loop(seconds: float, period: float = PERIOD_S) -> dict[str, float]:
    """Wake-up lateness (us) of a bare periodic loop: absolute deadlines and time.sleep.

    Like an rcl timer, a wake-up more than one period late skips the deadlines it slept
    through (counted in ``skipped``) instead of firing a burst of catch-up wake-ups.
    """
    period_ns = round(period * 1e9)
    n = max(1, round(seconds / period))
    late: list[float] = []
    skipped = 0
    clock = time.monotonic_ns
    deadline = clock() + period_ns
    for _ in range(n):
        delay = deadline - clock()
        if delay > 0:
            time.sleep(delay * 1e-9)
        now = clock()
        late.append((now - deadline) * 1e-3)
        deadline += period_ns
        if now > deadline:
            missed = (now - deadline) // period_ns + 1
            skipped += missed
            deadline += missed * period_ns
    late.sort()
    return {'floor_p50_us': _rank(late, 50.0), 'floor_p99_us': _rank(late, 99.0),
            'floor_p999_us': _rank(late, 99.9), 'floor_max_us': late[-1],
            'floor_wakeups': len(late), 'floor_skipped': skipped,
            # deadlines slept through, as the simulator's overruns / samples
            'floor_overrun_fraction': skipped / (len(late) + skipped)}


def _rank(ordered: Sequence[float], p: float) -> float:
    """Nearest-rank percentile of sorted values."""
    return ordered[max(0, math.ceil(p / 100.0 * len(ordered)) - 1)]


def _floor_main() -> None:
    """Entry of the floor subprocess: ``python -c ... SECONDS`` prints one JSON object."""
    print(json.dumps(floor_loop(float(sys.argv[1]))), flush=True)


class Floor:
    """The floor loop in its own process (own interpreter, no ROS, nothing else to do)."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.proc = subprocess.Popen(
            [sys.executable, '-c', 'from furuta_bringup.bench import _floor_main; _floor_main()',
             f'{seconds:g}'], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def result(self) -> dict[str, float]:
        """Wait for it and return its figures (NaN if it failed)."""
        try:
            out, err = self.proc.communicate(timeout=self.seconds + 60.0)
            return dict(json.loads(out))
        except (subprocess.TimeoutExpired, json.JSONDecodeError, ValueError):
            self.stop()
            return {'floor_p50_us': math.nan, 'floor_p99_us': math.nan,
                    'floor_p999_us': math.nan, 'floor_max_us': math.nan}

    def stop(self) -> None:
        """Kill it if it still runs."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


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


# --- one configuration ----------------------------------------------------------------

def _num(text: str | None) -> float:
    try:
        return float(text) if text not in (None, '') else math.nan
    except ValueError:
        return math.nan


def _ratio(value: float, floor: float) -> float:
    return value / floor if floor > 0.0 and math.isfinite(floor) else math.nan


def _sets(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    from furuta_bringup.graph import parse_sets

    sets = parse_sets(args.set or [])
    sets.setdefault('controller', {}).setdefault('stale_after', STALE_AFTER)
    if args.driver == 'hw':
        driver = sets.setdefault('driver', {})
        for key, value in DRIVER_SETS.items():
            driver.setdefault(key, value)
    return sets


def drops_from(reports: Mapping[str, Any]) -> dict[str, int]:
    """'topic@node' -> samples missing from that node's input (stamp gaps), recorder too."""
    drops: dict[str, int] = {}
    for node, key, topic in DROP_COUNTERS:
        report = reports.get(node)
        if report is not None and key in report.values:
            count = _num(report.values[key])
            if math.isfinite(count):
                drops[f'{topic}@{node}'] = int(count)
    recorder = reports.get('recorder')
    if recorder is not None:
        for key, value in recorder.values.items():
            if key.endswith('.gaps') and math.isfinite(_num(value)):
                drops[f'{key[:-5].rsplit("/", 1)[-1]}@recorder'] = int(_num(value))
    return drops


def summarise(deploy: str, executor: str, record: bool, result: Any,
              floor: Mapping[str, float], monitor_cpu: float, driver: str = 'sim'
              ) -> dict[str, Any]:
    """One configuration's figures from a RunResult and its floor."""
    sim = result.reports.get('driver' if driver == 'hw' else 'simulator')
    values = sim.values if sim is not None else {}
    samples = _num(values.get('samples'))
    misses = _num(values.get('misses'))
    # the driver cannot skip a sample; the board's samples that never arrived stand in
    overruns = _num(values.get('lost_samples' if driver == 'hw' else 'overruns'))
    row: dict[str, Any] = {'deploy': deploy, 'executor': executor, 'driver': driver,
                           'record': record, 'samples': samples,
                           'latency_count': _num(values.get('latency_count'))}
    for p in ('p50', 'p99', 'p999', 'max'):
        row[f'latency_{p}_us'] = _num(values.get(f'latency_{p}_us'))
    row['misses'] = misses
    row['miss_fraction'] = misses / samples if samples > 0 else math.nan
    row['overruns'] = overruns
    if driver == 'hw':      # read together with a later sample: could not be answered in time
        row['batched_samples'] = _num(values.get('batched_samples'))
    row['overrun_fraction'] = overruns / samples if samples > 0 else math.nan
    for p in ('p1', 'p50', 'p99'):
        row[f'period_{p}_us'] = _num(values.get(f'period_{p}_us'))
    for p in ('p50', 'p99', 'max'):    # the simulator timer's own wake-up lateness
        row[f'wake_{p}_us'] = _num(values.get(f'wake_{p}_us'))
    drops = drops_from(result.reports)
    skipped = int(overruns) if math.isfinite(overruns) else 0
    row['drops'] = drops
    row['drops_total'] = sum(drops.values())
    row['skipped_samples'] = skipped
    row['drops_net'] = {k: max(0, v - skipped) for k, v in drops.items()}
    row['cpu_percent'] = dict(result.cpu_percent)
    row['cpu_total_percent'] = sum(result.cpu_percent.values()) if result.cpu_percent else math.nan
    # realtime: one sample per period, so % of a core over the sampling -> us per sample
    row['cpu_us_per_sample'] = row['cpu_total_percent'] / 100.0 * PERIOD_S * 1e6
    # the recorder runs in a process of its own in both deployments: its cost apart
    recorder_cpu = result.cpu_percent.get('recorder', math.nan)
    row['recorder_cpu_us_per_sample'] = recorder_cpu / 100.0 * PERIOD_S * 1e6
    row['monitor_cpu_percent'] = monitor_cpu
    row['rss_mb'] = dict(result.rss_mb)
    row.update({k: floor.get(k, math.nan) for k in
                ('floor_p50_us', 'floor_p99_us', 'floor_p999_us', 'floor_max_us',
                 'floor_overrun_fraction')})
    for p in ('p50', 'p99', 'p999', 'max'):
        row[f'latency_{p}_ratio'] = _ratio(row[f'latency_{p}_us'], row['floor_p99_us'])
    controller = result.reports.get('controller')
    row['controller_state'] = controller.message if controller is not None else None
    faulted_in_run = any(p.startswith('controller fault') for p in result.problems)
    if row['controller_state'] == 'fault' and not faulted_in_run:
        # the last report comes after the simulator finished: the state went stale then
        row['controller_state'] = 'ran to the end'
    row['realtime'] = {k[len('realtime_'):]: v for k, v in values.items()
                       if k.startswith('realtime_')}
    row['problems'] = [p for p in result.problems if not p.startswith('controller fault')]
    if row['controller_state'] == 'fault':
        row['fault_reason'] = controller.values.get('fault_reason', '')
    return row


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


def bench_config(deploy: str, executor: str, args: argparse.Namespace, work: Path,
                 viewer: bool = False, tag: str = '') -> dict[str, Any]:
    """Run one configuration in realtime and return its figures.

    ``viewer``: with the viewer node serving Foxglove on a free port (``tag`` tells the
    repeated runs' logs apart).
    """
    from furuta_bringup.graph import GraphRun, RunOptions
    from furuta_bringup.launcher import Interrupted
    from furuta_bringup.relay_chain import run_chain

    name = f'{deploy}-{executor}{tag}'
    record = not args.no_record
    floor_before = Floor(floor_seconds(args)).result() if args.floor == 'before' else {}
    concurrent: list[Floor] = []

    def progress(_sim_time: float) -> None:
        if args.floor == 'concurrent' and not concurrent:
            concurrent.append(Floor(floor_seconds(args)))

    hardware = args.driver == 'hw'
    emulator = BoardEmulator(work / f'{name}-board', args.params or ()) if hardware else None
    try:
        opts = RunOptions(compensator=args.compensator, mode='realtime', deploy=deploy,
                          executor=executor, duration=args.duration,
                          params=args.params or (), sets=_sets(args), log_dir=str(work / name),
                          timeout=args.duration + 120.0, watch_loop=False, progress=progress,
                          bag=str(work / f'{name}.bag') if record else None,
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
    chain = run_chain(deploy, executor, args.duration, realtime=args.realtime)
    row['chain'] = {k: float(chain.get(k, math.nan)) for k in CHAIN_KEYS}
    if 'problem' in chain:
        row['problems'].append(f'bare chain: {chain["problem"]}')
    row['cpu_ratio_to_chain'] = _ratio(row['cpu_us_per_sample'],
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


def floor_seconds(args: argparse.Namespace) -> float:
    """How long the floor loop runs: --floor-seconds, else 3 s before / the run concurrently."""
    if args.floor_seconds is not None:
        seconds = float(args.floor_seconds)
    else:
        seconds = 3.0 if args.floor == 'before' else args.duration - 2.0
    if args.floor == 'concurrent':     # it starts with the first report, ~1 s in
        seconds = min(seconds, args.duration - 2.0)
    return max(1.0, seconds)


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
    samples = _num(sim.values.get('samples')) if sim is not None else math.nan
    wall = times[1] - times[0] if times else math.nan
    sample_time = samples * PERIOD_S
    shutil.rmtree(work / f'{name}.bag', ignore_errors=True)
    cpu_total = sum(result.cpu_percent.values()) if result.cpu_percent else math.nan
    return {'deploy': deploy, 'executor': executor, 'record': record, 'samples': samples,
            'sample_time_s': sample_time, 'wall_time_s': wall,
            'speed': sample_time / wall if wall > 0 else math.nan,
            'misses': _num(sim.values.get('misses')) if sim is not None else math.nan,
            'cpu_percent': dict(result.cpu_percent), 'cpu_total_percent': cpu_total,
            # CPU time the whole graph spends per sample (us): what bounds the speed
            'cpu_us_per_sample': (cpu_total / 100.0 * wall / samples * 1e6
                                  if samples > 0 else math.nan),
            'problems': list(result.problems)}


# --- budgets and output ---------------------------------------------------------------

def check_budgets(rows: Sequence[Mapping[str, Any]], lockstep: Sequence[Mapping[str, Any]]
                  ) -> list[dict[str, Any]]:
    """Each budget with its measured value and whether it is met (None: not measured)."""
    out: list[dict[str, Any]] = []
    for deploy, executor, key, limit, what in BUDGETS:
        ex = executor or DEFAULT_EXECUTOR
        row = next((r for r in rows if r['deploy'] == deploy and r['executor'] == ex
                    and not r.get('viewer')), None)
        value = math.nan if row is None else float(row.get(key, math.nan))
        if key == 'cpu_total_percent' and row is not None and not row['record']:
            value = math.nan            # the budget is for the graph *with* the recorder
        note = ''
        if row is not None and key == 'latency_p99_us' and row['floor_p99_us'] > limit:
            note = f'the bare 1 kHz timer alone had p99 {row["floor_p99_us"]:.0f} us'
        elif (row is not None and key == 'miss_fraction'
              and row['floor_overrun_fraction'] > limit):
            note = (f'the bare 1 kHz timer alone slept through '
                    f'{100 * row["floor_overrun_fraction"]:.1f} % of its deadlines')
        out.append({'budget': what, 'deploy': deploy, 'executor': ex, 'key': key,
                    'limit': limit, 'value': value, 'note': note,
                    'met': None if not math.isfinite(value) else value <= limit})
    for row in lockstep:
        value = float(row['speed'])
        need = 1e6 / (LOCKSTEP_BUDGET * 1000.0)
        note = (f'{row["cpu_us_per_sample"]:.0f} us of CPU per sample at '
                f'{row["cpu_total_percent"]:.0f} % of a core (3x needs <= {need:.0f} us and a '
                'whole core)') if math.isfinite(row['cpu_us_per_sample']) else ''
        out.append({'budget': f'lockstep, {row["deploy"]}, with recording: x real time',
                    'deploy': row['deploy'], 'executor': row['executor'], 'key': 'speed',
                    'limit': LOCKSTEP_BUDGET, 'value': value, 'note': note,
                    'met': None if not math.isfinite(value) or not row['record']
                    else value >= LOCKSTEP_BUDGET})
    return out


def _jsonable(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def _f(value: Any, fmt: str = '.0f') -> str:
    if isinstance(value, (int, float)) and math.isfinite(value):
        return format(value, fmt)
    return '-'


#: figures compared with the viewer on and off (on / off, means over the repeated runs)
VIEWER_KEYS = ('latency_p50_us', 'latency_p99_us', 'miss_fraction', 'overrun_fraction',
               'cpu_total_percent')


def viewer_ratios(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, float]]:
    """'deploy/executor' -> key -> mean with the viewer / mean without (``--foxglove both``)."""
    out: dict[str, dict[str, float]] = {}
    for deploy, executor in dict.fromkeys((r['deploy'], r['executor']) for r in rows):
        same = [r for r in rows if r['deploy'] == deploy and r['executor'] == executor]
        on = [r for r in same if r.get('viewer')]
        off = [r for r in same if not r.get('viewer')]
        if not on or not off:
            continue
        ratios = {}
        for key in VIEWER_KEYS:
            mean_on = sum(float(r[key]) for r in on) / len(on)
            mean_off = sum(float(r[key]) for r in off) / len(off)
            ratios[key] = mean_on / mean_off if mean_off > 0 else math.nan
        ratios['viewer_cpu_percent'] = sum(r['cpu_percent'].get('viewer', math.nan)
                                           for r in on) / len(on)
        out[f'{deploy}/{executor}'] = ratios
    return out


def viewer_ratio_lines(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The viewer's cost on the loop, as ratios with / without it."""
    lines = []
    for config, r in viewer_ratios(rows).items():
        lines.append(f'viewer on / off, {config}: latency p50 {_f(r["latency_p50_us"], ".2f")}'
                     f'x, p99 {_f(r["latency_p99_us"], ".2f")}x, misses '
                     f'{_f(r["miss_fraction"], ".2f")}x, overruns '
                     f'{_f(r["overrun_fraction"], ".2f")}x, CPU (whole graph, viewer included) '
                     f'{_f(r["cpu_total_percent"], ".2f")}x; the viewer itself '
                     f'{_f(r["viewer_cpu_percent"])} % of a core')
    return [''] + lines if lines else []


def report_lines(doc: Mapping[str, Any]) -> list[str]:
    """The human-readable report."""
    rows = doc['configurations']
    lines = [f'furuta bench: {doc["duration_s"]:g} s realtime per configuration, '
             f'compensator {doc["compensator"]}, recorder {"on" if doc["record"] else "off"}, '
             f'floor {doc["floor"]} ({doc["floor_seconds"]:g} s), {doc["cpus"]} CPUs, '
             f'{"realtime preset" if doc.get("realtime") else "default scheduling"}'
             + (f', --set {" ".join(doc["sets"])}' if doc['sets'] else ''), '',
             f'{"deploy":<10} {"executor":<8} {"latency p50/p99/p99.9/max us":>29} '
             f'{"x floor p99":>17} {"miss %":>7} {"ovr %":>6} {"period p1/p50/p99":>18} '
             f'{"drops":>6} {"CPU %":>6} {"tick late p50/p99":>17} {"floor p50/p99":>14}']
    for r in rows:
        label = r['executor'] + ('+viewer' if r.get('viewer') else '')
        lat = '/'.join(_f(r[f'latency_{p}_us']) for p in ('p50', 'p99', 'p999', 'max'))
        ratio = '/'.join(_f(r[f'latency_{p}_ratio'], '.2g') for p in ('p50', 'p99', 'max'))
        period = '/'.join(_f(r[f'period_{p}_us']) for p in ('p1', 'p50', 'p99'))
        floor = f'{_f(r["floor_p50_us"])}/{_f(r["floor_p99_us"])}'
        wake = f'{_f(r["wake_p50_us"])}/{_f(r["wake_p99_us"])}'
        lines.append(f'{r["deploy"]:<10} {label:<8} {lat:>29} {ratio:>17} '
                     f'{_f(100 * r["miss_fraction"], ".2f"):>7} '
                     f'{_f(100 * r["overrun_fraction"], ".1f"):>6} {period:>18} '
                     f'{r["drops_total"]:>6} {_f(r["cpu_total_percent"]):>6} {wake:>17} '
                     f'{floor:>14}')
    lines += viewer_ratio_lines(rows)
    lines.append('')
    for r in rows:
        procs = ', '.join(f'{n} {_f(c)} % / {_f(r["rss_mb"].get(n), ".0f")} MiB'
                          for n, c in r['cpu_percent'].items())
        lines.append(f'{r["deploy"]}/{r["executor"]}: CPU/RSS {procs}; monitor '
                     f'{_f(r["monitor_cpu_percent"])} %'
                     + (f'; board emulator {_f(r["emulator_cpu_percent"])} %, samples '
                        f'read in a batch {_f(r["batched_samples"])}'
                        if 'emulator_cpu_percent' in r else ''))
        lines.append(f'  floor p50/p99/p99.9/max {_f(r["floor_p50_us"])}/{_f(r["floor_p99_us"])}/'
                     f'{_f(r["floor_p999_us"])}/{_f(r["floor_max_us"])} us, '
                     f'{_f(100 * r["floor_overrun_fraction"], ".1f")} % of its deadlines slept '
                     f'through; latency p99.9 {_f(r["latency_p999_ratio"], ".2g")} x floor p99')
        c = r['chain']
        lines.append(f'  bare chain: latency p50/p99 {_f(c["latency_p50_us"])}/'
                     f'{_f(c["latency_p99_us"])} us, misses {_f(100 * c["miss_fraction"], ".2f")} '
                     f'%, CPU {_f(c["cpu_us_per_sample"])} us per sample; the graph '
                     f'{_f(r["cpu_us_per_sample"])} us = {_f(r["cpu_ratio_to_chain"], ".2f")} x')
        lost = {k: v for k, v in r['drops'].items() if v}
        lines.append(f'  drops {lost or "none"} (skipped samples {r["skipped_samples"]}); '
                     f'controller {r["controller_state"]}'
                     + (f' ({r["fault_reason"]})' if r.get('fault_reason') else '')
                     + (f'; realtime {r["realtime"]}' if r['realtime'] else ''))
        for problem in r['problems']:
            lines.append(f'  problem: {problem.splitlines()[0]}')
        for name, m in r.get('memory_trace', {}).items():
            lines.append(f'  RSS {name:<22} first {m["first_mb"]:.1f}  min {m["min_mb"]:.1f}  '
                         f'max {m["max_mb"]:.1f}  last {m["last_mb"]:.1f} MiB  slope '
                         f'{m["slope_mb_per_min"]:+.3f} MiB/min ({m["samples"]} samples over '
                         f'{m["span_s"]:.0f} s)')
    if doc['lockstep']:
        lines.append('')
        for r in doc['lockstep']:
            lines.append(f'lockstep {r["deploy"]}/{r["executor"]}: {r["sample_time_s"]:g} s of '
                         f'samples in {_f(r["wall_time_s"], ".2f")} s wall = '
                         f'{_f(r["speed"], ".2f")} x real time, CPU {_f(r["cpu_total_percent"])} '
                         f'% ({_f(r["cpu_us_per_sample"])} us per sample), '
                         f'misses {_f(r["misses"])}')
    lines.append('')
    for b in doc['budgets']:
        state = {True: 'MET', False: 'MISSED', None: 'not measured'}[b['met']]
        fmt = ('.2%' if b['key'] == 'miss_fraction'
               else '.2f' if b['key'] in ('speed', 'cpu_ratio_to_chain') else '.0f')
        op = '>=' if b['key'] == 'speed' else '<='
        lines.append(f'budget {b["budget"]}: {_f(b["value"], fmt)} {op} '
                     f'{format(b["limit"], fmt)}: {state}'
                     + (f' ({b["note"]})' if b.get('note') and b['met'] is False else ''))
    return lines


def machine() -> dict[str, Any]:
    """What the figures were measured on: CPU model and count, kernel, Python, load."""
    import platform

    model = platform.processor() or platform.machine()
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                model = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    return {'cpu_model': model, 'cpus': os.cpu_count(), 'kernel': platform.release(),
            'python': platform.python_version(), 'load_average': list(os.getloadavg())}


def markdown_lines(doc: Mapping[str, Any]) -> list[str]:
    """The short table of the docs: the graph beside its two floors, and where it ran."""
    m = doc['machine']
    end = doc['machine_end']['load_average'][0]
    load = f'{m["load_average"][0]:.1f} at the start, {end:.1f} at the end'
    lines = [f'`{doc["command"]}` on {m["cpus"]} x {m["cpu_model"]}, Linux {m["kernel"]}, '
             f'Python {m["python"]}, load {load}, {doc["date"]}; '
             f'{doc["duration_s"]:g} s realtime per configuration, compensator '
             f'{doc["compensator"]}, recorder {"on" if doc["record"] else "off"}, '
             f'{"realtime preset" if doc.get("realtime") else "default scheduling"}.', '',
             '| configuration | latency p50 / p99 us | misses | CPU us per sample '
             '| bare chain p50 / p99 us | chain misses | chain CPU us per sample '
             '| graph / chain CPU | timer floor p99 us |',
             '|---|---|---|---|---|---|---|---|---|']
    for r in doc['configurations']:
        c = r.get('chain') or {}
        label = f'{r["deploy"]}, {r["executor"]}' + (', viewer' if r.get('viewer') else '')
        lines.append(
            f'| {label} | {_f(r["latency_p50_us"])} / {_f(r["latency_p99_us"])} '
            f'| {_f(100 * r["miss_fraction"], ".1f")} % | {_f(r["cpu_us_per_sample"])} '
            f'| {_f(c.get("latency_p50_us"))} / {_f(c.get("latency_p99_us"))} '
            f'| {_f(100 * c["miss_fraction"], ".1f") if "miss_fraction" in c else "-"} % '
            f'| {_f(c.get("cpu_us_per_sample"))} | {_f(r.get("cpu_ratio_to_chain"), ".2f")} '
            f'| {_f(r["floor_p99_us"])} |')
    if doc['lockstep']:
        lines += ['', '| lockstep | speed (x real time) | CPU us per sample |', '|---|---|---|']
        for r in doc['lockstep']:
            lines.append(f'| {r["deploy"]}, {r["executor"]} | {_f(r["speed"], ".2f")} '
                         f'| {_f(r["cpu_us_per_sample"])} |')
    return lines


# --- the command ----------------------------------------------------------------------

def _choices(value: str, all_values: Iterable[str]) -> list[str]:
    return list(all_values) if value == 'both' else [value]


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``bench`` to the ``furuta`` subcommands."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        'bench', help='measure the 1 kHz loop in realtime: latency, misses, drops, CPU, memory',
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--json', action='store_true', help='print the result as JSON')
    p.add_argument('--markdown', action='store_true',
                   help='print the short table of docs/performance.md (the graph beside its '
                        'floors, with the machine it ran on)')
    p.add_argument('--deploy', choices=(*DEPLOYS, 'both'), default='both',
                   help='node deployment(s) (default: %(default)s)')
    p.add_argument('--executor', choices=(*EXECUTORS, 'both'), default=DEFAULT_EXECUTOR,
                   help='rclpy executor(s) (default: %(default)s)')
    p.add_argument('--duration', type=float, default=10.0, metavar='S',
                   help='s of realtime sampling per configuration (default: %(default)s)')
    p.add_argument('--driver', choices=('sim', 'hw'), default='sim')
    p.add_argument('--no-record', action='store_true', help='run without the recorder')
    p.add_argument('--realtime', action='store_true',
                   help="every node (and the bare chain) with furuta run --realtime's "
                   'scheduling preset')
    p.add_argument('--compensator', default='lugre', metavar='NAME',
                   help="friction compensator: a built-in or an installed plugin's name "
                   '(default: %(default)s)')
    p.add_argument('--floor', choices=('before', 'concurrent'), default='concurrent',
                   help='run the floor loop while each configuration runs, under the same '
                   'load, or right before it (default: %(default)s)')
    p.add_argument('--floor-seconds', type=float, metavar='S',
                   help='length of the floor measurement (default: 3 s before, the whole '
                   'run less 2 s concurrently)')
    p.add_argument('--lockstep-duration', type=float, default=10.0, metavar='S',
                   help='s of samples of the lockstep speed runs, 0 to skip them '
                   '(default: %(default)s)')
    p.add_argument('--memory-trace', type=float, metavar='N',
                   help='sample the RSS of every process every N s; print min/max/slope')
    p.add_argument('--params', action='append', metavar='FILE',
                   help='ROS 2 parameter file(s) applied over the declared defaults, in order')
    p.add_argument('--set', action='append', metavar='NODE.PARAM=VALUE',
                   help='one parameter, e.g. simulator.realtime.sched_priority=50')
    p.add_argument('--domain-id', type=int, metavar='N', help='ROS_DOMAIN_ID for the runs')
    p.add_argument('--log-dir', metavar='DIR', help='keep the node logs here')
    p.add_argument('--foxglove', choices=tuple(VIEWER_RUNS), default='off',
                   help='run each configuration with the viewer node serving Foxglove (on a '
                   'free port; --set viewer.port=P for a client), without it, or both: off, '
                   'on, off, on, with the ratios on/off (default: %(default)s)')
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """The ``furuta bench`` command."""
    from furuta_bringup.graph import BringupError, check_params_files, parse_sets
    from furuta_bringup.launcher import choose_domain
    from furuta_core.errors import FurutaError

    if args.duration < 3.0:
        print('furuta bench: --duration must be at least 3 s', file=sys.stderr)
        return 2
    # refused before anything starts (FurutaError: exit 2, one line)
    check_params_files(args.params or ())
    parse_sets(args.set or [])
    from furuta_core.plugins import check_method
    check_method(args.compensator)
    choose_domain(args.domain_id)
    deploys = _choices(args.deploy, DEPLOYS)
    executors = _choices(args.executor, EXECUTORS)
    started = machine()
    with tempfile.TemporaryDirectory(prefix='furuta-bench-') as tmp:
        work = Path(args.log_dir) if args.log_dir else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        rows: list[dict[str, Any]] = []
        lockstep: list[dict[str, Any]] = []
        try:
            for deploy in deploys:
                for executor in executors:
                    for i, viewer in enumerate(VIEWER_RUNS[args.foxglove]):
                        print(f'furuta bench: {deploy}/{executor}'
                              f'{" with the viewer" if viewer else ""}, {args.duration:g} s '
                              'realtime ...', file=sys.stderr, flush=True)
                        rows.append(bench_config(deploy, executor, args, work, viewer,
                                                 f'-{i}' if args.foxglove == 'both' else ''))
            if args.driver == 'hw' and args.lockstep_duration > 0:
                print('furuta bench: --driver hw: no lockstep runs (a rig has no lockstep)',
                      file=sys.stderr)
            elif args.lockstep_duration > 0:
                for deploy in deploys:
                    print(f'furuta bench: lockstep {deploy}, {args.lockstep_duration:g} s of '
                          'samples ...', file=sys.stderr, flush=True)
                    lockstep.append(bench_lockstep(deploy, DEFAULT_EXECUTOR
                                                   if DEFAULT_EXECUTOR in executors
                                                   else executors[0], args, work))
        except (BringupError, FurutaError, OSError) as exc:
            print(f'furuta bench: {exc}', file=sys.stderr)
            return 1
    doc = {'duration_s': args.duration, 'compensator': args.compensator,
           'record': not args.no_record, 'floor': args.floor, 'realtime': args.realtime,
           'floor_seconds': floor_seconds(args), 'cpus': os.cpu_count(),
           'sets': list(args.set or []),
           'configurations': rows, 'lockstep': lockstep,
           'budgets': check_budgets(rows, lockstep), 'viewer_ratios': viewer_ratios(rows),
           'machine': started, 'machine_end': machine(),
           'date': time.strftime('%Y-%m-%d %H:%M %Z'),
           'command': ' '.join(['furuta', *sys.argv[1:]]) if sys.argv[1:2] == ['bench']
           else 'furuta bench'}
    if args.json:
        print(json.dumps(_jsonable(doc), indent=2))
    elif args.markdown:
        print('\n'.join(markdown_lines(doc)))
    else:
        print('\n'.join(report_lines(doc)))
    return 0
