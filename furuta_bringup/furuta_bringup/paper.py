"""``furuta paper``: the paper's experiment on the simulator, recorded and analysed.

Runs none, coulomb, stiction, lugre, lugre_asymmetric (LuGre (11) with per-direction
alpha0, paper 5.6) and lugre_feedback on the simulator in lockstep with
the paper-rig plant preset (config/paper_rig.yaml), once per seed, records a bag per run
under ``OUT/<timestamp>/<scheme>`` (``<scheme>-seed<N>`` after the first seed), analyses
them like ``furuta analyze``, prints Table 1 (mean and spread over the seeds) beside the
paper's values with the ratio of each cell and whether the cell was fitted or predicted,
and writes Figure 6-9 style plots and a Markdown report next to the bags.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from furuta_bringup.launcher import Interrupted
from furuta_bringup.package_files import config_file
from furuta_core.analysis import DEFAULT_SETTLE, PAPER_TABLE1
from furuta_core.errors import FurutaError, ParameterError

METHODS = ('none', 'coulomb', 'stiction', 'lugre', 'lugre_feedback')
COLUMNS = (('sigma_phi', 0), ('sigma_theta', 1), ('sigma_u_bar', 2))
LABELS = {'none': 'None', 'coulomb': 'Coulomb', 'stiction': 'Coulomb + Stiction',
          'lugre': 'LuGre', 'lugre_feedback': 'LuGre + robust SPR feedback (12)',
          'lugre_asymmetric': 'LuGre, per-direction alpha0'}
#: Rows that run a compensator with other parameters: row -> (method, friction_compensator
#: overrides, the row it is compared with). lugre_asymmetric: the observer (11) with the
#: per-direction alpha0 [v > 0, v < 0] that `furuta identify --dir-out` finds on the
#: paper-rig preset (a 30 s run with a 0.5 V PRBS, docs/observer.md); alpha1 stays the
#: paper's (the PRBS does not resolve Fs).
VARIANTS: dict[str, tuple[str, dict[str, Any], str]] = {
    'lugre_asymmetric': ('lugre', {'lugre.alpha0_dir': [0.247, 0.198]}, 'lugre')}
#: The rows of ``furuta paper`` by default.
ROWS = ('none', 'coulomb', 'stiction', 'lugre', 'lugre_asymmetric', 'lugre_feedback')


def preset_path(name: str = 'paper_rig') -> Path:
    """A plant preset parameter file shipped in furuta_bringup/config."""
    path = config_file(f'{name}.yaml')
    if not path.is_file():
        raise ParameterError(f'no preset {name!r}: {path} does not exist')
    return path


class Progress:
    """One status line per run on stderr, refreshed while it runs (plain lines if not a tty)."""

    def __init__(self, total: int, duration: float) -> None:
        self.total = total
        self.duration = duration
        self.index = 0
        self.name = ''
        self.started = 0.0
        self.tty = sys.stderr.isatty()

    def begin(self, name: str) -> None:
        self.index += 1
        self.name = name
        self.started = time.monotonic()
        self._show(0.0)

    def update(self, sim_time: float) -> None:
        if self.tty:
            self._show(sim_time)

    def end(self, text: str) -> None:
        line = (f'[{self.index}/{self.total}] {self.name:<15} {text} '
                f'({time.monotonic() - self.started:.1f} s)')
        print(('\r' if self.tty else '') + line.ljust(78), file=sys.stderr, flush=True)

    def _show(self, sim_time: float) -> None:
        done = min(1.0, sim_time / self.duration) if self.duration else 0.0
        bar = '#' * int(30 * done) + '.' * (30 - int(30 * done))
        line = (f'[{self.index}/{self.total}] {self.name:<15} [{bar}] {sim_time:5.1f}/'
                f'{self.duration:g} s sim, {time.monotonic() - self.started:5.1f} s')
        print(('\r' + line) if self.tty else line, end='' if self.tty else '\n',
              file=sys.stderr, flush=True)


#: Which rows of Table 1 were fitted and which are predictions: the paper-rig preset was
#: calibrated on the None row only (docs/paper.md, "The paper-rig preset").
ROLES = {'none': 'fitted', 'coulomb': 'predicted', 'stiction': 'predicted',
         'lugre': 'predicted', 'lugre_feedback': 'extension'}


def _bag_name(method: str, seed: int, first: bool) -> str:
    return method if first else f'{method}-seed{seed}'


def _with_seed(sets: Mapping[str, Mapping[str, Any]], seed: int,
               compensator: Mapping[str, Any] | None = None) -> dict[str, dict[str, Any]]:
    out = {node: dict(values) for node, values in sets.items()}
    out.setdefault('simulator', {})['seed'] = int(seed)
    if compensator:
        out.setdefault('friction_compensator', {}).update(compensator)
    return out


def _preset_context(params: Sequence[str]) -> dict[str, Any]:
    """The plant the runs used: friction law and levels, drift, sensor noise (from files)."""
    from furuta_core.params import node_overrides, resolve

    values = resolve('simulator', node_overrides(params).get('simulator', {}))
    return {k: values[k] for k in sorted(values)
            if k.startswith(('friction.', 'sensors.', 'plant.'))}


def run_paper(out: Path, duration: float, deploy: str, params: Sequence[str],
              sets: Mapping[str, Mapping[str, Any]], methods: Sequence[str],
              settle: float, seeds: Sequence[int] = (0, 1, 2)) -> dict[str, Any]:
    """Run, record and analyse every scheme once per seed; return the JSON-ready result.

    Each row holds the mean over the seeds of sigma_phi, sigma_theta and sigma_u_bar,
    their spread (max - min) and the per-seed values; the other keys (timing, latency,
    limit cycle, figure) are those of the first seed's run.
    """
    # here, not at the top: building furuta's parser (--help) imports this module
    from furuta_bringup.analyze import analyze_run, plot_overlay, plot_run
    from furuta_bringup.bagio import load_run, project_version
    from furuta_bringup.graph import BringupError, GraphRun, RunOptions

    if not seeds:
        raise BringupError('furuta paper needs at least one seed')
    stamp = datetime.datetime.now(datetime.UTC).strftime('%Y%m%dT%H%M%SZ')
    run_dir = out / stamp
    run_dir.mkdir(parents=True, exist_ok=False)
    progress = Progress(len(methods) * len(seeds), duration)
    rows: list[dict[str, Any]] = []
    runs = []
    for method in methods:
        compensator, extra, _ = VARIANTS.get(method, (method, {}, ''))
        per_seed = []
        first_row: dict[str, Any] = {}
        for i, seed in enumerate(seeds):
            name = _bag_name(method, seed, i == 0)
            progress.begin(name)
            bag = run_dir / name
            opts = RunOptions(compensator=compensator, mode='lockstep', deploy=deploy,
                              duration=duration, params=list(params),
                              sets=_with_seed(sets, seed, extra), bag=str(bag),
                              watch_loop=False,
                              log_dir=str(run_dir / 'logs' / name), progress=progress.update)
            with GraphRun(opts) as graph:
                outcome = graph.run()
            if outcome.interrupted:      # stopped like Ctrl-C: keep what it recorded
                from furuta_bringup.recorder_node import repair_if_unclosed
                repair_if_unclosed(bag)
                raise Interrupted(outcome.interrupted)
            if not outcome.ok:
                progress.end('FAILED')
                raise BringupError(f'the {name} run failed: ' + '; '.join(outcome.problems))
            data = load_run(bag)
            row = analyze_run(data, settle=settle)
            progress.end(f'sigma_phi={row["sigma_phi"]:.4f}')
            per_seed.append({'seed': int(seed), 'bag': str(bag), 'faults': row['faults'],
                             **{c: row[c] for c, _ in COLUMNS}})
            if i == 0:
                first_row = row
                first_row['bag'] = str(bag)
                first_row['scheme'] = method
                if method in VARIANTS:       # not a row of the paper's Table 1
                    first_row['compensator_overrides'] = extra
                    first_row['paper'] = first_row['ratio_to_paper'] = None
                runs.append(data)
        row = first_row
        for col, _ in COLUMNS:
            values = [r[col] for r in per_seed if r[col] is not None]
            row[col] = sum(values) / len(values) if values else None
        row['spread'] = {c: (max(v) - min(v) if (v := [r[c] for r in per_seed
                                                       if r[c] is not None]) else None)
                         for c, _ in COLUMNS}
        row['faults'] = sum(int(r['faults']) for r in per_seed)
        row['seeds'] = per_seed
        row['role'] = ROLES.get(method, 'extension')
        rows.append(row)
    figures = run_dir / 'figures'
    figures.mkdir()
    for data, row, method in zip(runs, rows, methods, strict=True):
        row['figure'] = str(plot_run(data, row, figures / f'{method}.png'))
        row['figure_signals'] = str(plot_signals(data, row, _label(row),
                                                 figures / f'{method}_signals.png'))
    compare = plot_overlay(runs, rows, figures / 'compare.png')
    for row in rows:
        paper = _paper(row)
        row['paper'] = None if paper is None else dict(zip([c for c, _ in COLUMNS], paper,
                                                            strict=True))
        row['ratio'] = None if paper is None else {
            c: (row[c] / paper[i] if row[c] is not None else None) for c, i in COLUMNS}
        base = next((r for r in rows if r['scheme'] == VARIANTS[row['scheme']][2]),
                    None) if row['scheme'] in VARIANTS else None
        if base is not None:
            row['compared_with'] = base['scheme']
            row['ratio_to_compared'] = {
                c: (row[c] / base[c] if row[c] is not None and base[c] else None)
                for c, _ in COLUMNS}
    context = {'preset': [str(p) for p in params], 'plant': _preset_context(params),
               'seeds': [int(s) for s in seeds], 'version': project_version(),
               'date': datetime.datetime.now(datetime.UTC).isoformat(timespec='seconds')}
    result = {'run_dir': str(run_dir), 'duration': duration, 'settle': settle,
              'context': context, 'rows': rows, 'figures': str(figures),
              'compare': str(compare), 'report': str(run_dir / 'report.md')}
    (run_dir / 'report.md').write_text(markdown_report(result))
    (run_dir / 'results.json').write_text(json.dumps(result, indent=2))
    return result


#: Length (s) of the zoomed panels: 30 s of 1 kHz data is a solid block on a full-run axis.
ZOOM = 1.5


def plot_signals(data: Any, row: Mapping[str, Any], label: str, path: Path) -> Path:
    """u and u_bar over the run, and a ZOOM s close-up of phi_dot, F_hat, u and u_bar."""
    import numpy as np
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, 7.0), dpi=100, layout='constrained')
    top, mid, low = fig.subplots(3, 1)
    top.plot(data.t, data.u, lw=0.5, color='tab:red', label='u = u_bar + F_hat (command)')
    top.plot(data.t, data.u_bar, lw=0.5, color='tab:blue', label='u_bar = -L x')
    top.set_ylabel('[V]')
    top.set_xlabel('time [s]')
    start = row['window_start'] if row['window_start'] is not None else float(data.t[0])
    end = row['window_end'] if row['window_end'] is not None else float(data.t[-1])
    z0 = max(start, 0.5 * (start + end) - 0.5 * ZOOM)
    top.axvspan(z0, z0 + ZOOM, color='0.85', zorder=0)
    sel = (data.t >= z0) & (data.t <= z0 + ZOOM)
    mid.plot(data.t[sel], data.phi_dot[sel], lw=0.8, color='tab:green')
    mid.set_ylabel('arm velocity $\\dot\\phi$ [rad/s]')
    low.plot(data.t[sel], data.f_hat[sel], lw=0.8, color='tab:purple', label='F_hat')
    low.plot(data.t[sel], data.u[sel], lw=0.6, color='tab:red', label='u')
    low.plot(data.t[sel], data.u_bar[sel], lw=0.6, color='tab:blue', label='u_bar')
    low.set_ylabel('[V]')
    low.set_xlabel(f'time [s] (the shaded {ZOOM:g} s above)')
    for ax in (top, mid, low):
        ax.grid(True, lw=0.3)
    for ax in (top, low):
        ax.legend(fontsize=8, loc='upper right')
    if not np.any(sel):
        mid.text(0.5, 0.5, 'no samples', transform=mid.transAxes, ha='center')
    fig.suptitle(f'{label}: command u and linear control u_bar; close-up of '
                 f'$\\dot\\phi$ and $\\hat F$', fontsize=10)
    fig.savefig(path)
    return path


def _paper(row: Mapping[str, Any]) -> tuple[float, ...] | None:
    """The paper's Table 1 values of the row (None for rows the paper does not have)."""
    scheme = row.get('scheme', row['compensator'])
    return None if scheme in VARIANTS else PAPER_TABLE1.get(row['compensator'])


