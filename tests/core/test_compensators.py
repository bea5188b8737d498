"""Tests of furuta_core.compensators: (7), (9), the LuGre observers (11)-(12), Proposition 2."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from furuta_core.compensators import (
    Compensator,
    CoulombCompensator,
    LuGreFeedbackObserver,
    LuGreObserver,
    NoCompensator,
    StictionCompensator,
    compensator_from_params,
)
from furuta_core.design import robust_observer_gain, spr_observer_gain, state_feedback_gain
from furuta_core.errors import InputError, ParameterError, SPRError
from furuta_core.model import LinearModel
from furuta_core.params import resolve

FC, FS, DELTA_V, THRESHOLD = 0.21, 0.25, 0.05, 0.05
A23, B21 = -11.0, 45.0
ALPHA0, ALPHA1, SIGMA0, SIGMA1, VS = 0.21, 0.022, 80.0, 1.5, 0.1
H = 1e-3


def lugre(epsilon: float = 0.0) -> LuGreObserver:
    return LuGreObserver(ALPHA0, ALPHA1, SIGMA0, SIGMA1, VS, epsilon, H)


def g_ref(v: float) -> float:
    return ALPHA0 + ALPHA1 * math.exp(-(v / VS) ** 2)


def lugre_rhs(v: float, z: float) -> float:
    """The plant's LuGre law (10), written here independently of the code under test."""
    return v - SIGMA0 * abs(v) / g_ref(v) * z


def rk4_z(v_of_t: Callable[[float], float], z0: float, t0: float, t1: float, n: int) -> float:
    dt = (t1 - t0) / n
    z, t = z0, t0
    for _ in range(n):
        k1 = lugre_rhs(v_of_t(t), z)
        k2 = lugre_rhs(v_of_t(t + dt / 2), z + dt / 2 * k1)
        k3 = lugre_rhs(v_of_t(t + dt / 2), z + dt / 2 * k2)
        k4 = lugre_rhs(v_of_t(t + dt), z + dt * k3)
        z += dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += dt
    return z


def _held(v: float) -> Callable[[float], float]:
    return lambda _t: v


def x_of(v: float, phi: float = 0.0, theta: float = 0.0, theta_dot: float = 0.0) -> list[float]:
    return [phi, v, theta, theta_dot]


# --- none / Coulomb (7) -------------------------------------------------------------------

def test_no_compensator() -> None:
    c = NoCompensator()
    assert c.name == 'none' and c.observer_state is None
    assert c.step(x_of(1.0), 0.3) == 0.0
    with pytest.raises(InputError):
        c.step([0.0, float('nan'), 0.0, 0.0], 0.0)


@pytest.mark.parametrize('v, expected', [
    (1.0, FC), (-1.0, -FC), (DELTA_V * 1.0001, FC), (-DELTA_V * 1.0001, -FC),
    (0.0, 0.0), (DELTA_V / 2, FC / 2), (-DELTA_V / 4, -FC / 4), (DELTA_V, FC), (-DELTA_V, -FC),
])
def test_coulomb_values(v: float, expected: float) -> None:
    c = CoulombCompensator(FC, DELTA_V)
    assert c.step(x_of(v), 0.0) == pytest.approx(expected, rel=1e-12, abs=1e-15)


def test_coulomb_is_continuous_at_delta_v() -> None:
    c = CoulombCompensator(FC, DELTA_V)
    for sign in (1.0, -1.0):
        inside = c.step(x_of(sign * DELTA_V * (1 - 1e-9)), 0.0)
        outside = c.step(x_of(sign * DELTA_V * (1 + 1e-9)), 0.0)
        assert abs(inside - outside) < 1e-8
        assert outside == sign * FC


@settings(max_examples=200, deadline=None)
@given(v=st.floats(-100, 100), u=st.floats(-10, 10), theta=st.floats(-1, 1))
def test_coulomb_is_odd_bounded_and_ignores_u(v: float, u: float, theta: float) -> None:
    c = CoulombCompensator(FC, DELTA_V)
    f = c.step(x_of(v, theta=theta), u)
    assert abs(f) <= FC
    assert f == -c.step(x_of(-v), 0.0)
    assert f * v >= 0


