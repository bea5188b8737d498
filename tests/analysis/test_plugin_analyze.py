"""furuta analyze says which compensator plugin a bag records (name, version, parameters)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from furuta_bringup.cli import main

from .trajectory_bag import write_trajectory_bag


def test_furuta_analyze_shows_the_plugin_a_bag_records(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from furuta_core.closed_loop import simulate
    from furuta_core.plugins import check_method

    traj = simulate(3.0, {'friction_compensator': {'method': 'viscous_coulomb'}})
    plugin = check_method('viscous_coulomb').describe()
    write_trajectory_bag(traj, tmp_path / 'bag', run_info={
        'compensator': 'viscous_coulomb', 'mode': 'lockstep', 'compensator_plugin': plugin})
    assert main(['analyze', str(tmp_path / 'bag'), '--settle', '1']) == 0
    out = capsys.readouterr().out
    assert ('compensator plugin viscous_coulomb 0.1.0 (furuta-viscous-compensator, entry '
            'point furuta_viscous_compensator:ViscousCoulombCompensator): '
            'viscous_coulomb.fc=0.21, viscous_coulomb.viscous=0.02, '
            'viscous_coulomb.delta_v=0.05') in out
    assert main(['analyze', str(tmp_path / 'bag'), '--settle', '1', '--json']) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert row['compensator_plugin'] == plugin
