"""The theta filter / differentiator against its continuous transfer function."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal as sig
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from furuta_core.errors import InputError, ParameterError
from furuta_core.filters import ThetaFilter
from furuta_core.params import resolve

H = 1e-3
FloatArray = NDArray[np.float64]
HOLDS = ('zoh', 'foh')


def _continuous(wc: float, zeta: float) -> tuple[FloatArray, FloatArray, FloatArray,
                                                    FloatArray]:
    """State space of the continuous filter with both states as outputs."""
    a = np.array([[0.0, 1.0], [-wc * wc, -2.0 * zeta * wc]])
    b = np.array([[0.0], [wc * wc]])
    return a, b, np.eye(2), np.zeros((2, 1))


def _run(f: ThetaFilter, u: FloatArray) -> FloatArray:
    return np.array([f.step(float(v)) for v in u])


def _magnitude(wc: float, zeta: float, w: float) -> float:
    return wc * wc / math.hypot(wc * wc - w * w, 2 * zeta * wc * w)


def _fit(t: FloatArray, y: FloatArray, w: float) -> tuple[float, float]:
    """Amplitude and phase (rad) of y ~ amp sin(w t + phase), least squares."""
    m = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    (s, c, _), *_ = np.linalg.lstsq(m, y, rcond=None)
    return float(math.hypot(s, c)), float(math.atan2(c, s))


@pytest.mark.parametrize('hold', HOLDS)
def test_unit_dc_gain(hold: str) -> None:
    f = ThetaFilter(100.0, 0.7, H, hold=hold)
    f.reset(0.0)
    for _ in range(500):
        y = f.step(0.3)
    assert y[0] == pytest.approx(0.3, abs=1e-12)
    assert y[1] == pytest.approx(0.0, abs=1e-10)
    (a, p, n) = f.matrices
    # (theta, 0) is an equilibrium for a constant theta: rows of [I - Ad | Bp + Bn]
    assert 1 - a[0][0] == pytest.approx(p[0] + n[0], abs=1e-14)
    assert a[1][0] == pytest.approx(-(p[1] + n[1]), rel=1e-12)


@pytest.mark.parametrize('hold', HOLDS)
def test_first_step_has_no_start_transient(hold: str) -> None:
    f = ThetaFilter(100.0, 0.7, H, hold=hold)
    primed = [f.primed]
    assert f.step(0.2) == pytest.approx((0.2, 0.0), abs=1e-15)
    primed.append(f.primed)
    assert primed == [False, True]
    for _ in range(50):
        y = f.step(0.2)
    assert y == pytest.approx((0.2, 0.0), abs=1e-12)
    f.reset()                                   # un-primed again: starts at its input
    assert f.step(-0.1) == pytest.approx((-0.1, 0.0), abs=1e-15)
    f.reset(0.05)                               # explicit state
    assert f.state == (0.05, 0.0)
    assert f.step(0.05) == pytest.approx((0.05, 0.0), abs=1e-15)


@pytest.mark.parametrize('wc, zeta', [(100.0, 0.7), (30.0, 1.0), (300.0, 0.4)])
def test_ramp_slope_is_returned_as_derivative(wc: float, zeta: float) -> None:
    slope = 2.0
    n = 3000
    for hold in HOLDS:
        f = ThetaFilter(wc, zeta, H, hold=hold)
        f.reset(0.0)
        for k in range(1, n + 1):
            y = f.step(slope * k * H)
        t = n * H
        if hold == 'foh':
            assert y[1] == pytest.approx(slope, rel=1e-10)
            # steady ramp error of a 2nd-order low-pass: 2 zeta / wc * slope
            assert y[0] == pytest.approx(slope * (t - 2 * zeta / wc), abs=1e-10)
        else:
            assert y[1] == pytest.approx(slope * (1 - (wc * H) ** 2 / 12), rel=0.02 * (wc * H)
                                         ** 2)
            assert abs(y[1] - slope) <= slope * (wc * H) ** 2 / 12 * 1.05
            # half a sample ahead of the continuous filter
            assert y[0] == pytest.approx(slope * (t + H / 2 - 2 * zeta / wc), abs=slope * H
                                         * (wc * H) ** 2)


def _smooth(t: FloatArray) -> FloatArray:
    out: FloatArray = (0.1 * np.sin(13.0 * t) ** 2 + 0.02 * np.sin(71.0 * t)
                       - 0.03 * (1 - np.cos(5 * t)))
    return out


@pytest.mark.parametrize('wc, zeta', [(100.0, 0.7), (50.0, 0.3), (500.0, 1.2)])
def test_discrete_equals_lsim_of_the_continuous_filter(wc: float, zeta: float) -> None:
    t = np.arange(0.0, 0.6, H)
    u = _smooth(t)
    sys = _continuous(wc, zeta)
    # triangle hold: lsim's default linear interpolation of the input
    _, _, x_foh = sig.lsim(sys, u, t)
    f = ThetaFilter(wc, zeta, H, hold='foh')
    f.reset(0.0)
    assert np.abs(_run(f, u) - x_foh).max() < 1e-10 * max(1.0, wc)
    # zero-order hold: the output of sample k is lsim's state one period later
    _, _, x_zoh = sig.lsim(sys, u, t, interp=False)
    f = ThetaFilter(wc, zeta, H, hold='zoh')
    f.reset(0.0)
    assert np.abs(_run(f, u)[:-1] - x_zoh[1:]).max() < 1e-10 * max(1.0, wc)


def test_zoh_is_half_a_sample_ahead_of_the_smooth_continuous_filter() -> None:
    wc, zeta, fine = 100.0, 0.7, 10
    t = np.arange(0.0, 0.6, H)
    tf = np.arange(0.0, 0.6, H / fine)
    _, _, xc = sig.lsim(_continuous(wc, zeta), _smooth(tf), tf)
    f = ThetaFilter(wc, zeta, H)
    f.reset(0.0)
    y = _run(f, _smooth(t))
    at_sample = xc[::fine][: len(t)]
    half_ahead = xc[fine // 2::fine][: len(t)]
    scale = np.abs(np.diff(at_sample, axis=0)).max(axis=0)      # one-sample change
    err_sample = np.abs(y - at_sample).max(axis=0)
    err_half = np.abs(y - half_ahead).max(axis=0)
    assert np.all(err_sample < 0.6 * scale)       # within the h/2 lead
    assert np.all(err_half < 0.05 * scale)        # and nothing else of order h


@pytest.mark.parametrize('zeta', [0.3, 0.7, 1 / math.sqrt(2), 1.0])
@pytest.mark.parametrize('ratio', [0.3, 1.0, 2.0])
def test_sine_response_follows_the_second_order_formula(zeta: float, ratio: float) -> None:
    wc = 100.0
    w = ratio * wc
    t = np.arange(0.0, 1.0, H)
    f = ThetaFilter(wc, zeta, H, hold='foh')
    f.reset(0.0)
    y = _run(f, 0.01 * np.sin(w * t))
    settled = t > 0.5
    amp, phase = _fit(t[settled], y[settled, 0], w)
    damp, _ = _fit(t[settled], y[settled, 1], w)
    gain = _magnitude(wc, zeta, w)
    # linear interpolation of a sine between samples loses about (w h)^2 / 12
    tol = 5e-4 + (w * H) ** 2 / 10
    assert amp / 0.01 == pytest.approx(gain, rel=tol)
    assert damp / 0.01 == pytest.approx(w * gain, rel=tol)      # derivative: j w H
    expected_phase = -math.atan2(2 * zeta * wc * w, wc * wc - w * w)
    assert phase == pytest.approx(expected_phase, abs=2e-3)


def test_cutoff_attenuation_and_minus_3db() -> None:
    t = np.arange(0.0, 1.0, H)
    settled = t > 0.5
    f = ThetaFilter(100.0, 1 / math.sqrt(2), H)
    assert f.bandwidth == pytest.approx(100.0, rel=1e-12)
    f.reset(0.0)
    amp, phase = _fit(t[settled], _run(f, np.sin(100.0 * t))[settled, 0], 100.0)
    assert 20 * math.log10(amp) == pytest.approx(-3.01, abs=0.02)
    assert phase == pytest.approx(-math.pi / 2 + 100.0 * H / 2, abs=2e-3)   # zoh lead
    paper = ThetaFilter.from_params(resolve('theta_filter'))
    assert paper.bandwidth == pytest.approx(101.005, rel=1e-4)
    paper.reset(0.0)
    amp, _ = _fit(t[settled], _run(paper, np.sin(100.0 * t))[settled, 0], 100.0)
    assert amp == pytest.approx(1 / (2 * 0.7), rel=2e-3)         # |H(j wc)| = 1 / (2 zeta)
    paper.reset(0.0)
    amp, _ = _fit(t[settled], _run(paper, np.sin(paper.bandwidth * t))[settled, 0],
                  paper.bandwidth)
    assert amp == pytest.approx(1 / math.sqrt(2), rel=2e-3)


@pytest.mark.parametrize('hold', HOLDS)
@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_non_finite_input_rejected_state_unchanged(hold: str, bad: float) -> None:
    f = ThetaFilter(100.0, 0.7, H, hold=hold)
    f.reset(0.0)
    for k in range(20):
        f.step(0.01 * k)
    before = f.state
    with pytest.raises(InputError):
        f.step(bad)
    assert f.state == before
    ref = ThetaFilter(100.0, 0.7, H, hold=hold)
    ref.reset(0.0)
    for k in range(21):
        expected = ref.step(0.01 * k)
    assert f.step(0.2) == expected                # continues as if nothing happened
    with pytest.raises(InputError):
        f.reset(bad)


@settings(max_examples=40)
@given(st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=1, max_size=200))
def test_bounded_and_finite(values: list[float]) -> None:
    f = ThetaFilter(100.0, 0.7, H)
    for v in values:
        y0, y1 = f.step(v)
        assert math.isfinite(y0) and math.isfinite(y1)
        assert abs(y0) <= 1.1                    # overshoot of zeta = 0.7 is < 5 %
        assert abs(y1) <= 2 * 100.0 * 1.0 + 1e-9


def test_from_params_uses_the_node_parameters() -> None:
    values = resolve('theta_filter')
    f = ThetaFilter.from_params(values)
    assert (f.cutoff, f.damping, f.period) == (values['cutoff'], values['damping'],
                                               values['period'])
    assert f.hold == 'zoh'
    with pytest.raises(ParameterError, match='damping'):
        ThetaFilter.from_params({'cutoff': 100.0, 'period': 1e-3})


@pytest.mark.parametrize('kwargs, name', [
    ({'cutoff': 0.0}, 'cutoff'), ({'cutoff': -5.0}, 'cutoff'), ({'cutoff': math.nan}, 'cutoff'),
    ({'cutoff': 4000.0}, 'cutoff'),                 # above pi / h: Nyquist
    ({'damping': 0.0}, 'damping'), ({'damping': 11.0}, 'damping'),
    ({'period': 0.0}, 'period'), ({'hold': 'bilinear'}, 'hold')])
def test_bad_parameters_are_named(kwargs: dict[str, object], name: str) -> None:
    args: dict[str, object] = {'cutoff': 100.0, 'damping': 0.7, 'period': H, **kwargs}
    with pytest.raises(ParameterError, match=name) as info:
        ThetaFilter(**args)  # type: ignore[arg-type]
    assert any(word in str(info.value) for word in ('range', 'allowed', 'finite'))
