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


#: every method in one process per node; the composed deployment (the same node classes on
#: one executor) with the simplest and the most stateful compensator. lugre in processes is
#: tests/graph/test_recorder.py's round trip: the same run, with every recorded /state and
#: /command sample equal to the reference (bit for bit), so it is not run twice.
CONFIGS = [*((m, 'processes') for m in METHODS if m != 'lugre'), ('none', 'composed'),
           ('lugre_feedback', 'composed')]


@pytest.mark.parametrize(('method', 'deploy'), CONFIGS)
def test_lockstep_graph_equals_reference(method: str, deploy: str) -> None:
    # 3 s: balancing starts at 0.05 s and the arm has moved through several limit cycles;
    # a sample that differs from the reference differs at once
    duration = 3.0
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


def test_realtime_graph_runs_and_accounts_for_every_sample() -> None:
    """Realtime, composed: what holds however loaded the machine is.

    Whether the pendulum stays up when another job starves the loop for a second is the
    machine's figure (``furuta bench``); here: no node dies, the plant runs on the wall
    clock for the whole duration, every published sample is answered or counted as a miss,
    and a controller fault, if any, is reported with its reason.
    """
    result = graph_run('lugre', 'composed', 5.0, mode='realtime',
                       sets={'controller': {'stale_after': 1.0}})
    assert not result.dead, result.problems
    sim = result.reports['simulator'].values
    samples, overruns = int(sim['samples']), int(sim['overruns'])
    commands, misses = int(sim['commands']), int(sim['misses'])
    states = [s for _, s in sorted(result.supervisor_states)]
    controller = result.reports['controller']
    print(f"\nrealtime 5 s: samples={samples} commands={commands} misses={misses} "
          f"overruns={overruns} dropped_commands={sim['dropped_commands']} "
          f"watchdog_zeroed={sim['watchdog_zeroed']} controller={controller.message} "
          f"{controller.values.get('fault_reason', '')}")
    # the plant ran the whole 5 s (a last tick that overran runs its skipped samples first,
    # a few past the end)
    assert sim['state'] == 'finished' and samples >= 5000
    # a sample the timer slept through is an overrun; every other one was published and
    # either answered (commands) or counted as a miss (a late answer is both)
    assert commands + misses >= samples - overruns - 1
    assert 'balancing' in states
    if controller.message == 'fault':
        assert controller.values['fault_reason']
        assert any(controller.values['fault_reason'] in p for p in result.problems)
    else:
        assert result.ok, result.problems
        assert states[-1] == 'balancing'


def test_bad_parameter_file_exits_nonzero_naming_the_parameter(tmp_path: Path) -> None:
    bad = tmp_path / 'bad.yaml'
    bad.write_text('theta_filter:\n  ros__parameters:\n    cutoff: -3.0\n')
    proc = subprocess.run(
        [sys.executable, '-m', 'furuta_control.theta_filter_node', '--ros-args',
         '--params-file', str(bad)], capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0
    assert 'cutoff' in proc.stderr
    assert 'Traceback' not in proc.stderr
