"""``furuta analyze BAG... [--json] [--plots DIR] [--window START:END]``: Table 1 from bags.

Per bag (see furuta_core.analysis for the maths):

* sigma_phi, sigma_theta, sigma_u_bar (Table 1's columns; the paper's second column is
  read as sigma_theta), the limit cycle of phi (amplitude = half peak-to-peak, and
  period, averaged over the cycles) and the total variation of F_hat per second, all over
  the *balancing window*: from ``--settle`` s (default 2 s) after the supervisor first
  reports 'balancing' to the last balancing sample before it leaves that state (fault,
  disarm). ``--window START:END`` (s from the bag's first sample; either side may be left
  open) replaces it, and then every sample in it counts, balancing or not.
* samples (aligned samples in the bag), window_samples, dropped (samples of the sampling
  grid missing from at least one of /state, /linear_control, /friction_estimate, /command
  where they overlap) and dropped_by_topic (gaps in each topic's own stamps).
* latency: receive time of /command in the bag (when the recorder's DDS reader got it,
  system clock) minus its header stamp: p50/p99/max in us. It includes the delivery to
  the recorder's process, so it is an upper bound of the loop latency. None in lockstep,
  where stamps are sim time.
* faults: entries into the supervisor's 'fault' state (from /linear_control's frame_id),
  with the controller's fault_reason values from /diagnostics when recorded.
* timing: the simulator's (or driver's) last diagnostics, the run's timing health: its
  own latency histogram (latency_p50/p99/p999/max_us: t_k -> the command for t_k applied;
  in lockstep the wall time from publishing a sample to its command), misses, overruns
  (lost_samples on the driver), the sampling period p1/p50/p99, watchdog_zeroed,
  dropped_commands, ...
* unknowns: what the bag does not say (no run_info: compensator, mode, parameters).
* undecodable: per topic, messages that are not valid CDR of the topic's type (anyone on
  the domain can publish; the recorder stores what arrives). They are skipped and counted,
  and the rest of the bag is analysed.

``--json`` prints a JSON array with one object per bag (always an array, also for one
bag, like ``furuta simulate --json``); NaN values are null. ``--plots DIR`` writes
``<bag>.png`` per bag in the paper's Figure 6-9 layout (phi upper left, phi_dot upper
right, theta lower left, F_hat lower right, against time, the window shaded) and
``compare.png`` (phi of every bag over its window, and the three sigmas of every bag
beside the paper's Table 1). A bag that cannot be read is reported on stderr and left out;
a bag without a usable window (it never balanced, or ``--window`` holds no samples) is
reported on stderr and still listed, with the window statistics null and the reason
under ``error`` (drops, latency and faults are still counted). The others are analysed
either way; the exit code is then 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from furuta_core.analysis import (
    DEFAULT_SETTLE,
    PAPER_TABLE1,
    balancing_window,
    fault_entries,
    latency_stats,
    run_stats,
)
from furuta_core.errors import FurutaError, InputError

from .bagio import RunData, load_run

#: Paper figure of each compensator (Figures 6-9).
PAPER_FIGURE = {'none': 6, 'coulomb': 7, 'stiction': 8, 'lugre': 9}
SIGMAS = ('sigma_phi', 'sigma_theta', 'sigma_u_bar')
TIMING_KEYS = ('samples', 'commands', 'misses', 'overruns', 'lost_samples', 'watchdog_zeroed',
               'dropped_commands', 'rejected_non_finite', 'ignored_not_enabled',
               'latency_p50_us', 'latency_p99_us', 'latency_p999_us', 'latency_max_us',
               'latency_count', 'period_p1_us', 'period_p50_us', 'period_p99_us',
               'wake_p50_us', 'wake_p99_us', 'wake_max_us')
#: |median(receive - stamp)| above this: stamps and receive times are not on one clock.
_CLOCK_MISMATCH_NS = 10_000_000_000


def parse_window(text: str) -> tuple[float | None, float | None]:
    """'START:END' in s (either side may be empty) -> (start, end); ValueError if bad."""
    if ':' not in text:
        raise ValueError(f'window {text!r} must be START:END in s (e.g. 5:25, 5: or :25)')
    lo, hi = text.split(':', 1)
    try:
        start = float(lo) if lo.strip() else None
        end = float(hi) if hi.strip() else None
    except ValueError:
        raise ValueError(f'window {text!r} must be START:END with numbers in s') from None
    for v in (start, end):
        if v is not None and not math.isfinite(v):
            raise ValueError(f'window {text!r} must be finite')
    if start is not None and end is not None and end <= start:
        raise ValueError(f'window {text!r}: END must be greater than START')
    return start, end


def window_arg(text: str) -> tuple[float | None, float | None]:
    """argparse type of ``--window``."""
    try:
        return parse_window(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _num(v: Any) -> Any:
    """JSON-safe number: NaN/inf -> None; numpy scalars -> Python."""
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def _value(text: str) -> Any:
    """A diagnostics value as int or float, None for nan/inf (JSON null), else the string."""
    for cast in (int, float):
        try:
            value = cast(text)
        except ValueError:
            continue
        return value if math.isfinite(value) else None
    return text


def _window(run: RunData, window: tuple[float | None, float | None] | None,
            settle: float) -> tuple[float, float, bool]:
    """(start, end, explicit) of the analysis window in s."""
    t = run.t
    if window is None:
        start, end = balancing_window(t, run.balancing, settle)
        return start, end, False
    start = float(t[0]) if window[0] is None else window[0]
    end = float(t[-1]) if window[1] is None else window[1]
    n = int(np.count_nonzero((t >= start) & (t <= end)))
    if n < 2:
        raise InputError(f'the window {start:g}:{end:g} s holds {n} samples (need at least 2); '
                         f'the samples of this bag span 0..{t[-1]:.3f} s')
    return start, end, True


def analyze_run(run: RunData, window: tuple[float | None, float | None] | None = None,
                settle: float = DEFAULT_SETTLE, partial: bool = False) -> dict[str, Any]:
    """One bag's row (JSON-ready dict; see the module docstring for the keys).

    An empty or missing window (the run never balanced, or ``window`` holds no samples)
    raises InputError; with ``partial`` the row is returned anyway, with the window
    statistics null and the reason under 'error' (latency, drops, faults still count).
    """
    notes = list(run.unknowns)
    error = None
    stats = None
    explicit = window is not None
    try:
        start, end, explicit = _window(run, window, settle)
        stats = run_stats(run.t, run.phi, run.theta, run.u_bar, run.f_hat, run.balancing,
                          settle=settle, window=(start, end))
    except InputError as exc:
        if not partial:
            raise
        error = str(exc)
    if stats is not None:
        sel = (run.t >= stats.window_start) & (run.t <= stats.window_end)
        if explicit and not run.balancing[sel].all():
            notes.append('the window holds samples in which the supervisor was not balancing')
        if not np.isfinite(run.f_hat[sel]).all():
            notes.append('F_hat is missing for some samples of the window')

    latency, latency_by_topic = _latency(run, notes)
    faults = fault_entries(run.supervisor)
    statuses, refused = _checked_statuses(run, notes)
    reasons = list(dict.fromkeys(
        d.values['fault_reason'] for d in statuses if d.values.get('fault_reason')))
    if faults and not reasons:
        notes.append('supervisor faulted but no fault_reason is in the diagnostics')
    last: dict[str, dict[str, Any]] = {}
    for d in statuses:
        last[d.name] = {'level': d.level, 'message': d.message,
                        **{k: _value(v) for k, v in d.values.items()}}
    timing = None
    for name, values in last.items():
        if name.rsplit('/', 1)[-1] in ('simulator', 'driver'):
            timing = {'node': name, **{k: values[k] for k in TIMING_KEYS if k in values}}
    if timing is None:
        notes.append('no simulator/driver diagnostics: timing health (misses, overruns) '
                     'unknown')
    paper = PAPER_TABLE1.get(run.compensator or '')
    nan = math.nan
    measured = ((stats.sigma_phi, stats.sigma_theta, stats.sigma_u_bar) if stats is not None
                else (nan, nan, nan))
    row: dict[str, Any] = {
        'bag': str(run.path), 'label': run.label, 'storage': run.storage,
        'namespace': run.namespace or '/', 'compensator': run.compensator, 'mode': run.mode,
        'samples': run.samples, 'duration': _num(run.t[-1]) if run.samples else 0.0,
        'period_ms': run.period_ns * 1e-6,
        'window_start': None if stats is None else stats.window_start,
        'window_end': None if stats is None else stats.window_end,
        'window_samples': 0 if stats is None else stats.samples, 'window_explicit': explicit,
        'dropped': run.dropped,
        'dropped_by_topic': {k: v.dropped for k, v in run.drops.items()},
        'sigma_phi': _num(measured[0]), 'sigma_theta': _num(measured[1]),
        'sigma_u_bar': _num(measured[2]),
        'paper': None if paper is None else dict(zip(SIGMAS, paper, strict=True)),
        'ratio_to_paper': None if paper is None else {
            k: _num(m / p) for k, m, p in zip(SIGMAS, measured, paper, strict=True)},
        'limit_cycle_amplitude': None if stats is None else _num(stats.limit_cycle_amplitude),
        'limit_cycle_period': None if stats is None else _num(stats.limit_cycle_period),
        'f_hat_total_variation_per_s':
            None if stats is None else _num(stats.f_hat_total_variation_per_s),
        'latency_p50_us': None if latency is None else _num(latency.p50_us),
        'latency_p99_us': None if latency is None else _num(latency.p99_us),
        'latency_max_us': None if latency is None else _num(latency.max_us),
        'latency_by_topic': latency_by_topic,
        'faults': faults, 'fault_reasons': reasons,
        'timing': timing, 'diagnostics': last,
        'run_info': run.run_info is not None,
        'compensator_plugin': (run.run_info or {}).get('compensator_plugin'),
        'recorder_summary': run.recorder_summary,
        'refused_statuses': refused,
        'undecodable': dict(run.undecodable),
        'unknowns': notes,
        'error': error,
    }
    return row


def _checked_statuses(run: RunData, notes: list[str]
                      ) -> tuple[list[Any], dict[str, Any] | None]:
    """The /diagnostics statuses to believe, and what was refused (None: not checked).

    The recorder of ``furuta run`` checks every status against the run's token (which is
    not in the bag) and stores its verdicts; a status that failed is left out of the
    fault reasons, the timing and the last diagnostics, and reported.
    """
    check = run.status_check
    if check is None or not check.get('checked'):
        if run.diagnostics:
            notes.append('the /diagnostics statuses were not checked against a run token '
                         '(not recorded by furuta run): anyone on the domain may have sent '
                         'them')
        return list(run.diagnostics), None
    kept = [d for d in run.diagnostics if d.authentic]
    names: dict[str, int] = {}
    for d in run.diagnostics:
        if not d.authentic:
            names[d.name] = names.get(d.name, 0) + 1
    refused = {'count': sum(names.values()), 'names': names,
               'reasons_at_recording': check.get('refused', {})}
    if names:
        notes.append(f'{refused["count"]} /diagnostics statuses failed the run token check '
                     f'and were ignored (as {", ".join(sorted(names))})')
    return kept, refused


def _latency(run: RunData, notes: list[str]) -> tuple[Any, dict[str, Any] | None]:
    if run.mode == 'lockstep':
        notes.append('lockstep: stamps are sim time, so the loop latency cannot be measured '
                     'from the bag (latency is null)')
        return None, None
    if 'command' not in run.topic_stamps:
        notes.append('no /command in the bag: latency unknown')
        return None, None
    by_topic: dict[str, Any] = {}
    main = None
    for name, stamps in run.topic_stamps.items():
        rec = run.topic_receive[name]
        delay = np.median(rec - stamps) if stamps.size else 0
        if abs(float(delay)) > _CLOCK_MISMATCH_NS:
            if name == 'command':
                notes.append('the header stamps and the record times are not on one clock '
                             f'(median difference {float(delay) * 1e-9:.3g} s): latency unknown')
                return None, None
            continue
        stats = latency_stats(rec, stamps)
        by_topic[name] = stats.as_dict()
        if name == 'command':
            main = stats
    return main, by_topic


# --- output ---------------------------------------------------------------------------

def _fmt(v: Any, spec: str = '.4g') -> str:
    return '-' if v is None else format(v, spec)


def print_row(row: Mapping[str, Any], out: Any = None) -> None:
    """Human-readable block of one bag."""
    out = out or sys.stdout
    p = row['paper']
    print(f'{row["bag"]}  [{row["storage"]}, namespace {row["namespace"]}]', file=out)
    print(f'  compensator {row["compensator"] or "unknown"}, mode {row["mode"] or "unknown"}, '
          f'{row["samples"]} samples ({_fmt(row["duration"], ".3f")} s), '
          f'dropped {row["dropped"]}', file=out)
    plugin = row.get('compensator_plugin')
    if isinstance(plugin, Mapping) and not plugin.get('builtin', True):
        own = ', '.join(f'{k}={v}' for k, v in (plugin.get('parameters') or {}).items())
        print(f'  compensator plugin {plugin.get("name")} {plugin.get("version")} '
              f'({plugin.get("distribution")}, entry point {plugin.get("entry_point")})'
              f'{": " + own if own else ""}', file=out)
    if row['error']:
        print(f'  window: none ({row["error"]})', file=out)
    else:
        print(f'  window {row["window_start"]:.3f}..{row["window_end"]:.3f} s '
              f'({row["window_samples"]} samples'
              f'{", explicit" if row["window_explicit"] else ", balancing"})', file=out)
    ref = '' if p is None else (
        f'   paper {p["sigma_phi"]:.3g} {p["sigma_theta"]:.3g} {p["sigma_u_bar"]:.3g}, ratio '
        + ' '.join(_fmt(row['ratio_to_paper'][k], '.2f') for k in SIGMAS))
    print(f'  sigma_phi {_fmt(row["sigma_phi"])} rad, sigma_theta {_fmt(row["sigma_theta"])} '
          f'rad, sigma_u_bar {_fmt(row["sigma_u_bar"])} V{ref}', file=out)
    print(f'  limit cycle of phi: amplitude {_fmt(row["limit_cycle_amplitude"])} rad, period '
          f'{_fmt(row["limit_cycle_period"])} s; F_hat total variation '
          f'{_fmt(row["f_hat_total_variation_per_s"])} V/s', file=out)
    if row['latency_p99_us'] is None:
        print('  latency: -', file=out)
    else:
        print(f'  latency /command receive - stamp: p50 {_fmt(row["latency_p50_us"], ".0f")} us, '
              f'p99 {_fmt(row["latency_p99_us"], ".0f")} us, max '
              f'{_fmt(row["latency_max_us"], ".0f")} us', file=out)
    reasons = f' ({"; ".join(row["fault_reasons"])})' if row['fault_reasons'] else ''
    print(f'  supervisor faults: {row["faults"]}{reasons}', file=out)
    if row['timing']:
        t = row['timing']
        print(f'  timing ({t["node"]}): ' + ', '.join(
            f'{k} {"-" if t[k] is None else t[k]}' for k in TIMING_KEYS if k in t), file=out)
    if row['undecodable']:
        print('  undecodable messages skipped: ' + ', '.join(
            f'{topic} {n}' for topic, n in sorted(row['undecodable'].items())), file=out)
    for note in row['unknowns']:
        print(f'  note: {note}', file=out)
    for name, path in (row.get('plots') or {}).items():
        print(f'  plot {name}: {path}', file=out)


def print_table(rows: Sequence[Mapping[str, Any]], out: Any = None) -> None:
    """One line per bag: the Table 1 columns beside the paper's."""
    out = out or sys.stdout
    print(f'{"bag":<24} {"compensator":<15} {"sigma_phi":>10} {"sigma_theta":>12} '
          f'{"sigma_u_bar":>12}   paper (phi, theta, u_bar)', file=out)
    for r in rows:
        p = r['paper']
        ref = '' if p is None else ', '.join(f'{p[k]:.3g}' for k in SIGMAS)
        print(f'{r["label"][:24]:<24} {(r["compensator"] or "?"):<15} '
              f'{_fmt(r["sigma_phi"]):>10} {_fmt(r["sigma_theta"]):>12} '
              f'{_fmt(r["sigma_u_bar"]):>12}   {ref}', file=out)


