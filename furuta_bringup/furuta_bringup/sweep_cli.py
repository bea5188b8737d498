"""``furuta sweep``: documented parameter sweeps of the ROS-free closed loop.

Each case runs once per seed on the plant preset (default the paper rig) with the
ROS-free loop, which is the lockstep graph's reference; the tables give mean and spread
(max - min) over the seeds. ``furuta sweep gain`` chooses K B k of the feedback observer
(12): least sigma_phi with sigma_u_bar <= 1.5x and F_hat's total variation <= 2x the
open-loop LuGre observer's (11). ``furuta sweep threshold``: delta_v of (7) and the rest
threshold of (9) at the preset's and twice its tachometer noise. ``furuta sweep
robustness``: every scheme on off-nominal plants.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from furuta_core.analysis import DEFAULT_SETTLE

if TYPE_CHECKING:
    from furuta_core.sweep import CaseResult

DEFAULT_GAINS = (0.01, 0.1, 0.3, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0)
DEFAULT_THRESHOLDS = (0.02, 0.05, 0.1, 0.2, 0.4)
SCHEMES = ('none', 'coulomb', 'stiction', 'lugre', 'lugre_feedback')


def _base(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """Per-node overrides: the preset, then --params files, then --set."""
    from furuta_bringup.graph import parse_sets
    from furuta_bringup.paper import preset_path
    from furuta_core.params import node_overrides

    files = [str(preset_path(args.preset))] if args.preset else []
    base = node_overrides([*files, *(args.params or [])])
    for node, values in parse_sets(args.set or []).items():
        base.setdefault(node, {}).update(values)
    return base


def _cell(case: CaseResult, field: str, digits: int = 4) -> str:
    mean, spread = case.mean(field), case.spread(field)
    if not math.isfinite(mean):
        return '-'
    return f'{mean:.{digits}f} ± {spread / 2:.{digits}f}'


def case_table(rows: Sequence[tuple[str, CaseResult, str]]) -> list[str]:
    """Markdown rows: label, sigma_phi, sigma_theta, sigma_u_bar, F_hat TV, faults, note."""
    lines = ['| case | sigma_phi [rad] | sigma_theta [rad] | sigma_u_bar [V] '
             '| F_hat TV [V/s] | faults | |', '|---|---|---|---|---|---|---|']
    for label, case, note in rows:
        lines.append(f'| {label} | {_cell(case, "sigma_phi")} | {_cell(case, "sigma_theta")} '
                     f'| {_cell(case, "sigma_u_bar")} '
                     f'| {_cell(case, "f_hat_total_variation_per_s", 1)} '
                     f'| {case.faults}/{len(case.seeds)} | {note} |')
    return lines


def cmd_gain(args: argparse.Namespace) -> int:
    """The K B k sweep."""
    from furuta_core.sweep import gain_sweep

    sweep = gain_sweep(_base(args), args.gains, args.seeds, args.duration, args.u_ratio,
                       args.tv_ratio, args.settle)
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(sweep.as_dict(), indent=2))
    if args.json:
        print(json.dumps(sweep.as_dict(), indent=2))
        return 0
    chosen = sweep.chosen
    rows = [('open-loop LuGre (11)', sweep.baseline, 'baseline')]
    for gain, case in sweep.cases:
        note = ('**chosen**' if gain == chosen else
                'admissible' if sweep.admissible(case) else 'outside the bounds')
        rows.append((f'(12), K B k = {gain:g}', case, note))
    print(f'seeds {list(args.seeds)}, {args.duration:g} s each; mean ± half the spread '
          f'(max - min) over the seeds; bounds: sigma_u_bar <= {args.u_ratio:g}x and F_hat '
          f"TV <= {args.tv_ratio:g}x the open-loop observer's")
    print('\n'.join(case_table(rows)))
    verdict = (f'{chosen:g}' if chosen is not None
               else 'none (no admissible gain beats the open-loop observer)')
    print(f'chosen K B k: {verdict}')
    return 0


def _print_cases(args: argparse.Namespace, header: str,
                 rows: Sequence[tuple[str, CaseResult, str]]) -> None:
    if args.json_out or args.json:
        text = json.dumps([{'note': n, **c.as_dict()} for _, c, n in rows], indent=2)
        if args.json_out:
            Path(args.json_out).write_text(text)
        if args.json:
            print(text)
            return
    print(f'{header}; seeds {list(args.seeds)}, {args.duration:g} s each; mean ± half the '
          'spread (max - min) over the seeds')
    print('\n'.join(case_table(rows)))


def cmd_threshold(args: argparse.Namespace) -> int:
    """delta_v of (7) and the rest threshold of (9), at the preset's and a raised tach noise."""
    from furuta_core.params import get_float, resolve
    from furuta_core.sweep import run_cases

    base = _base(args)
    noise = get_float(resolve('simulator', base.get('simulator')), 'sensors.tach_noise')
    cases = []
    for factor in args.noise_factors:
        for value in args.values:
            sim = {'sensors.tach_noise': noise * factor}
            cases.append((f'coulomb, delta_v = {value:g}, tach noise {noise * factor:g}',
                          {'simulator': sim, 'friction_compensator': {
                              'method': 'coulomb', 'coulomb.delta_v': value}}))
            cases.append((f'stiction, threshold = {value:g}, tach noise {noise * factor:g}',
                          {'simulator': sim, 'friction_compensator': {
                              'method': 'stiction', 'stiction.velocity_threshold': value}}))
    results = run_cases(base, cases, args.seeds, args.duration, args.settle)
    _print_cases(args, 'delta_v (7) and the velocity threshold of (9)',
                 [(label, r, '') for (label, _), r in zip(cases, results, strict=True)])
    return 0