# --- stiction (9) -------------------------------------------------------------------------

def stiction() -> StictionCompensator:
    return StictionCompensator(FC, FS, THRESHOLD, A23, B21)


def test_stiction_moving_is_coulomb_whatever_f_bar() -> None:
    c = stiction()
    assert c.step(x_of(0.3, theta=0.1), -5.0) == FC
    assert c.step(x_of(-0.3, theta=-0.1), 5.0) == -FC
    assert c.step(x_of(THRESHOLD * 1.01), -1.0) == FC


def test_stiction_at_rest_follows_sign_of_f_bar() -> None:
    c = stiction()
    assert c.step(x_of(0.0), 0.01) == FS
    assert c.step(x_of(0.0), -0.01) == -FS
    assert c.step(x_of(0.0), 0.0) == 0.0
    # |phi_dot| <= threshold counts as phi_dot = 0
    assert c.step(x_of(THRESHOLD), 0.01) == FS
    assert c.step(x_of(-THRESHOLD), 0.01) == FS


def test_stiction_f_bar_uses_theta_and_u_bar() -> None:
    c = stiction()
    # u_bar > 0 alone would give +Fs, but a23 theta = -1.1 outweighs b21 u_bar = 0.9
    theta, u_bar = 0.1, 0.02
    assert A23 * theta + B21 * u_bar < 0
    assert c.step(x_of(0.0, theta=theta), u_bar) == -FS
    assert c.resultant(theta, u_bar) == pytest.approx(A23 * theta + B21 * u_bar)
    # and theta alone: a tilted pendulum (theta < 0) pushes the arm towards +phi
    assert c.step(x_of(0.0, theta=-0.01), 0.0) == FS
    # exactly balanced: F_bar = 0
    assert c.step(x_of(0.0, theta=0.09), 0.022) == 0.0


# --- LuGre open loop (11) -----------------------------------------------------------------

def test_lugre_first_step_and_f_hat_formula() -> None:
    c = lugre()
    v = 0.2
    assert c.observer_state == 0.0
    # z = 0: F_hat = sigma0 0 + sigma1 (v - a 0) = sigma1 v
    assert c.step(x_of(v), 0.0) == pytest.approx(SIGMA1 * v, rel=1e-12)
    z = c.observer_state
    assert z is not None and z > 0
    a = SIGMA0 * abs(v) / g_ref(v)
    expected = SIGMA0 * z + SIGMA1 * (v - a * z)
    assert c.step(x_of(v), 0.0) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize('v', [0.0, 1e-6, 0.003, 0.05, -0.2, 2.0, -30.0])
@pytest.mark.parametrize('epsilon', [0.0, 5.0])
def test_lugre_exact_discretisation_matches_ode_for_constant_v(v: float, epsilon: float) -> None:
    c = lugre(epsilon)
    n = 37
    for _ in range(n):
        c.step(x_of(v), 0.0)

    def rhs(_t: float, z: np.ndarray) -> list[float]:
        return [v - (epsilon + SIGMA0 * abs(v) / g_ref(v)) * z[0]]

    sol = solve_ivp(rhs, (0.0, n * H), [0.0], method='LSODA', rtol=1e-12, atol=1e-15)
    assert c.observer_state == pytest.approx(sol.y[0, -1], rel=1e-8, abs=1e-14)


def test_lugre_steady_state_is_the_stribeck_curve() -> None:
    c = lugre()
    for v in (0.01, 0.1, 1.0, -0.5):
        c.reset()
        for _ in range(30000):  # 30 s: even v = 0.01 rad/s (a = 3.5 1/s) has converged
            f = c.step(x_of(v), 0.0)
        assert f == pytest.approx(math.copysign(g_ref(v), v), rel=1e-9)
        assert c.g(v) == pytest.approx(g_ref(v), rel=1e-12)


