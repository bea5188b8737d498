"""Tests of furuta_core.sweep: cases over seeds, and the rule that chooses K B k of (12)."""

from __future__ import annotations

import math

import pytest

from furuta_core.analysis import RunStats
from furuta_core.errors import ParameterError
from furuta_core.sweep import CaseResult, GainSweep, gain_sweep, run_case


def stats(phi: float, u: float, tv: float) -> RunStats:
    return RunStats(samples=1000, window_start=2.0, window_end=30.0, sigma_phi=phi,
                    sigma_theta=phi / 10, sigma_u_bar=u, limit_cycle_amplitude=math.nan,
                    limit_cycle_period=math.nan, f_hat_total_variation_per_s=tv)


def case(label: str, *runs: tuple[float, float, float], faults: int = 0) -> CaseResult:
    return CaseResult(label=label, seeds=tuple(range(len(runs))),
                      runs=tuple(stats(*r) for r in runs), faults=faults)


BASE = case('lugre', (0.03, 0.04, 16.0), (0.032, 0.04, 17.0))


def test_case_mean_and_spread_over_seeds() -> None:
    assert BASE.mean('sigma_phi') == pytest.approx(0.031)
    assert BASE.spread('sigma_phi') == pytest.approx(0.002)
    d = BASE.as_dict()
    assert d['sigma_phi']['runs'] == [0.03, 0.032] and d['faults'] == 0


def test_chosen_gain_is_the_least_sigma_phi_within_the_bounds() -> None:
    sweep = GainSweep(baseline=BASE, u_ratio=1.5, tv_ratio=2.0, cases=(
        (1.0, case('1', (0.025, 0.04, 20.0))),
        (5.0, case('5', (0.012, 0.05, 28.0))),
        (8.0, case('8', (0.008, 0.07, 30.0))),    # sigma_u_bar 0.07 > 1.5 x 0.04
        (9.0, case('9', (0.007, 0.05, 40.0))),    # F_hat TV 40 > 2 x 16.5
        (6.0, case('6', (0.005, 0.05, 30.0), faults=1)),
    ))
    assert [sweep.admissible(c) for _, c in sweep.cases] == [True, True, False, False, False]
    assert sweep.chosen == 5.0
    assert sweep.as_dict()['chosen_KB_k'] == 5.0


def test_no_gain_is_chosen_when_none_beats_the_open_loop() -> None:
    sweep = GainSweep(baseline=BASE, u_ratio=1.5, tv_ratio=2.0,
                      cases=((1.0, case('1', (0.04, 0.04, 20.0))),))
    assert sweep.chosen is None


def test_run_case_is_deterministic_per_seed_and_seeds_differ() -> None:
    over = {'friction_compensator': {'method': 'coulomb'}}
    a = run_case('coulomb', over, [0, 1], duration=4.0)
    b = run_case('coulomb', over, [0], duration=4.0)
    assert a.faults == 0 and len(a.values('sigma_phi')) == 2
    assert a.values('sigma_phi')[0] == b.values('sigma_phi')[0]
    assert a.spread('sigma_phi') > 0.0


def test_gain_sweep_refuses_bad_gains() -> None:
    with pytest.raises(ParameterError, match='gains'):
        gain_sweep({}, [0.0], [0], 1.0)
    with pytest.raises(ParameterError, match='seed'):
        run_case('x', {}, [], 1.0)


def test_off_nominal_plants_scale_the_preset_values() -> None:
    from furuta_core.params import resolve
    from furuta_core.sweep import FRICTION_LEVELS, off_nominal_plants

    sim = resolve('simulator', {'friction.fc_pos': 0.25, 'friction.fc_neg': 0.19})
    cases = dict(off_nominal_plants(sim))
    assert list(cases) == ['nominal', 'b21 x 1.2', 'b41 x 0.8', 'friction x 1.3',
                           'friction x 0.7', 'tachometer noise x 2']
    assert cases['nominal'] == {}
    assert cases['b21 x 1.2'] == {'plant.b21': pytest.approx(1.2 * float(sim['plant.b21']))}
    assert cases['b41 x 0.8'] == {'plant.b41': pytest.approx(0.8 * float(sim['plant.b41']))}
    up = cases['friction x 1.3']
    assert set(up) == {f'friction.{n}' for n in FRICTION_LEVELS}
    assert up['friction.fc_neg'] == pytest.approx(1.3 * 0.19)
    # every case is a valid simulator override
    for over in cases.values():
        resolve('simulator', {**sim, **over})
