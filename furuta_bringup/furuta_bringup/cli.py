"""The ``furuta`` command: design, ROS-free simulation, and the launch-free bringup."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from furuta_core.analysis import PAPER_TABLE1, RunStats, run_stats
from furuta_core.errors import FurutaError

METHODS = ('none', 'coulomb', 'stiction', 'lugre', 'lugre_feedback')


class CliError(Exception):
    """A user error: printed as one line, exit code 2."""


# --- design -------------------------------------------------------------------------

def cmd_design(args: argparse.Namespace) -> int:
    """Print A, B, L, the closed-loop poles, K and its SPR margin."""
    from furuta_core.design import design_report

    overrides = _file_overrides(args.params)
    report = design_report(overrides.get('controller', {}),
                           overrides.get('friction_compensator', {}))
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    np.set_printoptions(precision=5, suppress=True)
    print('A =\n' + str(np.array(report['A'])))
    print('B =\n' + str(np.array(report['B'])))
    print('L = ' + str(np.array(report['L'])) + '   (u_bar = -L x)')
    poles = ', '.join(f'{re:.4g}{im:+.4g}j' for re, im in report['closed_loop_poles'])
    print(f'closed-loop poles: {poles}')
    print('K = ' + str(np.array(report['K'])) + '   (e = K x, observer (12))')
    print(f'SPR margin min Re G(jw) = {report["spr_min_real"]:.4g}  (> 0: G of (14) is SPR)')
    print(f'nonlinear model linearisation max relative error vs (2): '
          f'{report["linearization_max_rel_error"]:.2e}')
    return 0


def _file_overrides(paths: Sequence[str] | None) -> dict[str, dict[str, Any]]:
    from furuta_core.params import read_params_file

    merged: dict[str, dict[str, Any]] = {}
    for path in paths or ():
        for node, values in read_params_file(path).items():
            if node == '/**':
                for name in ('simulator', 'theta_filter', 'controller', 'friction_compensator'):
                    merged.setdefault(name, {}).update(values)
            else:
                merged.setdefault(node, {}).update(values)
    return merged


def _known_only(overrides: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Drop entries a node does not declare but a shared ``/**`` section may carry."""
    from furuta_core.params import NODE_SPECS

    out: dict[str, dict[str, Any]] = {}
    for node, values in overrides.items():
        names = {s.name for s in NODE_SPECS.get(node, ())}
        out[node] = {k: v for k, v in values.items() if k in names}
    return out


# --- simulate (ROS-free) --------------------------------------------------------------

def cmd_simulate(args: argparse.Namespace) -> int:
    """Run the ROS-free closed loop for each compensator and print Table 1 style stats."""
    from furuta_bringup.graph import parse_sets
    from furuta_core.closed_loop import STATE_CODES, simulate
    from furuta_core.supervisor import SupervisorState

    methods = METHODS if args.compensator == 'all' else (args.compensator,)
    base = _known_only(_file_overrides(args.params))
    for node, values in parse_sets(args.set or []).items():
        base.setdefault(node, {}).update(values)
    rows = []
    for method in methods:
        overrides = {k: dict(v) for k, v in base.items()}
        overrides.setdefault('friction_compensator', {})['method'] = method
        traj = simulate(args.duration, overrides)
        balancing = traj.supervisor == STATE_CODES[SupervisorState.BALANCING]
        stats = run_stats(traj.t, traj.x[:, 0], traj.x[:, 2], traj.u_bar, traj.f_hat,
                          balancing, settle=args.settle)
        rows.append((method, stats))
    _print_table(rows, args.json)
    return 0


