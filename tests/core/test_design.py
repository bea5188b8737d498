"""Tests of furuta_core.design against the paper's numbers: pole placement (5), G(s) of (14)."""

from __future__ import annotations

import json
from typing import Any

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from furuta_core.design import (
    Design,
    UncertaintyBox,
    closed_loop_poles_from_spec,
    design_from_params,
    observer_transfer,
    require_spr,
    robust_observer_gain,
    robust_spr,
    scale_free_margin,
    spr_check,
    spr_observer_gain,
    state_feedback_gain,
)
from furuta_core.errors import ParameterError, SPRError
from furuta_core.model import LinearModel

# The paper's design (5.1, 5.5).
W1, Z1, W2, Z2 = 7.0, 0.7, 5.0, 0.7
SIGMA0, SIGMA1 = 80.0, 1.5
ZERO, GAIN = 5.0, 0.01  # paper.yaml lugre.spr_zero, lugre.spr_gain


@pytest.fixture
def model() -> LinearModel:
    return LinearModel()


@pytest.fixture
def gain_l(model: LinearModel) -> np.ndarray:
    return state_feedback_gain(model, W1, Z1, W2, Z2)


@pytest.fixture
def gain_k(model: LinearModel, gain_l: np.ndarray) -> np.ndarray:
    return spr_observer_gain(model, gain_l, SIGMA0, SIGMA1, zero=ZERO, gain=GAIN)


def g_direct(model: LinearModel, gain_l: np.ndarray, gain_k: np.ndarray,
             w: float) -> complex:
    """G(jw) of (14) straight from the matrices: K (jwI - A + BL)^{-1} B (sigma1 jw + sigma0)."""
    s = 1j * w
    acl = model.A - model.B @ gain_l.reshape(1, 4)
    x = np.linalg.solve(s * np.eye(4) - acl, model.B[:, 0])
    return complex(gain_k @ x * (SIGMA1 * s + SIGMA0))


def numerator_matrix(model: LinearModel, gain_l: np.ndarray) -> np.ndarray:
    """Rows: coefficients (s^3..s^0) of e_i adj(sI - Acl) B, via control.ss2tf (independent)."""
    acl = model.A - model.B @ gain_l.reshape(1, 4)
    den = np.poly(acl)
    rows = []
    for i in range(4):
        c = np.zeros((1, 4))
        c[0, i] = 1.0
        tf = control.ss2tf(acl, model.B, c, np.zeros((1, 1)))
        num = np.asarray(tf.num[0][0], dtype=float)
        tf_den = np.asarray(tf.den[0][0], dtype=float)
        # bring to the monic det(sI - Acl) denominator, pad to 4 coefficients
        scale = den[0] / tf_den[0]
        num = num * scale
        num = np.concatenate([np.zeros(4 - num.size), num]) if num.size < 4 else num[-4:]
        rows.append(num)
    return np.array(rows)


# --- pole placement (4)-(5) ---------------------------------------------------------------

def test_poles_from_spec_are_roots_of_5() -> None:
    poles = closed_loop_poles_from_spec(W1, Z1, W2, Z2)
    expected = np.polymul([1, 2 * Z1 * W1, W1**2], [1, 2 * Z2 * W2, W2**2])
    np.testing.assert_allclose(np.real(np.poly(poles)), expected, rtol=1e-12)
    np.testing.assert_allclose(np.abs(poles), [W1, W1, W2, W2], rtol=1e-12)
    np.testing.assert_allclose(-poles.real / np.abs(poles), [Z1, Z1, Z2, Z2], rtol=1e-12)


def test_state_feedback_places_paper_poles(model: LinearModel, gain_l: np.ndarray) -> None:
    eig = np.linalg.eigvals(model.A - model.B @ gain_l.reshape(1, 4))
    wanted = closed_loop_poles_from_spec(W1, Z1, W2, Z2)
    np.testing.assert_allclose(np.sort_complex(eig), np.sort_complex(wanted), atol=1e-9)
    # characteristic polynomial of A - BL is exactly (5)
    expected = np.polymul([1, 2 * Z1 * W1, W1**2], [1, 2 * Z2 * W2, W2**2])
    np.testing.assert_allclose(np.real(np.poly(eig)), expected, rtol=1e-9)


