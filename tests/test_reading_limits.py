"""furuta run gives the theta filter the sensor ranges of the run's rig (docs/safety.md)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from furuta_bringup.graph import RunOptions, parse_sets, run_overrides
from furuta_core.sensors import PHI_MARGIN, POT_ZERO_SLACK


def limits(opts: RunOptions) -> dict[str, float]:
    values = run_overrides(opts)['theta_filter']
    return {k: v for k, v in values.items() if k.startswith('limits.')}


def test_the_simulators_sensors_and_the_controllers_phi_limit() -> None:
    got = limits(RunOptions(sets=parse_sets(['simulator.sensors.tach_gain=0.5',
                                             'controller.phi_limit=5.0'])))
    assert got['limits.theta_reading'] == pytest.approx(math.pi / 4 + POT_ZERO_SLACK)
    assert got['limits.phi_dot_reading'] == pytest.approx(20.0)
    assert got['limits.phi_reading'] == pytest.approx(5.0 + PHI_MARGIN)


def test_the_drivers_calibration(tmp_path: Path) -> None:
    params = tmp_path / 'rig.yaml'
    params.write_text('driver:\n  ros__parameters:\n    calibration:\n      pot_gain: -1.5\n'
                      '      pot_offset: 0.2\n      tach_gain: 2.0\n')
    got = limits(RunOptions(driver='hw', port='/dev/null', params=[str(params)]))
    assert got['limits.theta_reading'] == pytest.approx(1.5 * (math.pi / 4 + 0.2))
    assert got['limits.phi_dot_reading'] == pytest.approx(5.0)
    assert got['limits.phi_reading'] == pytest.approx(3.5 + PHI_MARGIN)   # limits.phi_max


def test_a_limit_the_user_sets_is_kept(tmp_path: Path) -> None:
    got = limits(RunOptions(sets=parse_sets(['theta_filter.limits.theta_reading=0.5'])))
    assert got['limits.theta_reading'] == 0.5
    params = tmp_path / 'filter.yaml'
    params.write_text('theta_filter:\n  ros__parameters:\n    limits:\n'
                      '      phi_reading: 50.0\n')
    got = limits(RunOptions(params=[str(params)]))
    assert 'limits.phi_reading' not in got          # the file's value applies
    assert got['limits.phi_dot_reading'] == pytest.approx(10.0)
