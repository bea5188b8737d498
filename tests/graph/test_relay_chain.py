"""The bare relay chain, furuta bench's floor: it runs the loop's topology and times it.

Counts and relations only (the figures themselves are the machine's, reported by bench).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader

from furuta_bench.relay_chain import run_chain
from furuta_bench.summary import CHAIN_KEYS
from furuta_bringup.graph import GraphRun, RunOptions, node_environment

pytestmark = pytest.mark.graph


@pytest.mark.parametrize(('deploy', 'record', 'tapped', 'processes'),
                         [('composed', True, False, 1), ('processes', True, False, 5),
                          ('composed', False, False, 1), ('composed', True, True, 2)])
def test_the_chain_samples_for_its_duration_and_times_every_answered_sample(
        deploy: str, record: bool, tapped: bool, processes: int) -> None:
    chain = run_chain(deploy, 'events', 2.0, timeout=90.0, record=record, tapped=tapped)
    print(f'\nbare chain {deploy}, record={record}, tapped={tapped}: {chain}')
    assert 'problem' not in chain, chain
    for key in CHAIN_KEYS:
        assert key in chain
    # every 1 ms grid point of the 2 s is either published or counted as slept through
    assert chain['samples'] == 2000
    assert chain['published'] + chain['overruns'] == chain['samples']
    # the commands came back through all four hops (a loaded machine may answer few)
    assert 0 < chain['latency_count'] <= chain['published']
    assert 0.0 <= chain['miss_fraction'] <= 1.0
    assert chain['misses'] >= chain['published'] - chain['latency_count']
    assert chain['cpu_us_per_sample'] > 0.0
    # grouped as furuta run groups the graph: realtime, composed, the recorder is on a
    # thread of the loop's process, or by tap in one of its own; no recorder, no sink (the
    # source would wait forever)
    assert chain['processes'] == processes


def test_the_chain_run_by_hand_exits_once_it_has_reported() -> None:
    # furuta bench's runner passes --linger (it reads the processes' CPU after the report);
    # by hand, the source's process ends with its figures, as `furuta run` does
    done = subprocess.run(
        [sys.executable, '-m', 'furuta_bench.relay_chain', '--part',
         'source,filter,controller,compensator', '--no-sink', '--duration', '0.5'],
        capture_output=True, text=True, timeout=60, env=node_environment(os.environ))
    assert done.returncode == 0, done.stderr
    figures = json.loads(next(line for line in done.stdout.splitlines()
                              if line.startswith('{')))
    assert figures['samples'] == 500
    assert 'Traceback' not in done.stderr


def test_a_realtime_composed_run_by_dds_records_on_a_thread_of_the_loops_process(
        tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    opts = RunOptions(mode='realtime', deploy='composed', duration=3.0, bag=str(bag),
                      watch_loop=False, timeout=90.0, sets={'controller': {'stale_after': 1.0}},
                      record_via='dds')
    with GraphRun(opts) as run:
        result = run.run()
        processes = set(run.procs)
    assert not result.dead, result.problems
    assert processes == {'composed'}
    # the reader thread did the recording: it has used CPU time of its own (on the
    # executor's thread, its clock would not have moved), and its cost is measured apart
    recorder = result.reports['recorder'].values
    assert float(recorder['reader_thread_cpu_s']) > 0.0
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts.get('/joint_states', 0) > 0 and counts.get('/command', 0) > 0


@pytest.mark.parametrize('deploy', ['composed', 'processes'])
def test_a_realtime_run_records_every_loop_message_from_the_taps(
        tmp_path: Path, deploy: str) -> None:
    bag = tmp_path / 'bag'
    opts = RunOptions(mode='realtime', deploy=deploy, duration=3.0, bag=str(bag),
                      watch_loop=False, timeout=90.0, sets={'controller': {'stale_after': 1.0}})
    with GraphRun(opts) as run:
        result = run.run()
        processes = set(run.procs)
    assert not result.dead, result.problems
    # the recorder in a process of its own, composed too; nothing subscribes for it
    assert 'recorder' in processes and (deploy == 'processes' or 'composed' in processes)
    recorder = result.reports['recorder'].values
    assert 'reader_thread_cpu_s' not in recorder
    sim = result.reports['simulator'].values
    # the samples the simulator published: its timer's skipped periods publish nothing
    published = int(sim['samples']) - int(sim['overruns'])
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        stamps = [reader.deserialize(raw, c.msgtype).header.stamp
                  for c, _t, raw in reader.messages(
                      [c for c in reader.connections if c.topic == '/joint_states'])]
    # every sample the simulator published is in the bag, on both its topics (the
    # recorder stopped last: the taps' last 10 ms reached it), and no tap dropped one
    assert counts['/joint_states'] == counts['/ground_truth'] == published > 500
    for topic in ('/state', '/linear_control', '/friction_estimate', '/command'):
        assert 0.9 * published <= counts[topic] <= published, (topic, counts, published)
    ns = [s.sec * 1_000_000_000 + s.nanosec for s in stamps]
    assert ns == sorted(ns) and len(set(ns)) == len(ns)
    for node in ('simulator', 'theta_filter', 'controller', 'friction_compensator'):
        assert result.reports[node].values['tap_dropped'] == '0', node
    assert recorder['tap_malformed'] == '0'


@pytest.mark.parametrize(('deploy', 'record', 'driver', 'groups'), [
    ('composed', True, 'sim', [['sink', 'source', 'filter', 'controller', 'compensator']]),
    ('composed', True, 'hw', [['source'], ['sink', 'filter', 'controller', 'compensator']]),
    ('composed', False, 'hw', [['source'], ['filter', 'controller', 'compensator']]),
    ('processes', True, 'sim', [['sink'], ['source'], ['filter'], ['controller'],
                                ['compensator']]),
    ('processes', False, 'sim', [['source'], ['filter'], ['controller'], ['compensator']]),
])
def test_the_chain_is_grouped_into_processes_as_the_graph_is(
        deploy: str, record: bool, driver: str, groups: list[list[str]]) -> None:
    from furuta_bench.relay_chain import chain_processes, parse_parts

    assert chain_processes(deploy, record, driver) == groups
    assert parse_parts('source,sink') == ['sink', 'source']     # subscribers built first
    with pytest.raises(ValueError, match='comma-separated list of sink'):
        parse_parts('filter,recorder')


@pytest.mark.parametrize(('deploy', 'driver', 'groups'), [
    ('composed', 'sim', [['sink'], ['source', 'filter', 'controller', 'compensator']]),
    ('composed', 'hw', [['sink'], ['source'], ['filter', 'controller', 'compensator']]),
    ('processes', 'sim', [['sink'], ['source'], ['filter'], ['controller'], ['compensator']]),
])
def test_by_tap_the_chains_sink_has_a_process_of_its_own(
        deploy: str, driver: str, groups: list[list[str]]) -> None:
    from furuta_bench.relay_chain import chain_processes

    # as the recorder taking the loop nodes' taps has
    assert chain_processes(deploy, True, driver, tapped=True) == groups
    assert chain_processes(deploy, False, driver, tapped=True) == [g for g in groups
                                                                   if g != ['sink']]


@pytest.mark.parametrize('chosen', [None, 'DEFAULT'])
def test_the_chain_uses_the_transport_of_the_graphs_node_processes(
        chosen: str | None, monkeypatch: pytest.MonkeyPatch) -> None:
    """The floor talks over what GraphRun's processes talk over (UDP unless the
    environment chooses), or the graph is compared with another transport."""
    import furuta_bench.relay_chain as chain
    from furuta_bringup.graph import DEFAULT_TRANSPORTS, TRANSPORTS_ENV

    if chosen is None:
        monkeypatch.delenv(TRANSPORTS_ENV, raising=False)
    else:
        monkeypatch.setenv(TRANSPORTS_ENV, chosen)
    seen: list[str | None] = []

    class Started(Exception):
        pass

    def popen(*_args: object, env: dict[str, str] | None = None, **_kw: object) -> None:
        seen.append((env or {}).get(TRANSPORTS_ENV))
        raise Started

    monkeypatch.setattr(chain.subprocess, 'Popen', popen)
    with pytest.raises(Started):
        run_chain('processes', 'events', 1.0)
    assert seen == [chosen or DEFAULT_TRANSPORTS]
