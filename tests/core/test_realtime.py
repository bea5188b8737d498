"""furuta_core.realtime: parameters parsed strictly, refusals are warnings, never errors."""

from __future__ import annotations

import os

import pytest

from furuta_core.errors import ParameterError
from furuta_core.params import resolve
from furuta_core.realtime import (
    RealtimeReport,
    RealtimeSettings,
    apply_realtime,
    as_params,
    parse_cpu_list,
    preset,
)


def test_cpu_lists() -> None:
    assert parse_cpu_list('') == frozenset()
    assert parse_cpu_list('1') == {1}
    assert parse_cpu_list('0,2-3') == {0, 2, 3}
    for bad in ('a', '3-1', '-1', '1-x'):
        with pytest.raises(ParameterError, match='cpu_affinity'):
            parse_cpu_list(bad)


def test_paper_defaults_are_all_off() -> None:
    settings = RealtimeSettings.from_params(resolve('simulator'))
    assert settings == RealtimeSettings()
    assert not settings.enabled
    report = apply_realtime(settings)
    assert report.applied == {} and report.warnings == []


def test_settings_from_parameters() -> None:
    values = resolve('simulator', {'realtime.sched_priority': 50,
                                   'realtime.cpu_affinity': '0-1',
                                   'realtime.timer_slack_ns': 1,
                                   'realtime.lock_memory': True})
    s = RealtimeSettings.from_params(values)
    assert (s.sched_priority, s.cpu_affinity, s.timer_slack_ns, s.lock_memory) == (
        50, frozenset({0, 1}), 1, True)
    assert s.enabled
    with pytest.raises(ParameterError):
        resolve('simulator', {'realtime.sched_priority': 100})


@pytest.mark.skipif(not hasattr(os, 'sched_setaffinity'), reason='Linux only')
def test_a_refused_setting_is_a_warning_and_changes_nothing() -> None:
    before = os.sched_getaffinity(0)
    report = apply_realtime(RealtimeSettings(cpu_affinity=frozenset({4095})))
    assert 'cpu_affinity' not in report.applied
    assert report.warnings and 'CPU affinity 4095 not applied' in report.warnings[0]
    assert os.sched_getaffinity(0) == before
    assert report.diagnostics() == {'realtime_warnings': report.warnings[0]}
    assert apply_realtime(RealtimeSettings()).diagnostics() == {}


def test_the_preset_orders_priorities_along_the_loop_and_the_recorder_below() -> None:
    chain = ['simulator', 'theta_filter', 'controller', 'friction_compensator']
    priorities = [preset(n, 'processes', 2).sched_priority for n in chain]
    assert priorities == sorted(priorities, reverse=True) and len(set(priorities)) == 4
    assert preset('driver', 'processes', 2).sched_priority == priorities[0]
    assert preset('recorder', 'processes', 2).sched_priority < min(priorities)
    for node in (*chain, 'recorder'):
        s = preset(node, 'processes', 2)
        assert s.lock_memory and s.timer_slack_ns > 0 and 1 <= s.sched_priority <= 99
        # what the preset sets is what the node's realtime.* parameters read back
        assert RealtimeSettings.from_params(resolve('controller', as_params(s))) == s


def test_the_preset_keeps_the_recorder_off_the_loops_cpu() -> None:
    loop = preset('controller', 'processes', 2).cpu_affinity
    recorder = preset('recorder', 'processes', 2).cpu_affinity
    assert loop and recorder and not loop & recorder
    assert preset('controller', 'processes', 1).cpu_affinity == frozenset()
    assert preset('simulator', 'composed', 2).cpu_affinity == frozenset()   # one process
    with pytest.raises(ValueError, match='no realtime preset'):
        preset('viewer', 'processes', 2)


def test_the_applied_settings_read_as_one_line() -> None:
    report = RealtimeReport(applied={'priority': '90', 'mlockall': 'True'})
    assert report.applied_text() == 'priority=90, mlockall=True'
    assert RealtimeReport().applied_text() == ''


def _slack(tid: int) -> int:
    with open(f'/proc/{tid}/timerslack_ns') as f:
        return int(f.read())


@pytest.mark.skipif(not os.path.exists(f'/proc/{os.getpid()}/timerslack_ns'),
                    reason='Linux >= 4.6 only')
def test_timer_slack_reaches_every_thread_or_only_the_ones_named() -> None:
    import threading

    release = threading.Event()
    tids: list[int] = []

    def idle() -> None:
        tids.append(threading.get_native_id())
        release.wait(10.0)
    me = threading.get_native_id()
    before = _slack(me)
    thread = threading.Thread(target=idle)
    thread.start()
    try:
        while not tids:
            threading.Event().wait(0.001)
        other = tids[0]
        # only the one named: the caller keeps its slack
        named = apply_realtime(RealtimeSettings(timer_slack_ns=before + 7000), [other])
        assert named.applied == {'timer_slack_ns': str(before + 7000)}, named.warnings
        assert (_slack(other), _slack(me)) == (before + 7000, before)
        # every thread of the process
        every = apply_realtime(RealtimeSettings(timer_slack_ns=before + 9000))
        assert every.applied == {'timer_slack_ns': str(before + 9000)}, every.warnings
        assert (_slack(other), _slack(me)) == (before + 9000, before + 9000)
    finally:
        release.set()
        thread.join(5.0)
        apply_realtime(RealtimeSettings(timer_slack_ns=before), [me])
