"""One configuration's figures: a graph run's result read into one row of ``furuta bench``."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from furuta_bench.floors import PERIOD_S

DEPLOYS = ('composed', 'processes')
EXECUTORS = ('events', 'single')
DEFAULT_EXECUTOR = 'events'          # furuta_ros.main.DEFAULT_EXECUTOR
#: the chain's figures reported beside each configuration's
CHAIN_KEYS = ('latency_p50_us', 'latency_p99_us', 'miss_fraction', 'cpu_us_per_sample')

#: (node, diagnostics key, topic) of the stamp-gap counters
DROP_COUNTERS = (
    ('theta_filter', 'dropped', 'joint_states'),
    ('controller', 'dropped', 'state'),
    ('friction_compensator', 'dropped_states', 'state'),
    ('friction_compensator', 'dropped_controls', 'linear_control'),
    ('simulator', 'dropped_commands', 'command'),
    ('driver', 'dropped_commands', 'command'),
)


def number(text: str | None) -> float:
    """A diagnostics value as a float; NaN if it is missing or not a number."""
    try:
        return float(text) if text not in (None, '') else math.nan
    except ValueError:
        return math.nan


def ratio(value: float, floor: float) -> float:
    """``value / floor``; NaN without a positive, finite floor."""
    return value / floor if floor > 0.0 and math.isfinite(floor) else math.nan


def drops_from(reports: Mapping[str, Any]) -> dict[str, int]:
    """'topic@node' -> samples missing from that node's input (stamp gaps), recorder too."""
    drops: dict[str, int] = {}
    for node, key, topic in DROP_COUNTERS:
        report = reports.get(node)
        if report is not None and key in report.values:
            count = number(report.values[key])
            if math.isfinite(count):
                drops[f'{topic}@{node}'] = int(count)
    recorder = reports.get('recorder')
    if recorder is not None:
        for key, value in recorder.values.items():
            if key.endswith('.gaps') and math.isfinite(number(value)):
                drops[f'{key[:-5].rsplit("/", 1)[-1]}@recorder'] = int(number(value))
    return drops


def summarise(deploy: str, executor: str, record: bool, result: Any,
              floor: Mapping[str, float], monitor_cpu: float, driver: str = 'sim'
              ) -> dict[str, Any]:
    """One configuration's figures from a RunResult and its floor."""
    sim = result.reports.get('driver' if driver == 'hw' else 'simulator')
    values = sim.values if sim is not None else {}
    samples = number(values.get('samples'))
    misses = number(values.get('misses'))
    # the driver cannot skip a sample; the board's samples that never arrived stand in
    overruns = number(values.get('lost_samples' if driver == 'hw' else 'overruns'))
    row: dict[str, Any] = {'deploy': deploy, 'executor': executor, 'driver': driver,
                           'record': record, 'samples': samples,
                           'latency_count': number(values.get('latency_count'))}
    for p in ('p50', 'p99', 'p999', 'max'):
        row[f'latency_{p}_us'] = number(values.get(f'latency_{p}_us'))
    row['misses'] = misses
    row['miss_fraction'] = misses / samples if samples > 0 else math.nan
    row['overruns'] = overruns
    if driver == 'hw':      # read together with a later sample: could not be answered in time
        row['batched_samples'] = number(values.get('batched_samples'))
    row['overrun_fraction'] = overruns / samples if samples > 0 else math.nan
    for p in ('p1', 'p50', 'p99'):
        row[f'period_{p}_us'] = number(values.get(f'period_{p}_us'))
    for p in ('p50', 'p99', 'max'):    # the simulator timer's own wake-up lateness
        row[f'wake_{p}_us'] = number(values.get(f'wake_{p}_us'))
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
    # the recorder's cost apart: its process's (one process per node), or composed its
    # reader thread's CPU time (idle until the loop samples) over the samples
    recorder_cpu = result.cpu_percent.get('recorder', math.nan)
    row['recorder_cpu_us_per_sample'] = recorder_cpu / 100.0 * PERIOD_S * 1e6
    recorder = result.reports.get('recorder')
    thread_cpu_s = number(recorder.values.get('reader_thread_cpu_s')) if recorder else math.nan
    if 'recorder' not in result.cpu_percent and samples > 0 and math.isfinite(thread_cpu_s):
        row['recorder_cpu_us_per_sample'] = thread_cpu_s / samples * 1e6
    row['monitor_cpu_percent'] = monitor_cpu
    row['rss_mb'] = dict(result.rss_mb)
    row.update({k: floor.get(k, math.nan) for k in
                ('floor_p50_us', 'floor_p99_us', 'floor_p999_us', 'floor_max_us',
                 'floor_overrun_fraction')})
    for p in ('p50', 'p99', 'p999', 'max'):
        row[f'latency_{p}_ratio'] = ratio(row[f'latency_{p}_us'], row['floor_p99_us'])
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

