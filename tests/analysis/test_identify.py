"""furuta identify: recovers the simulated plant within 5 % from a bag (the paper's 5.1)."""

from __future__ import annotations

import json
from pathlib import Path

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
