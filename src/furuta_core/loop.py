"""The per-sample arithmetic shared by the ROS nodes and the ROS-free closed loop.

Both must compute bit-identical numbers, so each operation lives here exactly once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

#: Actuator limit: the normalised command range is +-10 V.
U_MAX = 10.0

#: A sample stamped more than this many periods ahead of the receiver's own clock is
#: refused. A legitimate one is never ahead by more than one: in realtime the stamp is the
#: instant the sample was due on the same clock; in lockstep /clock carries t_k before
#: sample k goes out (and t_0 while the simulator waits to start).
MAX_AHEAD_PERIODS = 5


def linear_control(gain: Sequence[float], x: Sequence[float]) -> float:
    """u_bar = -L x (4) in V for state x = (phi, phi_dot, theta, theta_dot)."""
    return -(gain[0] * x[0] + gain[1] * x[1] + gain[2] * x[2] + gain[3] * x[3])


def actuator_command(u_bar: float, f_hat: float, enabled: bool) -> float:
    """u = clamp(u_bar + F_hat, +-10 V) (3) when enabled, else 0; never NaN or inf."""
    if not enabled:
        return 0.0
    u = u_bar + f_hat
    if not math.isfinite(u):
        return 0.0
    return U_MAX if u > U_MAX else -U_MAX if u < -U_MAX else u


def stamp_ahead(stamp_ns: int, now_ns: int, period_ns: int) -> bool:
    """True if ``stamp_ns`` lies more than MAX_AHEAD_PERIODS periods after ``now_ns``, the
    receiver's own clock (ns): such a sample must never become the newest.

    A clock at 0 has no time yet (use_sim_time with no /clock received, e.g. a driver graph
    run on sim time that nothing publishes): there is nothing to judge against, so no
    stamp is called ahead. The actuator is still safe: the simulator and the driver apply
    a command only for a sample they issued themselves.
    """
    return now_ns > 0 and stamp_ns - now_ns > MAX_AHEAD_PERIODS * period_ns


def period_ns(period: float) -> int:
    """A sampling period in s as whole nanoseconds (stamps are integer ns everywhere)."""
    return round(period * 1e9)


def stamp_seconds(stamp_ns: int) -> float:
    """Stamp (ns) -> s, the one conversion every component uses."""
    return stamp_ns * 1e-9
