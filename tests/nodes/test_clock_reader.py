"""The loop nodes' fast clock read follows the node's clock, sim time included."""

from __future__ import annotations

import time

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock as ClockMsg  # noqa: E402

from furuta_ros.clock import now_ns_reader  # noqa: E402
from furuta_ros.qos import CLOCK_QOS  # noqa: E402

from .conftest import Harness  # noqa: E402

SIM_NS = 7_000_000_123


def test_the_reader_reads_wall_time_then_the_sim_time_switched_on_after_it(
        harness: Harness) -> None:
    node = harness.add(Node, node_name='clock_reader_under_test')
    now_ns = now_ns_reader(node)
    before = time.time_ns()
    read = now_ns()
    assert before - 1_000_000 <= read <= time.time_ns() + 1_000_000

    # switched on after the reader was made, as ClockFollower does at the first sample
    node.set_parameters([Parameter('use_sim_time', value=True)])
    pub = harness.node.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
    msg = ClockMsg()
    msg.clock.sec, msg.clock.nanosec = divmod(SIM_NS, 1_000_000_000)

    def at_sim_time() -> bool:
        pub.publish(msg)
        return node.get_clock().now().nanoseconds == SIM_NS

    assert harness.spin_until(at_sim_time)
    assert now_ns() == SIM_NS

    # and back on wall time once use_sim_time is switched off again
    node.set_parameters([Parameter('use_sim_time', value=False)])
    before = time.time_ns()
    read = now_ns()
    assert before - 1_000_000 <= read <= time.time_ns() + 1_000_000


def test_a_reader_made_on_sim_time_reads_sim_time(harness: Harness) -> None:
    node = harness.add(Node, node_name='clock_reader_on_sim_time',
                       parameter_overrides=[Parameter('use_sim_time', value=True)])
    now_ns = now_ns_reader(node)
    assert now_ns() == 0            # no /clock yet: ROS time is on, at 0
    pub = harness.node.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
    msg = ClockMsg()
    msg.clock.sec, msg.clock.nanosec = divmod(SIM_NS, 1_000_000_000)

    def at_sim_time() -> bool:
        pub.publish(msg)
        return now_ns() == SIM_NS

    assert harness.spin_until(at_sim_time)
    assert node.get_clock().now().nanoseconds == SIM_NS
