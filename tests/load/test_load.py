"""Opt-in load test (``make load-test``): the whole graph at 1 kHz in realtime for 10 minutes.

Not part of the default run (marker ``load``; ``FURUTA_LOAD_SECONDS`` shortens it). The
graph runs one process per node with the recorder. It asserts that no process keeps
growing in memory after the first minute and that the bag is readable and holds the run,
and prints what it saw: RSS per process over time, misses, overruns, the latency
histogram, drops per topic and node, and the recorder's gaps.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest

from furuta_bench.measure import RssSampler
from furuta_bench.summary import drops_from
from furuta_bringup.bagio import load_run
from furuta_bringup.graph import GraphRun, RunOptions

pytestmark = pytest.mark.load

DURATION = float(os.environ.get('FURUTA_LOAD_SECONDS', '600'))
#: RSS sampling period (s)
EVERY = 5.0
#: after the warm-up a process may drift at most this much (MiB/min): 0.5 MiB/min is
#: 5 MiB over the 10 minutes, 300 MiB over a 10-hour run
MAX_SLOPE = 0.5


def test_ten_minutes_realtime_with_recorder(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    opts = RunOptions(compensator='lugre', mode='realtime', duration=DURATION, bag=str(bag),
                      timeout=DURATION + 120.0, watch_loop=False,
                      sets={'controller': {'stale_after': 0.1}})
    run = GraphRun(opts)
    sampler = RssSampler(lambda: run.procs, EVERY)
    with run:
        sampler.start()
        try:
            result = run.run()
        finally:
            sampler.stop()
    assert not result.dead, result.problems
    sim = result.reports['simulator'].values
    samples = int(sim['samples'])
    print(f"\n{DURATION:g} s realtime: samples={samples} misses={sim['misses']} "
          f"overruns={sim['overruns']} dropped_commands={sim['dropped_commands']} "
          f"latency p50/p99/p99.9/max={sim['latency_p50_us']}/{sim['latency_p99_us']}/"
          f"{sim['latency_p999_us']}/{sim['latency_max_us']} us")
    print(f'drops (stamp gaps, skipped samples included): {drops_from(result.reports)}')
    controller = result.reports['controller']
    print(f"controller: {controller.message} {controller.values.get('fault_reason', '')}")
    print(f'problems: {result.problems}')
    summary = sampler.summary()
    for name, m in summary.items():
        print(f"RSS {name:<22} first {m['first_mb']:.1f} min {m['min_mb']:.1f} max "
              f"{m['max_mb']:.1f} last {m['last_mb']:.1f} MiB, slope "
              f"{m['slope_mb_per_min']:+.3f} MiB/min ({m['samples']} samples)")
    data = load_run(bag)
    recorded = data.samples
    print(f'bag: {recorded} aligned samples of {samples} '
          f'({100.0 * (1.0 - recorded / max(samples, 1)):.2f} % missing); gaps per topic '
          f'{ {t: g.dropped for t, g in data.drops.items()} }')
    assert recorded > 0.5 * samples, 'the bag lost most of the run'
    for name, m in summary.items():
        if DURATION >= 120.0:      # a slope over less than ~2 minutes says little
            assert math.isfinite(m['slope_mb_per_min'])
            assert m['slope_mb_per_min'] < MAX_SLOPE, f'{name} grows: {m}'
        assert m['max_mb'] - m['min_mb'] < 25.0, f'{name} grew: {m}'
