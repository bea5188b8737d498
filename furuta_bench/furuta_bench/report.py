"""``furuta bench``'s budgets and its output: the text report, the markdown table, JSON."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from furuta_bench.summary import DEFAULT_EXECUTOR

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
#: with ``--realtime`` (the preset), issue 12's targets, as BUDGETS; the ratio keys are the
#: graph's figure over its bare chain's in the same run
REALTIME_BUDGETS = (
    ('composed', None, 'miss_fraction', 0.01, 'composed, --realtime: misses'),
    ('composed', None, 'latency_p99_to_chain', 2.0,
     "composed, --realtime: latency p99, x the bare chain's"),
    ('processes', None, 'miss_fraction', 0.05, 'one process per node, --realtime: misses'),
)
#: x real time, whole graph with recording, per deployment: every sample crosses five
#: processes in turn when each node has its own, so that deployment's target is real time
LOCKSTEP_BUDGETS = {'composed': 3.0, 'processes': 1.0}
#: keys that are ratios (printed with two decimals)
RATIO_KEYS = ('speed', 'cpu_ratio_to_chain', 'latency_p99_to_chain')


def _row(rows: Sequence[Mapping[str, Any]], deploy: str, executor: str
         ) -> Mapping[str, Any] | None:
    return next((r for r in rows if r['deploy'] == deploy and r['executor'] == executor
                 and not r.get('viewer')), None)


def _value(row: Mapping[str, Any] | None, key: str) -> float:
    if row is None:
        return math.nan
    if key == 'latency_p99_to_chain':
        chain = float((row.get('chain') or {}).get('latency_p99_us') or math.nan)
        return float(row['latency_p99_us']) / chain if chain > 0 else math.nan
    return float(row.get(key, math.nan))


def _note(row: Mapping[str, Any], key: str, limit: float, against_chain: bool) -> str:
    """What explains a budget's value: its bare chain's misses (``against_chain``, the
    --realtime budgets), or the bare timer's own lateness where that alone breaks it."""
    if against_chain:
        chain = (row.get('chain') or {}).get('miss_fraction')
        if key == 'miss_fraction' and chain is not None:
            return f'its bare chain missed {100 * chain:.1f} %'
        return ''
    if key == 'latency_p99_us' and row['floor_p99_us'] > limit:
        return f'the bare 1 kHz timer alone had p99 {row["floor_p99_us"]:.0f} us'
    if key == 'miss_fraction' and row['floor_overrun_fraction'] > limit:
        return (f'the bare 1 kHz timer alone slept through '
                f'{100 * row["floor_overrun_fraction"]:.1f} % of its deadlines')
    return ''


def check_budgets(rows: Sequence[Mapping[str, Any]], lockstep: Sequence[Mapping[str, Any]],
                  realtime: bool = False) -> list[dict[str, Any]]:
    """Each budget with its measured value and whether it is met (None: not measured).

    ``realtime``: the runs had the ``--realtime`` preset, so its targets are checked too.
    """
    out: list[dict[str, Any]] = []
    for budget in BUDGETS + (REALTIME_BUDGETS if realtime else ()):
        deploy, executor, key, limit, what = budget
        ex = executor or DEFAULT_EXECUTOR
        row = _row(rows, deploy, ex)
        value = _value(row, key)
        if key == 'cpu_total_percent' and row is not None and not row['record']:
            value = math.nan            # the budget is for the graph *with* the recorder
        note = '' if row is None else _note(row, key, limit, budget in REALTIME_BUDGETS)
        out.append({'budget': what, 'deploy': deploy, 'executor': ex, 'key': key,
                    'limit': limit, 'value': value, 'note': note,
                    'met': None if not math.isfinite(value) else value <= limit})
    for row in lockstep:
        value = float(row['speed'])
        limit = LOCKSTEP_BUDGETS.get(row['deploy'], max(LOCKSTEP_BUDGETS.values()))
        need = 1e6 / (limit * 1000.0)
        note = (f'{row["cpu_us_per_sample"]:.0f} us of CPU per sample at '
                f'{row["cpu_total_percent"]:.0f} % of a core ({limit:g}x needs <= {need:.0f} '
                'us and a whole core)') if math.isfinite(row['cpu_us_per_sample']) else ''
        out.append({'budget': f'lockstep, {row["deploy"]}, with recording: x real time',
                    'deploy': row['deploy'], 'executor': row['executor'], 'key': 'speed',
                    'limit': limit, 'value': value, 'note': note,
                    'met': None if not math.isfinite(value) or not row['record']
                    else value >= limit})
    return out


def jsonable(value: Any) -> Any:
    """``value`` with every non-finite float as None (JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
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
             f'compensator {doc["compensator"]}, recorder {_recording(doc)}, '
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
               else '.2f' if b['key'] in RATIO_KEYS else '.0f')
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
             f'{doc["compensator"]}, recorder {_recording(doc)}, '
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


def _recording(doc: Mapping[str, Any]) -> str:
    """'off', or how the recorder took the loop topics ('on, by tap')."""
    if not doc['record']:
        return 'off'
    via = doc.get('record_via')
    return f'on, by {via}' if via else 'on'
