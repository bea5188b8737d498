"""Compensator plugins through the whole graph in lockstep: bit-identical to the ROS-free
loop with the same plugin, also for a plugin whose results are contained; the bag records
the plugin, and ``furuta analyze`` reads it back."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from furuta_bringup.analyze import analyze_run
from furuta_bringup.bagio import load_run
from furuta_bringup.graph import GraphRun, RunOptions
from furuta_core.closed_loop import ClosedLoop, resolve_all
from furuta_core.plugins import refresh
from furuta_core.rig import EPOCH_NS

from . import test_graph
from .test_graph import START

pytestmark = pytest.mark.graph

SITE = Path(__file__).resolve().parents[1] / 'plugin_site'


@pytest.fixture
def test_plugins(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """tests/plugin_site's plugins for this process and the node processes it starts."""
    monkeypatch.syspath_prepend(str(SITE))
    monkeypatch.setenv('PYTHONPATH', os.pathsep.join(
        p for p in (str(SITE), os.environ.get('PYTHONPATH', '')) if p))
    try:
        refresh()
        yield
    finally:
        monkeypatch.undo()
        refresh()


def test_the_example_plugin_in_the_lockstep_graph_equals_the_reference() -> None:
    # the built-ins' lockstep test, unchanged, on the installed example plugin
    test_graph.test_lockstep_graph_equals_reference('viscous_coulomb', 'processes')


def test_a_contained_plugin_in_the_graph_equals_the_reference_and_is_recorded(
        test_plugins: None, tmp_path: Path) -> None:
    # NaN, inf, -inf, then 0.05 V: three samples in four are contained (F_hat = 0)
    method, duration = 'test_non_finite', 2.0
    bag = tmp_path / 'bag'
    opts = RunOptions(compensator=method, mode='lockstep', deploy='composed',
                      duration=duration, sets=START, timeout=120.0, bag=str(bag))
    with GraphRun(opts) as run:
        result = run.run()
    assert result.ok, result.problems
    sim = result.reports['simulator'].values
    assert int(sim['samples']) == int(duration * 1000) and int(sim['misses']) == 0
    comp = result.reports['friction_compensator']
    assert comp.message == method
    non_finite = int(comp.values['plugin_non_finite'])
    assert non_finite >= 0.7 * duration * 1000
    assert comp.values['last_plugin_error'].startswith(f'{method}.step returned')

    reference = ClosedLoop(resolve_all({**START, 'friction_compensator': {'method': method}}))
    traj = reference.run(duration)
    assert traj.meta['plugin']['non_finite'] >= non_finite
    graph_u = {(stamp - EPOCH_NS) // 1_000_000: v for stamp, v in result.samples['command']}
    ku = np.array(sorted(k for k in graph_u if k < len(traj.t)))
    assert len(ku) >= 0.1 * len(traj.t)
    got = np.array([graph_u[k][0] for k in ku])
    assert all(math.isfinite(u) for u in got)    # the actuator never saw NaN
    np.testing.assert_array_equal(got, traj.u[ku])

    data = load_run(bag)
    plugin = data.run_info['compensator_plugin']
    assert (plugin['name'], plugin['version'], plugin['builtin']) == (method, '0.0.1', False)
    assert plugin['distribution'] == 'furuta-test-plugins'
    assert plugin['parameters'] == {f'{method}.level': 0.05}
    row = analyze_run(data, settle=0.5)
    assert row['compensator'] == method and row['compensator_plugin'] == plugin
    # the bag holds every command (composed lockstep records on the loop's executor): all
    # finite, each the reference's
    assert data.samples == len(traj.t) and np.all(np.isfinite(data.u))
    np.testing.assert_array_equal(data.u, traj.u)


def test_furuta_paper_runs_a_plugin_as_a_row_of_its_own(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, '-m', 'furuta_bringup.cli', 'paper', '--json', '--duration', '4',
         '--seeds', '0', '--methods', 'viscous_coulomb', '--out', str(tmp_path)],
        capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout)
    (row,) = result['rows']
    assert row['compensator'] == 'viscous_coulomb' and row['role'] == 'extension'
    assert row['paper'] is None and row['ratio'] is None     # not in the paper's Table 1
    assert row['samples'] == 4000 and row['dropped'] == 0 and row['sigma_phi'] > 0.0
    assert row['compensator_plugin']['version'] == '0.1.0'
    assert Path(row['figure']).is_file()
    assert '| viscous_coulomb | extension |' in Path(result['report']).read_text()