def _label(row: Mapping[str, Any]) -> str:
    scheme = row.get('scheme', row['compensator'])
    return str(LABELS.get(scheme, scheme))


def _mean_spread(row: Mapping[str, Any], col: str) -> str:
    ours = row[col]
    if ours is None:
        return '-'
    spread = (row.get('spread') or {}).get(col)
    return f'{ours:.4f}' + (f' ± {spread / 2:.4f}' if spread is not None else '')


def table_lines(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """Table 1: mean ± half the seed spread, the paper's value, our/paper ratio, the role."""
    head = f'{"compensation":<33}' + ''.join(f'{c:>30}' for c, _ in COLUMNS) + '  role'
    lines = [head, f'{"":<33}' + ''.join(f'{"mean ± spread/2 (paper) ratio":>30}'
                                         for _ in COLUMNS)]
    for row in rows:
        cells = []
        paper = _paper(row)
        for col, i in COLUMNS:
            text = _mean_spread(row, col)
            if paper is not None and row[col] is not None:
                text += f' ({paper[i]:.4g}) {row[col] / paper[i]:.2f}'
            cells.append(text)
        lines.append(f'{_label(row):<33}'
                     + ''.join(f'{c:>30}' for c in cells) + f'  {row.get("role", "")}')
    lines += _compared_lines(rows)
    return lines


def _compared_lines(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """One line per variant row: its sigmas as ratios of the row it is compared with."""
    out = []
    by_scheme = {r.get('scheme', r['compensator']): r for r in rows}
    for row in rows:
        ratio = row.get('ratio_to_compared')
        if not ratio:
            continue
        base = by_scheme[row['compared_with']]
        cells = ', '.join(f'{c} {ratio[c]:.2f}x' for c, _ in COLUMNS if ratio[c] is not None)
        out.append(f'{_label(row)} against {_label(base)} (same plant, same seeds): {cells}')
    return out


def markdown_report(result: Mapping[str, Any]) -> str:
    """The run's report: what ran, Table 1 beside the paper, statistics, figures."""
    rows = result['rows']
    ctx = result.get('context', {})
    seeds = ctx.get('seeds', [])
    plant = ctx.get('plant', {})
    out = ["# Friction compensation on the Furuta pendulum: the paper's experiment", '',
           f'Simulator in lockstep, {result["duration"]:g} s per scheme and seed, seeds '
           f'{", ".join(str(s) for s in seeds)}; statistics over the balancing window (from '
           f'{result["settle"]:g} s after balancing starts to the end). furuta_bringup '
           f'{ctx.get("version", "?")}, {ctx.get("date", "?")}. Parameter files: '
           + ', '.join(f'`{Path(p).name}`' for p in ctx.get('preset', [])) + '.', '',
           'Plant: ' + ', '.join(f'{k} = {v}' for k, v in plant.items()) + '.', '',
           "The paper's second column is read as sigma_theta. *fitted*: the preset was "
           'calibrated on this row; *predicted*: not fitted, the ratio to the paper is a '
           'prediction; *extension*: not in the paper.', '', '## Table 1', '',
           '| compensation | role | sigma_phi (paper) | ratio | sigma_theta (paper) | ratio '
           '| sigma_u_bar (paper) | ratio | faults |', '|---|---|---|---|---|---|---|---|---|']
    for row in rows:
        cells = []
        paper = _paper(row)
        for col, i in COLUMNS:
            text = _mean_spread(row, col)
            cells.append(f'{text} ({paper[i]:.4g})' if paper else f'{text} (-)')
            cells.append(f'{row[col] / paper[i]:.2f}' if paper and row[col] is not None
                         else '-')
        out.append(f'| {_label(row)} | '
                   f'{row.get("role", "")} | ' + ' | '.join(cells) + f' | {row["faults"]} |')
    out += ['', 'Cells: mean ± half the spread (max - min) over the seeds.']
    for row in rows:
        if row.get('compensator_overrides'):
            sets = ', '.join(f'`{k}: {v}`' for k, v in row['compensator_overrides'].items())
            out.append(f'{_label(row)}: the {row["compensator"]} compensator with {sets}.')
    out += [f'{line}.' for line in _compared_lines(rows)]
    out += ['',
            '## Limit cycle and smoothness (first seed)', '',
            '| compensation | limit-cycle amplitude [rad] | period [s] | F_hat TV [V/s] '
            '| samples | dropped |', '|---|---|---|---|---|---|']
    for row in rows:
        amp, per = row.get('limit_cycle_amplitude'), row.get('limit_cycle_period')
        tv = row.get('f_hat_total_variation_per_s')
        out.append(f'| {_label(row)} | '
                   f'{_f(amp)} | {_f(per)} | {_f(tv)} | {row["samples"]} | '
                   f'{row["dropped"]} |')
    out += ['', '## Figures (Figures 6-9 of the paper; first seed)', '']
    for row in rows:
        rel = Path(row['figure']).relative_to(result['run_dir'])
        label = _label(row)
        out.append(f'![{label}]({rel})')
        if row.get('figure_signals'):
            sig = Path(row['figure_signals']).relative_to(result['run_dir'])
            out.append(f'![{label}: u, u_bar and a {ZOOM:g} s close-up]({sig})')
    out.append(f'![all schemes]({Path(result["compare"]).relative_to(result["run_dir"])})')
    out.append('')
    return '\n'.join(out)


def _f(v: Any) -> str:
    return '-' if v is None else f'{v:.4g}'


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``paper`` to the ``furuta`` subcommands."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        'paper', help="run the paper's schemes and the extensions, record, analyse: Table 1",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--out', default='bags', metavar='DIR',
                   help='bags, figures and report go to DIR/<timestamp>/ (default: %(default)s)')
    p.add_argument('--json', action='store_true', help='print the result as JSON')
    p.add_argument('--duration', type=float, default=30.0, metavar='S',
                   help='sim time per scheme (default: %(default)s)')
    p.add_argument('--settle', type=float, default=DEFAULT_SETTLE, metavar='S',
                   help='s cut after balancing starts (default: %(default)s)')
    p.add_argument('--deploy', choices=('composed', 'processes'), default='composed',
                   help='node deployment (default: %(default)s, the faster in lockstep)')
    p.add_argument('--preset', default='paper_rig', help='plant preset (default: %(default)s)')
    p.add_argument('--params', action='append', metavar='FILE',
                   help='more parameter files, after the preset')
    p.add_argument('--set', action='append', metavar='NODE.PARAM=VALUE')
    p.add_argument('--methods', nargs='+', default=list(ROWS), metavar='METHOD',
                   help="schemes to run: built-ins, installed plugins' names, or "
                   'lugre_asymmetric (lugre with per-direction alpha0) (default: %(default)s)')
    p.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2], metavar='N',
                   help='simulator (sensor noise) seeds; every scheme runs once per seed '
                   '(default: 0 1 2)')
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """The ``furuta paper`` command."""
    from furuta_bringup.graph import BringupError, check_params_files, parse_sets
    from furuta_bringup.launcher import choose_domain

    params = [str(preset_path(args.preset)), *(args.params or [])]
    # refused before anything starts (FurutaError: exit 2, one line)
    check_params_files(params)
    from furuta_core.plugins import check_method
    for method in args.methods:
        check_method(VARIANTS[method][0] if method in VARIANTS else method)
    sets = parse_sets(args.set or [])
    try:
        choose_domain(None)
        result = run_paper(Path(args.out), args.duration, args.deploy, params, sets,
                           args.methods, args.settle, args.seeds)
    except (BringupError, FurutaError, OSError) as exc:
        print(f'furuta paper: {exc}', file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print()
    print('\n'.join(table_lines(result['rows'])))
    print()
    print(f'bags:    {result["run_dir"]}')
    print(f'figures: {result["figures"]}')
    print(f'report:  {result["report"]}')
    return 0
