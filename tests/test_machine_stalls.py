"""benchmarks/machine_stalls.py: which late wake-ups make a stall of the whole machine."""

from __future__ import annotations

import importlib.util
import json
import os
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / 'benchmarks' / 'machine_stalls.py'
spec = importlib.util.spec_from_file_location('machine_stalls', SCRIPT)
assert spec is not None and spec.loader is not None
machine_stalls = importlib.util.module_from_spec(spec)
sys.modules['machine_stalls'] = machine_stalls
spec.loader.exec_module(machine_stalls)


def test_a_stall_is_the_whole_machine_only_when_every_cpu_was_late_together() -> None:
    late = {0: [(100.000, 12.0, 0), (105.000, 7.0, 0), (110.000, 30.0, 3)],
            1: [(100.004, 20.9, 0), (107.000, 9.0, 0), (110.009, 28.0, 0)]}
    stalls = machine_stalls.whole_machine(late, 0.010)
    assert [s['wall_time'] for s in stalls] == [100.004, 110.009]
    assert stalls[0]['stall_ms'] == [12.0, 20.9]
    # 9 ms apart is not together at 5 ms
    assert [s['wall_time'] for s in machine_stalls.whole_machine(late, 0.005)] == [100.004]


def test_no_whole_machine_stall_while_one_cpu_was_never_late() -> None:
    assert machine_stalls.whole_machine({0: [(1.0, 50.0, 0)], 1: []}, 0.010) == []


def test_a_short_run_on_this_machine_reports_every_cpu_it_may_use(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert machine_stalls.main(['--duration', '0.3', '--json']) == 0
    report = json.loads(capsys.readouterr().out)
    assert [c['cpu'] for c in report['cpus']] == sorted(os.sched_getaffinity(0))
    # 1 ms sleeps for 0.3 s: a sleeper that never slept, or never woke, fails
    assert all(10 <= c['wakes'] <= 300 for c in report['cpus'])
