"""The timing instrumentation itself: a controller that is 2 ms late must show as misses.

Realtime, composed (one process: the delayed callback also holds up the simulator's tick,
the case where a miss is easy to overlook), once with a controller 2 ms late in every
callback (the test-only graph of ``delayed_graph.py``) and once without; the same on the
driver and a board emulator. Only what the delay itself
guarantees is asserted (the delayed run's misses and latency); the undelayed run is a
figure of the machine and is printed, never compared.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from furuta_bench.measure import DRIVER_SETS, BoardEmulator
from furuta_bringup.graph import GraphRun, RunOptions

pytestmark = pytest.mark.graph

DELAY = 0.002       # s, twice the sampling period
HERE = Path(__file__).resolve().parent
#: the composed process runs the test-only graph with the delayed controller
DELAYED = {'composed': 'delayed_graph'}
#: delayed_graph.DELAY_ENV: the delay of its controller (s)
DELAY_ENV = 'FURUTA_TEST_CONTROLLER_DELAY'


@pytest.fixture(autouse=True)
def environment(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """The run's processes find delayed_graph (GraphRun passes this environment on), and
    whatever set_delay sets is undone after the test."""
    monkeypatch.setenv('PYTHONPATH', os.pathsep.join(
        [str(HERE), *filter(None, [os.environ.get('PYTHONPATH')])]))
    monkeypatch.setenv(DELAY_ENV, '0')
    yield


def set_delay(delay: float) -> None:
    """The delay of the next run's controller (s), through its environment."""
    os.environ[DELAY_ENV] = repr(delay)


def realtime_run(delay: float) -> dict[str, dict[str, float]]:
    """3 s of realtime sampling; the last diagnostics of the simulator and the controller."""
    set_delay(delay)
    opts = RunOptions(compensator='none', mode='realtime', deploy='composed', duration=3.0,
                      watch_loop=False, timeout=60.0, modules=DELAYED,
                      sets={'controller': {'stale_after': 0.1}})
    with GraphRun(opts) as run:
        result = run.run()
    assert not result.dead, result.problems
    return {node: {k: float(v) for k, v in result.reports[node].values.items()
                   if _is_number(v)} for node in ('simulator', 'controller')}


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def test_an_injected_controller_delay_is_counted_as_misses() -> None:
    slow = realtime_run(DELAY)
    fast = realtime_run(0.0)
    sim_slow, sim_fast = slow['simulator'], fast['simulator']
    print(f"\nwith {DELAY * 1e3:g} ms delay: samples={sim_slow['samples']:.0f} "
          f"misses={sim_slow['misses']:.0f} overruns={sim_slow['overruns']:.0f} "
          f"latency p50={sim_slow['latency_p50_us']:.0f} us; without: "
          f"samples={sim_fast['samples']:.0f} misses={sim_fast['misses']:.0f} "
          f"overruns={sim_fast['overruns']:.0f} latency p50={sim_fast['latency_p50_us']:.0f} us")
    for sim in (sim_slow, sim_fast):
        assert sim['samples'] >= 2900          # the plant ran the whole 3 s either way
        assert sim['latency_count'] > 0
    # every sample the slow loop published came back after its deadline: at most one in
    # three samples can be published when each round takes > 2 periods, all of them late
    published = sim_slow['samples'] - sim_slow['overruns']
    assert sim_slow['misses'] >= 0.9 * published
    assert sim_slow['misses'] / sim_slow['samples'] > 0.2
    # the tick slept through periods (how many is a figure of the machine: 0.34 of the
    # samples at load 3.7, above 0.4 when quiet; printed above)
    assert sim_slow['overruns'] > 0
    # a command cannot come back sooner than the controller slept
    assert sim_slow['latency_p50_us'] >= DELAY * 1e6
    # the controller counts its own overlong callbacks
    assert slow['controller']['overruns'] >= 0.9 * slow['controller']['received']
    # How the undelayed run compares is a figure of the machine (a loaded one misses most
    # deadlines without any delay): printed above, measured by `furuta bench`, not asserted.


def driver_run(tmp_path: Path, delay: float) -> dict[str, float]:
    """3 s of the composed graph on the driver and a board emulator; the driver's report."""
    emulator = BoardEmulator(tmp_path / f'board-{delay:g}', ())
    try:
        set_delay(delay)
        opts = RunOptions(compensator='none', mode='realtime', deploy='composed', duration=3.0,
                          watch_loop=False, timeout=60.0, driver='hw', port=str(emulator.link),
                          modules=DELAYED, sets={'controller': {'stale_after': 0.1},
                                                 'driver': dict(DRIVER_SETS)})
        with GraphRun(opts) as run:
            result = run.run()
            processes = set(run.procs)
    finally:
        emulator.stop()
    assert not result.dead, result.problems
    # composed on the rig: the driver's serial thread in a process of its own, off the GIL
    # of the loop's executor thread
    assert processes == {'driver', 'composed'}
    return {k: float(v) for k, v in result.reports['driver'].values.items() if _is_number(v)}


def test_the_driver_counts_an_injected_controller_delay_as_misses(tmp_path: Path) -> None:
    slow, fast = driver_run(tmp_path, DELAY), driver_run(tmp_path, 0.0)
    print(f"\ndriver with {DELAY * 1e3:g} ms delay: samples={slow['samples']:.0f} "
          f"misses={slow['misses']:.0f} latency p50={slow['latency_p50_us']:.0f} us; "
          f"without: samples={fast['samples']:.0f} misses={fast['misses']:.0f} "
          f"latency p50={fast['latency_p50_us']:.0f} us")
    for drv in (slow, fast):
        assert drv['samples'] >= 2000 and drv['latency_count'] > 0
    # a 2 ms controller answers at most every other 1 ms sample, each one late: every
    # answered sample is a miss (counted once, at its answer or when the next sample came),
    # but the first, which comes before the driver holds a command. Not a share of all
    # samples: those before the first command are no misses, and a loaded machine has more
    # of them (0.78 of 4901 at load 3.9, where 0.8 was asserted)
    assert slow['misses'] >= slow['latency_count'] - 1, slow
    # a command cannot come back sooner than the controller slept
    assert slow['latency_p50_us'] >= DELAY * 1e6
    # the undelayed run's misses and latency are figures of the machine (printed above;
    # `furuta bench --driver hw` measures them against a floor), not asserted here
