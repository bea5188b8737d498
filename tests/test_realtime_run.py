"""``furuta run --realtime``: the preset reaches every node of the run, --set still wins."""

from __future__ import annotations

from furuta_bringup.graph import RunOptions, run_overrides
from furuta_core.realtime import preset


def test_the_preset_is_set_on_every_node_of_the_run_and_set_overrides_it() -> None:
    opts = RunOptions(deploy='processes', bag='/tmp/never-written', realtime=True,
                      sets={'controller': {'realtime.sched_priority': 10}})
    nodes = run_overrides(opts)
    for node in ('simulator', 'theta_filter', 'friction_compensator', 'recorder'):
        assert nodes[node]['realtime.sched_priority'] == preset(node, 'processes').sched_priority
        assert nodes[node]['realtime.lock_memory'] is True
    assert nodes['controller']['realtime.sched_priority'] == 10
    hw = run_overrides(RunOptions(driver='hw', port='/dev/null', realtime=True))
    assert hw['driver']['realtime.sched_priority'] == preset('driver', 'processes').sched_priority
    assert 'simulator' not in hw and 'recorder' not in hw


def test_without_the_flag_nothing_realtime_is_set() -> None:
    nodes = run_overrides(RunOptions(bag='/tmp/never-written'))
    assert not any(k.startswith('realtime.') for values in nodes.values() for k in values)


def test_the_recorder_reads_on_a_thread_of_its_own_only_beside_a_realtime_loop() -> None:
    def reader_thread(**kw: object) -> object:
        return run_overrides(RunOptions(bag='/tmp/never-written', **kw))['recorder'][
            'reader_thread']
    assert reader_thread(deploy='composed', mode='realtime') is True
    assert reader_thread(deploy='composed', mode='lockstep') is False   # on the executor
    assert reader_thread(deploy='processes', mode='realtime') is False  # its own process


def test_a_realtime_run_records_by_tap_with_every_loop_node_tapped() -> None:
    from pathlib import Path

    from furuta_bringup.graph import GraphRun

    for driver, source in (('sim', 'simulator'), ('hw', 'driver')):
        with GraphRun(RunOptions(bag='/tmp/never-written', mode='realtime', deploy='composed',
                                 driver=driver, port='/dev/null')) as run:
            tap = run.opts.tap_path
            nodes = run_overrides(run.opts)
            # in the run's private directory, which goes with the run
            assert Path(tap).parent == Path(run._tmp.name) and len(tap) < 108
        assert not Path(tap).parent.exists()
        assert nodes['recorder']['tap_path'] == tap
        assert nodes['recorder']['reader_thread'] is False      # a process of its own
        for node in (source, 'theta_filter', 'controller', 'friction_compensator'):
            assert nodes[node]['record_tap'] == tap, node
    # lockstep, or asked to, it subscribes: nobody taps
    for kw in ({'mode': 'lockstep'}, {'mode': 'realtime', 'record_via': 'dds'},
               {'mode': 'realtime', 'reliable_recording': True},     # every sample, reliably
               {'mode': 'realtime', 'bag': None}):
        with GraphRun(RunOptions(**{'bag': '/tmp/never-written', **kw})) as run:
            nodes = run_overrides(run.opts)
        assert run.opts.tap_path == ''
        assert not any(values.get('record_tap') for values in nodes.values())