# --- plots ----------------------------------------------------------------------------

def _unique_names(runs: Sequence[RunData]) -> list[str]:
    names: list[str] = []
    for run in runs:
        base = run.label or 'bag'
        name, i = base, 2
        while name in names or name == 'compare':
            name, i = f'{base}_{i}', i + 1
        names.append(name)
    return names


def plot_run(run: RunData, row: Mapping[str, Any], path: Path) -> Path:
    """Figure 6-9 style: phi, phi_dot / theta, F_hat against time, window shaded."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, 6.5), dpi=100, layout='constrained')
    axes = fig.subplots(2, 2, sharex=True)
    panels = ((axes[0, 0], run.phi, 'arm position $\\phi$ [rad]'),
              (axes[0, 1], run.phi_dot, 'arm velocity $\\dot\\phi$ [rad/s]'),
              (axes[1, 0], run.theta, 'pendulum position $\\theta$ [rad]'),
              (axes[1, 1], run.f_hat, 'friction estimate $\\hat F$ [V]'))
    for ax, y, label in panels:
        ax.plot(run.t, y, lw=0.6, color='tab:blue')
        if row['window_start'] is not None:
            ax.axvspan(row['window_start'], row['window_end'], color='0.92', zorder=0)
        ax.set_ylabel(label)
        ax.grid(True, lw=0.3)
    for ax in axes[1]:
        ax.set_xlabel('time [s]')
    comp = row['compensator'] or 'compensator unknown'
    figure = PAPER_FIGURE.get(row['compensator'] or '')
    ref = f' (cf. paper Figure {figure})' if figure else ''
    title = comp if run.label in (comp, '') else f'{run.label}: {comp}'
    fig.suptitle(f'{title}{ref}; sigma phi {_fmt(row["sigma_phi"], ".3g")} rad, '
                 f'theta {_fmt(row["sigma_theta"], ".3g")} rad, u_bar '
                 f'{_fmt(row["sigma_u_bar"], ".3g")} V (shaded: analysis window)', fontsize=10)
    fig.savefig(path)
    return path


def plot_overlay(runs: Sequence[RunData], rows: Sequence[Mapping[str, Any]],
                 path: Path) -> Path:
    """phi of every bag over its window, and the three sigmas beside the paper's Table 1."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11.0, 7.5), dpi=100, layout='constrained')
    grid = fig.add_gridspec(2, 3, height_ratios=(1.2, 1.0))
    ax = fig.add_subplot(grid[0, :])
    names = [f'{r["label"]} ({r["compensator"] or "?"})' for r in rows]
    for run, row, name in zip(runs, rows, names, strict=True):
        if row['window_start'] is None:
            continue
        sel = (run.t >= row['window_start']) & (run.t <= row['window_end'])
        ax.plot(run.t[sel] - row['window_start'], run.phi[sel], lw=0.7, label=name)
    ax.set_xlabel('time in the analysis window [s]')
    ax.set_ylabel('arm position $\\phi$ [rad]')
    ax.grid(True, lw=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc='upper right')
    x = np.arange(len(rows))
    comps = [r['compensator'] or '?' for r in rows]
    ticks = comps if len(set(comps)) == len(comps) else [
        f'{c} ({r["label"]})' for c, r in zip(comps, rows, strict=True)]
    titles = {'sigma_phi': '$\\sigma_\\phi$ [rad]', 'sigma_theta': '$\\sigma_\\theta$ [rad]',
              'sigma_u_bar': '$\\sigma_{\\bar u}$ [V]'}
    for j, key in enumerate(SIGMAS):
        bx = fig.add_subplot(grid[1, j])
        measured = [r[key] if r[key] is not None else np.nan for r in rows]
        paper = [r['paper'][key] if r['paper'] else np.nan for r in rows]
        bx.bar(x - 0.2, measured, 0.4, label='measured', color='tab:blue')
        bx.bar(x + 0.2, paper, 0.4, label='paper Table 1', color='tab:orange', hatch='//')
        bx.set_xticks(x, ticks, rotation=30, ha='right', fontsize=8)
        bx.set_title(titles[key], fontsize=10)
        bx.grid(True, axis='y', lw=0.3)
        if j == 0:
            fig.legend(*bx.get_legend_handles_labels(), loc='outside lower center', ncols=2,
                       fontsize=8)
    fig.suptitle('compensators compared (paper values where the paper has the scheme)',
                 fontsize=10)
    fig.savefig(path)
    return path


