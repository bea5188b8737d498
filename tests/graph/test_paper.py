"""`furuta paper --json` on a shortened run: a row per scheme with the contract's keys.

The graph run of every scheme is tested in tests/graph/test_graph.py (lockstep equals the
reference); here one scheme of each role (fitted, predicted, extension) and the asymmetric
LuGre row (compared with the symmetric one) go through the whole command, and the default
scheme list is checked without running it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from furuta_bringup.cli import build_parser
from furuta_bringup.paper import METHODS, ROLES

pytestmark = pytest.mark.graph

KEYS = {'compensator', 'samples', 'dropped', 'sigma_phi', 'sigma_theta', 'sigma_u_bar',
        'limit_cycle_amplitude', 'limit_cycle_period', 'latency_p99_us'}


SCHEMES = ['none', 'lugre', 'lugre_asymmetric', 'lugre_feedback']


def test_paper_runs_the_five_schemes_and_the_asymmetric_row_by_default() -> None:
    assert METHODS == ('none', 'coulomb', 'stiction', 'lugre', 'lugre_feedback')
    assert [ROLES.get(m, 'extension') for m in METHODS] == [
        'fitted', 'predicted', 'predicted', 'predicted', 'extension']
    assert build_parser().parse_args(['paper']).methods == [
        'none', 'coulomb', 'stiction', 'lugre', 'lugre_asymmetric', 'lugre_feedback']


def test_paper_json_on_a_short_run(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, '-m', 'furuta_bringup.cli', 'paper', '--json', '--duration', '4',
         '--seeds', '0', '--methods', *SCHEMES, '--out', str(tmp_path)],
        capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout)
    rows = result['rows']
    assert [r['scheme'] for r in rows] == SCHEMES
    assert [r['compensator'] for r in rows] == ['none', 'lugre', 'lugre', 'lugre_feedback']
    for row in rows:
        assert KEYS <= set(row), KEYS - set(row)
        assert row['samples'] == 4000 and row['dropped'] == 0
        assert row['sigma_phi'] is not None and row['sigma_phi'] >= 0.0
        # the simulator's timing health travels in the bag: its latency histogram too
        timing = row['timing']
        assert timing['node'] == '/simulator' and timing['misses'] == 0
        assert timing['latency_count'] >= 1000      # the last report recorded
        assert 0 < timing['latency_p50_us'] <= timing['latency_p99_us']
    assert rows[0]['ratio']['sigma_phi'] > 0
    assert [r['role'] for r in rows] == ['fitted', 'predicted', 'extension', 'extension']
    # the asymmetric LuGre row: the lugre compensator with per-direction alpha0, compared
    # with the symmetric row, not with the paper
    sym, asym = rows[1], rows[2]
    assert asym['compensator_overrides']['lugre.alpha0_dir'] == [0.247, 0.198]
    assert asym['paper'] is None and asym['ratio'] is None and asym['compared_with'] == 'lugre'
    assert asym['ratio_to_compared']['sigma_phi'] == pytest.approx(
        asym['sigma_phi'] / sym['sigma_phi'])
    assert asym['sigma_phi'] != sym['sigma_phi']        # the levels reached the node
    assert 'ratio_to_compared' not in sym
    for row in rows:
        assert [s['seed'] for s in row['seeds']] == [0]
        assert row['sigma_phi'] == row['seeds'][0]['sigma_phi']
    context = result['context']
    assert context['seeds'] == [0] and context['plant']['friction.law'] == 'lugre'
    report = Path(result['report']).read_text()
    assert 'none: none' not in report and 'fitted' in report and 'predicted' in report
    assert 'LuGre, per-direction alpha0 | extension' in report
    assert 'lugre.alpha0_dir' in report and 'against LuGre' in report
    assert Path(result['report']).is_file()
    figures = sorted(p.name for p in Path(result['figures']).glob('*.png'))
    assert figures == sorted(['compare.png', *(f'{m}{tail}.png' for m in SCHEMES
                                               for tail in ('', '_signals'))])
    for method in ('none', 'lugre'):
        assert (Path(result['run_dir']) / method / 'metadata.yaml').is_file()
