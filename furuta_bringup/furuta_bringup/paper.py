"""``furuta paper``: the paper's experiment on the simulator, recorded and analysed.

Runs none, coulomb, stiction, lugre and lugre_feedback on the simulator in lockstep with
the paper-rig plant preset (config/paper_rig.yaml), records a bag per scheme under
``OUT/<timestamp>/<scheme>``, analyses them like ``furuta analyze``, prints Table 1 beside
the paper's values with the ratio of each cell, and writes Figure 6-9 style plots and a
Markdown report next to the bags.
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

from furuta_bringup.analyze import analyze_run, plot_overlay, plot_run
from furuta_bringup.bagio import load_run
from furuta_bringup.graph import (
    BringupError,
    GraphRun,
    RunOptions,
    check_params_files,
    parse_sets,
)
from furuta_bringup.launcher import Interrupted, repair_if_unclosed
from furuta_core.analysis import DEFAULT_SETTLE, PAPER_TABLE1
from furuta_core.errors import FurutaError, ParameterError
from furuta_core.params import paper_yaml_path

METHODS = ('none', 'coulomb', 'stiction', 'lugre', 'lugre_feedback')
COLUMNS = (('sigma_phi', 0), ('sigma_theta', 1), ('sigma_u_bar', 2))
LABELS = {'none': 'None', 'coulomb': 'Coulomb', 'stiction': 'Coulomb + Stiction',
          'lugre': 'LuGre', 'lugre_feedback': 'LuGre + SPR feedback (12)'}


def preset_path(name: str = 'paper_rig') -> Path:
    """A plant preset parameter file shipped beside paper.yaml."""
    path = paper_yaml_path().with_name(f'{name}.yaml')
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


def run_paper(out: Path, duration: float, deploy: str, params: Sequence[str],
              sets: Mapping[str, Mapping[str, Any]], methods: Sequence[str],
              settle: float) -> dict[str, Any]:
    """Run, record and analyse every scheme; return the JSON-ready result."""
    stamp = datetime.datetime.now(datetime.UTC).strftime('%Y%m%dT%H%M%SZ')
    run_dir = out / stamp
    run_dir.mkdir(parents=True, exist_ok=False)
    progress = Progress(len(methods), duration)
    rows: list[dict[str, Any]] = []
    runs = []
    for method in methods:
        progress.begin(method)
        bag = run_dir / method
        opts = RunOptions(compensator=method, mode='lockstep', deploy=deploy,
                          duration=duration, params=list(params), sets=sets, bag=str(bag),
                          watch_loop=False, log_dir=str(run_dir / 'logs' / method),
                          progress=progress.update)
        with GraphRun(opts) as graph:
            result = graph.run()
        if result.interrupted:           # stopped like Ctrl-C: keep what it recorded
            repair_if_unclosed(bag)
            raise Interrupted(result.interrupted)
        if not result.ok:
            progress.end('FAILED')
            raise BringupError(f'the {method} run failed: ' + '; '.join(result.problems))
        data = load_run(bag)
        row = analyze_run(data, settle=settle)
        row['bag'] = str(bag)
        runs.append(data)
        rows.append(row)
        progress.end(f'sigma_phi={row["sigma_phi"]:.4f}')
    figures = run_dir / 'figures'
    figures.mkdir()
    for data, row, method in zip(runs, rows, methods, strict=True):
        row['figure'] = str(plot_run(data, row, figures / f'{method}.png'))
    compare = plot_overlay(runs, rows, figures / 'compare.png')
    for row in rows:
        paper = PAPER_TABLE1.get(row['compensator'])
        row['paper'] = None if paper is None else dict(zip([c for c, _ in COLUMNS], paper,
                                                            strict=True))
        row['ratio'] = None if paper is None else {
            c: (row[c] / paper[i] if row[c] is not None else None) for c, i in COLUMNS}
    result = {'run_dir': str(run_dir), 'duration': duration, 'settle': settle,
              'rows': rows, 'figures': str(figures), 'compare': str(compare),
              'report': str(run_dir / 'report.md')}
    (run_dir / 'report.md').write_text(markdown_report(result))
    (run_dir / 'results.json').write_text(json.dumps(result, indent=2))
    return result


def table_lines(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """Table 1 with the paper's value and our/paper ratio in each cell."""
    head = f'{"compensation":<26}' + ''.join(f'{c:>26}' for c, _ in COLUMNS)
    lines = [head, f'{"":<26}' + ''.join(f'{"ours / paper = ratio":>26}' for _ in COLUMNS)]
    for row in rows:
        cells = []
        for col, i in COLUMNS:
            paper = PAPER_TABLE1.get(row['compensator'])
            ours = row[col]
            if paper is None:
                cells.append(f'{ours:.4f} / -' if ours is not None else '-')
            else:
                cells.append(f'{ours:.4f} / {paper[i]:.4g} = {ours / paper[i]:.2f}')
        lines.append(f'{LABELS.get(row["compensator"], row["compensator"]):<26}'
                     + ''.join(f'{c:>26}' for c in cells))
    return lines


