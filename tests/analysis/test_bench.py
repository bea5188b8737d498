"""furuta bench's own arithmetic: the floor loop, the per-configuration summary, budgets."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

from furuta_bench.cli import run
from furuta_bench.floors import floor_loop
from furuta_bench.measure import _slope, lockstep_times
from furuta_bench.report import check_budgets, machine, markdown_lines
from furuta_bench.summary import drops_from, summarise
from furuta_bringup.cli import build_parser
from furuta_bringup.graph import NodeReport


def report(name: str, message: str = 'ok', **values: object) -> NodeReport:
    return NodeReport(name, 0, message, {k: str(v) for k, v in values.items()})


def fake_result() -> SimpleNamespace:
    reports = {
        'simulator': report('simulator', 'finished', samples=10000, misses=25, overruns=40,
                            latency_p50_us=300, latency_p99_us=900, latency_p999_us=1500,
                            latency_max_us=4000, latency_count=9900, period_p1_us=700,
                            period_p50_us=1000, period_p99_us=1400, wake_p50_us=100,
                            wake_p99_us=600, wake_max_us=3000, dropped_commands=45,
                            realtime_sched='SCHED_FIFO 50'),
        'theta_filter': report('theta_filter', dropped=40),
        'controller': report('controller', 'balancing', dropped=41),
        'friction_compensator': report('friction_compensator', dropped_states=40,
                                       dropped_controls=42),
        'recorder': report('recorder', 'recording', **{'/state.gaps': 40, '/state.count': 9960,
                                                      '/diagnostics.count': 50}),
    }
    return SimpleNamespace(reports=reports, cpu_percent={'composed': 35.0, 'recorder': 10.0},
                           rss_mb={'composed': 190.0}, problems=[])


def test_floor_loop_counts_every_deadline() -> None:
    floor = floor_loop(0.2)
    assert floor['floor_wakeups'] == 200
    assert 0.0 <= floor['floor_p50_us'] <= floor['floor_p99_us'] <= floor['floor_max_us']
    assert 0.0 <= floor['floor_overrun_fraction'] < 1.0


def test_summary_of_one_configuration() -> None:
    floor = {'floor_p50_us': 50.0, 'floor_p99_us': 300.0, 'floor_p999_us': 900.0,
             'floor_max_us': 2000.0, 'floor_overrun_fraction': 0.002}
    row = summarise('composed', 'events', True, fake_result(), floor, 1.0)
    assert row['miss_fraction'] == 25 / 10000
    assert row['overrun_fraction'] == 40 / 10000
    assert row['latency_p99_ratio'] == 3.0
    assert row['drops'] == {'joint_states@theta_filter': 40, 'state@controller': 41,
                            'state@friction_compensator': 40,
                            'linear_control@friction_compensator': 42,
                            'command@simulator': 45, 'state@recorder': 40}
    assert row['drops_net']['command@simulator'] == 5     # minus the 40 skipped samples
    assert row['cpu_total_percent'] == 45.0
    assert math.isclose(row['cpu_us_per_sample'], 450.0)   # 45 % of a core at 1 kHz
    assert math.isclose(row['recorder_cpu_us_per_sample'], 100.0)
    assert row['realtime'] == {'sched': 'SCHED_FIFO 50'}
    for key in ('deploy', 'executor', 'latency_p50_us', 'latency_p99_us', 'latency_max_us',
                'miss_fraction', 'drops', 'cpu_total_percent', 'floor_p99_us'):
        assert key in row


def test_budgets_say_met_missed_or_not_measured() -> None:
    floor = {'floor_p99_us': 800.0, 'floor_overrun_fraction': 0.05}
    row = summarise('composed', 'events', True, fake_result(), floor, 1.0)
    lockstep = [{'deploy': 'composed', 'executor': 'events', 'record': True, 'speed': 2.5,
                 'cpu_us_per_sample': 400.0, 'cpu_total_percent': 100.0}]
    budgets = {(b['deploy'], b['key']): b for b in check_budgets([row], lockstep)}
    assert budgets['composed', 'latency_p99_us']['met'] is False
    assert '800' in budgets['composed', 'latency_p99_us']['note']
    assert budgets['composed', 'miss_fraction']['met'] is False
    assert budgets['composed', 'cpu_total_percent']['met'] is True
    assert budgets['processes', 'latency_p99_us']['met'] is None
    assert budgets['composed', 'cpu_ratio_to_chain']['met'] is None   # no chain was run
    row['cpu_ratio_to_chain'] = 1.4
    budgets = {(b['deploy'], b['key']): b for b in check_budgets([row], lockstep)}
    assert budgets['composed', 'cpu_ratio_to_chain']['met'] is True
    assert budgets['composed', 'speed']['met'] is False
    assert '400 us' in budgets['composed', 'speed']['note']


def test_realtime_budgets_are_the_preset_targets_and_lockstep_is_per_deployment() -> None:
    floor = {'floor_p99_us': 300.0, 'floor_overrun_fraction': 0.0}
    row = summarise('composed', 'events', True, fake_result(), floor, 1.0)
    row['chain'] = {'latency_p99_us': 400.0, 'miss_fraction': 0.001}
    lockstep = [{'deploy': deploy, 'executor': 'events', 'record': True, 'speed': 1.2,
                 'cpu_us_per_sample': 800.0, 'cpu_total_percent': 100.0}
                for deploy in ('composed', 'processes')]
    plain = {(b['deploy'], b['key']) for b in check_budgets([row], lockstep)}
    assert ('composed', 'latency_p99_to_chain') not in plain
    budgets = {(b['deploy'], b['key']): b
               for b in check_budgets([row], lockstep, realtime=True)
               if '--realtime' not in b['budget']}
    assert budgets['composed', 'miss_fraction']['limit'] == 0.001     # the README's budget
    budgets = {(b['deploy'], b['key']): b
               for b in check_budgets([row], lockstep, realtime=True)}
    p99 = budgets['composed', 'latency_p99_to_chain']
    assert math.isclose(p99['value'], 900.0 / 400.0) and p99['met'] is False
    row['chain']['latency_p99_us'] = 450.0
    budgets = {(b['deploy'], b['key']): b
               for b in check_budgets([row], lockstep, realtime=True)}
    assert budgets['composed', 'latency_p99_to_chain']['met'] is True
    realtime_misses = [b for b in check_budgets([row], lockstep, realtime=True)
                       if b['key'] == 'miss_fraction' and '--realtime' in b['budget']]
    composed = next(b for b in realtime_misses if b['deploy'] == 'composed')
    assert composed['limit'] == 0.01 and composed['met'] is True      # 25 misses in 10000
    assert '0.1 %' in composed['note']
    processes = next(b for b in realtime_misses if b['deploy'] == 'processes')
    assert processes['limit'] == 0.05 and processes['met'] is None    # not run
    assert budgets['composed', 'speed']['met'] is False
    assert budgets['processes', 'speed']['met'] is True               # >= 1x real time


def test_memory_slope_and_lockstep_log(tmp_path: Path) -> None:
    assert math.isclose(_slope([(0.0, 1.0), (10.0, 2.0), (20.0, 3.0)]), 0.1)
    assert _slope([(0.0, 5.0)]) == 0.0
    log = tmp_path / 'simulator.log'
    log.write_text('[INFO] [1700000000.250000000] [simulator]: sampling started (lockstep)\n'
                   '[INFO] [1700000004.250000000] [simulator]: finished after 10000 samples\n')
    assert lockstep_times(log) == (1700000000.25, 1700000004.25)
    assert lockstep_times(tmp_path / 'none.log') is None


def test_command_line(capsys: object) -> None:
    args = build_parser(bench=True).parse_args(['bench', '--json', '--deploy', 'composed',
                                                '--executor', 'both', '--duration', '5'])
    assert (args.deploy, args.executor, args.duration, args.floor) == (
        'composed', 'both', 5.0, 'concurrent')
    args = build_parser(bench=True).parse_args(['bench', '--driver', 'hw', '--duration', '1'])
    assert run(args) == 2      # too short to measure anything


def test_controller_state_after_the_end_and_the_driver_summary() -> None:
    result = fake_result()
    floor = {'floor_p99_us': 300.0}
    # stale only after the simulator finished: no problem was recorded, the run was fine
    result.reports['controller'] = report('controller', 'fault', fault_reason='state stale')
    row = summarise('composed', 'events', True, result, floor, 1.0)
    assert row['controller_state'] == 'ran to the end' and 'fault_reason' not in row
    result.problems = ['controller fault: pendulum fell']
    row = summarise('composed', 'events', True, result, floor, 1.0)
    assert row['controller_state'] == 'fault' and row['fault_reason'] == 'state stale'
    # on the driver: its report, lost samples as the overruns, batched samples kept
    result.reports['driver'] = report('driver', 'running', samples=5000, misses=50,
                                      lost_samples=10, batched_samples=30,
                                      latency_p99_us=1200, dropped_commands=12)
    row = summarise('composed', 'events', True, result, floor, 1.0, driver='hw')
    assert (row['driver'], row['samples'], row['misses'], row['overruns']) == (
        'hw', 5000, 50, 10)
    assert row['batched_samples'] == 30 and row['latency_p99_ratio'] == 4.0
    assert row['drops']['command@driver'] == 12


def test_drops_skip_values_that_are_not_counts() -> None:
    reports = {'controller': report('controller', dropped='many'),
               'theta_filter': report('theta_filter', dropped='nan'),
               'recorder': report('recorder', **{'/state.gaps': 'x', '/command.gaps': 3})}
    assert drops_from(reports) == {'command@recorder': 3}


def test_the_markdown_table_puts_the_graph_beside_its_floors_and_names_the_machine() -> None:
    floor = {'floor_p50_us': 50.0, 'floor_p99_us': 300.0, 'floor_p999_us': 900.0,
             'floor_max_us': 2000.0, 'floor_overrun_fraction': 0.002}
    row = summarise('composed', 'events', True, fake_result(), floor, 1.0)
    row['chain'] = {'latency_p50_us': 120.0, 'latency_p99_us': 700.0, 'miss_fraction': 0.01,
                    'cpu_us_per_sample': 300.0}
    row['cpu_ratio_to_chain'] = 1.5
    here = machine()
    doc = {'duration_s': 10.0, 'compensator': 'lugre', 'record': True, 'realtime': False,
           'configurations': [row], 'machine': here, 'machine_end': here,
           'date': '2026-12-16 10:00 UTC', 'command': 'furuta bench --markdown',
           'lockstep': [{'deploy': 'composed', 'executor': 'events', 'speed': 2.5,
                         'cpu_us_per_sample': 400.0}]}
    lines = markdown_lines(doc)
    assert str(here['cpus']) in lines[0] and here['kernel'] in lines[0]
    assert '`furuta bench --markdown`' in lines[0]
    graph = next(line for line in lines if line.startswith('| composed, events'))
    cells = [c.strip() for c in graph.strip('|').split('|')]
    assert cells == ['composed, events', '300 / 900', '0.2 %', '450', '120 / 700', '1.0 %',
                     '300', '1.50', '300']
    assert '| composed, events | 2.50 | 400 |' in lines
    assert all(line.count('|') in (0, 4, 10) for line in lines)
