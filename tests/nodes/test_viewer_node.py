"""The viewer node with a recording stand-in for the Foxglove server: decimation on stamps,
transforms from joint_states, robot_description on subscribe, hostile input counted."""

from __future__ import annotations

import math
from typing import Any

import pytest
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from furuta_bringup.viewer_node import ViewerNode
from furuta_core.errors import ParameterError

from .conftest import Harness

QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


class RecordingChannel:
    def __init__(self, topic: str) -> None:
        self.topic = topic
        self.logged: list[Any] = []

    def log(self, message: Any, log_time: int | None = None) -> None:
        self.logged.append(message)


class RecordingSink:
    """What ViewerNode needs of FoxgloveSink, without a server."""

    def __init__(self, host: str, port: int) -> None:
        self.port = port
        self.pending: set[str] = set()
        self.subscribed: dict[str, int] = {}
        self.channels: dict[str, RecordingChannel] = {}
        self.stopped = False

    def ros_channel(self, topic: str, ros_type: str) -> RecordingChannel:
        return self.channels.setdefault(topic, RecordingChannel(topic))

    def transforms_channel(self, topic: str) -> RecordingChannel:
        return self.channels.setdefault(topic, RecordingChannel(topic))

    def stop(self) -> None:
        self.stopped = True


def joint_state(k: int, phi: float, theta: float) -> JointState:
    msg = JointState(name=['arm', 'pendulum'], position=[phi, theta], velocity=[0.0, 0.0])
    ns = 1_000_000_000 + k * 1_000_000
    msg.header.stamp.sec, msg.header.stamp.nanosec = ns // 10**9, ns % 10**9
    return msg


def viewer(harness: Harness) -> tuple[ViewerNode, RecordingSink]:
    sinks: list[RecordingSink] = []

    def make_sink(host: str, port: int) -> RecordingSink:
        sinks.append(RecordingSink(host, port))
        return sinks[0]
    node = harness.add(ViewerNode, make_sink=make_sink)
    return node, sinks[0]


def test_forwards_one_sample_per_10_ms_and_the_transforms(harness: Harness) -> None:
    node, sink = viewer(harness)
    pub = harness.node.create_publisher(JointState, 'joint_states', QOS)
    assert harness.spin_until(lambda: pub.get_subscription_count() > 0)
    for k in range(100):
        pub.publish(joint_state(k, 0.1, 0.05))
        harness.spin_for(0.002)
    assert harness.spin_until(lambda: node.views['joint_states'].received == 100)
    forwarded = [deserialize_message(b, JointState) for b in sink.channels['/joint_states'].logged]
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in forwarded]
    assert len(stamps) == 10 and len({s // 10_000_000 for s in stamps}) == 10
    transforms = sink.channels['/tf'].logged
    assert len(transforms) == len(forwarded)
    encoded = transforms[-1].encode()     # foxglove.FrameTransforms, protobuf
    for frame in (b'base_link', b'arm_link', b'pendulum_link'):
        assert frame in encoded
    # the poses themselves: tests/core/test_viewer.py (joint_transform)


def test_hostile_input_is_counted_never_forwarded_or_fatal(harness: Harness) -> None:
    node, sink = viewer(harness)
    pub = harness.node.create_publisher(JointState, 'joint_states', QOS)
    assert harness.spin_until(lambda: pub.get_subscription_count() > 0)
    pub.publish(b'\x00\x01\x00\x00garbage that is not a JointState')
    pub.publish(b'\x01')
    pub.publish(joint_state(0, math.nan, 0.0))
    assert harness.spin_until(lambda: node.views['joint_states'].received == 3)
    view = node.views['joint_states']
    assert view.malformed == 2
    assert len(sink.channels['/joint_states'].logged) == 1     # the NaN sample is forwarded
    assert node.skipped_transforms == 1 and not sink.channels['/tf'].logged
    assert node._report()[0] == 1                             # WARN: malformed input seen


def test_robot_description_on_subscribe_and_on_ros(harness: Harness) -> None:
    node, sink = viewer(harness)
    described = sink.channels['/robot_description']
    assert harness.spin_until(lambda: len(described.logged) == 1)   # the first, at once
    sink.pending.add('/robot_description')                          # a client subscribes
    assert harness.spin_until(lambda: len(described.logged) == 2, timeout=0.6)
    got: list[String] = []
    late = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
    harness.node.create_subscription(String, 'robot_description', got.append, late)
    assert harness.spin_until(lambda: bool(got))
    assert '<joint name="pendulum"' in got[0].data
    assert deserialize_message(described.logged[0], String).data == got[0].data
    node.destroy_node()
    harness.nodes.remove(node)
    assert sink.stopped


def test_unreadable_urdf_is_refused_at_start(harness: Harness, tmp_path: Any) -> None:
    with pytest.raises(ParameterError, match='urdf_path'):
        harness.add(ViewerNode, make_sink=RecordingSink,
                    parameter_overrides=[Parameter('urdf_path', value=str(tmp_path / 'no'))])
    bad = tmp_path / 'bad.urdf'
    bad.write_text('<robot><joint name="j" type="floating"/></robot>')
    with pytest.raises(ParameterError, match='floating'):
        harness.add(ViewerNode, make_sink=RecordingSink,
                    parameter_overrides=[Parameter('urdf_path', value=str(bad))])
