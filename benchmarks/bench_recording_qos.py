"""Recording QoS: best effort vs reliable_recording, side by side, optionally under load.

For each repeat, mode (lockstep, realtime) and deployment (processes, composed), the graph
runs with the recorder once best effort and once with ``reliable_recording`` (the order
alternates between repeats, since this machine's timing drifts within minutes) and
reports per run: the recorder's sample gaps on the loop topics (and the loss as a share of
the messages it should have seen), the simulator's loop latency p50/p99 (us), misses and
overruns, the CPU of every process (% of one core, summed), and in lockstep the speed
(sample time / wall time between the simulator's 'sampling started' and 'finished').

``--load N`` runs N busy Python loops (``while True: pass``) during every run, so that
the 2-core machine is starved as when another job runs; they are stopped by pid.

    .venv/bin/python benchmarks/bench_recording_qos.py --repeats 2 --load 0 --load 3 --json
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from furuta_bringup.graph import GraphRun, RunOptions

LOOP = ('joint_states', 'state', 'linear_control', 'friction_estimate', 'command',
        'ground_truth')
_LOG_LINE = re.compile(r'\[(\d+\.\d+)\] \[[\w./]*simulator\]: (sampling started|finished after)')


@contextmanager
def busy_loops(n: int) -> Iterator[None]:
    """n CPU-bound Python processes for the duration of the block."""
    procs = [subprocess.Popen([sys.executable, '-c', 'while True: pass'],
                              start_new_session=True) for _ in range(n)]
    try:
        yield
    finally:
        for p in procs:
            p.send_signal(signal.SIGKILL)
            p.wait()


def sampling_wall(log_dir: Path) -> float | None:
    """Wall time (s) from sampling started to finished, from the simulator's log lines."""
    times: dict[str, float] = {}
    for log in log_dir.glob('*.log'):
        for match in _LOG_LINE.finditer(log.read_text(errors='replace')):
            times.setdefault(match.group(2), float(match.group(1)))
    if len(times) < 2:
        return None
    return times['finished after'] - times['sampling started']


def _value(result: Any, node: str, key: str) -> str | None:
    report = result.reports.get(node)
    return None if report is None else report.values.get(key)


