"""furuta identify: recovers the simulated plant within 5 % from a bag (the paper's 5.1)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from furuta_bringup.bagio import load_run
from furuta_bringup.identify_cli import identify_run, print_report
from furuta_core.errors import InputError, ParameterError
from furuta_core.identify import (
    excitation_overrides,
    identify,
    params_yaml,
    simulate_recorded,
    trajectory_arrays,
)
from furuta_core.params import read_params_file, resolve

from .conftest import furuta, synthetic_trajectory
from .trajectory_bag import write_trajectory_bag

#: The plant of the test (not the paper's, so that nothing can come from paper.yaml).
PLANT = {'a23': -10.0, 'a43': 30.0, 'b21': 40.0, 'b41': -26.0}
FC = 0.2


@pytest.fixture(scope='module')
def excited_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """30 s of balancing with a 0.5 V / 0.1 s PRBS on u_bar, Coulomb plant, as an MCAP bag."""
    overrides = {'simulator': {**{f'plant.{k}': v for k, v in PLANT.items()},
                               'friction.law': 'coulomb', 'friction.fc_pos': FC,
                               'friction.fc_neg': FC, 'initial_state': [0.0, 0.0, 0.02, 0.0]},
                 **excitation_overrides(0.5, 0.1)}
    traj = simulate_recorded(30.0, overrides)
    assert (traj.supervisor == 2).mean() > 0.99           # balanced all along, no fault
    return write_trajectory_bag(traj, tmp_path_factory.mktemp('identify') / 'excited')


def test_identify_recovers_the_plant_within_5_percent(excited_bag: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    out = tmp_path / 'identified.yaml'
    assert furuta('identify', str(excited_bag), '--out', str(out), '--json') == 0
    result = json.loads(capsys.readouterr().out)
    truth = {**PLANT, 'fc': FC}
    for name, value in truth.items():
        assert result[name] == pytest.approx(value, rel=0.05), name
        # the 95 % interval is honest: it holds the truth (and is not absurdly wide)
        assert abs(result[name] - value) <= result['ci95'][name], name
        assert result['ci95'][name] < 0.05 * abs(value), name
    assert result['r2_phi'] > 0.99 and result['r2_theta'] > 0.99
    assert result['fs'] == pytest.approx(result['fc'])     # Coulomb plant: no stiction
    assert result['fc_pos'] == pytest.approx(FC, rel=0.05)
    assert result['fc_neg'] == pytest.approx(FC, rel=0.05)

    # the file is a ROS 2 parameter file the nodes accept
    tree = read_params_file(out)
    for name, value in PLANT.items():
        assert tree['/**'][f'model.{name}'] == pytest.approx(value, rel=0.05)
    comp = tree['friction_compensator']
    assert comp['coulomb.fc'] == pytest.approx(FC, rel=0.05)
    assert comp['stiction.fs'] >= comp['coulomb.fc']
    for node in ('controller', 'friction_compensator'):
        resolve(node, {k: v for k, v in tree[node if node in tree else '/**'].items()
                       if not (node == 'controller' and k.startswith(('coulomb', 'stiction',
                                                                      'lugre')))})
    assert furuta('identify', str(excited_bag), '--out', str(out)) == 2   # no overwrite
    assert 'exists' in capsys.readouterr().err


def test_identify_text_report(excited_bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ident = identify_run(load_run(excited_bag, require=('state', 'linear_control',
                                                        'command')))
    print_report(ident)
    print(params_yaml(ident, 'bag'))
    out = capsys.readouterr().out
    for text in ('a23', 'R^2', '95 %', 'fv', '/**:', 'ros__parameters', 'coulomb:',
                 'fc: 0.', 'a43: ', 'b41: -2'):
        assert text in out, text


def test_identify_refuses_unusable_data(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    bag = write_trajectory_bag(synthetic_trajectory(n=1500), tmp_path / 'short')
    assert furuta('identify', str(bag)) == 2
    err = capsys.readouterr().err
    assert err.startswith('furuta identify: ') and 'balancing' in err
    assert furuta('identify', str(tmp_path / 'nothing')) == 2
    assert 'no such file' in capsys.readouterr().err


def test_identify_checks_its_inputs() -> None:
    t = np.arange(100) * 1e-3
    ok = np.ones(100, dtype=bool)
    with pytest.raises(InputError, match='shape'):
        identify(t, t, t, t, t[:50], ok)
    with pytest.raises(ParameterError, match='cutoff'):
        identify(t, t, t, t, t, ok, cutoff=400.0)


def test_recording_loop_keeps_the_raw_potentiometer() -> None:
    traj = simulate_recorded(0.2, {'simulator': {'sensors.theta_noise': 0.0}})
    raw = traj.meta['theta_raw']
    assert raw.shape == traj.t.shape
    # the raw angle is the potentiometer's quantised reading of the true angle
    assert np.abs(raw - traj.truth[:, 2]).max() <= 3.8e-4
    assert traj.meta['parameters']['controller']['excitation.amplitude'] == 0.0
    arrays = trajectory_arrays(traj)
    assert arrays['theta'] is raw or np.array_equal(arrays['theta'], raw)


#: Asymmetric Coulomb levels of the plant [towards +phi, towards -phi] (a brushed motor, 5.6).
FC_POS, FC_NEG = 0.25, 0.17


@pytest.fixture(scope='module')
def asymmetric_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """As excited_bag, with Fc = 0.25 V towards +phi and 0.17 V towards -phi."""
    overrides = {'simulator': {**{f'plant.{k}': v for k, v in PLANT.items()},
                               'friction.law': 'coulomb', 'friction.fc_pos': FC_POS,
                               'friction.fc_neg': FC_NEG, 'friction.fs_pos': FC_POS,
                               'friction.fs_neg': FC_NEG,
                               'initial_state': [0.0, 0.0, 0.02, 0.0]},
                 **excitation_overrides(0.5, 0.1)}
    traj = simulate_recorded(30.0, overrides)
    assert (traj.supervisor == 2).mean() > 0.99
    return write_trajectory_bag(traj, tmp_path_factory.mktemp('identify') / 'asymmetric')


def _interval(level: dict[str, Any]) -> tuple[float, float]:
    lo, hi = level['ci95']
    assert lo <= level['value'] <= hi
    return lo, hi


def test_identify_per_direction_levels_hold_the_asymmetric_truth(
        asymmetric_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    frag = tmp_path / 'dir.yaml'
    assert furuta('identify', str(asymmetric_bag), '--dir-out', str(frag), '--json') == 0
    result = json.loads(capsys.readouterr().out)
    d = result['per_direction']
    assert 'delta method' in d['method']['fc'] and 'bootstrap' in d['method']['fs']
    for key, truth in (('pos', FC_POS), ('neg', FC_NEG)):
        lo, hi = _interval(d['fc'][key])
        assert lo <= truth <= hi, (key, lo, hi)
        assert hi - lo < 0.05 * truth                 # informative, not absurdly wide
        assert d['alpha0'][key]['value'] == d['fc'][key]['value']
        # a Coulomb plant: the breakaway level is not resolved above Fc, so Fs = Fc
        assert d['fs'][key]['value'] == d['fc'][key]['value']
        assert d['alpha1'][key]['value'] == 0.0
    assert result['fc_pos'] == d['fc']['pos']['value']
    assert result['ci95']['fc_pos'] > 0.0
    # the two intervals are apart: the asymmetry is seen
    assert _interval(d['fc']['neg'])[1] < _interval(d['fc']['pos'])[0]
    asym = d['fc_asymmetry']
    assert asym['significant'] and asym['ci95'][0] <= FC_POS - FC_NEG <= asym['ci95'][1]

    # the fragment: the *_dir values, accepted by the compensator node
    tree = read_params_file(frag)
    comp = tree['friction_compensator']
    assert set(comp) == {'coulomb.fc_dir', 'stiction.fs_dir', 'lugre.alpha0_dir',
                         'lugre.alpha1_dir'}
    assert comp['coulomb.fc_dir'] == pytest.approx([FC_POS, FC_NEG], rel=0.01)
    assert comp == result['parameters_per_direction']['friction_compensator']
    assert resolve('friction_compensator', comp)['coulomb.fc_dir'] == comp['coulomb.fc_dir']
    assert 'significant' in frag.read_text()
    assert furuta('identify', str(asymmetric_bag), '--dir-out', str(frag)) == 2  # no overwrite
    assert 'exists' in capsys.readouterr().err


def test_identify_symmetric_plant_gives_overlapping_direction_intervals(
        excited_bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert furuta('identify', str(excited_bag), '--json') == 0
    d = json.loads(capsys.readouterr().out)['per_direction']
    pos, neg = _interval(d['fc']['pos']), _interval(d['fc']['neg'])
    assert pos[0] <= neg[1] and neg[0] <= pos[1], (pos, neg)
    for lo, hi in (pos, neg):
        assert lo <= FC <= hi
    assert not d['fc_asymmetry']['significant']
    assert d['fc_asymmetry']['ci95'][0] <= 0.0 <= d['fc_asymmetry']['ci95'][1]


def test_identify_text_report_per_direction(asymmetric_bag: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    assert furuta('identify', str(asymmetric_bag)) == 0
    out = capsys.readouterr().out
    for text in ('per direction', 'fc+', 'fc-', 'significant', 'breakaway'):
        assert text in out, text


def test_stiction_of_the_default_plant_is_not_resolved_by_the_prbs() -> None:
    """The default plant has Fs = 0.25, Fc = 0.21 V. From the PRBS excitation the breakaway
    statistic scatters over more than Fs - Fc, so Fs = Fc (alpha1 = 0) is written and the
    note says why; the reported interval of the breakaway level still holds the true Fs."""
    plant = resolve('simulator')
    fc_true, fs_true = plant['friction.fc_pos'], plant['friction.fs_pos']
    assert plant['friction.law'] == 'stiction' and fs_true > 1.15 * fc_true
    traj = simulate_recorded(30.0, excitation_overrides(0.5, 0.1))
    ident = identify(**trajectory_arrays(traj))
    assert ident.fc == pytest.approx(fc_true, rel=0.01)
    assert ident.fs == ident.fc
    assert ident.parameters()['friction_compensator']['lugre.alpha1'] == 0.0
    lo = ident.settings['fs_breakaway_ci95_low']
    hi = ident.settings['fs_breakaway_ci95_high']
    assert lo <= fs_true <= hi                       # the interval is honest ...
    assert lo < 1.15 * ident.fc                      # ... and too wide to resolve Fs
    note = next(n for n in ident.notes if n.startswith('breakaway level'))
    assert 'not resolved' in note and 'slow torque ramp' in note and 'PRBS' in note
