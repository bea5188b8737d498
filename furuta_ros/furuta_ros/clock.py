"""The loop nodes' clock: when use_sim_time is not given, follow the simulator's time mode (sim
time with a lockstep /clock, wall time without).
"""

from __future__ import annotations

import time
import weakref
from collections.abc import Callable

from rclpy.clock import ClockChange, JumpThreshold, ROSClock, TimeJump
from rclpy.node import Node
from rclpy.parameter import Parameter

from furuta_ros.cdr import JointSample
from furuta_ros.throttle import throttled_logger

#: The loop nodes whose clock follows the simulator's time mode when use_sim_time is unset.
FOLLOWS_SIMULATOR_CLOCK = frozenset(('theta_filter', 'controller', 'friction_compensator'))


#: A first sample stamped this long before the wall clock is sim time (lockstep stamps are
#: t_k = 1 s + k h): with no /clock publisher seen yet, it is held back, never judged stale.
SIM_STAMP_AGE_NS = 60 * 1_000_000_000


class ClockFollower:
    """Chooses a loop node's clock at its first input sample when use_sim_time is unset.

    A lockstep simulator publishes /clock (from its start, before sample 0), the driver and
    a realtime simulator do not. So: a /clock publisher in the graph at the first sample:
    use_sim_time becomes true (the lockstep graph: its stale check measures sim time); none:
    wall time stays (the rig: its stale check measures wall time, as furuta run sets it).
    A first sample stamped minutes before the wall clock with no /clock publisher seen yet
    (a lockstep sample that beat the discovery of /clock) is dropped, not judged: the
    simulator sends it again with its /clock. Decided once; a use_sim_time given as a
    parameter (file, ``-p``) is kept as is, and nothing is followed.
    """

    def __init__(self, node: Node) -> None:
        self._node = node
        self.pending = True
        self.held_back = 0

    def admit(self, sample: JointSample) -> bool:
        """Decide on this first sample; False: drop it (sim-time stamp, no /clock yet)."""
        node = self._node
        if node.count_publishers('/clock') > 0:
            self.pending = False
            node.set_parameters([Parameter('use_sim_time', value=True)])
            node.get_logger().info('a /clock publisher is up (a lockstep simulator): on sim '
                                   'time (use_sim_time true; set use_sim_time to choose)')
            return True
        age_ns = node.get_clock().now().nanoseconds - sample.stamp_ns
        if age_ns > SIM_STAMP_AGE_NS:
            self.held_back += 1
            throttled_logger(node).warn(
                f'sample stamped {age_ns * 1e-9:.0f} s ago and no /clock publisher yet: '
                "waiting for a lockstep simulator's /clock (or set use_sim_time)",
                throttle_duration_sec=2.0)
            return False
        self.pending = False
        node.get_logger().info('no /clock publisher: on wall time (use_sim_time false; set '
                               'use_sim_time to choose)')
        return True


CLOCK_FOLLOWERS: weakref.WeakKeyDictionary[Node, ClockFollower] = weakref.WeakKeyDictionary()


def use_sim_time_given(node: Node) -> bool:
    """Whether use_sim_time came as a parameter (file, ``-p``, parameter_overrides)."""
    overrides = getattr(node, '_parameter_overrides', None)   # rclpy keeps them there
    return overrides is None or 'use_sim_time' in overrides


def follow_simulator_clock(node: Node) -> ClockFollower | None:
    """Let ``node``'s clock follow the simulator's time mode (:class:`ClockFollower`)
    unless use_sim_time was given; call before its joint_state_subscription calls."""
    if use_sim_time_given(node):
        return None
    follower = CLOCK_FOLLOWERS[node] = ClockFollower(node)
    return follower


def now_ns_reader(node: Node) -> Callable[[], int]:
    """``node``'s clock as a call that returns its time in ns (sim time once it is active).

    The loop reads its clock several times a sample. rclpy's ``Clock.now`` builds a ``Time``
    for each read (about 2.2 us on this machine class); a read of the clock handle is 0.9-1.7
    us. While ROS time is not active, a ROS clock reads the system clock (rcl: CLOCK_REALTIME,
    what ``time.time_ns`` reads, 0.05 us), so the reader does that, and reads the handle while
    sim time is on: a jump callback on the clock's change (rclpy's TimeSource switches the
    node's clock object when use_sim_time changes) tells which. One reader serves the node's
    life.
    """
    clock = node.get_clock()
    handle = clock.handle   # what Clock.now reads, without the Time around it

    def by_handle() -> int:
        with handle:
            return handle.get_now().nanoseconds
    if not isinstance(clock, ROSClock):
        return by_handle
    sim_time = [clock.ros_time_is_active]

    def on_change(jump: TimeJump) -> None:
        if jump.clock_change == ClockChange.ROS_TIME_ACTIVATED:
            sim_time[0] = True
        elif jump.clock_change == ClockChange.ROS_TIME_DEACTIVATED:
            sim_time[0] = False
    # kept by the reader: the callback lives as long as its handle
    jump_handle = clock.create_jump_callback(
        JumpThreshold(min_forward=None, min_backward=None, on_clock_change=True),
        post_callback=on_change)
    wall_ns = time.time_ns

    def now_ns() -> int:
        return by_handle() if sim_time[0] else wall_ns()
    now_ns.jump_handle = jump_handle  # type: ignore[attr-defined]
    return now_ns
