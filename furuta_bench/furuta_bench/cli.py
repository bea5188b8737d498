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
  work (:mod:`furuta_bench.relay_chain`: a 1 kHz source, three relays, a sink in the
  recorder's place, grouped into processes as the graph's nodes are), run right after
  each configuration; its latency, misses and CPU us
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
import os
import sys
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from furuta_bench.floors import floor_seconds
from furuta_bench.measure import bench_config, bench_lockstep
from furuta_bench.report import (
    check_budgets,
    jsonable,
    machine,
    markdown_lines,
    report_lines,
    viewer_ratios,
)
from furuta_bench.summary import DEFAULT_EXECUTOR, DEPLOYS, EXECUTORS

#: --foxglove: the viewer off/on per run; 'both' alternates, twice, in one session
VIEWER_RUNS = {'off': (False,), 'on': (True,), 'both': (False, True, False, True)}


def _choices(value: str, all_values: Iterable[str]) -> list[str]:
    return list(all_values) if value == 'both' else [value]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Give the ``furuta bench`` subparser (furuta_bringup.cli) its description and options."""
    p.description = __doc__
    p.formatter_class = argparse.RawDescriptionHelpFormatter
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
    p.add_argument('--record-via', choices=('tap', 'dds'), default='tap',
                   help="how the recorder takes the loop topics, as furuta run's option "
                   "(the bare chain's sink alike; default: %(default)s)")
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
           'record': not args.no_record, 'record_via': args.record_via, 'floor': args.floor,
           'realtime': args.realtime,
           'floor_seconds': floor_seconds(args), 'cpus': os.cpu_count(),
           'sets': list(args.set or []),
           'configurations': rows, 'lockstep': lockstep,
           'budgets': check_budgets(rows, lockstep, args.realtime),
           'viewer_ratios': viewer_ratios(rows),
           'machine': started, 'machine_end': machine(),
           'date': time.strftime('%Y-%m-%d %H:%M %Z'),
           'command': ' '.join(['furuta', *sys.argv[1:]]) if sys.argv[1:2] == ['bench']
           else 'furuta bench'}
    if args.json:
        print(json.dumps(jsonable(doc), indent=2))
    elif args.markdown:
        print('\n'.join(markdown_lines(doc)))
    else:
        print('\n'.join(report_lines(doc)))
    return 0