def test_sign_convention_u_bar_is_minus_lx(model: LinearModel, gain_l: np.ndarray) -> None:
    # with u_bar = -L x the loop is A - BL (Hurwitz); the opposite sign would be unstable
    assert np.max(np.linalg.eigvals(model.A - model.B @ gain_l.reshape(1, 4)).real) < 0
    assert np.max(np.linalg.eigvals(model.A + model.B @ gain_l.reshape(1, 4)).real) > 0
    # and a simulated loop with u_bar = -L x decays from a tilted pendulum
    sys = control.ss(model.A - model.B @ gain_l.reshape(1, 4), model.B, np.eye(4),
                     np.zeros((4, 1)))
    t = np.linspace(0.0, 5.0, 501)
    resp = control.initial_response(sys, T=t, X0=[0.0, 0.0, 0.05, 0.0])
    assert np.max(np.abs(resp.states[:, -1])) < 1e-3 * 0.05


def test_paper_gain_regression(gain_l: np.ndarray, model: LinearModel) -> None:
    # Ackermann gives the same unique single-input gain
    acker = np.asarray(control.acker(model.A, model.B, closed_loop_poles_from_spec(
        W1, Z1, W2, Z2))).reshape(4)
    np.testing.assert_allclose(gain_l, acker, rtol=1e-9)
    np.testing.assert_allclose(gain_l, [-1.0506003, -0.5042882, -7.6854143, -1.3618265],
                               rtol=1e-6)


@pytest.mark.parametrize('w1, z1, w2, z2', [
    (6.0, 0.8, 6.0, 0.8),                    # repeated: control.place refuses
    (2.0, 0.375, 2.0000000000000004, 0.375),  # nearly repeated: place is silently wrong
])
def test_repeated_poles_fall_back_to_ackermann(model: LinearModel, w1: float, z1: float,
                                               w2: float, z2: float) -> None:
    gain = state_feedback_gain(model, w1, z1, w2, z2)
    eig = np.linalg.eigvals(model.A - model.B @ gain.reshape(1, 4))
    np.testing.assert_allclose(
        np.real(np.poly(eig)),
        np.polymul([1, 2 * z1 * w1, w1**2], [1, 2 * z2 * w2, w2**2]), rtol=1e-6)


@settings(max_examples=60, deadline=None)
@given(w1=st.floats(0.5, 50.0), z1=st.floats(0.1, 2.0), w2=st.floats(0.5, 50.0),
       z2=st.floats(0.1, 2.0))
