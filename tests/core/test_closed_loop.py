"""The ROS-free closed loop: limit cycles without compensation, and each compensator helps."""

from __future__ import annotations

import numpy as np
import pytest

from furuta_core.analysis import run_stats
from furuta_core.closed_loop import STATE_CODES, ClosedLoop, resolve_all, simulate
from furuta_core.errors import ParameterError
from furuta_core.excitation import Prbs, PrbsConfig
from furuta_core.supervisor import SupervisorState

BALANCING = STATE_CODES[SupervisorState.BALANCING]
METHODS = ['coulomb', 'stiction', 'lugre', 'lugre_feedback']


def sigma_phi(method: str, duration: float = 20.0, **sim: object) -> float:
    traj = simulate(duration, {'friction_compensator': {'method': method},
                               'simulator': dict(sim)})
    stats = run_stats(traj.t, traj.x[:, 0], traj.x[:, 2], traj.u_bar, traj.f_hat,
                      traj.supervisor == BALANCING)
    return stats.sigma_phi


@pytest.fixture(scope='module')
def uncompensated() -> float:
    return sigma_phi('none')


def test_uncompensated_loop_limit_cycles(uncompensated: float) -> None:
    # friction-induced limit cycle: far above the encoder resolution (6.3 mrad)
    assert uncompensated > 0.05


@pytest.mark.parametrize('method', METHODS)
def test_each_compensator_lowers_sigma_phi(method: str, uncompensated: float) -> None:
    assert sigma_phi(method) < 0.6 * uncompensated


def test_without_friction_there_is_no_limit_cycle() -> None:
    assert sigma_phi('none', **{'friction.law': 'none'}) < 0.02


def test_same_seed_same_run_other_seed_other_noise() -> None:
    a = simulate(2.0, {'simulator': {'seed': 3}})
    b = simulate(2.0, {'simulator': {'seed': 3}})
    c = simulate(2.0, {'simulator': {'seed': 4}})
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.array_equal(a.x, c.x)


def test_balances_and_the_supervisor_arms_after_the_hold_time() -> None:
    params = resolve_all()
    loop = ClosedLoop(params)
    traj = loop.run(3.0)
    first = int(np.flatnonzero(traj.supervisor == BALANCING)[0])
    hold = params['controller']['arm_hold']
    assert first == pytest.approx(hold / 1e-3, abs=2)
    assert (traj.supervisor[first:] == BALANCING).all()
    assert np.abs(traj.u).max() <= 10.0


def test_unknown_node_in_overrides_is_refused() -> None:
    with pytest.raises(ParameterError, match='unknown node'):
        resolve_all({'controler': {'arm_hold': 0.1}})


def test_prbs_depends_on_time_only_and_switches_between_plus_and_minus() -> None:
    cfg = PrbsConfig(amplitude=0.5, bit_period=0.01, seed=7)
    t = np.arange(0, 5, 1e-3)
    dense = [Prbs(cfg).value(float(x)) for x in t]
    skipping = Prbs(cfg)
    sparse = {float(x): skipping.value(float(x)) for x in t[::7]}
    assert all(dense[int(round(x / 1e-3))] == v for x, v in sparse.items())
    assert set(dense) == {0.5, -0.5}
    assert 0.3 < np.mean(np.array(dense) > 0) < 0.7
    assert Prbs(PrbsConfig()).value(1.0) == 0.0