def markdown_report(result: Mapping[str, Any]) -> str:
    """The run's report: Table 1 beside the paper, the other statistics, the figures."""
    rows = result['rows']
    out = ["# Friction compensation on the Furuta pendulum: the paper's experiment", '',
           f'Simulator in lockstep, paper-rig preset, {result["duration"]:g} s per scheme, '
           f'statistics over the balancing window (from {result["settle"]:g} s after '
           "balancing starts to the end). The paper's second column is read as sigma_theta.",
           '', '## Table 1', '',
           '| compensation | sigma_phi (paper) | ratio | sigma_theta (paper) | ratio '
           '| sigma_u_bar (paper) | ratio |', '|---|---|---|---|---|---|---|']
    for row in rows:
        cells = []
        for col, i in COLUMNS:
            paper = PAPER_TABLE1.get(row['compensator'])
            ours = row[col]
            cells.append(f'{ours:.4f} ({paper[i]:.4g})' if paper else f'{ours:.4f} (-)')
            cells.append(f'{ours / paper[i]:.2f}' if paper else '-')
        out.append(f'| {LABELS.get(row["compensator"], row["compensator"])} | '
                   + ' | '.join(cells) + ' |')
    out += ['', '## Limit cycle and smoothness', '',
            '| compensation | limit-cycle amplitude [rad] | period [s] | F_hat TV [V/s] '
            '| samples | dropped |', '|---|---|---|---|---|---|']
    for row in rows:
        amp, per = row.get('limit_cycle_amplitude'), row.get('limit_cycle_period')
        tv = row.get('f_hat_total_variation_per_s')
        out.append(f'| {LABELS.get(row["compensator"], row["compensator"])} | '
                   f'{_f(amp)} | {_f(per)} | {_f(tv)} | {row["samples"]} | '
                   f'{row["dropped"]} |')
    out += ['', '## Figures (Figures 6-9 of the paper)', '']
    for row in rows:
        rel = Path(row['figure']).relative_to(result['run_dir'])
        out.append(f'![{row["compensator"]}]({rel})')
    out.append(f'![compare]({Path(result["compare"]).relative_to(result["run_dir"])})')
    out.append('')
    return '\n'.join(out)


def _f(v: Any) -> str:
    return '-' if v is None else f'{v:.4g}'


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``paper`` to the ``furuta`` subcommands."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        'paper', help="run the paper's five schemes, record, analyse: Table 1 and Figures 6-9",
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
    p.add_argument('--methods', nargs='+', choices=METHODS, default=list(METHODS),
                   metavar='METHOD', help='schemes to run (default: all five)')
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """The ``furuta paper`` command."""
    from furuta_bringup.cli import choose_domain

    params = [str(preset_path(args.preset)), *(args.params or [])]
    # refused before anything starts (FurutaError: exit 2, one line)
    check_params_files(params)
    sets = parse_sets(args.set or [])
    try:
        choose_domain(None)
        result = run_paper(Path(args.out), args.duration, args.deploy, params, sets,
                           args.methods, args.settle)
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
