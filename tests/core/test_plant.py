"""Tests of the simulated plant (furuta_core.plant): dynamics, integration, stick-slip, LuGre."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from furuta_core.errors import InputError, ParameterError
from furuta_core.friction import (
    NO_FRICTION,
    Directional,
    Drift,
    FrictionLaw,
    LuGreFriction,
    StaticFriction,
)
from furuta_core.model import FurutaConstants, LinearModel
from furuta_core.plant import Plant, PlantState

LIN = LinearModel()
K = FurutaConstants.from_linear(LIN)
PAPER_STICTION = StaticFriction.stiction(0.21, 0.25)
PAPER_LUGRE = LuGreFriction(Directional(0.21, 0.21), Directional(0.022, 0.022), 80.0, 1.5)
#: the arm alone: a heavy arm decoupled from the pendulum (c = 0), j0 phi'' = u - F
ARM_ONLY = FurutaConstants(j0=50.0, j1=K.j1, c=0.0, g=K.g)


def state(phi: float = 0.0, phi_dot: float = 0.0, theta: float = 0.0, theta_dot: float = 0.0,
          z: float = 0.0, stuck: bool = False, t: float = 0.0) -> PlantState:
    return PlantState(phi, phi_dot, theta, theta_dot, z, stuck, t)


def energy(k: FurutaConstants, s: PlantState) -> float:
    """Kinetic + potential energy of the standard Furuta Lagrangian (V rad units)."""
    sn, co = math.sin(s.theta), math.cos(s.theta)
    kin = 0.5 * ((k.j0 + k.j1 * sn * sn) * s.phi_dot ** 2
                 + 2.0 * k.c * co * s.phi_dot * s.theta_dot + k.j1 * s.theta_dot ** 2)
    return kin + k.g * co


def arm_momentum(k: FurutaConstants, s: PlantState) -> float:
    """Generalised momentum of the cyclic coordinate phi."""
    sn, co = math.sin(s.theta), math.cos(s.theta)
    return (k.j0 + k.j1 * sn * sn) * s.phi_dot + k.c * co * s.theta_dot


# --- frictionless dynamics ------------------------------------------------------------

def test_falls_from_upright_like_the_linear_model() -> None:
    """Early trajectory = exp(A t) x0 of (2); theta grows at sqrt(a43)."""
    theta0 = 1e-5
    plant = Plant(K, NO_FRICTION, initial=state(theta=theta0))
    x0 = np.array([0.0, 0.0, theta0, 0.0])
    worst = 0.0
    for k in range(1, 601):
        s = plant.step(0.0)
        lin = expm(LIN.A * k * 1e-3) @ x0
        worst = max(worst, float(np.abs(s.as_array() - lin).max() / np.abs(lin).max()))
    assert worst < 1e-5
    # growth rate from the trajectory: theta = theta0 cosh(lambda t)
    rate = math.acosh(plant.state.theta / theta0) / 0.6
    assert rate == pytest.approx(math.sqrt(LIN.a43), rel=1e-5)
    assert plant.state.phi == pytest.approx(LIN.a23 / LIN.a43 * (plant.state.theta - theta0),
                                            rel=1e-4)


def test_energy_and_arm_momentum_are_conserved_without_friction() -> None:
    plant = Plant(K, NO_FRICTION, initial=state(0.3, 2.0, 0.4, -1.0))
    e0, p0 = energy(K, plant.state), arm_momentum(K, plant.state)
    thetas = []
    for _ in range(3000):
        s = plant.step(0.0)
        thetas.append(s.theta)
        assert energy(K, s) == pytest.approx(e0, rel=1e-9, abs=1e-11)
        assert arm_momentum(K, s) == pytest.approx(p0, rel=1e-9, abs=1e-11)
    assert max(abs(t) for t in thetas) > 2.0        # it really swung down, far from linear


def reference(k: FurutaConstants, x0: list[float], inputs: list[float], period: float,
              friction: FrictionLaw = NO_FRICTION, tp: float = 0.0) -> list[np.ndarray]:
    """Tight-tolerance solve_ivp, one sample at a time with u held (ZOH).

    Uses model.FurutaConstants.accelerations (independent of the plant's inlined loop);
    the pendulum torque enters through the mass matrix, the LuGre law through its methods.
    """
    def rhs(t: float, x: np.ndarray, u: float) -> list[float]:
        v = x[1]
        if isinstance(friction, LuGreFriction):
            f = friction.force(v, x[4], t)
        else:
            f = friction.sliding_force(v, t)
        a, b = k.accelerations(x[2], x[1], x[3], u - f)
        if tp:
            # (phi'', theta'') response to a pendulum torque: M^-1 [0, tp]
            sn, co = math.sin(x[2]), math.cos(x[2])
            m = np.array([[k.j0 + k.j1 * sn * sn, k.c * co], [k.c * co, k.j1]])
            da, db = np.linalg.solve(m, [0.0, tp])
            a, b = a + da, b + db
        out = [x[1], a, x[3], b]
        if isinstance(friction, LuGreFriction):
            out.append(friction.z_dot(v, x[4], t))
        return out

    x = np.array(x0, dtype=float)
    out = []
    for i, u in enumerate(inputs):
        sol = solve_ivp(rhs, (i * period, (i + 1) * period), x, method='DOP853', args=(u,),
                        rtol=1e-13, atol=1e-15)
        x = sol.y[:, -1]
        out.append(x)
    return out


def test_substeps_match_a_fine_reference_without_friction() -> None:
    inputs = [0.8 * math.sin(0.02 * k) + 0.3 * (k % 50 < 25) for k in range(300)]
    plant = Plant(K, NO_FRICTION, period=1e-3, substeps=10, initial=state(0.1, -0.5, 0.15, 0.3))
    ref = reference(K, [0.1, -0.5, 0.15, 0.3], inputs, 1e-3)
    err = max(float(np.abs(plant.step(u).as_array() - r).max()) for u, r in zip(inputs, ref,
                                                                                 strict=True))
    assert err < 1e-9
    # and the sub-steps matter: a single RK4 step per sample is visibly worse
    coarse = Plant(K, NO_FRICTION, substeps=1, initial=state(0.1, -0.5, 0.15, 0.3))
    err1 = max(float(np.abs(coarse.step(u).as_array() - r).max()) for u, r in zip(inputs, ref,
                                                                                  strict=True))
    assert err1 > 100 * err


def test_pendulum_torque_matches_reference() -> None:
    inputs = [0.2] * 200
    plant = Plant(K, NO_FRICTION, initial=state(theta=0.05))
    ref = reference(K, [0.0, 0.0, 0.05, 0.0], inputs, 1e-3, tp=-0.01)
    err = max(float(np.abs(plant.step(u, pendulum_torque=-0.01).as_array() - r).max())
              for u, r in zip(inputs, ref, strict=True))
    assert err < 1e-9


def test_smooth_friction_laws_match_reference() -> None:
    viscous = StaticFriction.viscous_only(Directional(0.05, 0.08))
    inputs = [0.4 * math.sin(0.03 * k) for k in range(300)]
    plant = Plant(K, viscous, initial=state(phi_dot=0.3, theta=0.02))
    ref = reference(K, [0.0, 0.3, 0.02, 0.0], inputs, 1e-3, viscous)
    err = max(float(np.abs(plant.step(u).as_array() - r).max())
              for u, r in zip(inputs, ref, strict=True))
    assert err < 1e-7        # the coefficient switches at phi_dot = 0: a kink inside a step


def test_lugre_matches_reference_while_sliding() -> None:
    law = LuGreFriction(Directional(0.21, 0.3), Directional(0.04, 0.05), 80.0, 1.5,
                        Directional(0.01, 0.02), stribeck_velocity=0.1)
    inputs = [0.5] * 150                      # keeps phi_dot > 0: no |v| kink
    plant = Plant(K, law, initial=state(phi_dot=0.5, theta=0.01, z=0.001))
    ref = reference(K, [0.0, 0.5, 0.01, 0.0, 0.001], inputs, 1e-3, law)
    for u, r in zip(inputs, ref, strict=True):
        s = plant.step(u)
        assert s.phi_dot > 0.0
        got = [s.phi, s.phi_dot, s.theta, s.theta_dot, s.z]
        assert np.abs(np.array(got) - r).max() < 1e-9


def test_pendulum_torque_can_hold_the_pendulum_tilted() -> None:
    theta0 = 0.2
    plant = Plant(K, NO_FRICTION, initial=state(theta=theta0))
    for _ in range(500):
        s = plant.step(0.0, pendulum_torque=-K.g * math.sin(theta0))
    assert s.theta == pytest.approx(theta0, abs=1e-12)
    assert abs(s.phi) < 1e-12


def test_arm_torque_adds_to_u() -> None:
    a = Plant(K, PAPER_STICTION, initial=state(theta=0.01))
    b = Plant(K, PAPER_STICTION, initial=state(theta=0.01))
    for k in range(200):
        u = 0.4 * math.sin(0.05 * k)
        sa, sb = a.step(u + 0.1), b.step(u, arm_torque=0.1)
        assert sa.as_array() == pytest.approx(sb.as_array(), abs=1e-12)


# --- stick-slip (8) -------------------------------------------------------------------

def test_arm_stays_stuck_below_breakaway() -> None:
    """|F_bar| < Fs: phi_dot exactly 0, phi constant; the pendulum falls as with a fixed arm."""
    theta0, phi0 = 0.01, 0.3
    plant = Plant(K, PAPER_STICTION, initial=state(phi=phi0, theta=theta0))
    for _ in range(300):
        s = plant.step(0.1)
        assert s.phi_dot == 0.0 and s.phi == phi0 and s.stuck
        # F_bar of (8), linearised: (a23 theta + b21 u) / b21, stays below Fs = 0.25
        f_bar = (LIN.a23 * s.theta + LIN.b21 * 0.1) / LIN.b21
        assert abs(f_bar) < 0.25
        assert plant.friction_force == pytest.approx(
            K.holding_torque(s.theta, s.theta_dot, 0.1), abs=1e-5)
    # with the arm held the pendulum is a plain inverted pendulum: rate sqrt(G / J1),
    # slower than the free-arm rate sqrt(a43) of (2)
    rate = math.sqrt(K.g / K.j1)
    assert rate < 0.95 * math.sqrt(LIN.a43)
    assert s.theta == pytest.approx(theta0 * math.cosh(rate * 0.3), rel=1e-4)


@pytest.mark.parametrize('theta', [0.0, 0.05, -0.05])
def test_breakaway_threshold_is_fs_of_f_bar(theta: float) -> None:
    """The arm moves iff |F_bar| = |a23 theta + b21 u| / b21 > Fs (paper's F_bar of (8))."""
    u_star = 0.25 - LIN.a23 * theta / LIN.b21          # F_bar = +Fs here
    for u, moves in ((u_star - 3e-3, False), (u_star + 3e-3, True),
                     (-0.5 - LIN.a23 * theta / LIN.b21 + 0.25 - 3e-3, True),
                     (-0.5 - LIN.a23 * theta / LIN.b21 + 0.25 + 3e-3, False)):
        plant = Plant(K, PAPER_STICTION, initial=state(theta=theta))
        s = plant.step(u)
        assert (s.phi_dot != 0.0) is moves, (u, s)
        assert (s.phi != 0.0) is moves, (u, s)
        if moves:
            f_bar = (LIN.a23 * theta + LIN.b21 * u) / LIN.b21
            assert math.copysign(1.0, s.phi_dot) == math.copysign(1.0, f_bar)
            assert not s.stuck


def test_stiction_arm_stops_between_the_fs_and_fc_times() -> None:
    """Sliding on the Stribeck curve: fc <= F <= fs, so fc/j0 <= deceleration <= fs/j0."""
    arm = FurutaConstants(j0=0.05, j1=K.j1, c=0.0, g=K.g)
    v0 = 0.1
    plant = Plant(arm, PAPER_STICTION, initial=state(phi_dot=v0))
    stopped = None
    for k in range(1, 100):
        s = plant.step(0.0)
        if stopped is None and s.phi_dot == 0.0:
            stopped = (k * 1e-3, s.phi)
        if stopped is not None:
            assert s.phi_dot == 0.0 and s.stuck and s.phi == stopped[1]
    assert stopped is not None
    assert v0 * arm.j0 / 0.25 - 1e-3 <= stopped[0] <= v0 * arm.j0 / 0.21 + 1e-3


def held_arm_reaction(k: FurutaConstants, theta: float, u: float, tp: float,
                      theta_dot: float = 0.0) -> float:
    """F_bar from the mass matrix: the friction making phi'' = 0 at phi' = 0."""
    sn, co = math.sin(theta), math.cos(theta)
    m = np.array([[k.j0 + k.j1 * sn * sn, k.c * co], [k.c * co, k.j1]])

    # phi'' is affine in the net arm torque tau: solve phi''(tau) = 0 from two evaluations
    def phi_ddot(tau: float) -> float:
        rhs = [tau + k.c * sn * theta_dot ** 2, k.g * sn + tp]
        return float(np.linalg.solve(m, rhs)[0])

    p0, p1 = phi_ddot(0.0), phi_ddot(1.0)
    return u - (-p0 / (p1 - p0))


def test_held_arm_friction_is_the_reaction_of_a_swinging_pendulum() -> None:
    """Stuck arm, fast pendulum: F = F_bar including the centrifugal term c sin th th'^2."""
    plant = Plant(K, PAPER_STICTION, initial=state(theta=0.2, theta_dot=-3.0))
    for _ in range(20):
        s = plant.step(0.05, pendulum_torque=0.01)
        assert s.stuck and s.phi == 0.0
        expected = held_arm_reaction(K, s.theta, 0.05, 0.01, s.theta_dot)
        assert plant.friction_force == pytest.approx(expected, abs=1e-4)


@pytest.mark.parametrize(('margin', 'moves'), [(-5e-3, False), (5e-3, True)])
def test_breakaway_of_a_swinging_pendulum_counts_the_centrifugal_term(margin: float,
                                                                      moves: bool) -> None:
    theta, theta_dot = 0.2, -3.0
    centrifugal = K.c * math.sin(theta) * theta_dot ** 2
    assert centrifugal > 3 * abs(margin)
    u = 0.25 + margin - held_arm_reaction(K, theta, 0.0, 0.0, theta_dot)  # F_bar = Fs + margin
    s = Plant(K, PAPER_STICTION, initial=state(theta=theta, theta_dot=theta_dot)).step(u)
    assert (s.phi != 0.0) is moves


@pytest.mark.parametrize(('tp', 'moves'), [(0.3, False), (0.5, True), (-0.5, True),
                                           (-0.3, False)])
def test_pendulum_torque_reacts_on_the_held_arm(tp: float, moves: bool) -> None:
    """A torque on the pendulum pushes the arm back through the coupling c."""
    f_bar = held_arm_reaction(K, 0.0, 0.0, tp)
    assert (abs(f_bar) > 0.25) is moves                 # the cases straddle Fs
    plant = Plant(K, PAPER_STICTION)
    s = plant.step(0.0, pendulum_torque=tp)
    assert (s.phi != 0.0) is moves
    if moves:
        assert math.copysign(1.0, s.phi_dot) == math.copysign(1.0, f_bar)
    else:
        assert plant.friction_force == pytest.approx(f_bar, rel=1e-3)


def test_sliding_arm_stops_at_the_coulomb_time_and_distance() -> None:
    """A coupled-free arm of inertia j0 decelerates at F_c / j0 and stops for good."""
    arm = FurutaConstants(j0=0.05, j1=K.j1, c=0.0, g=K.g)
    law = StaticFriction.coulomb(0.21)
    v0 = 0.3
    plant = Plant(arm, law, initial=state(phi_dot=v0))
    stops = []
    for k in range(1, 300):
        s = plant.step(0.0)
        if s.phi_dot == 0.0:
            stops.append((k, s.phi))
    assert stops
    t_stop = v0 * arm.j0 / 0.21                       # 71.4 ms
    assert stops[0][0] * 1e-3 == pytest.approx(t_stop, abs=1.1e-3)
    assert stops[0][1] == pytest.approx(v0 ** 2 * arm.j0 / (2 * 0.21), rel=1e-3)
    assert all(phi == stops[0][1] for _, phi in stops)   # and never moves again


def test_stick_slip_trajectory_converges_with_substeps() -> None:
    """10 sub-steps vs 640 on a run with many stops and break-aways.

    Break-away is checked once per sub-step (an O(h) event delay), stops are located
    inside the sub-step; theta of the 1 ms / 10 sub-step run stays within 1e-4 rad.
    """
    def run(n: int) -> tuple[np.ndarray, int]:
        plant = Plant(K, PAPER_STICTION, substeps=n, initial=state(0.0, 0.3, -0.05, 0.4))
        out, events, was = [], 0, False
        for k in range(400):
            s = plant.step(0.4 * math.sin(2 * math.pi * k / 100))
            out.append(s.as_array())
            events += s.stuck != was
            was = s.stuck
        return np.array(out), events

    ref, events = run(640)
    got, _ = run(10)
    assert events >= 10
    assert np.abs(got[:, 2] - ref[:, 2]).max() < 1e-4
    assert np.abs(got[:, 0] - ref[:, 0]).max() < 2e-3


def test_asymmetric_levels_change_behaviour_by_direction() -> None:
    law = StaticFriction.stiction(Directional(0.15, 0.30), Directional(0.25, 0.40))
    # breakaway: +0.3 V exceeds fs_pos = 0.25 but -0.3 V is below fs_neg = 0.40
    up = Plant(K, law).step(0.3)
    held = Plant(K, law)
    for _ in range(20):
        down = held.step(-0.3)
        assert down.phi == 0.0
    assert up.phi_dot > 0.0 and not up.stuck
    assert down.phi_dot == 0.0 and down.stuck
    # sliding: the deceleration over one sample is b21 * fc of that direction
    fwd = Plant(K, law, initial=state(phi_dot=0.5)).step(0.0)
    back = Plant(K, law, initial=state(phi_dot=-0.5)).step(0.0)
    dv_fwd, dv_back = 0.5 - fwd.phi_dot, back.phi_dot + 0.5
    assert dv_fwd == pytest.approx(LIN.b21 * 0.15 * 1e-3, rel=1e-3)
    assert dv_back / dv_fwd == pytest.approx(0.30 / 0.15, rel=1e-3)


def test_drift_scales_the_levels_over_time() -> None:
    drift = Drift(amplitude=0.5, period=1.0)          # scale 1.5 at t = 0.25, 0.5 at 0.75
    law = StaticFriction.stiction(0.21, 0.25, drift=drift)
    # 0.3 V breaks a fixed 0.25 V joint, but not the drifted 0.375 V one at t = 0.25
    assert Plant(K, PAPER_STICTION).step(0.3).phi_dot > 0.0
    assert Plant(K, law, initial=state(t=0.25)).step(0.3).phi_dot == 0.0
    # 0.2 V holds a fixed joint but breaks the drifted 0.125 V one at t = 0.75
    assert Plant(K, PAPER_STICTION).step(0.2).phi_dot == 0.0
    assert Plant(K, law, initial=state(t=0.75)).step(0.2).phi_dot > 0.0
    # the sliding friction scales too: deceleration ratio 1.5 / 0.5
    hi = Plant(K, law, initial=state(phi_dot=0.5, t=0.25)).step(0.0)
    lo = Plant(K, law, initial=state(phi_dot=0.5, t=0.75)).step(0.0)
    assert (0.5 - hi.phi_dot) / (0.5 - lo.phi_dot) == pytest.approx(3.0, rel=1e-3)
    # a phase of pi swaps the two instants
    shifted = StaticFriction.stiction(0.21, 0.25, drift=Drift(0.5, 1.0, math.pi))
    assert Plant(K, shifted, initial=state(t=0.25)).step(0.2).phi_dot > 0.0
    assert Plant(K, shifted, initial=state(t=0.75)).step(0.3).phi_dot == 0.0


@settings(max_examples=25, deadline=None)
@given(phi_dot=st.floats(-2.0, 2.0), theta=st.floats(-0.3, 0.3),
       theta_dot=st.floats(-1.0, 1.0))
def test_stiction_never_adds_energy(phi_dot: float, theta: float, theta_dot: float) -> None:
    """With u = 0 friction only dissipates (up to round-off and the O(h^2) stop location)."""
    law = StaticFriction.stiction(0.21, 0.25, viscous=0.02)
    plant = Plant(K, law, initial=state(0.0, phi_dot, theta, theta_dot))
    e = energy(K, plant.state)
    for _ in range(150):
        s = plant.step(0.0)
        e_new = energy(K, s)
        assert e_new <= e + 1e-8
        e = e_new


# --- LuGre (10) in the plant ----------------------------------------------------------

@pytest.mark.parametrize('v0', [0.5, -0.5, 0.05])
def test_lugre_plant_force_settles_on_g_sign_v(v0: float) -> None:
    law = LuGreFriction(Directional(0.21, 0.3), Directional(0.04, 0.06), 80.0, 1.5,
                        viscous=Directional(0.02, 0.05), stribeck_velocity=0.3)
    # u equal to the steady-state friction keeps the heavy arm at (nearly) constant speed
    u = law.steady_state_force(v0, 0.0)
    plant = Plant(ARM_ONLY, law, initial=state(phi_dot=v0))
    for _ in range(1000):
        s = plant.step(u)
    v = s.phi_dot
    assert v == pytest.approx(v0, abs=5e-4)
    a0, a1, fv = (0.21, 0.04, 0.02) if v > 0 else (0.3, 0.06, 0.05)
    expected = math.copysign(a0 + a1 * math.exp(-(v / 0.3) ** 2), v) + fv * v
    assert plant.friction_force == pytest.approx(expected, rel=1e-5)
    assert law.sigma0 * s.z == pytest.approx(math.copysign(a0 + a1 * math.exp(-(v / 0.3) ** 2),
                                                           v), rel=1e-5)


@pytest.mark.parametrize('v0', [80.0, -300.0])
def test_lugre_plant_stays_accurate_at_high_arm_speed(v0: float) -> None:
    """sigma0 |v| / g * h > 2.8 here: a plain 0.1 ms RK4 step on z would blow up."""
    law = PAPER_LUGRE
    assert 80.0 * abs(v0) / 0.21 * 1e-4 > 2.8
    plant = Plant(ARM_ONLY, law, initial=state(phi_dot=v0))
    for _ in range(100):
        s = plant.step(law.steady_state_force(v0, 0.0))
    assert s.phi_dot == pytest.approx(v0, rel=1e-5)
    assert plant.friction_force == pytest.approx(math.copysign(0.21, v0), rel=1e-9)


def test_lugre_plant_drift_scales_the_friction() -> None:
    drift = Drift(0.4, 1000.0, math.pi / 2)            # scale ~1.4 for the whole run
    law = LuGreFriction(Directional(0.21, 0.3), Directional(0.04, 0.06), 80.0, 1.5,
                        stribeck_velocity=0.3, drift=drift)
    base = LuGreFriction(Directional(0.21, 0.3), Directional(0.04, 0.06), 80.0, 1.5,
                         stribeck_velocity=0.3)
    plant = Plant(ARM_ONLY, law, initial=state(phi_dot=-0.5))
    u = law.steady_state_force(-0.5, 0.0)
    for _ in range(1000):
        s = plant.step(u)
    assert plant.friction_force == pytest.approx(
        1.4 * base.steady_state_force(s.phi_dot, 0.0), rel=1e-4)


def test_lugre_plant_at_rest_presliding() -> None:
    """|u| < alpha0: the bristles hold the arm; at rest F = sigma0 z (no sigma1 term) = u."""
    plant = Plant(FurutaConstants(j0=0.05, j1=K.j1, c=0.0, g=K.g), PAPER_LUGRE,
                  initial=state(phi=1.0))
    for _ in range(3000):
        s = plant.step(0.1)
    assert abs(s.phi_dot) < 1e-9
    assert s.z == pytest.approx(0.1 / 80.0, rel=1e-6)
    assert 0.0 < s.phi - 1.0 < 5 * 0.1 / 80.0       # a micro-displacement, no sliding
    assert plant.friction_force == pytest.approx(80.0 * s.z, rel=1e-6)
    assert plant.friction_force == pytest.approx(0.1, rel=1e-6)


@settings(max_examples=20, deadline=None)
@given(us=st.lists(st.floats(-1.5, 1.5), min_size=5, max_size=5))
def test_lugre_bristle_deflection_stays_bounded(us: list[float]) -> None:
    """|z| <= max g / sigma0 for z(0) = 0, whatever the input ([3])."""
    plant = Plant(FurutaConstants(0.05, K.j1, 0.0, K.g), PAPER_LUGRE)
    bound = (0.21 + 0.022) / 80.0
    for u in us:
        for _ in range(100):
            s = plant.step(u)
            assert abs(s.z) <= bound * (1 + 1e-6)


# --- interface, state handling, errors ------------------------------------------------

def test_state_is_a_snapshot_and_time_advances() -> None:
    plant = Plant(K, PAPER_STICTION, period=2e-3, initial=state(theta=0.01, t=1.0))
    s = plant.step(0.0)
    s.theta = 99.0
    assert plant.state.theta != 99.0
    for _ in range(999):
        s = plant.step(0.0)
    assert s.t == pytest.approx(3.0, abs=1e-12)


def test_reset_and_push() -> None:
    plant = Plant(K, PAPER_STICTION, initial=state(theta=0.02))
    for _ in range(10):
        plant.step(0.0)
    plant.reset(state(phi=0.5, theta=-0.01, theta_dot=0.2))
    s = plant.state
    assert (s.phi, s.phi_dot, s.theta, s.theta_dot, s.t) == (0.5, 0.0, -0.01, 0.2, 0.0)
    assert s.stuck                                  # at rest under a sticking law
    plant.push_pendulum(0.25)
    assert plant.state.theta_dot == pytest.approx(0.45, abs=1e-15)
    assert plant.state.stuck


def test_non_finite_inputs_are_refused_and_change_nothing() -> None:
    plant = Plant(K, PAPER_STICTION, initial=state(theta=0.01))
    plant.step(0.1)
    before = plant.state
    for kwargs, name in (({'u': float('nan')}, 'u'),
                         ({'u': 0.0, 'arm_torque': float('inf')}, 'arm_torque'),
                         ({'u': 0.0, 'pendulum_torque': float('-inf')}, 'pendulum_torque')):
        with pytest.raises(InputError, match=name):
            plant.step(**kwargs)
    with pytest.raises(InputError, match='delta_theta_dot'):
        plant.push_pendulum(float('nan'))
    with pytest.raises(InputError, match='phi_dot'):
        plant.reset(state(phi_dot=0.1, stuck=True))
    with pytest.raises(InputError, match='theta'):
        plant.reset(state(theta=float('nan')))
    assert plant.state == before


@pytest.mark.parametrize(('kwargs', 'words'), [
    ({'period': 0.0}, ('period', '(0, inf)')),
    ({'period': -1e-3}, ('period', '(0, inf)')),
    ({'substeps': 0}, ('substeps', '[1, inf)')),
    ({'substeps': 2.5}, ('substeps', '[1, inf)')),
])
def test_bad_plant_parameters(kwargs: dict[str, float], words: tuple[str, ...]) -> None:
    with pytest.raises(ParameterError) as info:
        Plant(K, NO_FRICTION, **kwargs)  # type: ignore[arg-type]
    for word in words:
        assert word in str(info.value)


def test_too_few_substeps_for_a_stiff_lugre_law_is_refused() -> None:
    stiff = LuGreFriction(Directional(0.21, 0.21), Directional(0.02, 0.02), 80.0, 1000.0)
    with pytest.raises(ParameterError, match=r'substeps=10 .* use substeps >= \d+') as info:
        Plant(K, stiff, substeps=10)
    # the suggested number works and integrates stably (the bristles hold the arm)
    need = int(str(info.value).rsplit(' ', 1)[1])
    plant = Plant(K, stiff, substeps=need, initial=state(theta=0.01))
    for _ in range(50):
        s = plant.step(0.1)
    assert math.isfinite(s.phi_dot) and abs(s.phi_dot) < 1.0


def test_bad_friction_object_is_refused() -> None:
    with pytest.raises(ParameterError, match='friction'):
        Plant(K, 'stiction')  # type: ignore[arg-type]
