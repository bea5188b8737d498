"""The controller's supervisor: arming, balancing, latched faults, configuration."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from furuta_core.errors import InputError, ParameterError
from furuta_core.params import SUPERVISOR, resolve
from furuta_core.supervisor import Supervisor, SupervisorConfig, SupervisorState

S = SupervisorState
H = 1e-3
CFG = SupervisorConfig.from_params(resolve('controller'))
CALM = (0.0, 0.0, 0.01, 0.1)


def t_of(k: int) -> float:
    """Sample time as the nodes compute it: integer ns stamps from a 1 s epoch."""
    return (1_000_000_000 + k * 1_000_000) * 1e-9


def state(sup: Supervisor) -> SupervisorState:
    """The current state, read through a call (no type narrowing across mutations)."""
    return sup.state


def balancing(cfg: SupervisorConfig = CFG) -> tuple[Supervisor, int]:
    sup = Supervisor(cfg)
    k = 0
    while sup.update(CALM, t_of(k)) is not S.BALANCING:
        k += 1
        assert k < 10_000
    return sup, k


def test_paper_config() -> None:
    assert (CFG.auto_arm, CFG.arm_theta, CFG.arm_theta_dot, CFG.arm_hold, CFG.theta_limit,
            CFG.phi_limit, CFG.stale_after) == (True, 0.05, 0.5, 0.05, 0.7, 3.0, 0.02)
    assert Supervisor(CFG).state is S.WAITING
    sup = Supervisor(replace(CFG, auto_arm=False))
    assert sup.state is S.DISARMED and not sup.enabled
    assert sup.update(CALM, t_of(0)) is S.DISARMED
    assert S.BALANCING.value == 'balancing' and str(S.FAULT) == 'fault'
    assert isinstance(S.WAITING, str)


def test_balancing_only_after_arm_hold_of_calm_samples() -> None:
    sup = Supervisor(CFG)
    n_hold = round(CFG.arm_hold / H)              # 50 periods -> 51 calm samples
    for k in range(n_hold):
        assert sup.update(CALM, t_of(k)) is S.WAITING
        assert not sup.enabled
    assert sup.update(CALM, t_of(n_hold)) is S.BALANCING
    assert sup.enabled
    assert sup.transitions == 1 and sup.fault_reason == ''


@pytest.mark.parametrize('spoiler', [(0.0, 0.0, 0.06, 0.0), (0.0, 0.0, -0.06, 0.0),
                                     (0.0, 0.0, 0.0, 0.6), (0.0, 0.0, 0.0, -0.6),
                                     (3.5, 0.0, 0.0, 0.0)])
def test_calm_must_hold_continuously(spoiler: tuple[float, ...]) -> None:
    sup = Supervisor(CFG)
    for k in range(40):
        sup.update(CALM, t_of(k))
    assert sup.update(spoiler, t_of(40)) is S.WAITING       # no fault while waiting
    for k in range(41, 91):
        assert sup.update(CALM, t_of(k)) is S.WAITING
    assert sup.update(CALM, t_of(91)) is S.BALANCING         # 41..91 = arm_hold again


def test_waiting_ignores_a_hanging_pendulum() -> None:
    sup = Supervisor(CFG)
    for k in range(500):
        assert sup.update((0.0, 0.0, math.pi / 4, 0.0), t_of(k)) is S.WAITING
    assert sup.fault_reason == '' and sup.transitions == 0


def test_zero_arm_hold_balances_on_the_first_calm_sample() -> None:
    sup = Supervisor(replace(CFG, arm_hold=0.0))
    assert sup.update(CALM, 0.0) is S.BALANCING


def test_time_going_backwards_restarts_the_hold() -> None:
    sup = Supervisor(CFG)
    for k in range(45):
        sup.update(CALM, t_of(1000 + k))
    for k in range(50):
        assert sup.update(CALM, t_of(k)) is S.WAITING
    assert sup.update(CALM, t_of(50)) is S.BALANCING


@pytest.mark.parametrize('theta', [0.71, -0.71, 1.0])
def test_theta_beyond_limit_faults_and_latches(theta: float) -> None:
    sup, k = balancing()
    assert sup.update((0.0, 0.0, 0.69, 0.0), t_of(k + 1)) is S.BALANCING
    assert sup.update((0.0, 0.0, theta, 0.0), t_of(k + 2)) is S.FAULT
    assert 'theta' in sup.fault_reason and 'limit' in sup.fault_reason
    assert not sup.enabled
    for j in range(200):                                   # theta comes back: still latched
        assert sup.update(CALM, t_of(k + 3 + j)) is S.FAULT
    assert sup.stale(0.0) is S.FAULT
    assert 'theta' in sup.fault_reason


@pytest.mark.parametrize('phi', [3.01, -3.5])
def test_phi_beyond_limit_faults(phi: float) -> None:
    sup, k = balancing()
    assert sup.update((2.99, 0.0, 0.0, 0.0), t_of(k + 1)) is S.BALANCING
    assert sup.update((phi, 0.0, 0.0, 0.0), t_of(k + 2)) is S.FAULT
    assert 'phi' in sup.fault_reason
    assert sup.update(CALM, t_of(k + 3)) is S.FAULT


def test_stale_state_faults_while_balancing() -> None:
    sup = balancing()[0]
    assert sup.stale(0.019) is S.BALANCING
    assert sup.stale(CFG.stale_after) is S.BALANCING
    assert sup.stale(0.0201) is S.FAULT
    assert 'stale' in sup.fault_reason
    assert sup.update(CALM, t_of(10_000)) is S.FAULT
    assert sup.stale_while_waiting == 0


def test_stale_state_while_waiting_restarts_the_calm_count_without_a_fault() -> None:
    """A late first sample (a realtime source starting) does not latch a fault before
    anyone balances, and balancing still needs arm_hold of calm samples after it."""
    hold = round(CFG.arm_hold / H)
    sup = Supervisor(CFG)
    for k in range(hold):                                  # one sample short of balancing
        assert sup.update(CALM, t_of(k)) is S.WAITING
    assert sup.stale(0.032) is S.WAITING and sup.fault_reason == ''
    assert sup.stale(math.nan) is S.WAITING
    assert sup.stale_while_waiting == 2
    k = hold
    while sup.update(CALM, t_of(k)) is S.WAITING:
        k += 1
    assert k - hold == hold                                # a whole hold again: 51 samples
    assert sup.stale(CFG.stale_after) is S.BALANCING       # the limit itself is not stale


def test_stale_nan_age_faults_and_disarmed_ignores_staleness() -> None:
    sup = balancing()[0]
    assert sup.stale(math.nan) is S.FAULT
    sup.disarm()
    assert sup.stale(10.0) is S.DISARMED


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize('index', range(4))
@pytest.mark.parametrize('start', ['waiting', 'balancing'])
def test_non_finite_state_faults(bad: float, index: int, start: str) -> None:
    sup, k = balancing() if start == 'balancing' else (Supervisor(CFG), 0)
    x = list(CALM)
    x[index] = bad
    assert sup.update(x, t_of(k + 1)) is S.FAULT
    assert 'not finite' in sup.fault_reason
    assert not sup.enabled


def test_non_finite_time_faults_and_bad_shape_raises() -> None:
    sup = Supervisor(CFG)
    assert sup.update(CALM, math.nan) is S.FAULT
    sup = Supervisor(CFG)
    with pytest.raises(InputError):
        sup.update((0.0, 0.0, 0.0), 0.0)
    assert sup.state is S.WAITING


def test_arm_rearms_from_fault_and_disarm() -> None:
    sup, k = balancing()
    assert not sup.arm()                                   # already armed
    assert sup.update((0.0, 0.0, 0.75, 0.0), t_of(k + 1)) is S.FAULT
    n = sup.transitions
    assert sup.arm()
    assert state(sup) is S.WAITING and sup.fault_reason == ''
    assert sup.transitions == n + 1
    assert not sup.arm()
    # re-armed: needs a fresh calm hold before balancing again
    k2 = k + 2
    for j in range(50):
        assert sup.update(CALM, t_of(k2 + j)) is S.WAITING
    assert sup.update(CALM, t_of(k2 + 50)) is S.BALANCING
    assert sup.disarm()
    assert state(sup) is S.DISARMED and not sup.enabled
    assert not sup.disarm()
    for j in range(100):
        assert sup.update(CALM, t_of(k2 + 51 + j)) is S.DISARMED
    assert sup.arm() and state(sup) is S.WAITING
    sup.update((0.0, 0.0, math.nan, 0.0), 0.0)
    assert sup.disarm() and sup.fault_reason == ''


def test_hold_does_not_carry_over_a_rearm() -> None:
    sup = Supervisor(CFG)
    for k in range(45):
        sup.update(CALM, t_of(k))
    sup.disarm()
    sup.arm()
    for k in range(45, 95):
        assert sup.update(CALM, t_of(k)) is S.WAITING
    assert sup.update(CALM, t_of(95)) is S.BALANCING


state_values = st.floats(-1.0, 1.0, allow_nan=False)
samples = st.lists(st.tuples(st.floats(-4.0, 4.0), st.floats(-5.0, 5.0),
                             st.one_of(state_values, st.just(math.nan)),
                             st.floats(-2.0, 2.0)), min_size=1, max_size=300)


@settings(max_examples=200)
@given(samples)
def test_invariants_on_random_sequences(xs: list[tuple[float, float, float, float]]) -> None:
    sup = Supervisor(CFG)
    calm_run: list[int] = []
    faulted = False
    for k, x in enumerate(xs):
        before = sup.state
        after = sup.update(x, t_of(k))
        phi, _, theta, theta_dot = x
        calm = (abs(theta) < CFG.arm_theta and abs(theta_dot) < CFG.arm_theta_dot
                and abs(phi) <= CFG.phi_limit)
        calm_run = calm_run + [k] if calm else []
        if faulted:
            assert after is S.FAULT                        # latched
        if after is S.FAULT:
            faulted = True
            assert sup.fault_reason and not sup.enabled
        if before is S.WAITING and after is S.BALANCING:
            assert len(calm_run) >= round(CFG.arm_hold / H) + 1
        if after is S.BALANCING:
            assert abs(theta) <= CFG.theta_limit and abs(phi) <= CFG.phi_limit
        assert sup.enabled == (after is S.BALANCING)


@pytest.mark.parametrize('spec', SUPERVISOR[1:], ids=lambda s: s.name)
def test_bad_config_values_name_parameter_and_range(spec: object) -> None:
    from furuta_core.params import ParamSpec
    assert isinstance(spec, ParamSpec)
    assert spec.low is not None and spec.high is not None
    lo_text, hi_text = f'{spec.low:g}', f'{spec.high:g}'
    for bad in (spec.low / 2 if spec.low > 0 else -1.0, spec.high * 2 + 1.0, math.nan):
        values = dict(resolve('controller'))
        values[spec.name] = bad
        with pytest.raises(ParameterError, match=spec.name) as info:
            SupervisorConfig.from_params(values)
        if bad == bad:
            assert lo_text in str(info.value) and hi_text in str(info.value)


def test_bad_config_combinations() -> None:
    with pytest.raises(ParameterError, match='arm_theta.*theta_limit'):
        SupervisorConfig(arm_theta=0.3, theta_limit=0.2)
    with pytest.raises(ParameterError, match='auto_arm'):
        SupervisorConfig(auto_arm=1)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match='theta_limit'):
        SupervisorConfig(theta_limit=0.8)               # beyond the pot range pi/4
    values = {k: v for k, v in resolve('controller').items() if k != 'stale_after'}
    with pytest.raises(ParameterError, match='stale_after'):
        SupervisorConfig.from_params(values)
