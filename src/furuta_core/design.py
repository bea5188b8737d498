"""Controller and observer-gain design: L by pole placement (5), K that makes G(s) of (14) SPR.

Sign conventions: the linear control is u_bar = -L x (4), so the closed loop is
x' = (A - B L) x - B F_tilde with F_tilde = F - F_hat, and the observer feedback of (12)
is e = K x. With F_tilde = (sigma1 s + sigma0) z_tilde this gives e = -G z_tilde with

    G(s) = K (sI - A + B L)^{-1} B (sigma1 s + sigma0)        (14)

and G(inf) = sigma1 K B. Units: L maps x (rad, rad/s) to V; K maps x to e in rad/s (the
units of dz/dt, with k dimensionless); sigma0 in V/rad, sigma1 in V s/rad; frequencies in
rad/s.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.polynomial import polynomial as npoly
from numpy.typing import NDArray

from .errors import ParameterError, SPRError, check_range
from .model import LinearModel, linearization_max_rel_error

if TYPE_CHECKING:
    import control

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

#: Frequency grid of the SPR check (rad/s): 1e-4 ... 1e5, 4501 points (500 per decade).
SPR_GRID = np.logspace(-4.0, 5.0, 4501)


def closed_loop_poles_from_spec(omega1: float, zeta1: float, omega2: float,
                                zeta2: float) -> ComplexArray:
    """The four roots of (5): (s^2 + 2 z1 w1 s + w1^2)(s^2 + 2 z2 w2 s + w2^2), w in rad/s.

    Ordered as the pair of the first factor, then the pair of the second.
    """
    w1 = check_range('omega1', omega1, low=0.0, low_open=True)
    z1 = check_range('zeta1', zeta1, low=0.0, low_open=True)
    w2 = check_range('omega2', omega2, low=0.0, low_open=True)
    z2 = check_range('zeta2', zeta2, low=0.0, low_open=True)
    roots = [np.roots([1.0, 2.0 * z * w, w * w]) for w, z in ((w1, z1), (w2, z2))]
    return np.concatenate(roots).astype(np.complex128)


def _vector(name: str, value: Sequence[float] | FloatArray, n: int = 4) -> FloatArray:
    """``value`` as a flat float vector of length n, or ParameterError."""
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ParameterError(f'{name} must be {n} numbers, got {value!r}') from None
    if arr.size != n:
        raise ParameterError(f'{name} must have {n} values, got {arr.size}')
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f'{name} must be finite, got {arr.tolist()}')
    return arr


def state_feedback_gain(model: LinearModel, omega1: float, zeta1: float, omega2: float,
                        zeta2: float) -> FloatArray:
    """Gain L (4,) of u_bar = -L x placing eig(A - B L) at the roots of (5).

    Ackermann's formula (what ``control.acker`` computes; the single-input gain is
    unique), in numpy: the controller and compensator nodes design L when they start, and
    importing python-control costs them about 2 s of CPU on a small machine. Should it
    miss, ``control.place`` is tried. The result is verified: the characteristic
    polynomial of A - B L must match (5).
    """
    poles = closed_loop_poles_from_spec(omega1, zeta1, omega2, zeta2)
    a, b = model.A, model.B
    wanted = np.real(np.poly(poles))
    scale = np.maximum(np.abs(wanted), 1.0)

    def placed(gain: Any) -> FloatArray | None:
        vec = np.asarray(gain, dtype=np.float64).reshape(4)
        got = np.real(np.poly(a - b @ vec.reshape(1, 4)))
        ok = np.all(np.isfinite(vec)) and np.all(np.abs(got - wanted) <= 1e-6 * scale)
        return vec if ok else None

    result = placed(ackermann_gain(a, b, wanted))
    if result is None:
        import control

        try:
            result = placed(control.place(a, b, poles))
        except ValueError:
            result = None
    if result is None:
        raise ParameterError(f'pole placement failed for the poles {poles.tolist()} of (5)')
    return result


def ackermann_gain(a: FloatArray, b: FloatArray, charpoly: FloatArray) -> FloatArray:
    """Single-input gain L (n,) with det(sI - A + B L) = ``charpoly`` (descending, monic):
    the last row of C^-1 p(A), C = [B, AB, ..., A^(n-1) B] (Ackermann's formula)."""
    n = a.shape[0]
    powers = [np.eye(n)]
    for _ in range(n):
        powers.append(a @ powers[-1])
    controllability = np.column_stack([powers[k] @ b[:, 0] for k in range(n)])
    p_of_a = sum(float(c) * powers[n - i] for i, c in enumerate(charpoly))
    gain: FloatArray = np.linalg.solve(controllability, p_of_a)[-1, :]
    return gain


def _closed_loop(model: LinearModel, L: Sequence[float] | FloatArray) -> FloatArray:
    return model.A - model.B @ _vector('L', L).reshape(1, 4)


def _numerator_basis(acl: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(M, charpoly): N_K(s) = K adj(sI - Acl) B has coefficients K @ M (descending powers).

    Faddeev-LeVerrier: adj(sI - Acl) = sum_k s^(n-1-k) S_k with S_0 = I and
    S_k = Acl S_(k-1) + c_k I, where det(sI - Acl) = s^n + c_1 s^(n-1) + ... + c_n.
    """
    n = acl.shape[0]
    charpoly = np.asarray(np.real(np.poly(acl)), dtype=np.float64)
    s_k = np.eye(n)
    cols = [s_k @ b[:, 0]]
    for k in range(1, n):
        s_k = acl @ s_k + charpoly[k] * np.eye(n)
        cols.append(s_k @ b[:, 0])
    return np.column_stack(cols), charpoly


def observer_polynomials(model: LinearModel, L: Sequence[float] | FloatArray,
                         K: Sequence[float] | FloatArray, sigma0: float,
                         sigma1: float) -> tuple[FloatArray, FloatArray]:
    """(numerator, denominator) of G(s) in (14), descending powers of s."""
    acl = _closed_loop(model, L)
    basis, den = _numerator_basis(acl, model.B)
    n_k = _vector('K', K) @ basis
    num = np.asarray(np.polymul(n_k, [float(sigma1), float(sigma0)]), dtype=np.float64)
    return num, den


def observer_transfer(model: LinearModel, L: Sequence[float] | FloatArray,
                      K: Sequence[float] | FloatArray, sigma0: float,
                      sigma1: float) -> control.TransferFunction:
    """G(s) = K (sI - A + B L)^{-1} B (sigma1 s + sigma0) of (14) as a TransferFunction."""
    import control

    acl = _closed_loop(model, L)
    k_row = _vector('K', K).reshape(1, 4)
    plant = control.ss2tf(control.ss(acl, model.B, k_row, np.zeros((1, 1))))
    return plant * control.tf([float(sigma1), float(sigma0)], [1.0])


@dataclass(frozen=True)
class SPRReport:
    """Outcome of the SPR test of G(s) in (14).

    min_real is the minimum of Re G(jw) over the grid, the critical points of Re G(jw),
    w = 0 and w -> inf; argmin_omega (rad/s) is where it occurs (inf for w -> inf).
    """

    stable: bool
    g_infinity: float
    g_zero: float
    min_real: float
    argmin_omega: float
    is_spr: bool
    reason: str


def _even_odd_at_minus_y(coef_desc: FloatArray) -> tuple[FloatArray, FloatArray]:
    """p(jw) = E(y) + j w O(y) with y = w^2; E, O as ascending coefficients in y.

    A constant (or identically zero) p has O = 0, not an empty coefficient array.
    """
    asc = np.concatenate([coef_desc[::-1], np.zeros(max(0, 2 - coef_desc.size))])
    even = asc[0::2].copy()
    odd = asc[1::2].copy()
    even *= (-1.0) ** np.arange(even.size)
    odd *= (-1.0) ** np.arange(odd.size)
    return even, odd


def _critical_frequencies(num: FloatArray, den: FloatArray) -> FloatArray:
    """Frequencies w > 0 (rad/s) where d/dw Re G(jw) = 0, from the polynomial in y = w^2."""
    ne, no = _even_odd_at_minus_y(num)
    de, do = _even_odd_at_minus_y(den)
    y = np.array([0.0, 1.0])
    p = npoly.polyadd(npoly.polymul(ne, de), npoly.polymul(y, npoly.polymul(no, do)))
    q = npoly.polyadd(npoly.polymul(de, de), npoly.polymul(y, npoly.polymul(do, do)))
    crit = npoly.polysub(npoly.polymul(npoly.polyder(p), q), npoly.polymul(p, npoly.polyder(q)))
    crit = npoly.polytrim(crit, tol=0.0)
    if crit.size < 2 or not np.all(np.isfinite(crit)):
        return np.zeros(0)
    roots = npoly.polyroots(crit)
    keep = (np.abs(roots.imag) <= 1e-6 * np.maximum(1.0, np.abs(roots))) & (roots.real > 0.0)
    return np.sqrt(roots.real[keep])


def spr_check(model: LinearModel, L: Sequence[float] | FloatArray,
              K: Sequence[float] | FloatArray, sigma0: float, sigma1: float,
              omega_grid: Sequence[float] | FloatArray | None = None) -> SPRReport:
    """Test whether G(s) of (14) is strictly positive real; never raises SPRError.

    Conditions: A - B L Hurwitz; G(inf) = sigma1 K B > 0; Re G(jw) > 0 for all w, checked on
    ``omega_grid`` (default SPR_GRID, 1e-4..1e5 rad/s), at every critical point of
    Re G(jw), at w = 0 and w -> inf. Malformed L or K (length, NaN) raise ParameterError.
    """
    acl = _closed_loop(model, L)
    k_vec = _vector('K', K)
    s0 = float(sigma0)
    s1 = float(sigma1)
    eig = np.linalg.eigvals(acl)
    max_re = float(np.max(eig.real))
    stable = max_re < 0.0
    num, den = observer_polynomials(model, L, k_vec, s0, s1)
    g_inf = s1 * float(k_vec @ model.B[:, 0])
    g_zero = float(num[-1] / den[-1]) if den[-1] != 0.0 else math.inf
    grid = SPR_GRID if omega_grid is None else np.asarray(omega_grid, dtype=np.float64)
    w = np.concatenate([grid[np.isfinite(grid) & (grid > 0.0)], _critical_frequencies(num, den)])
    with np.errstate(divide='ignore', invalid='ignore'):
        re_g = np.real(np.polyval(num, 1j * w) / np.polyval(den, 1j * w))
    candidates = [(g_zero, 0.0), (g_inf, math.inf)]
    if w.size:
        i = int(np.nanargmin(re_g)) if np.any(np.isfinite(re_g)) else 0
        candidates.append((float(re_g[i]), float(w[i])))
    min_real, argmin = min(candidates, key=lambda c: c[0] if math.isfinite(c[0]) else -math.inf)
    if not np.any(num):
        reason = (f'G(s) is identically 0 for K = {k_vec.tolist()} (sigma1 = {s1:g}): '
                  'K must not be 0')
    elif not stable:
        reason = (f'A - B L is not Hurwitz (largest eigenvalue real part {max_re:.4g} 1/s), '
                  'so G(s) is not stable')
    elif not g_inf > 0.0:
        reason = (f'G(inf) = sigma1 K B = {g_inf:.4g} must be > 0 '
                  f'(K B = {float(k_vec @ model.B[:, 0]):.4g}, sigma1 = {s1:g})')
    elif not min_real > 0.0:
        reason = f'Re G(jw) = {min_real:.4g} <= 0 at w = {argmin:.4g} rad/s'
    else:
        reason = (f'SPR: A - B L Hurwitz, G(inf) = {g_inf:.4g}, '
                  f'min Re G(jw) = {min_real:.4g} at w = {argmin:.4g} rad/s')
    is_spr = bool(np.any(num)) and stable and g_inf > 0.0 and min_real > 0.0
    return SPRReport(stable=stable, g_infinity=g_inf, g_zero=g_zero, min_real=min_real,
                     argmin_omega=argmin, is_spr=is_spr, reason=reason)


def require_spr(model: LinearModel, L: Sequence[float] | FloatArray,
                K: Sequence[float] | FloatArray, sigma0: float,
                sigma1: float) -> SPRReport:
    """spr_check that raises SPRError(reason) when G(s) of (14) is not SPR."""
    report = spr_check(model, L, K, sigma0, sigma1)
    if not report.is_spr:
        raise SPRError(f'observer gain K = {np.asarray(K, dtype=float).tolist()} does not make '
                       f'G(s) of (14) strictly positive real: {report.reason}')
    return report


def _fastest_pair(eig: ComplexArray) -> ComplexArray:
    """The complex-conjugate pole pair of largest modulus (two fastest real poles if none)."""
    upper = [p for p in eig if p.imag > 1e-9 * max(1.0, abs(p))]
    if upper:
        p = max(upper, key=abs)
        return np.array([p, np.conj(p)])
    real = sorted(eig.real, key=abs)
    return np.array(real[-2:], dtype=np.complex128)


def spr_observer_gain(model: LinearModel, L: Sequence[float] | FloatArray,
                      sigma0: float, sigma1: float, zero: float = 5.0, gain: float = 0.01,
                      *, cancel: Sequence[complex] | ComplexArray | None = None) -> FloatArray:
    """Observer gain K (4,) of e = K x making G(s) of (14) SPR (Proposition 1).

    K solves K adj(sI - A + B L) B = gain (s - p)(s - conj p)(s + zero): the numerator
    cancels the closed-loop pole pair ``cancel`` (default: the fastest pair of A - B L,
    i.e. s^2 + 2 zeta1 omega1 s + omega1^2 for the paper's design), leaving
    G(s) = gain (s + zero)(sigma1 s + sigma0) / (remaining pole pair). ``zero`` (rad/s)
    is the free zero, ``gain`` = K B. Raises SPRError if the result is not SPR.
    """
    z = check_range('zero', zero, low=0.0, low_open=True)
    g = check_range('gain', gain, low=0.0, low_open=True)
    check_range('sigma0', sigma0, low=0.0, low_open=True)
    check_range('sigma1', sigma1, low=0.0)
    acl = _closed_loop(model, L)
    eig = np.asarray(np.linalg.eigvals(acl), dtype=np.complex128)
    pair = _fastest_pair(eig) if cancel is None else np.asarray(
        cancel, dtype=np.complex128).reshape(-1)
    if pair.size != 2:
        raise ParameterError(f'cancel must be two poles, got {pair.size}')
    factor = np.real_if_close(np.poly(pair), tol=1e6)
    if np.iscomplexobj(factor):
        raise ParameterError(f'cancel must be a real or complex-conjugate pair, got {pair}')
    target = g * np.polymul(factor, [1.0, z])
    basis, _ = _numerator_basis(acl, model.B)
    try:
        k_vec = np.linalg.solve(basis.T, target)
    except np.linalg.LinAlgError:
        raise ParameterError('(A - B L, B) is not controllable: no K places the zeros of G'
                             ) from None
    require_spr(model, L, k_vec, sigma0, sigma1)
    return np.asarray(k_vec, dtype=np.float64)


#: Frequencies (rad/s) the robust design's linear programme constrains G(jw) at: 0 and
#: 1e-2 ... 1e3 (40 per decade); w -> inf is added as its own row.
ROBUST_GRID = np.concatenate([[0.0], np.logspace(-2.0, 3.0, 201)])

#: Sides of the polygon that stands in for |G(jw)| <= 1 in the linear programme (its
#: corners reach 1 / cos(pi / 16) = 1.02).
_POLYGON_SIDES = 16


@dataclass(frozen=True)
class UncertaintyBox:
    """The model-uncertainty box: each of a23, a43, b21, b41 of (2) within +-``relative``.

    relative: half-width as a fraction of each nominal coefficient, in [0, 0.9].
    points: grid points per axis (>= 2; the grid has points^4 plants, 2 gives the vertices).
    """

    relative: float = 0.2
    points: int = 5

    def __post_init__(self) -> None:
        object.__setattr__(self, 'relative',
                           check_range('uncertainty', self.relative, 0.0, 0.9))
        if isinstance(self.points, bool) or not isinstance(self.points, int) or self.points < 2:
            raise ParameterError(f'uncertainty grid points must be an integer >= 2, got '
                                 f'{self.points!r}')

    def plants(self, model: LinearModel, points: int | None = None) -> list[LinearModel]:
        """The grid's plants around ``model`` (``points`` per axis, default self.points)."""
        n = self.points if points is None else points
        levels = np.linspace(1.0 - self.relative, 1.0 + self.relative, n)
        return [LinearModel(a23=model.a23 * f0, a43=model.a43 * f1, b21=model.b21 * f2,
                            b41=model.b41 * f3)
                for f0, f1, f2, f3 in itertools.product(levels.tolist(), repeat=4)]

    def vertices(self, model: LinearModel) -> list[LinearModel]:
        """The 16 corners of the box around ``model``."""
        return self.plants(model, 2)


def _is_stabilised(model: LinearModel, L: Sequence[float] | FloatArray) -> bool:
    return bool(np.max(np.linalg.eigvals(_closed_loop(model, L)).real) < 0.0)


def _frequency_rows(model: LinearModel, L: Sequence[float] | FloatArray, sigma0: float,
                    sigma1: float, omega: FloatArray) -> ComplexArray:
    """Rows r(jw) with G(jw) = K . r(jw) for each w, then the row of w -> inf (sigma1 B)."""
    acl = _closed_loop(model, L)
    s = 1j * np.asarray(omega, dtype=np.float64)
    b = np.broadcast_to(model.B.astype(np.complex128), (s.size, 4, 1))
    rows = np.linalg.solve(s[:, None, None] * np.eye(4) - acl, b)[..., 0]
    rows = rows * (sigma1 * s + sigma0)[:, None]
    return np.vstack([rows, sigma1 * model.B[:, 0].astype(np.complex128)[None, :]])


def scale_free_margin(model: LinearModel, L: Sequence[float] | FloatArray,
                      K: Sequence[float] | FloatArray, sigma0: float, sigma1: float) -> float:
    """min Re G(jw) / max |G(jw)| of (14): > 0 iff G is SPR, and unchanged when K is scaled.

    min Re G is spr_check's (grid, critical points, 0, inf); max |G| is taken on SPR_GRID,
    0 and inf. -inf when A - B L is not Hurwitz (G is then not stable). ParameterError for
    K = 0, where G = 0 has no margin.
    """
    k_vec = _vector('K', K)
    if not np.any(k_vec):
        raise ParameterError('K = [0, 0, 0, 0]: G(s) of (14) is 0 and has no SPR margin; '
                             'K needs at least one non-zero entry')
    report = spr_check(model, L, k_vec, sigma0, sigma1)
    if not report.stable:
        return -math.inf
    omega = np.concatenate([[0.0], SPR_GRID])
    peak = float(np.max(np.abs(_frequency_rows(model, L, float(sigma0), float(sigma1),
                                               omega) @ k_vec)))
    return report.min_real / peak


@dataclass(frozen=True)
class RobustSPRReport:
    """How G(s) of (14) for one K fares over an uncertainty box (L fixed at the nominal).

    Counts are over the box's grid (points^4 plants) and its 16 vertices: how many the
    nominal L stabilises and, of those, for how many G stays SPR. worst_margin is the
    smallest scale-free margin over the stabilised grid plants and vertices.
    """

    box: UncertaintyBox
    nominal_margin: float
    worst_margin: float
    grid_plants: int
    grid_stabilised: int
    grid_spr: int
    vertex_plants: int
    vertex_stabilised: int
    vertex_spr: int

    @property
    def fraction(self) -> float:
        """Share of the stabilised grid plants for which G stays SPR (1.0 if none)."""
        return self.grid_spr / self.grid_stabilised if self.grid_stabilised else 1.0


def robust_spr(model: LinearModel, L: Sequence[float] | FloatArray,
               K: Sequence[float] | FloatArray, sigma0: float, sigma1: float,
               box: UncertaintyBox | None = None) -> RobustSPRReport:
    """Check K over ``box`` (default +-20 %, 5 points per axis) around ``model``."""
    box = box or UncertaintyBox()
    k_vec = _vector('K', K)

    def tally(plants: Sequence[LinearModel]) -> tuple[int, int, list[float]]:
        margins = [scale_free_margin(p, L, k_vec, sigma0, sigma1) for p in plants
                   if _is_stabilised(p, L)]
        return len(margins), sum(m > 0.0 for m in margins), margins

    grid = box.plants(model)
    vertices = box.vertices(model)
    g_stable, g_spr, g_margins = tally(grid)
    v_stable, v_spr, v_margins = tally(vertices)
    worst = min(g_margins + v_margins, default=math.nan)
    return RobustSPRReport(box=box, nominal_margin=scale_free_margin(model, L, k_vec, sigma0,
                                                                     sigma1),
                           worst_margin=worst, grid_plants=len(grid), grid_stabilised=g_stable,
                           grid_spr=g_spr, vertex_plants=len(vertices),
                           vertex_stabilised=v_stable, vertex_spr=v_spr)


def robust_observer_gain(model: LinearModel, L: Sequence[float] | FloatArray,
                         sigma0: float, sigma1: float, gain: float = 1.0,
                         uncertainty: float = 0.2) -> FloatArray:
    """Observer gain K (4,) of e = K x that keeps G(s) of (14) SPR over an uncertainty box.

    The direction of K maximises t subject to Re G_p(jw) >= t and |G_p(jw)| <= 1 for the
    nominal plant and every vertex of the +-``uncertainty`` box that the nominal L
    stabilises, on ROBUST_GRID and at w -> inf (a linear programme; |G| <= 1 as a
    16-sided polygon). With |G_p| <= 1, t is a lower bound of the worst scale-free margin
    min Re G / max |G| over those plants. K is then scaled so that K B = ``gain`` (the
    nominal B): the scale does not change SPR, only how hard (12) pulls.
    Raises ParameterError for sigma1 <= 0 or gain <= 0, SPRError if no K keeps every
    stabilised vertex SPR (a smaller box may).
    """
    from scipy.optimize import linprog

    s0 = check_range('sigma0', sigma0, low=0.0, low_open=True)
    s1 = float(sigma1)
    if not s1 > 0.0:
        raise ParameterError(f'sigma1={s1:g}: the robust K needs sigma1 > 0 (with sigma1 = 0, '
                             'G(jw) -> 0 as w -> inf and its scale-free SPR margin is 0)')
    g = check_range('gain', gain, low=0.0, low_open=True)
    box = UncertaintyBox(relative=uncertainty, points=2)
    if not _is_stabilised(model, L):
        raise SPRError('A - B L is not Hurwitz for the nominal model: no K makes G SPR')
    plants = [model] + [p for p in box.vertices(model) if _is_stabilised(p, L)]
    rows = np.vstack([_frequency_rows(p, L, s0, s1, ROBUST_GRID) for p in plants])
    angles = np.arange(_POLYGON_SIDES) * (2.0 * math.pi / _POLYGON_SIDES)
    bound = np.vstack([(np.exp(-1j * a) * rows).real for a in angles])
    # variables (K0..K3, t): maximise t; t - Re(r . K) <= 0; Re(e^{-ja} r . K) <= 1
    a_ub = np.vstack([np.hstack([-rows.real, np.ones((rows.shape[0], 1))]),
                      np.hstack([bound, np.zeros((bound.shape[0], 1))])])
    b_ub = np.concatenate([np.zeros(rows.shape[0]), np.ones(bound.shape[0])])
    result = linprog(np.array([0.0, 0.0, 0.0, 0.0, -1.0]), A_ub=a_ub, b_ub=b_ub,
                     bounds=[(None, None)] * 5, method='highs')
    if result.status != 0 or not result.x[4] > 0.0:
        raise SPRError(f'no observer gain K keeps G(s) of (14) SPR at every stabilised vertex '
                       f'of the +-{100 * box.relative:g} % box (linear programme: '
                       f'{result.message}); use a smaller lugre.spr_uncertainty')
    direction = np.asarray(result.x[:4], dtype=np.float64)
    k_vec = direction * (g / float(direction @ model.B[:, 0]))
    require_spr(model, L, k_vec, s0, s1)
    return k_vec


@dataclass(frozen=True)
class Design:
    """A complete design: L of (4)-(5), its closed-loop poles, K and k of (12), SPR reports."""

    model: LinearModel
    L: FloatArray
    poles: ComplexArray
    K: FloatArray
    spr: SPRReport
    k: float
    sigma0: float
    sigma1: float
    robust: RobustSPRReport

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary (plain lists and floats)."""
        kb = float(self.K @ self.model.B[:, 0])
        r = self.robust
        return {
            'A': self.model.A.tolist(),
            'B': self.model.B.tolist(),
            'L': [float(v) for v in self.L],
            'closed_loop_poles': [[float(p.real), float(p.imag)] for p in self.poles],
            'K': [float(v) for v in self.K],
            'k': self.k,
            'KB_k': kb * self.k,
            'spr_min_real': float(self.spr.min_real),
            'spr_scale_free_margin': float(r.nominal_margin),
            'spr_robust_fraction': float(r.fraction),
            'spr_robust': {
                'uncertainty': r.box.relative, 'grid_points': r.box.points,
                'grid_plants': r.grid_plants, 'grid_stabilised': r.grid_stabilised,
                'grid_spr': r.grid_spr, 'vertex_plants': r.vertex_plants,
                'vertex_stabilised': r.vertex_stabilised, 'vertex_spr': r.vertex_spr,
                'worst_scale_free_margin': float(r.worst_margin)},
            'linearization_max_rel_error': float(linearization_max_rel_error(self.model)),
        }


def _number(values: Mapping[str, Any], name: str, fallback: Mapping[str, Any]) -> float:
    value = values[name] if name in values else fallback[name]
    return check_range(name, value)


def designed_observer_gain(values: Mapping[str, Any], model: LinearModel,
                           L: Sequence[float] | FloatArray,
                           cancel: Sequence[complex] | ComplexArray | None = None
                           ) -> FloatArray:
    """K of (12) for an empty ``lugre.K``, from friction_compensator values (dotted names).

    ``lugre.spr_design`` 'robust': robust_observer_gain over +-``lugre.spr_uncertainty``;
    'cancel': spr_observer_gain with ``lugre.spr_zero`` (cancels ``cancel``, default the
    fastest pole pair). Both scale K to K B = ``lugre.spr_gain``.
    """
    method = values['lugre.spr_design']
    sigma0 = check_range('lugre.sigma0', values['lugre.sigma0'], low=0.0, low_open=True)
    sigma1 = check_range('lugre.sigma1', values['lugre.sigma1'], low=0.0)
    gain = check_range('lugre.spr_gain', values['lugre.spr_gain'], low=0.0, low_open=True)
    if method == 'robust':
        return robust_observer_gain(model, L, sigma0, sigma1, gain=gain,
                                    uncertainty=values['lugre.spr_uncertainty'])
    if method == 'cancel':
        return spr_observer_gain(model, L, sigma0, sigma1, zero=values['lugre.spr_zero'],
                                 gain=gain, cancel=cancel)
    raise ParameterError(f"lugre.spr_design={method!r} is not allowed: one of 'robust', "
                         "'cancel'")


def design_from_params(values: Mapping[str, Any], box: UncertaintyBox | None = None
                       ) -> Design:
    """Design from node parameters (dotted names of params.CONTROLLER or params.COMPENSATOR).

    model.* and design.* give L (an explicit non-empty ``gain`` is used instead, as the
    controller node does); lugre.* give K (explicit non-empty ``lugre.K`` is checked, not
    designed). Names missing from ``values`` take the declared friction_compensator
    defaults. K is checked over ``box`` (default: +-lugre.spr_uncertainty, 5 points per
    axis). Raises ParameterError / SPRError for a designed K that is not SPR; an explicit
    K that is not SPR is returned with ``spr.is_spr`` False.
    """
    from .params import paper_defaults

    fallback = paper_defaults()['friction_compensator']
    merged = {**fallback, **values}
    model = LinearModel(a23=_number(values, 'model.a23', fallback),
                        a43=_number(values, 'model.a43', fallback),
                        b21=_number(values, 'model.b21', fallback),
                        b41=_number(values, 'model.b41', fallback))
    spec = [_number(values, f'design.{n}', fallback)
            for n in ('omega1', 'zeta1', 'omega2', 'zeta2')]
    explicit_l = values.get('gain', [])
    if isinstance(explicit_l, Sequence) and len(explicit_l) > 0:
        gain_l = _vector('gain', explicit_l)
    else:
        gain_l = state_feedback_gain(model, *spec)
    poles = np.linalg.eigvals(_closed_loop(model, gain_l)).astype(np.complex128)
    sigma0 = _number(values, 'lugre.sigma0', fallback)
    sigma1 = _number(values, 'lugre.sigma1', fallback)
    explicit_k = merged['lugre.K']
    if isinstance(explicit_k, Sequence) and len(explicit_k) > 0:
        k_vec = _vector('lugre.K', explicit_k)
    else:
        k_vec = designed_observer_gain(merged, model, gain_l,
                                       cancel_pair(model, gain_l, spec[0], spec[1]))
    report = spr_check(model, gain_l, k_vec, sigma0, sigma1)
    box = box or UncertaintyBox(_number(values, 'lugre.spr_uncertainty', fallback))
    return Design(model=model, L=gain_l, poles=poles, K=k_vec, spr=report,
                  k=_number(values, 'lugre.k', fallback), sigma0=sigma0, sigma1=sigma1,
                  robust=robust_spr(model, gain_l, k_vec, sigma0, sigma1, box))


def cancel_pair(model: LinearModel, L: Sequence[float] | FloatArray,
                omega1: float, zeta1: float) -> ComplexArray | None:
    """The first factor's pole pair of (5) if it is a pole pair of A - B L, else None.

    Used to cancel exactly s^2 + 2 zeta1 omega1 s + omega1^2 when L was designed from (5),
    and to fall back to the fastest pair when L was given explicitly.
    """
    pair = closed_loop_poles_from_spec(omega1, zeta1, omega1, zeta1)[:2]
    eig = np.linalg.eigvals(_closed_loop(model, L))
    scale = max(1.0, float(np.max(np.abs(eig))))
    if all(float(np.min(np.abs(eig - p))) <= 1e-6 * scale for p in pair):
        return pair
    return None


def gain_from_params(values: Mapping[str, Any]) -> FloatArray:
    """L for the controller node: explicit non-empty ``gain``, else placed from design.*."""
    explicit_l = values.get('gain', [])
    if isinstance(explicit_l, Sequence) and len(explicit_l) > 0:
        return _vector('gain', explicit_l)
    model = LinearModel(a23=float(values['model.a23']), a43=float(values['model.a43']),
                        b21=float(values['model.b21']), b41=float(values['model.b41']))
    return state_feedback_gain(model, *(float(values[f'design.{n}'])
                                        for n in ('omega1', 'zeta1', 'omega2', 'zeta2')))


def design_report(controller: Mapping[str, Any] | None = None,
                  compensator: Mapping[str, Any] | None = None,
                  grid_points: int = 5) -> dict[str, Any]:
    """``furuta design``: L from the controller's values, K from the compensator's.

    Both are the declared defaults with the given overrides applied and validated; the
    compensator's model/design values are those of the controller unless overridden.
    K is checked over the +-lugre.spr_uncertainty box with ``grid_points`` per axis.
    """
    from .params import get_float, resolve

    ctrl = resolve('controller', controller)
    shared = {k: v for k, v in ctrl.items() if k.startswith(('model.', 'design.'))}
    comp = resolve('friction_compensator', {**shared, **(compensator or {})})
    box = UncertaintyBox(get_float(comp, 'lugre.spr_uncertainty'), grid_points)
    design = design_from_params({**comp, 'gain': ctrl['gain']}, box)
    return design.as_dict()