def _print_table(rows: Sequence[tuple[str, RunStats]], as_json: bool) -> None:
    if as_json:
        print(json.dumps([{'compensator': m, **s.as_dict()} for m, s in rows], indent=2))
        return
    print(f'{"compensator":<15} {"sigma_phi":>10} {"sigma_theta":>12} {"sigma_u_bar":>12} '
          f'{"lc_amp":>8} {"lc_period":>10} {"F_hat TV/s":>11}   paper (phi, theta, u_bar)')
    for method, s in rows:
        paper = PAPER_TABLE1.get(method)
        ref = '' if paper is None else f'{paper[0]:.3g}, {paper[1]:.3g}, {paper[2]:.3g}'
        print(f'{method:<15} {s.sigma_phi:>10.4f} {s.sigma_theta:>12.5f} {s.sigma_u_bar:>12.4f} '
              f'{_num(s.limit_cycle_amplitude):>8} {_num(s.limit_cycle_period):>10} '
              f'{s.f_hat_total_variation_per_s:>11.3f}   {ref}')


def _num(v: float) -> str:
    return '-' if not math.isfinite(v) else f'{v:.3g}'


# --- run (the node graph) -------------------------------------------------------------

def cmd_run(args: argparse.Namespace) -> int:
    """Start the graph, run it, stop it, print the per-node summary."""
    from furuta_bringup.graph import BringupError, GraphRun, RunOptions, parse_sets

    if args.driver == 'hw':
        raise CliError('--driver hw: the hardware driver is not available yet (issue 5); '
                       'use --driver sim')
    if args.domain_id is not None:
        os.environ['ROS_DOMAIN_ID'] = str(args.domain_id)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    sets = parse_sets(args.set or [])
    if args.excitation:
        sets.setdefault('controller', {})['excitation.amplitude'] = args.excitation
    opts = RunOptions(compensator=args.compensator, mode=args.mode, deploy=args.deploy,
                      executor=args.executor, duration=args.duration, params=args.params or (),
                      sets=sets, namespace=args.namespace or '',
                      timeout=args.timeout, log_dir=args.log_dir, bag=args.bag,
                      storage=args.storage, overwrite=args.overwrite)
    try:
        with GraphRun(opts) as run:
            result = run.run()
    except BringupError as exc:
        print(f'furuta run: {exc}', file=sys.stderr)
        return 1
    print_summary(result, args.compensator, args.settle)
    if args.bag:
        _finish_bag(args.bag, 'recorder' in result.dead or 'composed' in result.dead)
    for problem in result.problems:
        print(f'furuta run: {problem}', file=sys.stderr)
    return 0 if result.ok else 1


def _finish_bag(bag: str, recorder_died: bool) -> None:
    from furuta_bringup.recorder_node import repair_bag

    if recorder_died and Path(bag).is_dir():
        recovered = repair_bag(bag)
        print(f'bag: {bag} (the recorder died; repaired, {recovered} messages recovered)')
    else:
        print(f'bag: {bag}')


def loop_arrays(result: Any) -> dict[str, Any]:
    """Align the monitor's recorded loop signals by stamp into arrays."""
    state = dict(result.samples['state'])
    control = dict(result.samples['linear_control'])
    estimate = dict(result.samples['friction_estimate'])
    sup = dict(result.supervisor_states)
    stamps = sorted(set(state) & set(control) & set(estimate))
    if not stamps:
        return {}
    t = (np.array(stamps, dtype=np.int64) - stamps[0]) * 1e-9
    return {
        't': t,
        'phi': np.array([state[s][0] for s in stamps]),
        'theta': np.array([state[s][1] for s in stamps]),
        'u_bar': np.array([control[s][0] for s in stamps]),
        'f_hat': np.array([estimate[s][0] for s in stamps]),
        'balancing': np.array([sup.get(s) == 'balancing' for s in stamps]),
    }