def test_lugre_converges_to_the_plant_z_piecewise_constant_v() -> None:
    # the plant's z from (10) under the same held v, integrated finely and independently
    c = lugre()
    z = 2e-3  # the plant starts with deflected bristles, the observer at 0
    for k in range(3000):
        v = 0.4 * math.sin(2.0 * k * H) + 0.15
        f_hat = c.step(x_of(v), 0.0)
        if k == 0:
            initial_error = abs(z - 0.0)
        f_plant = SIGMA0 * z + SIGMA1 * lugre_rhs(v, z)
        z = rk4_z(_held(v), z, 0.0, H, 20)
    assert initial_error == 2e-3
    zhat = c.observer_state
    assert zhat is not None
    assert abs(z - zhat) < 1e-10
    assert abs(f_plant - f_hat) < 1e-6


def _continuous_v_errors(period: float) -> list[float]:
    """|z - z_hat| at each sample: plant (10) under a continuous v(t), observer sampling it."""
    def v_of_t(t: float) -> float:
        return 0.3 * math.sin(3.0 * t) + 0.05 * math.sin(17.0 * t)

    c = LuGreObserver(ALPHA0, ALPHA1, SIGMA0, SIGMA1, VS, 0.0, period)
    z = -1e-3
    errors = []
    for k in range(int(round(4.0 / period))):
        t = k * period
        c.step(x_of(v_of_t(t)), 0.0)
        z = rk4_z(v_of_t, z, t, t + period, 10)
        zhat = c.observer_state
        assert zhat is not None
        errors.append(abs(z - zhat))
    return errors


