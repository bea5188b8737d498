"""The loop's contract, stated once: topics, joints, what each field means, who may drive the
actuator, the lockstep repeat rule, and how a lost sample is counted.

Every node, the recorder, the bag reader and the ROS-free loop use these names; nothing
here imports ROS. The message type of every loop topic is sensor_msgs/JointState, stamped
with t_k of the sample it was computed from.
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import NDArray

from .supervisor import SupervisorState

#: The loop topics (relative to the namespace), in the order of the loop.
LOOP_TOPICS: Final = ('joint_states', 'state', 'linear_control', 'friction_estimate',
                      'command', 'ground_truth')

#: Joint names of the two-joint messages (joint_states, state, ground_truth).
JOINTS: Final = ('arm', 'pendulum')
#: Joint names of the one-joint messages (linear_control, friction_estimate, command).
ARM: Final = ('arm',)

#: What each array of each loop topic holds (units: rad, rad/s, V).
FIELDS: Final = {
    'joint_states': 'position [phi, theta] rad (encoder, potentiometer); velocity '
                    '[phi_dot rad/s (tachometer), NaN: the pendulum rate is not measured]',
    'state': 'position [phi, theta_f] rad; velocity [phi_dot, theta_f_dot] rad/s',
    'linear_control': 'effort [u_bar] V; header.frame_id: the supervisor state',
    'friction_estimate': 'effort [F_hat] V',
    'command': 'effort [u] V = clamp(u_bar + F_hat, +-10 V); header.frame_id: the '
               'supervisor state it was computed under',
    'ground_truth': 'position [phi, theta] rad; velocity [phi_dot, theta_dot] rad/s; '
                    'effort [true friction V, applied u V]',
}

#: header.frame_id values of linear_control and command: the supervisor's states.
AUTHORITY_VALUES: Final = tuple(state.value for state in SupervisorState)
#: The one frame_id under which a command may move the arm.
DRIVE: Final = SupervisorState.BALANCING.value


def authorises(frame_id: str) -> bool:
    """True if a command carrying ``frame_id`` may reach the actuator (the supervisor was
    balancing when it was computed); anything else is applied as 0 V."""
    return frame_id == DRIVE


def sample_steps(delta_ns: int, period_ns: int) -> int:
    """Whole sampling periods in ``delta_ns`` (ns), rounded half up, in integers.

    Consecutive samples are 1 step apart; a step of n > 1 means n - 1 samples were lost,
    a step below 1 a repeat or a sample out of order. Every gap counter uses this.
    """
    return (delta_ns + period_ns // 2) // period_ns


def sample_steps_array(delta_ns: NDArray[np.int64], period_ns: int) -> NDArray[np.int64]:
    """:func:`sample_steps` of every element (same rounding, exact in int64)."""
    out: NDArray[np.int64] = (np.asarray(delta_ns, dtype=np.int64) + period_ns // 2
                              ) // period_ns
    return out


class RepeatRule:
    """Lockstep's repeat rule for a loop node's input.

    The simulator sends a sample again when its command did not arrive in time; a node
    that has already answered that stamp answers it again with the same output and does
    not step its state, so a lost message costs time, never determinism.
    """

    __slots__ = ('answered_ns', 'repeats')

    def __init__(self) -> None:
        self.answered_ns = -1
        self.repeats = 0

    def is_repeat(self, stamp_ns: int) -> bool:
        """True (and counted) if ``stamp_ns`` is the stamp this node answered last."""
        if stamp_ns == self.answered_ns:
            self.repeats += 1
            return True
        return False

    def answer(self, stamp_ns: int) -> None:
        """``stamp_ns`` is being answered now (after every check that may refuse it)."""
        self.answered_ns = stamp_ns
