"""`furuta design --json` and `furuta simulate --json`: the contract's keys, and true values."""

from __future__ import annotations

import json

import numpy as np
import pytest

from furuta_bringup.cli import main


def test_design_json_keys_and_invariants(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['design', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {'A', 'B', 'L', 'closed_loop_poles', 'K', 'spr_min_real',
                        'linearization_max_rel_error'}
    a, b, gain = np.array(out['A']), np.array(out['B']), np.array(out['L'])
    poles = np.sort_complex(np.linalg.eigvals(a - b @ gain.reshape(1, 4)))
    reported = np.sort_complex([complex(re, im) for re, im in out['closed_loop_poles']])
    np.testing.assert_allclose(poles, reported, atol=1e-9)
    expected = np.sort_complex(np.roots(np.polymul([1, 2 * 0.7 * 7, 49], [1, 2 * 0.7 * 5, 25])))
    np.testing.assert_allclose(poles, expected, atol=1e-9)
    assert out['spr_min_real'] > 0
    assert out['linearization_max_rel_error'] < 1e-6
    # the robust K: scale-free margin, SPR over >= 95 % of the stabilised +-20 % box, k
    assert out['spr_scale_free_margin'] > 0 and out['spr_robust_fraction'] >= 0.95
    np.testing.assert_allclose(out['KB_k'], out['k'] * float(np.array(out['K']) @ b[:, 0]))


def test_design_uncertainty_option_sets_the_box(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['design', '--json', '--uncertainty', '0.1', '--grid', '3']) == 0
    box = json.loads(capsys.readouterr().out)['spr_robust']
    assert box['uncertainty'] == 0.1 and box['grid_plants'] == 81
    assert main(['design', '--uncertainty', '2']) == 2
    assert 'spr_uncertainty' in capsys.readouterr().err


def test_design_with_a_parameter_file(tmp_path: object, capsys: pytest.CaptureFixture[str]
                                      ) -> None:
    from pathlib import Path
    f = Path(str(tmp_path)) / 'p.yaml'
    f.write_text('/**:\n  ros__parameters:\n    design:\n      omega1: 9.0\n')
    # the poles only: the coarsest box check (the robust figures are checked above)
    assert main(['design', '--json', '--grid', '2', '--params', str(f)]) == 0
    out = json.loads(capsys.readouterr().out)
    magnitudes = sorted({round(abs(complex(re, im)), 6) for re, im in out['closed_loop_poles']})
    assert magnitudes == [5.0, 9.0]


def test_simulate_json_rows(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['simulate', '--compensator', 'coulomb', '--duration', '4', '--json']) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows[0]['compensator'] == 'coulomb' and rows[0]['sigma_phi'] > 0


def test_sweep_gain_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['sweep', 'gain', '--gains', '0.01', '7', '--seeds', '0', '--duration', '5',
                 '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['baseline']['label'] == 'lugre' and out['u_ratio'] == 1.5
    assert [c['KB_k'] for c in out['cases']] == [0.01, 7.0]
    tiny, strong = out['cases']
    # K B k = 0.01 is the open-loop observer within noise; 7 acts
    assert abs(tiny['sigma_phi']['mean'] / out['baseline']['sigma_phi']['mean'] - 1) < 0.1
    assert strong['sigma_phi']['mean'] < 0.7 * out['baseline']['sigma_phi']['mean']
    assert out['chosen_KB_k'] in (0.01, 7.0, None)


def test_sweep_robustness_json_has_a_row_per_plant_and_scheme(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['sweep', 'robustness', '--methods', 'coulomb', '--seeds', '0',
                 '--duration', '4', '--json']) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r['label'] for r in rows] == [
        f'{p}: coulomb' for p in ('nominal', 'b21 x 1.2', 'b41 x 0.8', 'friction x 1.3',
                                  'friction x 0.7', 'tachometer noise x 2')]
    assert all(r['faults'] == 0 and r['sigma_phi']['mean'] > 0 for r in rows)
    # the cases differ: the plant really changed
    assert len({r['sigma_phi']['mean'] for r in rows}) == len(rows)
