"""Whole-graph tests: real node processes (or one composed process), no launch.

Lockstep runs must reproduce the ROS-free closed loop sample for sample: the graph and
the reference are the same system. Every process a test starts is stopped by GraphRun,
also when the test fails.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from furuta_bringup.graph import GraphRun, RunOptions
from furuta_core.closed_loop import ClosedLoop, resolve_all
from furuta_core.rig import EPOCH_NS

pytestmark = pytest.mark.graph

METHODS = ['none', 'coulomb', 'stiction', 'lugre', 'lugre_feedback']
# a generous lockstep timeout: on a loaded machine a process can stall for half a second,
# and a lockstep miss would (correctly) make the run differ from the reference
START = {'simulator': {'initial_state': [0.0, 0.0, 0.02, 0.0], 'lockstep_timeout': 10.0}}


def graph_run(method: str, deploy: str, duration: float, mode: str = 'lockstep',
              sets: dict | None = None):
    opts = RunOptions(compensator=method, mode=mode, deploy=deploy, duration=duration,
                      sets={**START, **(sets or {})}, timeout=120.0)
    with GraphRun(opts) as run:
        return run.run()


@pytest.mark.parametrize('deploy', ['processes', 'composed'])
@pytest.mark.parametrize('method', METHODS)
def test_lockstep_graph_equals_reference(method: str, deploy: str) -> None:
    duration = 10.0
    result = graph_run(method, deploy, duration)
    assert result.ok, result.problems
    sim = result.reports['simulator'].values
    assert int(sim['samples']) == int(duration * 1000)
    assert int(sim['misses']) == 0
    # the supervisor balanced and stayed balancing to the end
    states = [s for _, s in sorted(result.supervisor_states)]
    assert 'balancing' in states
    assert states[-1] == 'balancing'
    assert 'fault' not in states

    reference = ClosedLoop(resolve_all({**START, 'friction_compensator': {'method': method}}))
    traj = reference.run(duration)
    graph_x = {(stamp - EPOCH_NS) // 1_000_000: v for stamp, v in result.samples['state']}
    graph_u = {(stamp - EPOCH_NS) // 1_000_000: v for stamp, v in result.samples['command']}
    missing = sorted(set(range(len(traj.t))) - set(graph_x))
    print(f'monitor missed {len(missing)} state samples: {missing[:5]}...{missing[-5:]}')
    # the monitor subscribes best effort and may miss samples under load (the loop may not:
    # misses == 0 above); every sample it did see must equal the reference
    assert len(graph_x) >= 0.1 * len(traj.t)
    ks = np.array(sorted(k for k in graph_x if k < len(traj.t)))
    got = np.array([[graph_x[k][0], graph_x[k][2], graph_x[k][1], graph_x[k][3]] for k in ks])
    np.testing.assert_allclose(got, traj.x[ks], rtol=0, atol=1e-12)
    ku = np.array(sorted(k for k in graph_u if k < len(traj.t)))
    np.testing.assert_allclose([graph_u[k][0] for k in ku], traj.u[ku], rtol=0, atol=1e-12)
    assert np.std(traj.x[len(traj.t) // 2:, 0]) > 0.0  # the run actually moved


# realtime on a shared 2-core machine: a run that another job starves for a second may
# lose the pendulum, which is the physics, not a bug; such a run is retried twice
@pytest.mark.flaky(reruns=2)
def test_realtime_graph_balances() -> None:
    # correctness only: on a shared 2-core machine a scheduling hiccup of a few tens of ms
    # would trip the default 5 ms stale-state fault, which is the benchmark's business
    result = graph_run('lugre', 'composed', 5.0, mode='realtime',
                       sets={'controller': {'stale_after': 1.0}})
    assert result.ok, result.problems
    states = [s for _, s in sorted(result.supervisor_states)]
    assert states[-1] == 'balancing' and 'fault' not in states
    sim = result.reports['simulator'].values
    samples = int(sim['samples'])
    print(f"\nrealtime 5 s: samples={samples} commands={sim['commands']} "
          f"misses={sim['misses']} overruns={sim['overruns']} "
          f"dropped_commands={sim['dropped_commands']} watchdog_zeroed={sim['watchdog_zeroed']}")
    assert samples >= 4900


def test_bad_parameter_file_exits_nonzero_naming_the_parameter(tmp_path: Path) -> None:
    bad = tmp_path / 'bad.yaml'
    bad.write_text('theta_filter:\n  ros__parameters:\n    cutoff: -3.0\n')
    proc = subprocess.run(
        [sys.executable, '-m', 'furuta_control.theta_filter_node', '--ros-args',
         '--params-file', str(bad)], capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0
    assert 'cutoff' in proc.stderr
    assert 'Traceback' not in proc.stderr
