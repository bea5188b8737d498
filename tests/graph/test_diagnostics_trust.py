"""furuta run trusts only its own nodes' /diagnostics: a spoofer neither crashes nor ends it."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from furuta_bringup.analyze import analyze_run
from furuta_bringup.bagio import load_run
from furuta_bringup.graph import GraphRun, RunOptions

pytestmark = pytest.mark.graph


def test_spoofed_statuses_are_refused_and_the_run_completes(tmp_path: Path) -> None:
    duration = 4.0
    bag = tmp_path / 'bag'
    spoofer = subprocess.Popen([sys.executable, str(Path(__file__).with_name(
        'spoof_diagnostics.py'))], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        opts = RunOptions(compensator='none', duration=duration, timeout=180.0,
                          sets={'simulator': {'lockstep_timeout': 10.0}}, bag=str(bag))
        with GraphRun(opts) as run:
            result = run.run()
        assert spoofer.poll() is None, 'the spoofer died: the test proves nothing'
    finally:
        spoofer.send_signal(signal.SIGINT)
        try:
            spoofer.wait(timeout=10)
        except subprocess.TimeoutExpired:
            spoofer.kill()
            spoofer.wait()
    assert result.ok, result.problems
    sim = result.reports['simulator']
    # the full duration, not a spoofed 'finished' after a second
    assert int(sim.values['samples']) == int(duration * 1000)
    assert result.reports['controller'].message != 'fault'
    assert not result.reports['recorder'].values.get('failure')   # not the spoofed one
    print('rejected statuses:', result.rejected_statuses)
    assert result.rejected_statuses.get('bad or missing MAC', 0) > 0
    # genuine statuses copied by the spoofer: refused as replays (or, altered, by the MAC)
    assert result.rejected_statuses.get('replayed or bad sequence number', 0) > 0

    # the bag holds the spoofed statuses as they came; the recorder checked each against
    # the run's token (which the bag does not hold), and analyze believes only those
    row = analyze_run(load_run(bag))
    refused = row['refused_statuses']
    print('refused in the bag:', refused)
    assert refused is not None and refused['count'] > 0
    assert {'/simulator', '/controller', '/recorder'} <= set(refused['names'])
    assert refused['reasons_at_recording'].get('bad or missing MAC', 0) > 0
    assert 'spoofed' not in row['fault_reasons']
    assert row['diagnostics']['/simulator']['samples'] == int(duration * 1000)
    assert row['diagnostics']['/controller']['message'] != 'fault'
    assert any('failed the run token check' in note for note in row['unknowns'])