# --- command --------------------------------------------------------------------------

def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``analyze`` to the ``furuta`` subcommands; sets ``func=run``."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        'analyze', help='statistics (Table 1), latency, drops and plots of recorded bags',
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('bags', nargs='+', metavar='BAG',
                   help='rosbag2 bag directory (or .mcap / .db3 file)')
    p.add_argument('--json', action='store_true', help='print a JSON array, one object per bag')
    p.add_argument('--plots', metavar='DIR', help='write Figure 6-9 style PNGs and compare.png')
    p.add_argument('--window', type=window_arg, metavar='START:END',
                   help='analysis window in s from the first sample (default: the balancing '
                        'window)')
    p.add_argument('--settle', type=float, default=DEFAULT_SETTLE, metavar='S',
                   help=f's cut after balancing starts (default {DEFAULT_SETTLE:g})')
    p.add_argument('--namespace', metavar='NS',
                   help='the loop namespace in the bag (default: detected)')
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Analyse every bag; 0 if all could be analysed, 2 otherwise."""
    if not math.isfinite(args.settle) or args.settle < 0:
        print(f'furuta analyze: --settle {args.settle:g} must be >= 0', file=sys.stderr)
        return 2
    runs: list[RunData] = []
    rows: list[dict[str, Any]] = []
    failed = 0
    for bag in args.bags:
        try:
            data = load_run(bag, namespace=getattr(args, 'namespace', None))
            row = analyze_run(data, args.window, args.settle, partial=True)
        except FurutaError as exc:
            failed += 1
            print(f'furuta analyze: {bag}: {exc}', file=sys.stderr)
            continue
        if row['error']:
            failed += 1
            print(f'furuta analyze: {bag}: {row["error"]}', file=sys.stderr)
        runs.append(data)
        rows.append(row)
    if args.plots and rows:
        out = Path(args.plots)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            print(f'furuta analyze: --plots {out}: cannot create the directory: {exc}',
                  file=sys.stderr)
            return 2
        for data, row, name in zip(runs, rows, _unique_names(runs), strict=True):
            row['plots'] = {'figure': str(plot_run(data, row, out / f'{name}.png'))}
        compare = str(plot_overlay(runs, rows, out / 'compare.png'))
        for row in rows:
            row['plots']['compare'] = compare
    if args.json:
        print(json.dumps(rows, indent=2, allow_nan=False))
    else:
        for row in rows:
            print_row(row)
            print()
        if len(rows) > 1:
            print_table(rows)
    return 2 if failed else 0