def one_run(mode: str, deploy: str, reliable: bool, duration: float) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix='qos-bench-') as tmp:
        sets: dict[str, dict[str, Any]] = {
            'simulator': {'initial_state': [0.0, 0.0, 0.02, 0.0], 'lockstep_timeout': 10.0},
            # a stall on a loaded machine must not latch a fault that changes the loop
            'controller': {'stale_after': 0.1}}
        opts = RunOptions(compensator='lugre', mode=mode, deploy=deploy, duration=duration,
                          sets=sets, bag=str(Path(tmp) / 'bag'), log_dir=str(Path(tmp) / 'logs'),
                          reliable_recording=reliable, timeout=240.0, watch_loop=False)
        with GraphRun(opts) as run:
            result = run.run()
        wall = sampling_wall(Path(tmp) / 'logs')
    sim = result.reports.get('simulator')
    rec = result.reports.get('recorder')
    samples = int(sim.values.get('samples', 0)) if sim else 0
    gaps = int(rec.values.get('gaps', -1)) if rec else -1
    counts = {t: int(rec.values.get(f'/{t}.count', 0)) for t in LOOP} if rec else {}
    lost: dict[str, int] = {}
    if rec and sim:
        upstream = {'joint_states': sim.values.get('overruns'),
                    'ground_truth': sim.values.get('overruns'),
                    'state': _value(result, 'theta_filter', 'dropped'),
                    'linear_control': _value(result, 'controller', 'dropped')}
        lost = {t: int(rec.values[f'/{t}.gaps']) - int(u) for t, u in upstream.items()
                if u is not None and f'/{t}.gaps' in rec.values}
    row: dict[str, Any] = {
        'mode': mode, 'deploy': deploy, 'qos': 'reliable' if reliable else 'best_effort',
        'ok': result.ok, 'problems': result.problems, 'samples': samples,
        'recorder_gaps': gaps,
        # what the recorder itself lost: its gaps on a topic less the samples that were
        # never published there (a skipped sample, i.e. a simulator overrun, is on no
        # topic; a joint_states sample the filter lost has no state, ...); exact for these
        # four topics, whose publishers publish once per input
        'recorder_lost_by_topic': lost,
        'recorder_lost': sum(lost.values()) if lost else None,
        # what the recorder did not get, of what it should have: gaps plus a lost tail
        'recorder_missing': sum(max(0, samples - c) for c in counts.values()),
        'loss_percent': (100.0 * sum(max(0, samples - c) for c in counts.values())
                         / max(1, samples * len(LOOP))),
        'latency_p50_us': float(sim.values.get('latency_p50_us', 'nan')) if sim else None,
        'latency_p99_us': float(sim.values.get('latency_p99_us', 'nan')) if sim else None,
        'misses': int(sim.values.get('misses', 0)) if sim else None,
        'overruns': int(sim.values.get('overruns', 0)) if sim else None,
        'cpu_total_percent': round(sum(result.cpu_percent.values()), 1),
        'cpu_recorder_percent': (round(result.cpu_percent['recorder'], 1)
                                 if 'recorder' in result.cpu_percent else None),
        'rss_total_mb': round(sum(result.rss_mb.values()), 1),
    }
    if mode == 'lockstep' and wall:
        row['speed_x'] = round(samples / 1000.0 / wall, 2)
        # CPU per sample: the CPU share is averaged over about the sampling wall time
        row['cpu_us_per_sample'] = round(row['cpu_total_percent'] * 10.0 / row['speed_x'], 1)
    return row


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    keys = sorted({(r['load'], r['mode'], r['deploy'], r['qos']) for r in rows})
    out = []
    for key in keys:
        group = [r for r in rows if (r['load'], r['mode'], r['deploy'], r['qos']) == key]
        entry: dict[str, Any] = dict(zip(('load', 'mode', 'deploy', 'qos'), key, strict=True))
        entry['runs'] = len(group)
        for field in ('recorder_gaps', 'recorder_lost', 'recorder_missing', 'loss_percent',
                      'latency_p50_us', 'latency_p99_us', 'misses', 'overruns',
                      'cpu_total_percent', 'cpu_recorder_percent', 'rss_total_mb', 'speed_x',
                      'cpu_us_per_sample'):
            values = [r[field] for r in group if r.get(field) is not None]
            if values:
                entry[field] = [round(v, 2) if isinstance(v, float) else v for v in values]
                if all(isinstance(v, (int, float)) for v in values):
                    entry[field + '_median'] = round(statistics.median(values), 2)
        out.append(entry)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--repeats', type=int, default=2)
    parser.add_argument('--duration', type=float, default=10.0, help='s of sample time')
    parser.add_argument('--mode', action='append', choices=('lockstep', 'realtime'))
    parser.add_argument('--deploy', action='append', choices=('processes', 'composed'))
    parser.add_argument('--load', action='append', type=int,
                        help='busy loops during the runs (repeatable; default 0)')
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    rows: list[dict[str, Any]] = []
    for repeat in range(args.repeats):
        for load in args.load or [0]:
            for mode in args.mode or ['lockstep', 'realtime']:
                for deploy in args.deploy or ['processes', 'composed']:
                    order = (False, True) if (repeat + load) % 2 == 0 else (True, False)
                    for reliable in order:
                        with busy_loops(load):
                            time.sleep(0.5 if load else 0.0)
                            row = one_run(mode, deploy, reliable, args.duration)
                        row['load'] = load
                        row['repeat'] = repeat
                        rows.append(row)
                        print(json.dumps(row), file=sys.stderr, flush=True)
    summary = summarise(rows)
    if args.json:
        print(json.dumps({'runs': rows, 'summary': summary}, indent=1))
    else:
        for e in summary:
            print({k: v for k, v in e.items() if not isinstance(v, list) or k == 'runs'})
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