def print_summary(result: Any, compensator: str, settle: float) -> None:
    """Per-node table from the last diagnostics, then the loop statistics."""
    keys = {
        'simulator': ('samples', 'commands', 'dropped_commands', 'misses', 'watchdog_zeroed'),
        'theta_filter': ('received', 'dropped', 'rejected_non_finite'),
        'controller': ('received', 'dropped', 'state', 'fault_reason'),
        'friction_compensator': ('states', 'dropped_states', 'dropped_controls', 'unpaired'),
    }
    print(f'run finished in {result.wall_time:.1f} s wall; node logs in {result.log_dir}')
    for node, fields in keys.items():
        report = result.reports.get(node)
        if report is None:
            print(f'  {node:<21} no diagnostics received')
            continue
        text = ', '.join(f'{f}={report.values.get(f, "?")}' for f in fields
                         if report.values.get(f, '') != '')
        print(f'  {node:<21} [{report.message}] {text}')
    arrays = loop_arrays(result)
    if not arrays:
        print('  no loop samples were seen by the monitor')
        return
    try:
        stats = run_stats(arrays['t'], arrays['phi'], arrays['theta'], arrays['u_bar'],
                          arrays['f_hat'], arrays['balancing'], settle=settle)
    except FurutaError as exc:
        print(f'  loop statistics: {exc}')
        return
    _print_table([(compensator, stats)], as_json=False)


# --- parser -----------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    """The argparse tree of every subcommand."""
    parser = argparse.ArgumentParser(prog='furuta', description=__doc__)
    sub = parser.add_subparsers(dest='command', required=True)

    p = sub.add_parser('design', help='print the controller and observer design')
    p.add_argument('--params', action='append', metavar='FILE',
                   help='ROS 2 parameter file(s) applied over paper.yaml')
    p.add_argument('--json', action='store_true', help='print JSON')
    p.set_defaults(func=cmd_design)

    p = sub.add_parser('simulate', help='ROS-free closed-loop simulation (lockstep reference)')
    p.add_argument('--compensator', choices=(*METHODS, 'all'), default='all')
    p.add_argument('--duration', type=float, default=30.0, help='s of sim time')
    p.add_argument('--settle', type=float, default=2.0, help='s cut after balancing starts')
    p.add_argument('--params', action='append', metavar='FILE')
    p.add_argument('--set', action='append', metavar='NODE.PARAM=VALUE')
    p.add_argument('--json', action='store_true')
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser('run', help='run the node graph (launch-free bringup)')
    p.add_argument('--driver', choices=('sim', 'hw'), default='sim')
    p.add_argument('--compensator', choices=METHODS, default='none')
    p.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep')
    p.add_argument('--deploy', choices=('processes', 'composed'), default='processes')
    p.add_argument('--executor', choices=('events', 'single'), default='events')
    p.add_argument('--duration', type=float, default=10.0, help='s of sample time')
    p.add_argument('--params', action='append', metavar='FILE',
                   help='ROS 2 parameter file(s) applied over paper.yaml, in order')
    p.add_argument('--set', action='append', metavar='NODE.PARAM=VALUE',
                   help='one parameter, e.g. controller.arm_hold=0.1 (YAML-typed)')
    p.add_argument('--excitation', type=float, metavar='V',
                   help='add a PRBS of this amplitude to u_bar while balancing (identification)')
    p.add_argument('--bag', metavar='DIR', help='record the run to a rosbag2 bag at DIR')
    p.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap',
                   help='bag storage (default: %(default)s)')
    p.add_argument('--overwrite', action='store_true', help='replace an existing bag')
    p.add_argument('--namespace', metavar='NS', help='run the graph under this namespace')
    p.add_argument('--domain-id', type=int, metavar='N',
                   help='ROS_DOMAIN_ID for this run (default: inherited)')
    p.add_argument('--timeout', type=float, help='wall-clock limit in s')
    p.add_argument('--settle', type=float, default=2.0, help='s cut after balancing starts')
    p.add_argument('--log-dir', metavar='DIR', help='keep the node logs here')
    p.set_defaults(func=cmd_run)

    from furuta_bringup import analyze, identify_cli, paper
    analyze.add_parser(sub)
    paper.add_parser(sub)
    identify_cli.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``furuta``."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (CliError, FurutaError) as exc:
        print(f'furuta {args.command}: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    raise SystemExit(main())
