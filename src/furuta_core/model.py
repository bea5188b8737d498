"""Plant models: the paper's linear model (1)-(2) and the full nonlinear Furuta equations.

The nonlinear model is the standard Lagrangian Furuta pendulum (Cazzolato & Prime 2011)
for a slender pendulum, in lumped constants and normalised input (u in V)::

    (J0 + J1 sin^2 th) phi'' + c cos th th'' + 2 J1 sin th cos th phi' th' - c sin th th'^2 = u - F
    c cos th phi'' + J1 th'' - J1 sin th cos th phi'^2 - G sin th = 0

J0 is the arm inertia about the motor axis (with the pendulum mass at the arm tip), J1 the
pendulum inertia about its pivot, c = m l r the coupling, G = m g l the gravity torque.
Linearised at upright this is J0 phi'' + c th'' = u - F, c phi'' + J1 th'' = G th, so
a23 = -c G / D, a43 = J0 G / D, b21 = J1 / D, b41 = -c / D with D = J0 J1 - c^2.
These four equations fix (J0, J1, c, G) uniquely once the input scale (torque per volt)
is set to 1; that choice is free and changes nothing observable.

The one free physical assumption is the split of the pendulum inertia: the coefficient of
sin^2 th in the arm inertia is taken equal to J1, i.e. the pendulum is slender (its moment
of inertia about its own long axis is zero). A thick pendulum would add (Jyy - Jxx) terms
that vanish at upright and so cannot be identified from (2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .errors import ParameterError, check_range

FloatArray = NDArray[np.float64]

#: The paper's identified coefficients (section 5.1); the paper's "b22" is b41.
PAPER_A23 = -11.0
PAPER_A43 = 33.0
PAPER_B21 = 45.0
PAPER_B41 = -29.0


@dataclass(frozen=True)
class LinearModel:
    """The linear model (2) at upright: dx/dt = A x + B (u - F), x = (phi, phi', th, th')."""

    a23: float = PAPER_A23
    a43: float = PAPER_A43
    b21: float = PAPER_B21
    b41: float = PAPER_B41

    def __post_init__(self) -> None:
        check_range('a23', self.a23, high=0.0, high_open=True)
        check_range('a43', self.a43, low=0.0, low_open=True)
        check_range('b21', self.b21, low=0.0, low_open=True)
        check_range('b41', self.b41, high=0.0, high_open=True)

    @property
    def A(self) -> FloatArray:  # noqa: N802 - the paper's name
        """State matrix A of (2), 4x4."""
        return np.array([[0.0, 1.0, 0.0, 0.0],
                         [0.0, 0.0, self.a23, 0.0],
                         [0.0, 0.0, 0.0, 1.0],
                         [0.0, 0.0, self.a43, 0.0]])

    @property
    def B(self) -> FloatArray:  # noqa: N802 - the paper's name
        """Input matrix B of (2), 4x1 (u and friction in V)."""
        return np.array([[0.0], [self.b21], [0.0], [self.b41]])

    def controllability_matrix(self) -> FloatArray:
        """[B, AB, A^2 B, A^3 B]."""
        a, b = self.A, self.B
        return np.hstack([np.linalg.matrix_power(a, i) @ b for i in range(4)])

    def is_controllable(self) -> bool:
        """True when (A, B) is controllable (rank 4)."""
        return bool(np.linalg.matrix_rank(self.controllability_matrix()) == 4)


@dataclass(frozen=True)
class FurutaConstants:
    """Lumped constants of the nonlinear model (input scale: 1 torque unit per V).

    j0: arm inertia, j1: pendulum inertia about its pivot, c: coupling m l r,
    g: gravity torque m g l; all in V s^2/rad (V for g) because torque is in V.
    """

    j0: float
    j1: float
    c: float
    g: float

    @classmethod
    def from_linear(cls, lin: LinearModel) -> FurutaConstants:
        """The unique constants whose linearisation at upright is exactly ``lin``."""
        p = -lin.a23 / lin.a43      # c / J0
        q = -lin.b41 / lin.b21      # c / J1
        if p * q >= 1.0:
            raise ParameterError(
                f'(a23/a43)*(b41/b21) = {p * q:g} must be < 1 for a physical Furuta pendulum '
                '(positive-definite inertia matrix)')
        j0 = 1.0 / (lin.b21 * (1.0 - p * q))
        c = p * j0
        j1 = c / q
        g = lin.a43 * j1 * (1.0 - p * q)
        return cls(j0=j0, j1=j1, c=c, g=g)

    def accelerations(self, theta: float, phi_dot: float, theta_dot: float,
                      torque: float) -> tuple[float, float]:
        """(phi'', theta'') for arm torque ``torque`` = u - F in V."""
        s = math.sin(theta)
        co = math.cos(theta)
        m11 = self.j0 + self.j1 * s * s
        m12 = self.c * co
        m22 = self.j1
        r1 = torque - 2.0 * self.j1 * s * co * phi_dot * theta_dot + self.c * s * theta_dot ** 2
        r2 = self.j1 * s * co * phi_dot ** 2 + self.g * s
        det = m11 * m22 - m12 * m12
        return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det

    def holding_torque(self, theta: float, theta_dot: float, u: float) -> float:
        """Joint torque F_bar (V) that keeps the arm still (phi' = phi'' = 0) under input u.

        This is the 'resultant force at the friction joint' of (8): the arm sticks while
        |F_bar| < Fs. Linearised it is (a23 theta + b21 u) / b21.
        """
        s = math.sin(theta)
        co = math.cos(theta)
        theta_ddot = self.g * s / self.j1
        return u - self.c * co * theta_ddot + self.c * s * theta_dot ** 2

    def derivative(self, x: FloatArray, torque: float) -> FloatArray:
        """dx/dt of the nonlinear model for x = (phi, phi', th, th') and arm torque u - F."""
        phi_ddot, theta_ddot = self.accelerations(float(x[2]), float(x[1]), float(x[3]), torque)
        return np.array([x[1], phi_ddot, x[3], theta_ddot])


def numerical_linearization(consts: FurutaConstants, step: float = 1e-6
                            ) -> tuple[FloatArray, FloatArray]:
    """Central-difference Jacobians (A, B) of the nonlinear model at upright rest."""
    x0 = np.zeros(4)
    a = np.zeros((4, 4))
    for i in range(4):
        dx = np.zeros(4)
        dx[i] = step
        a[:, i] = (consts.derivative(x0 + dx, 0.0) - consts.derivative(x0 - dx, 0.0)) / (2 * step)
    b = ((consts.derivative(x0, step) - consts.derivative(x0, -step)) / (2 * step)).reshape(4, 1)
    return a, b


def linearization_max_rel_error(lin: LinearModel) -> float:
    """Largest relative error of the four coefficients of (2) from the nonlinear model."""
    a, b = numerical_linearization(FurutaConstants.from_linear(lin))
    pairs = ((a[1, 2], lin.a23), (a[3, 2], lin.a43), (b[1, 0], lin.b21), (b[3, 0], lin.b41))
    coefficient_error = max(abs(num - ref) / abs(ref) for num, ref in pairs)
    # the structural entries (zeros and the two ones of A) are compared absolutely
    structural_error = max(float(np.abs(a - lin.A).max() / abs(lin.a43)),
                           float(np.abs(b - lin.B).max() / abs(lin.b21)))
    return float(max(coefficient_error, structural_error))