def cmd_robustness(args: argparse.Namespace) -> int:
    """Every scheme on off-nominal plants (the compensators keep their parameters)."""
    from furuta_core.params import resolve
    from furuta_core.plugins import check_method
    from furuta_core.sweep import off_nominal_plants, run_cases

    for method in args.methods:
        check_method(method)
    base = _base(args)
    simulator = resolve('simulator', base.get('simulator'))
    cases = [(f'{plant}: {method}', {'simulator': over,
                                     'friction_compensator': {'method': method}})
             for plant, over in off_nominal_plants(simulator) for method in args.methods]
    results = run_cases(base, cases, args.seeds, args.duration, args.settle)
    _print_cases(args, 'off-nominal plants (compensators and L unchanged)',
                 [(label, r, 'FAULT' if r.faults else '')
                  for (label, _), r in zip(cases, results, strict=True)])
    return 0


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument('--preset', default='paper_rig',
                   help="plant preset beside paper.yaml ('' for none; default: %(default)s)")
    p.add_argument('--params', action='append', metavar='FILE',
                   help='more parameter files, after the preset')
    p.add_argument('--set', action='append', metavar='NODE.PARAM=VALUE')
    p.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2], metavar='N',
                   help='simulator (sensor noise) seeds (default: 0 1 2)')
    p.add_argument('--duration', type=float, default=30.0, metavar='S',
                   help='sim time per run (default: %(default)s)')
    p.add_argument('--settle', type=float, default=DEFAULT_SETTLE, metavar='S',
                   help='s cut after balancing starts (default: %(default)s)')
    p.add_argument('--json', action='store_true', help='print the result as JSON')
    p.add_argument('--json-out', metavar='FILE', help='also write the JSON result to FILE')


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``sweep`` to the ``furuta`` subcommands."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        'sweep', help='documented parameter sweeps of the ROS-free loop (gain of (12), ...)',
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest='sweep', required=True)
    g = sub.add_parser('gain', help='K B k of the feedback observer (12)')
    _common(g)
    g.add_argument('--gains', type=float, nargs='+', default=list(DEFAULT_GAINS),
                   metavar='G', help='values of K B k (default: %(default)s)')
    g.add_argument('--u-ratio', type=float, default=1.5, metavar='R',
                   help='bound: sigma_u_bar <= R x open-loop LuGre (default: %(default)s)')
    g.add_argument('--tv-ratio', type=float, default=2.0, metavar='R',
                   help='bound: F_hat total variation <= R x open-loop LuGre '
                   '(default: %(default)s)')
    g.set_defaults(func=cmd_gain)
    t = sub.add_parser('threshold', help='delta_v of (7) and the rest threshold of (9), '
                       'with tachometer noise')
    _common(t)
    t.add_argument('--values', type=float, nargs='+', default=list(DEFAULT_THRESHOLDS),
                   metavar='V', help='delta_v = threshold values, rad/s (default: %(default)s)')
    t.add_argument('--noise-factors', type=float, nargs='+', default=[1.0, 2.0], metavar='F',
                   help="tachometer noise as multiples of the preset's (default: 1 2)")
    t.set_defaults(func=cmd_threshold)
    r = sub.add_parser('robustness', help='the schemes on off-nominal plants (b21 x 1.2, '
                       'b41 x 0.8, friction x 1.3 / x 0.7, tachometer noise x 2)')
    _common(r)
    r.add_argument('--methods', nargs='+', default=list(SCHEMES), metavar='METHOD',
                   help="schemes: built-ins or installed plugins' names (default: the five "
                   'built-ins)')
    r.set_defaults(func=cmd_robustness)
    return p


