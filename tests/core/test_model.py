"""The linear model (2) and the nonlinear Furuta model that must linearise to it."""

from __future__ import annotations

import numpy as np
import pytest

from furuta_core.errors import ParameterError
from furuta_core.model import (
    FurutaConstants,
    LinearModel,
    linearization_max_rel_error,
    numerical_linearization,
)


def test_linear_model_has_the_papers_numbers_and_eigenvalues() -> None:
    lin = LinearModel()
    assert lin.A[1, 2] == -11.0 and lin.A[3, 2] == 33.0
    assert lin.B[1, 0] == 45.0 and lin.B[3, 0] == -29.0
    eig = np.sort_complex(np.linalg.eigvals(lin.A))
    # the paper: the eigenvalues of A are {0, 0, +-sqrt(a43)}
    np.testing.assert_allclose(eig, np.sort_complex([-np.sqrt(33.0), 0, 0, np.sqrt(33.0)]),
                               atol=1e-7)
    assert lin.is_controllable()
    assert np.linalg.matrix_rank(lin.controllability_matrix()) == 4


@pytest.mark.parametrize('coeffs', [(-11.0, 33.0, 45.0, -29.0), (-5.0, 20.0, 60.0, -20.0),
                                    (-30.0, 50.0, 10.0, -3.0)])
def test_nonlinear_model_linearises_to_2_within_1e_6(coeffs: tuple[float, ...]) -> None:
    lin = LinearModel(*coeffs)
    a, b = numerical_linearization(FurutaConstants.from_linear(lin))
    np.testing.assert_allclose(a, lin.A, rtol=1e-6, atol=1e-6 * 33)
    np.testing.assert_allclose(b, lin.B, rtol=1e-6, atol=1e-6 * 45)
    assert linearization_max_rel_error(lin) < 1e-6


def test_lumped_constants_are_physical() -> None:
    k = FurutaConstants.from_linear(LinearModel())
    assert k.j0 > 0 and k.j1 > 0 and k.c > 0 and k.g > 0
    assert k.j0 * k.j1 - k.c ** 2 > 0      # positive-definite inertia matrix
    # eigenfrequency of the hanging pendulum with the arm free: sqrt(a43) ~ 5.7 rad/s (5.1)
    assert np.sqrt(33.0) == pytest.approx(5.74, abs=0.01)


def test_inertia_terms_depend_on_theta() -> None:
    k = FurutaConstants.from_linear(LinearModel())
    # same torque, pendulum tilted: the sin^2 term adds arm inertia, so less acceleration
    upright, _ = k.accelerations(0.0, 0.0, 0.0, 1.0)
    tilted, _ = k.accelerations(1.0, 0.0, 0.0, 1.0)
    assert abs(tilted) != pytest.approx(abs(upright), rel=1e-3)
    # centrifugal term: a spinning arm pushes a tilted pendulum outwards
    _, th_spin = k.accelerations(0.5, 3.0, 0.0, 0.0)
    _, th_still = k.accelerations(0.5, 0.0, 0.0, 0.0)
    assert th_spin > th_still


def test_holding_torque_linearises_to_f_bar_over_b21() -> None:
    lin = LinearModel()
    k = FurutaConstants.from_linear(lin)
    theta, u = 1e-4, 0.02
    assert k.holding_torque(theta, 0.0, u) == pytest.approx(
        (lin.a23 * theta + lin.b21 * u) / lin.b21, rel=1e-6)


@pytest.mark.parametrize('kwargs, word', [({'a23': 1.0}, 'a23'), ({'a43': -1.0}, 'a43'),
                                          ({'b21': 0.0}, 'b21'), ({'b41': 2.0}, 'b41')])
def test_bad_model_coefficients_name_the_parameter(kwargs: dict[str, float], word: str) -> None:
    with pytest.raises(ParameterError, match=word):
        LinearModel(**kwargs)


def test_unphysical_coefficient_combination_is_refused() -> None:
    with pytest.raises(ParameterError, match='< 1'):
        FurutaConstants.from_linear(LinearModel(a23=-40.0, a43=33.0, b21=45.0, b41=-50.0))