def test_state_feedback_places_any_spec(w1: float, z1: float, w2: float, z2: float) -> None:
    model = LinearModel()
    gain = state_feedback_gain(model, w1, z1, w2, z2)
    got = np.real(np.poly(model.A - model.B @ gain.reshape(1, 4)))
    wanted = np.polymul([1, 2 * z1 * w1, w1**2], [1, 2 * z2 * w2, w2**2])
    np.testing.assert_allclose(got, wanted, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize('bad', [dict(omega1=0.0), dict(zeta2=-0.1), dict(omega2=float('nan'))])
def test_pole_spec_rejects_bad_values(model: LinearModel, bad: dict[str, float]) -> None:
    args = dict(omega1=W1, zeta1=Z1, omega2=W2, zeta2=Z2) | bad
    name = next(iter(bad))
    with pytest.raises(ParameterError, match=name):
        state_feedback_gain(model, **args)


# --- G(s) of (14) ---------------------------------------------------------------------------

def test_observer_transfer_matches_matrix_expression(model: LinearModel, gain_l: np.ndarray,
                                                     gain_k: np.ndarray) -> None:
    g = observer_transfer(model, gain_l, gain_k, SIGMA0, SIGMA1)
    for w in (0.0, 0.3, 3.57, 7.0, 40.0, 1e3):
        np.testing.assert_allclose(complex(g(1j * w)), g_direct(model, gain_l, gain_k, w),
                                   rtol=1e-9, atol=1e-12)
    # G(inf) = sigma1 K B
    g_inf = complex(g(1j * 1e9))
    np.testing.assert_allclose(g_inf.real, SIGMA1 * float(gain_k @ model.B[:, 0]), rtol=1e-6)


def test_observer_transfer_is_14_in_the_papers_form(model: LinearModel, gain_l: np.ndarray,
                                                    gain_k: np.ndarray) -> None:
    # (14): K (sI - A)^{-1} B (sigma1 s + sigma0) / (1 + L (sI - A)^{-1} B)
    ol = np.linalg.solve
    for w in (0.5, 2.0, 20.0):
        s = 1j * w
        r = ol(s * np.eye(4) - model.A, model.B[:, 0])
        paper = gain_k @ r * (SIGMA1 * s + SIGMA0) / (1.0 + gain_l @ r)
        np.testing.assert_allclose(paper, g_direct(model, gain_l, gain_k, w), rtol=1e-9)


# --- the designed K (Proposition 1) ---------------------------------------------------------

def test_designed_k_solves_the_numerator_equation(model: LinearModel, gain_l: np.ndarray,
                                                  gain_k: np.ndarray) -> None:
    target = GAIN * np.polymul([1, 2 * Z1 * W1, W1**2], [1, ZERO])
    np.testing.assert_allclose(gain_k @ numerator_matrix(model, gain_l), target, rtol=1e-8,
                               atol=1e-12)
    np.testing.assert_allclose(float(gain_k @ model.B[:, 0]), GAIN, rtol=1e-12)


def test_designed_g_is_first_order_over_remaining_pair(model: LinearModel, gain_l: np.ndarray,
                                                       gain_k: np.ndarray) -> None:
    # after cancelling s^2 + 2 z1 w1 s + w1^2: G = gain (s + zero)(sigma1 s + sigma0)/(s^2 + ..)
    for w in (0.0, 1.0, 5.0, 33.0, 500.0):
        s = 1j * w
        reduced = GAIN * (s + ZERO) * (SIGMA1 * s + SIGMA0) / (s * s + 2 * Z2 * W2 * s + W2**2)
        np.testing.assert_allclose(g_direct(model, gain_l, gain_k, w), reduced, rtol=1e-8)


def test_designed_k_is_spr(model: LinearModel, gain_l: np.ndarray, gain_k: np.ndarray) -> None:
    report = require_spr(model, gain_l, gain_k, SIGMA0, SIGMA1)
    assert report.is_spr and report.stable
    assert report.min_real > 0
    # Re G(jw) = gain (w1^2... ) closed form: gain (10000 + 175 y + 1.5 y^2)/(625 - y + y^2)
    for w in (0.0, 0.1, 1.0, 3.0, 5.0, 7.0, 10.0, 50.0, 1e3, 1e5):
        re = g_direct(model, gain_l, gain_k, w).real
        y = w * w
        np.testing.assert_allclose(re, GAIN * (10000 + 175 * y + 1.5 * y * y)
                                   / (625 - y + y * y), rtol=1e-8)
        assert re > 0
    # the infimum is G(inf) = sigma1 K B = 0.015, reached as w -> inf
    np.testing.assert_allclose(report.g_infinity, SIGMA1 * GAIN, rtol=1e-9)
    np.testing.assert_allclose(report.min_real, SIGMA1 * GAIN, rtol=1e-9)
    assert report.argmin_omega == np.inf
    np.testing.assert_allclose(report.g_zero, GAIN * ZERO * SIGMA0 / W2**2, rtol=1e-9)


def _k_for_numerator(model: LinearModel, gain_l: np.ndarray, target: np.ndarray) -> np.ndarray:
    return np.linalg.solve(numerator_matrix(model, gain_l).T, target)


def test_minus_k_fails(model: LinearModel, gain_l: np.ndarray, gain_k: np.ndarray) -> None:
    report = spr_check(model, gain_l, -gain_k, SIGMA0, SIGMA1)
    assert not report.is_spr
    assert report.g_infinity < 0
    assert 'G(inf)' in report.reason
    with pytest.raises(SPRError, match='G\\(inf\\)'):
        require_spr(model, gain_l, -gain_k, SIGMA0, SIGMA1)


def test_k_with_negative_dc_gain_fails(model: LinearModel, gain_l: np.ndarray) -> None:
    # K B > 0 but a right-half-plane zero: G(0) < 0
    k_bad = _k_for_numerator(model, gain_l, GAIN * np.polymul([1, 9.8, 49], [1, -5.0]))
    assert float(k_bad @ model.B[:, 0]) > 0
    assert g_direct(model, gain_l, k_bad, 0.0).real < 0
    report = spr_check(model, gain_l, k_bad, SIGMA0, SIGMA1)
    assert not report.is_spr and report.g_infinity > 0
    assert report.min_real < 0 and 'Re G(jw)' in report.reason
    with pytest.raises(SPRError, match='Re G'):
        require_spr(model, gain_l, k_bad, SIGMA0, SIGMA1)


def test_k_with_lightly_damped_zeros_fails_even_off_grid(model: LinearModel,
                                                         gain_l: np.ndarray) -> None:
    # zeros at 20 rad/s, zeta 0.02 (no pole cancelled): Re G(jw) < 0 for w in about 4.5..20
    k_bad = _k_for_numerator(model, gain_l, GAIN * np.polymul([1, 0.8, 400], [1, 5.0]))
    w = np.linspace(0.1, 100.0, 100001)
    re = np.array([g_direct(model, gain_l, k_bad, wi).real for wi in w])
    assert re.min() < 0  # independent evidence that this K is not SPR
    w_min = w[int(np.argmin(re))]
    for grid in (None, [1.0, 100.0]):  # the second grid misses the negative band entirely
        report = spr_check(model, gain_l, k_bad, SIGMA0, SIGMA1, omega_grid=grid)
        assert not report.is_spr
        assert report.min_real < 0
        np.testing.assert_allclose(report.argmin_omega, w_min, rtol=1e-4)
        np.testing.assert_allclose(report.min_real, re.min(), rtol=1e-6)


def test_unstable_loop_fails(model: LinearModel, gain_k: np.ndarray) -> None:
    report = spr_check(model, np.zeros(4), gain_k, SIGMA0, SIGMA1)
    assert not report.stable and not report.is_spr
    assert 'Hurwitz' in report.reason


def test_malformed_k_raises_parameter_error(model: LinearModel, gain_l: np.ndarray) -> None:
    with pytest.raises(ParameterError, match='K'):
        spr_check(model, gain_l, [1.0, 2.0], SIGMA0, SIGMA1)
    with pytest.raises(ParameterError, match='K'):
        spr_check(model, gain_l, [1.0, float('nan'), 0.0, 0.0], SIGMA0, SIGMA1)


@pytest.mark.parametrize('kwargs, name', [(dict(zero=0.0), 'zero'), (dict(gain=-1.0), 'gain')])
def test_spr_gain_rejects_bad_design_values(model: LinearModel, gain_l: np.ndarray,
                                            kwargs: dict[str, Any], name: str) -> None:
    with pytest.raises(ParameterError, match=name):
        spr_observer_gain(model, gain_l, SIGMA0, SIGMA1, **kwargs)


def test_spr_gain_raises_when_the_result_is_not_spr(model: LinearModel) -> None:
    # cancelling a pair that is not a pole of A - BL leaves a G with negative real part
    gain_l = state_feedback_gain(model, W1, Z1, W2, Z2)
    with pytest.raises(SPRError):
        spr_observer_gain(model, gain_l, SIGMA0, SIGMA1, cancel=[0.5j + 2.0, -0.5j + 2.0])


@settings(max_examples=40, deadline=None)
@given(w1=st.floats(2.0, 30.0), z1=st.floats(0.3, 1.0), w2=st.floats(2.0, 30.0),
       z2=st.floats(0.3, 1.0), zero=st.floats(0.5, 50.0))
def test_spr_gain_never_returns_a_non_spr_k(w1: float, z1: float, w2: float, z2: float,
                                             zero: float) -> None:
    model = LinearModel()
    gain_l = state_feedback_gain(model, w1, z1, w2, z2)
    eig = np.linalg.eigvals(model.A - model.B @ gain_l.reshape(1, 4))
    assert np.max(eig.real) < 0
    try:
        k = spr_observer_gain(model, gain_l, SIGMA0, SIGMA1, zero=zero, gain=GAIN)
    except SPRError:
        return
    for w in (0.0, 0.5, 2.0, 10.0, 100.0):
        assert g_direct(model, gain_l, k, w).real > 0
    np.testing.assert_allclose(float(k @ model.B[:, 0]), GAIN, rtol=1e-9)


# --- Design -------------------------------------------------------------------------------

def test_design_from_paper_params() -> None:
    design = design_from_params({})
    assert isinstance(design, Design)
    np.testing.assert_allclose(np.sort_complex(design.poles),
                               np.sort_complex(closed_loop_poles_from_spec(W1, Z1, W2, Z2)),
                               atol=1e-9)
    assert design.spr.is_spr
    d = design.as_dict()
    assert set(d) == {'A', 'B', 'L', 'closed_loop_poles', 'K', 'k', 'KB_k', 'spr_min_real',
                      'spr_scale_free_margin', 'spr_robust_fraction', 'spr_robust',
                      'linearization_max_rel_error'}
    back = json.loads(json.dumps(d))
    assert back == d
    np.testing.assert_array_equal(np.array(d['A']), LinearModel().A)
    np.testing.assert_array_equal(np.array(d['B']), LinearModel().B)
    assert len(d['closed_loop_poles']) == 4 and all(len(p) == 2 for p in d['closed_loop_poles'])
    assert d['spr_min_real'] > 0
    assert d['linearization_max_rel_error'] < 1e-6


def test_design_with_explicit_gains() -> None:
    model = LinearModel()
    gain_l = state_feedback_gain(model, 6.0, 0.7, 4.0, 0.7)
    design = design_from_params({'gain': list(gain_l), 'lugre.K': [0.0, 0.0, 0.0, -1.0]})
    np.testing.assert_allclose(design.L, gain_l)
    # K B = -b41 > 0 but not SPR: reported, not raised
    assert not design.spr.is_spr
    assert design.as_dict()['spr_min_real'] == design.spr.min_real


# --- degenerate inputs inside the documented ranges (numpy raised ValueError) -------------

def _constant_numerator_k(model: LinearModel, gain_l: np.ndarray) -> np.ndarray:
    """K whose K adj(sI - A + B L) B is the constant 1: with sigma1 = 0, G(s) has degree 0."""
    return np.linalg.solve(numerator_matrix(model, gain_l).T, [0.0, 0.0, 0.0, 1.0])


@pytest.mark.parametrize('sigma1', [0.0, SIGMA1])
def test_zero_k_is_reported_not_spr_not_raised(model: LinearModel, gain_l: np.ndarray,
                                               sigma1: float) -> None:
    report = spr_check(model, gain_l, np.zeros(4), SIGMA0, sigma1)
    assert not report.is_spr
    assert 'identically 0' in report.reason
    with pytest.raises(SPRError, match='identically 0'):
        require_spr(model, gain_l, np.zeros(4), SIGMA0, sigma1)


def test_constant_g_with_zero_sigma1_is_checked(model: LinearModel, gain_l: np.ndarray) -> None:
    k = _constant_numerator_k(model, gain_l)
    report = spr_check(model, gain_l, k, SIGMA0, 0.0)
    # G(s) = sigma0 / den(s): G(inf) = 0, so never SPR
    assert not report.is_spr
    assert report.g_infinity == pytest.approx(0.0, abs=1e-12)
    assert report.g_zero == pytest.approx(SIGMA0 / np.poly(
        model.A - model.B @ gain_l.reshape(1, 4))[-1])


@settings(max_examples=60, deadline=None)
@given(k=st.lists(st.sampled_from([0.0, 1e-6, -1e-3, 0.5, -2.0, 1e6]), min_size=4, max_size=4),
       sigma1=st.sampled_from([0.0, 1e-9, 1.5, 1e3]), sigma0=st.sampled_from([1e-6, 80.0, 1e6]))
def test_any_in_range_lugre_values_build_or_raise_furuta_error(k: list[float], sigma1: float,
                                                                sigma0: float) -> None:
    from furuta_core.compensators import compensator_from_params
    from furuta_core.design import gain_from_params
    from furuta_core.errors import FurutaError
    from furuta_core.params import resolve

    values = resolve('friction_compensator', {'method': 'lugre_feedback', 'lugre.K': k,
                                              'lugre.sigma1': sigma1, 'lugre.sigma0': sigma0})
    try:
        compensator_from_params(values, gain_from_params(values))
    except FurutaError as exc:
        assert str(exc)


# --- the robust K: scale-free SPR margin over a model-uncertainty box ------------------------

def g_plant(plant: LinearModel, gain_l: np.ndarray, gain_k: np.ndarray,
            w: np.ndarray) -> np.ndarray:
    """G(jw) of (14) for ``plant`` with the nominal L, straight from the matrices, per w."""
    acl = plant.A - plant.B @ gain_l.reshape(1, 4)
    s = 1j * w
    x = np.linalg.solve(s[:, None, None] * np.eye(4) - acl,
                        np.broadcast_to(plant.B.astype(complex), (w.size, 4, 1)))[..., 0]
    return np.asarray(x @ gain_k * (SIGMA1 * s + SIGMA0))


#: An independent frequency grid (not the design's), with w -> inf approximated by 1e7 rad/s.
DENSE = np.concatenate([[0.0], np.logspace(-3.0, 4.0, 3000), [1e7]])


def test_cancelling_k_has_the_scale_free_margin_of_its_closed_form(
        model: LinearModel, gain_l: np.ndarray, gain_k: np.ndarray) -> None:
    # G = 0.01 (s + 5)(1.5 s + 80) / (s^2 + 7 s + 25): min Re = 0.015 (w -> inf), max |G| = G(0)
    g = g_plant(model, gain_l, gain_k, DENSE)
    expected = GAIN * SIGMA1 / np.max(np.abs(g))
    margin = scale_free_margin(model, gain_l, gain_k, SIGMA0, SIGMA1)
    np.testing.assert_allclose(margin, expected, rtol=1e-4)
    np.testing.assert_allclose(margin, 0.085, atol=5e-4)   # the figure of the issue


@pytest.mark.parametrize('scale', [1e-4, 0.3, 1.0, 7.0, 1e3])
def test_scale_free_margin_is_invariant_to_the_scale_of_k(
        model: LinearModel, gain_l: np.ndarray, gain_k: np.ndarray, scale: float) -> None:
    robust = robust_observer_gain(model, gain_l, SIGMA0, SIGMA1, gain=1.0)
    for k in (gain_k, robust):
        base = scale_free_margin(model, gain_l, k, SIGMA0, SIGMA1)
        assert base > 0
        np.testing.assert_allclose(scale_free_margin(model, gain_l, scale * k, SIGMA0, SIGMA1),
                                   base, rtol=1e-9)
        assert scale_free_margin(model, gain_l, -scale * k, SIGMA0, SIGMA1) < 0
    # the plain min Re G does scale: it alone says nothing about robustness
    r1 = spr_check(model, gain_l, gain_k, SIGMA0, SIGMA1).min_real
    r2 = spr_check(model, gain_l, scale * gain_k, SIGMA0, SIGMA1).min_real
    np.testing.assert_allclose(r2, scale * r1, rtol=1e-9)


def test_robust_k_is_scaled_to_the_requested_kb_and_stabilises_the_nominal_plant(
        model: LinearModel, gain_l: np.ndarray) -> None:
    for gain in (0.01, 1.0, 20.0):
        k = robust_observer_gain(model, gain_l, SIGMA0, SIGMA1, gain=gain)
        np.testing.assert_allclose(float(k @ model.B[:, 0]), gain, rtol=1e-12)
        assert require_spr(model, gain_l, k, SIGMA0, SIGMA1).stable
    assert np.max(np.linalg.eigvals(model.A - model.B @ gain_l.reshape(1, 4)).real) < 0


def test_robust_k_keeps_g_spr_over_the_box_fraction_it_claims(
        model: LinearModel, gain_l: np.ndarray, gain_k: np.ndarray) -> None:
    robust = robust_observer_gain(model, gain_l, SIGMA0, SIGMA1, gain=1.0, uncertainty=0.2)
    box = UncertaintyBox(0.2, 5)
    report = robust_spr(model, gain_l, robust, SIGMA0, SIGMA1, box)
    assert report.grid_plants == 625 and report.vertex_plants == 16
    # independent count: stable A_p - B_p L and Re G_p(jw) > 0 on a grid of our own
    stabilised = spr = 0
    margins = []
    for plant in box.plants(model):
        if np.max(np.linalg.eigvals(plant.A - plant.B @ gain_l.reshape(1, 4)).real) >= 0:
            continue
        stabilised += 1
        g = g_plant(plant, gain_l, robust, DENSE)
        margins.append(float(np.min(g.real) / np.max(np.abs(g))))
        spr += margins[-1] > 0
    assert report.grid_stabilised == stabilised
    # the dense grid can only miss a negative dip, never invent one
    assert spr >= report.grid_spr
    assert report.fraction >= 0.95 and spr / stabilised >= 0.95
    # the K that cancels the fast pole pair is fragile on the same box (the issue: 394/560)
    fragile = robust_spr(model, gain_l, gain_k, SIGMA0, SIGMA1, box)
    assert fragile.grid_stabilised == stabilised
    assert fragile.fraction < 0.8 < report.fraction
    assert report.nominal_margin > 2 * fragile.nominal_margin
    # every vertex L stabilises stays SPR, with a positive worst-case margin over them
    assert report.vertex_spr == report.vertex_stabilised > 0


@pytest.mark.parametrize('b21, b41', [(1.2, 1.0), (1.0, 0.8)])
def test_robust_k_survives_the_single_coefficient_changes_that_break_the_cancelling_k(
        model: LinearModel, gain_l: np.ndarray, gain_k: np.ndarray, b21: float,
        b41: float) -> None:
    plant = LinearModel(b21=model.b21 * b21, b41=model.b41 * b41)
    robust = robust_observer_gain(model, gain_l, SIGMA0, SIGMA1)
    assert not spr_check(plant, gain_l, gain_k, SIGMA0, SIGMA1).is_spr
    assert spr_check(plant, gain_l, robust, SIGMA0, SIGMA1).is_spr


def test_robust_design_refuses_degenerate_inputs(model: LinearModel,
                                                 gain_l: np.ndarray) -> None:
    with pytest.raises(ParameterError, match='sigma1'):
        robust_observer_gain(model, gain_l, SIGMA0, 0.0)
    with pytest.raises(ParameterError, match='gain'):
        robust_observer_gain(model, gain_l, SIGMA0, SIGMA1, gain=0.0)
    with pytest.raises(ParameterError, match='uncertainty'):
        robust_observer_gain(model, gain_l, SIGMA0, SIGMA1, uncertainty=0.95)
    with pytest.raises(ParameterError, match='K'):
        scale_free_margin(model, gain_l, np.zeros(4), SIGMA0, SIGMA1)
    with pytest.raises(ParameterError, match='points'):
        UncertaintyBox(0.2, 1)
    with pytest.raises(SPRError, match='Hurwitz'):
        robust_observer_gain(model, np.zeros(4), SIGMA0, SIGMA1)


def test_design_reports_the_robust_k_by_default() -> None:
    d = design_from_params({}, UncertaintyBox(0.2, 3)).as_dict()
    model = LinearModel()
    np.testing.assert_allclose(d['KB_k'], float(np.array(d['K']) @ model.B[:, 0]) * d['k'])
    assert d['spr_scale_free_margin'] > 0.2
    box = d['spr_robust']
    assert box['grid_plants'] == 81 and box['grid_stabilised'] > 0
    assert d['spr_robust_fraction'] == box['grid_spr'] / box['grid_stabilised']
    cancel = design_from_params({'lugre.spr_design': 'cancel'}, UncertaintyBox(0.2, 3))
    assert cancel.robust.nominal_margin < d['spr_scale_free_margin']