def test_lugre_converges_to_the_plant_z_continuous_v() -> None:
    # continuous v(t) crossing zero; the observer holds v over each sample
    errors = _continuous_v_errors(H)
    assert errors[0] > 5e-4
    tail = errors[len(errors) // 2:]
    # after the transient only the O(h) effect of holding v is left (largest at the zero
    # crossings of v, where z swings fastest)
    assert max(tail) < 0.1 * errors[0]
    assert sum(tail) / len(tail) < 1e-2 * errors[0]
    # ... and it is O(h): halving the period halves it
    fine = _continuous_v_errors(H / 2)
    fine_tail = fine[len(fine) // 2:]
    ratio = (sum(tail) / len(tail)) / (sum(fine_tail) / len(fine_tail))
    assert 1.6 < ratio < 2.4


def test_lugre_matches_the_plant_friction_module_if_present() -> None:
    # cross-check against furuta_core.friction.LuGreFriction (another module; skipped if absent)
    try:
        from furuta_core.friction import Directional, LuGreFriction

        law = LuGreFriction(alpha0=Directional(ALPHA0, ALPHA0),
                            alpha1=Directional(ALPHA1, ALPHA1), sigma0=SIGMA0, sigma1=SIGMA1,
                            stribeck_velocity=VS)
        law.z_dot(0.1, 0.0, 0.0)
    except (ImportError, TypeError, AttributeError) as exc:
        pytest.skip(f'furuta_core.friction.LuGreFriction not usable yet: {exc}')
    c = lugre()
    z = 1e-3
    for k in range(1500):
        v = 0.5 * math.sin(4.0 * k * H)
        f_hat = c.step(x_of(v), 0.0)
        f_plant = law.force(v, z, k * H)
        dt = H / 20
        for _ in range(20):  # RK4 of the plant law under the held v
            k1 = law.z_dot(v, z, 0.0)
            k2 = law.z_dot(v, z + dt / 2 * k1, 0.0)
            k3 = law.z_dot(v, z + dt / 2 * k2, 0.0)
            k4 = law.z_dot(v, z + dt * k3, 0.0)
            z += dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert c.observer_state == pytest.approx(z, abs=1e-9)
    assert f_hat == pytest.approx(f_plant, abs=1e-6)


# --- LuGre with feedback (12) -------------------------------------------------------------

def feedback(k: float, gains: list[float], epsilon: float = 0.0) -> LuGreFeedbackObserver:
    return LuGreFeedbackObserver(ALPHA0, ALPHA1, SIGMA0, SIGMA1, VS, epsilon, k, gains, H)


@pytest.mark.parametrize('k, gains', [(0.0, [1.0, -2.0, 3.0, 4.0]), (3.0, [0.0] * 4)])
def test_feedback_observer_reduces_to_open_loop(k: float, gains: list[float]) -> None:
    rng = np.random.default_rng(1)
    a, b = lugre(0.0), feedback(k, gains)
    for _ in range(500):
        x = list(rng.normal(0.0, 0.3, 4))
        u = float(rng.normal())
        assert a.step(x, u) == b.step(x, u)
        assert a.observer_state == b.observer_state


def test_feedback_observer_adds_minus_k_k_x() -> None:
    gains = [0.5, -0.2, 1.0, 0.1]
    k = 2.0
    c = feedback(k, gains)
    x = [0.1, 0.3, -0.02, 0.4]
    e = float(np.dot(gains, x))
    v = x[1]
    assert c.step(x, 0.0) == pytest.approx(SIGMA1 * (v - k * e), rel=1e-12)
    # the z update is the exact solution of dz/dt = v - k e - a z over one period
    a = SIGMA0 * abs(v) / g_ref(v)
    z1 = (v - k * e) / a * (1 - math.exp(-a * H))
    assert c.observer_state == pytest.approx(z1, rel=1e-12)


def _closed_loop_run(k: float, seconds: float) -> tuple[float, float]:
    """Linear plant (1) with LuGre friction (10), u = -L x + F_hat, observer (12) at 1 kHz.

    Returns (max |x| at the end, |z - z_hat| at the end). Plain-float RK4, 5 sub-steps.
    """
    model = LinearModel()
    gain_l = state_feedback_gain(model, 7.0, 0.7, 5.0, 0.7)
    gains = spr_observer_gain(model, gain_l, SIGMA0, SIGMA1, zero=5.0, gain=0.01)
    obs = feedback(k, list(gains))
    l0, l1, l2, l3 = (float(v) for v in gain_l)
    x = [0.1, 0.0, 0.05, 0.0]
    z = 0.0
    n = 5
    dt = H / n

    def f(s: list[float], zz: float, u: float) -> tuple[list[float], float]:
        v = s[1]
        zd = lugre_rhs(v, zz)
        torque = u - (SIGMA0 * zz + SIGMA1 * zd)
        return [v, A23 * s[2] + B21 * torque, s[3], 33.0 * s[2] - 29.0 * torque], zd

    for _ in range(int(seconds / H)):
        u_bar = -(l0 * x[0] + l1 * x[1] + l2 * x[2] + l3 * x[3])
        u = u_bar + obs.step(x, u_bar)
        for _ in range(n):
            k1, q1 = f(x, z, u)
            k2, q2 = f([a + dt / 2 * b for a, b in zip(x, k1, strict=True)], z + dt / 2 * q1, u)
            k3, q3 = f([a + dt / 2 * b for a, b in zip(x, k2, strict=True)], z + dt / 2 * q2, u)
            k4, q4 = f([a + dt * b for a, b in zip(x, k3, strict=True)], z + dt * q3, u)
            x = [a + dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
                 for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)]
            z += dt / 6 * (q1 + 2 * q2 + 2 * q3 + q4)
    zhat = obs.observer_state
    assert zhat is not None
    return max(abs(v) for v in x), abs(z - zhat)


def test_proposition_2_feedback_observer_drives_x_and_error_to_zero() -> None:
    x_ol, err_ol = _closed_loop_run(k=0.0, seconds=12.0)
    x_fb, err_fb = _closed_loop_run(k=100.0, seconds=12.0)
    x_paper, _ = _closed_loop_run(k=1.0, seconds=12.0)  # paper.yaml's k, slower
    # the open-loop observer (11) freezes its error when the arm stops: x keeps an offset
    assert x_ol > 1e-6 and err_ol > 1e-8
    assert x_fb < 1e-6 and err_fb < 1e-8
    assert x_fb < 0.05 * x_ol
    assert x_paper < 0.2 * x_ol


# --- state handling and validation ------------------------------------------------------------

ALL: list[Callable[[], Compensator]] = [
    NoCompensator, lambda: CoulombCompensator(FC, DELTA_V), stiction, lugre,
    lambda: feedback(1.0, [0.1, 0.2, 0.3, 0.4]),
]


@pytest.mark.parametrize('make', ALL)
def test_reset_restores_the_initial_state(make: Callable[[], Compensator]) -> None:
    c = make()
    x = [0.1, 0.2, 0.01, -0.1]
    first = c.step(x, 0.1)
    for _ in range(50):
        c.step([0.0, 0.5, 0.0, 0.0], 0.3)
    c.reset()
    assert c.observer_state in (None, 0.0)
    assert c.step(x, 0.1) == first


@pytest.mark.parametrize('make', ALL)
@pytest.mark.parametrize('bad_x, bad_u', [
    ([0.0, float('nan'), 0.0, 0.0], 0.0), ([0.0, 0.0, float('inf'), 0.0], 0.0),
    ([0.0, 0.1, 0.0], 0.0), ([0.0, 0.1, 0.0, 0.0, 0.0], 0.0), ([0.0, 0.1, 0.0, 0.0], math.nan),
    ([float('-inf'), 0.1, 0.0, 0.0], 0.0), (np.array([0.0, 0.1, 0.0, np.nan]), 0.0),
])
def test_bad_input_raises_and_keeps_the_state(make: Callable[[], Compensator],
                                              bad_x: list[float], bad_u: float) -> None:
    c, ref = make(), make()
    for comp in (c, ref):
        comp.step([0.0, 0.3, 0.0, 0.0], 0.0)
    before = c.observer_state
    with pytest.raises(InputError):
        c.step(bad_x, bad_u)
    assert c.observer_state == before
    assert c.step([0.0, -0.1, 0.01, 0.0], 0.05) == ref.step([0.0, -0.1, 0.01, 0.0], 0.05)


def test_numpy_state_is_accepted() -> None:
    c = lugre()
    assert c.step(np.array([0.0, 0.2, 0.0, 0.0]), np.float64(0.0)) == pytest.approx(SIGMA1 * 0.2)


@pytest.mark.parametrize('make, name, allowed', [
    (lambda: CoulombCompensator(-0.1, DELTA_V), 'fc', '[0, inf)'),
    (lambda: CoulombCompensator(FC, 0.0), 'delta_v', '(0, inf)'),
    (lambda: CoulombCompensator(FC, -1.0), 'delta_v', '(0, inf)'),
    (lambda: StictionCompensator(FC, 0.2, THRESHOLD, A23, B21), 'fs', '[fc, inf)'),
    (lambda: StictionCompensator(FC, FS, -0.01, A23, B21), 'velocity_threshold', '[0, inf)'),
    (lambda: StictionCompensator(FC, FS, THRESHOLD, A23, 0.0), 'b21', '(0, inf)'),
    (lambda: LuGreObserver(ALPHA0, ALPHA1, -80.0, SIGMA1, VS, 0.0, H), 'sigma0', '(0, inf)'),
    (lambda: LuGreObserver(0.0, ALPHA1, SIGMA0, SIGMA1, VS, 0.0, H), 'alpha0', '(0, inf)'),
    (lambda: LuGreObserver(ALPHA0, -0.1, SIGMA0, SIGMA1, VS, 0.0, H), 'alpha1', '[0, inf)'),
    (lambda: LuGreObserver(ALPHA0, ALPHA1, SIGMA0, -1.0, VS, 0.0, H), 'sigma1', '[0, inf)'),
    (lambda: LuGreObserver(ALPHA0, ALPHA1, SIGMA0, SIGMA1, 0.0, 0.0, H),
     'stribeck_velocity', '(0, inf)'),
    (lambda: LuGreObserver(ALPHA0, ALPHA1, SIGMA0, SIGMA1, VS, -1.0, H), 'epsilon', '[0, inf)'),
    (lambda: LuGreObserver(ALPHA0, ALPHA1, SIGMA0, SIGMA1, VS, 0.0, 0.0), 'period', '(0, inf)'),
    (lambda: LuGreObserver(ALPHA0, ALPHA1, math.nan, SIGMA1, VS, 0.0, H), 'sigma0', 'finite'),
    (lambda: feedback(-1.0, [0.0] * 4), 'k', '[0, inf)'),
    (lambda: feedback(1.0, [0.0] * 3), 'K', '4 values'),
    (lambda: feedback(1.0, [0.0, math.inf, 0.0, 0.0]), 'K[1]', 'finite'),
])
def test_bad_parameters_are_named_with_their_range(make: Callable[[], object], name: str,
                                                    allowed: str) -> None:
    with pytest.raises(ParameterError) as info:
        make()
    message = str(info.value)
    assert message.startswith(name) and allowed in message


def test_step_is_cheap() -> None:
    # CPU time of this process (another job on the machine does not count), a loose bound
    # far below the 1 ms period; the figure is printed
    c = feedback(1.0, [0.1, 0.2, 0.3, 0.4])
    x = [0.01, 0.2, 0.001, -0.01]
    n = 20000
    t0 = time.process_time()
    for _ in range(n):
        c.step(x, 0.1)
    per_call = (time.process_time() - t0) / n
    print(f'\nLuGre feedback step: {per_call * 1e6:.2f} us of CPU per call')
    assert per_call < 50e-6


# --- from parameters --------------------------------------------------------------------------

@pytest.mark.parametrize('method, cls', [
    ('none', NoCompensator), ('coulomb', CoulombCompensator), ('stiction', StictionCompensator),
    ('lugre', LuGreObserver), ('lugre_feedback', LuGreFeedbackObserver),
])
def test_from_params_builds_each_method(method: str, cls: type[Compensator]) -> None:
    values = resolve('friction_compensator', {'method': method})
    gain_l = state_feedback_gain(LinearModel(), 7.0, 0.7, 5.0, 0.7)
    c = compensator_from_params(values, gain_l)
    assert type(c) is cls and c.name == method


def test_from_params_uses_the_paper_values() -> None:
    gain_l = state_feedback_gain(LinearModel(), 7.0, 0.7, 5.0, 0.7)
    c = compensator_from_params(resolve('friction_compensator', {'method': 'lugre'}), gain_l)
    assert isinstance(c, LuGreObserver)
    assert (c.alpha0, c.alpha1, c.sigma0, c.sigma1, c.epsilon, c.period) == (
        ALPHA0, ALPHA1, SIGMA0, SIGMA1, 0.0, H)
    s = compensator_from_params(resolve('friction_compensator', {'method': 'stiction'}), gain_l)
    assert isinstance(s, StictionCompensator)
    assert (s.fc, s.fs, s.a23, s.b21) == (FC, FS, A23, B21)


def test_from_params_designs_k_or_checks_an_explicit_one() -> None:
    model = LinearModel()
    gain_l = state_feedback_gain(model, 7.0, 0.7, 5.0, 0.7)
    defaults = resolve('friction_compensator', {'method': 'lugre_feedback'})
    designed = robust_observer_gain(model, gain_l, SIGMA0, SIGMA1,
                                    gain=float(defaults['lugre.spr_gain']),
                                    uncertainty=float(defaults['lugre.spr_uncertainty']))
    c = compensator_from_params(defaults, gain_l)
    assert isinstance(c, LuGreFeedbackObserver)
    np.testing.assert_allclose(c.K, designed, rtol=1e-12)
    cancelling = compensator_from_params(resolve('friction_compensator', {
        'method': 'lugre_feedback', 'lugre.spr_design': 'cancel', 'lugre.spr_gain': 0.01}),
        gain_l)
    assert isinstance(cancelling, LuGreFeedbackObserver)
    np.testing.assert_allclose(cancelling.K, spr_observer_gain(
        model, gain_l, SIGMA0, SIGMA1, zero=5.0, gain=0.01), rtol=1e-12)
    ok = resolve('friction_compensator', {'method': 'lugre_feedback',
                                          'lugre.K': [float(v) for v in designed]})
    assert isinstance(compensator_from_params(ok, gain_l), LuGreFeedbackObserver)
    bad = resolve('friction_compensator', {'method': 'lugre_feedback',
                                           'lugre.K': [-float(v) for v in designed]})
    with pytest.raises(SPRError, match='lugre.K'):
        compensator_from_params(bad, gain_l)


# --- asymmetric levels (paper 5.6) -----------------------------------------------------------

def _sequence(n: int = 400) -> list[tuple[list[float], float]]:
    rng = np.random.default_rng(3)
    return [([float(rng.normal(0, 0.1)), float(rng.normal(0, 0.3)),
              float(rng.normal(0, 0.01)), float(rng.normal(0, 0.1))],
             float(rng.normal(0, 0.1))) for _ in range(n)]


@pytest.mark.parametrize('method', ['coulomb', 'stiction', 'lugre', 'lugre_feedback'])
def test_equal_per_direction_levels_are_bit_identical_to_the_symmetric_default(
        method: str) -> None:
    gain_l = state_feedback_gain(LinearModel(), 7.0, 0.7, 5.0, 0.7)
    sym = compensator_from_params(resolve('friction_compensator', {'method': method}), gain_l)
    dirs = compensator_from_params(resolve('friction_compensator', {
        'method': method, 'coulomb.fc_dir': [FC, FC], 'stiction.fs_dir': [FS, FS],
        'lugre.alpha0_dir': [ALPHA0, ALPHA0], 'lugre.alpha1_dir': [ALPHA1, ALPHA1]}), gain_l)
    for x, u_bar in _sequence():
        assert sym.step(x, u_bar) == dirs.step(x, u_bar)


def test_per_direction_levels_act_in_their_direction() -> None:
    gain_l = state_feedback_gain(LinearModel(), 7.0, 0.7, 5.0, 0.7)

    def build(method: str) -> Any:
        return compensator_from_params(resolve('friction_compensator', {
            'method': method, 'coulomb.fc_dir': [0.25, 0.19], 'stiction.fs_dir': [0.31, 0.25],
            'lugre.alpha0_dir': [0.25, 0.19], 'lugre.alpha1_dir': [0.06, 0.06]}), gain_l)

    c = build('coulomb')
    assert c.step([0, 1.0, 0, 0], 0.0) == 0.25 and c.step([0, -1.0, 0, 0], 0.0) == -0.19
    s = build('stiction')
    assert s.step([0, 0.0, 0, 0], 0.1) == 0.31 and s.step([0, 0.0, 0, 0], -0.1) == -0.25
    assert s.step([0, -1.0, 0, 0], 0.0) == -0.19
    lg = build('lugre')
    assert lg.g(2.0) == pytest.approx(0.25, abs=1e-6)
    assert lg.g(-2.0) == pytest.approx(0.19, abs=1e-6)
    # steady sliding: F_hat settles at g(v) sign(v) per direction
    for v, level in ((0.5, 0.25), (-0.5, -0.19)):
        lg.reset()
        for _ in range(3000):
            f = lg.step([0, v, 0, 0], 0.0)
        assert f == pytest.approx(level + SIGMA1 * 0.0, abs=2e-3)


def test_per_direction_stiction_below_coulomb_is_refused() -> None:
    gain_l = state_feedback_gain(LinearModel(), 7.0, 0.7, 5.0, 0.7)
    with pytest.raises(ParameterError, match='fs_neg'):
        compensator_from_params(resolve('friction_compensator', {
            'method': 'stiction', 'coulomb.fc_dir': [0.2, 0.3], 'stiction.fs_dir': [0.3, 0.25]}),
            gain_l)
