"""furuta run trusts only its own nodes' /diagnostics: a spoofer neither crashes nor ends it."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from furuta_bringup.graph import GraphRun, RunOptions

pytestmark = pytest.mark.graph


def test_spoofed_statuses_are_refused_and_the_run_completes() -> None:
    duration = 4.0
    spoofer = subprocess.Popen([sys.executable, str(Path(__file__).with_name(
        'spoof_diagnostics.py'))], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        opts = RunOptions(compensator='none', duration=duration, timeout=180.0,
                          sets={'simulator': {'lockstep_timeout': 10.0}})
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
    assert 'failure' not in result.reports.get('recorder', sim).values
    print('rejected statuses:', result.rejected_statuses)
    assert result.rejected_statuses.get('bad or missing MAC', 0) > 0
    # genuine statuses copied by the spoofer: refused as replays (or, altered, by the MAC)
    assert result.rejected_statuses.get('replayed or bad sequence number', 0) > 0
