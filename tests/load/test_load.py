"""Opt-in load test (``make load-test``): the whole graph at 1 kHz in realtime for 10 minutes.

Not part of the default run (marker ``load``). Asserts that no process grows in memory
and prints the drops and misses it saw.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest

from furuta_bringup.graph import GraphRun, RunOptions, process_rss_mb

pytestmark = pytest.mark.load

DURATION = float(os.environ.get('FURUTA_LOAD_SECONDS', '600'))


def test_ten_minutes_realtime_with_recorder(tmp_path: Path) -> None:
    opts = RunOptions(compensator='lugre', mode='realtime', duration=DURATION,
                      bag=str(tmp_path / 'bag'), timeout=DURATION + 120.0,
                      sets={'controller': {'stale_after': 0.05}})
    run = GraphRun(opts)
    trace: dict[str, list[tuple[float, float]]] = {}
    stop = threading.Event()

    def sample() -> None:
        t0 = time.monotonic()
        while not stop.wait(10.0):
            for name, proc in list(run.procs.items()):
                if proc.poll() is None:
                    trace.setdefault(name, []).append((time.monotonic() - t0,
                                                       process_rss_mb(proc.pid)))

    thread = threading.Thread(target=sample, daemon=True)
    thread.start()
    try:
        with run:
            result = run.run()
    finally:
        stop.set()
        thread.join(timeout=15)
    sim = result.reports['simulator'].values
    print(f"\nsamples={sim['samples']} misses={sim['misses']} overruns={sim['overruns']} "
          f"dropped_commands={sim['dropped_commands']} latency_p99_us={sim['latency_p99_us']}")
    for name, points in trace.items():
        later = [mb for t, mb in points if t > 60.0] or [mb for _t, mb in points]
        print(f'{name:<22} rss first={points[0][1]:.1f} MiB min={min(later):.1f} '
              f'max={max(later):.1f} MiB over {points[-1][0]:.0f} s')
        # after the first minute (imports, buffers warm) a process may not keep growing
        assert max(later) - min(later) < 25.0, f'{name} grew from {min(later)} to {max(later)}'
    assert not result.dead, result.problems
