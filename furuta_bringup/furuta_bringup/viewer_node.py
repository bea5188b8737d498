"""viewer node: the running loop, live, on a Foxglove WebSocket server (foxglove-sdk).

Its own process, so it can never slow the loop: it subscribes best effort and raw to
every loop topic, keeps the first sample of every ``1 / rate`` of sample time (decided on
the stamp read from the CDR header, before anything is decoded) and hands those bytes to
the server as they came off the wire (ROS 2 schemas, CDR encoding: Foxglove decodes
them). It also forwards ``/diagnostics``, serves the rig's URDF (``robot_description``,
also on ROS with transient-local durability) and the link transforms computed from
``joint_states`` with that URDF, so Foxglove's 3D panel shows the arm and the pendulum
move. ``furuta run --foxglove`` starts it with the graph; ``viewer --ros-args -p
port:=8765`` watches a graph started by hand.
"""

from __future__ import annotations

import os
import struct
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import foxglove
from diagnostic_msgs.msg import DiagnosticArray
from foxglove.channels import FrameTransformsChannel
from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Timestamp, Vector3
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from furuta_bringup.package_files import package_file
from furuta_core.contract import LOOP_TOPICS
from furuta_core.errors import FurutaError, InputError, ParameterError
from furuta_core.params import ParamValue, get_float, get_int, get_str
from furuta_core.viewer import Decimator, UrdfJoint, joint_transform, urdf_joints
from furuta_ros.cdr import decode_joint_state
from furuta_ros.diagnostics import OK, WARN, Diagnostics
from furuta_ros.main import run_nodes
from furuta_ros.parameters import ParameterBinding

#: the subprotocol foxglove-sdk's server speaks (the renamed foxglove.websocket.v1)
SUBPROTOCOL = 'foxglove.sdk.v1'
#: joint_states drives the transforms: the angles the sensors measured
TRANSFORM_SOURCE = 'joint_states'
DESCRIPTION_TOPIC = 'robot_description'
TRANSFORMS_TOPIC = 'tf'
#: a late client gets robot_description within this (s), or at once when it subscribes
DESCRIPTION_PERIOD = 1.0
#: niceness the viewer process adds to its own: when the CPU is short, the loop's
#: processes (nice 0) run first and the viewer, best effort, loses samples instead
VIEWER_NICE = 10

#: the loop's publishers are best effort: a shallow best-effort reader, nothing queued up
VIEW_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                      history=HistoryPolicy.KEEP_LAST, depth=10)
DIAGNOSTICS_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                             history=HistoryPolicy.KEEP_LAST, depth=50)
#: robot_description as robot_state_publisher offers it: a late subscriber gets it too
DESCRIPTION_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                             history=HistoryPolicy.KEEP_LAST, depth=1,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)

_STAMP = struct.Struct('<iI')     # header.stamp right after the 4-byte CDR encapsulation
_CDR_LE = b'\x00\x01'


class ViewerError(FurutaError):
    """The viewer cannot serve: no URDF, or the server cannot bind its address."""


def rig_urdf_path() -> Path:
    """The rig's URDF, ``furuta_bringup/urdf/furuta.urdf``."""
    return package_file('urdf', 'furuta.urdf')


def layout_path() -> Path:
    """The Foxglove layout, ``furuta_bringup/config/foxglove_layout.json``."""
    return package_file('config', 'foxglove_layout.json')


@dataclass(frozen=True)
class ViewerSettings:
    """The viewer's parameters, checked: address, rate (Hz) and the URDF with its joints."""

    host: str
    port: int
    rate: float
    urdf: str
    joints: tuple[UrdfJoint, ...]

    @classmethod
    def from_params(cls, values: Mapping[str, ParamValue]) -> ViewerSettings:
        host = get_str(values, 'host').strip()
        if not host:
            raise ParameterError("parameter 'host' must be an address, e.g. 127.0.0.1")
        path = get_str(values, 'urdf_path') or str(rig_urdf_path())
        try:
            text = Path(path).read_text()
        except OSError as exc:
            raise ParameterError(f"parameter 'urdf_path': cannot read {path}: "
                                 f'{exc.strerror}') from None
        return cls(host=host, port=get_int(values, 'port'), rate=get_float(values, 'rate'),
                   urdf=text, joints=tuple(urdf_joints(text)))


def ros_schema(ros_type: str) -> foxglove.Schema:
    """The ros2msg schema of ``pkg/msg/Name`` with its dependencies, as MCAP writes it."""
    text, _ = get_typestore(Stores.ROS2_JAZZY).generate_msgdef(ros_type, ros_version=2)
    return foxglove.Schema(name=ros_type, encoding='ros2msg', data=text.encode())


class FoxgloveSink:
    """The Foxglove WebSocket server and its channels (one foxglove Context of its own)."""

    def __init__(self, host: str, port: int) -> None:
        self.context = foxglove.Context()
        self.subscribed: dict[str, int] = {}   # topic -> subscriptions of all clients
        self.pending: set[str] = set()         # topics a client just subscribed to
        try:
            self.server = foxglove.start_server(name='furuta', host=host, port=port,
                                                server_listener=self,  # type: ignore[arg-type]
                                                context=self.context)
        except RuntimeError as exc:
            raise ViewerError(f'cannot serve Foxglove on {host}:{port}: {exc}') from None
        self.port = self.server.port
        self._channels: dict[str, Any] = {}

    def ros_channel(self, topic: str, ros_type: str) -> Any:
        """A channel carrying the CDR bytes of a ROS 2 message type."""
        channel = foxglove.Channel(topic, schema=ros_schema(ros_type), message_encoding='cdr',
                                   context=self.context)
        self._channels[topic] = channel
        return channel

    def transforms_channel(self, topic: str) -> Any:
        """A channel of foxglove.FrameTransforms (the 3D panel's transform tree)."""
        channel = FrameTransformsChannel(topic, context=self.context)
        self._channels[topic] = channel
        return channel

    # ServerListener (called on the server's thread: record only)
    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.subscribed[channel.topic] = self.subscribed.get(channel.topic, 0) + 1
        self.pending.add(channel.topic)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        self.subscribed[channel.topic] = max(0, self.subscribed.get(channel.topic, 0) - 1)

    def stop(self) -> None:
        """Stop serving (idempotent)."""
        self.server.stop()


class TopicView:
    """One forwarded topic: the decimator and what it counted."""

    __slots__ = ('channel', 'decimator', 'malformed', 'received')

    def __init__(self, channel: Any, rate: float) -> None:
        self.channel = channel
        self.decimator = Decimator(rate)
        self.received = 0
        self.malformed = 0


class ViewerNode(Node):
    """Serves the loop topics, /diagnostics, robot_description and the rig's transforms."""

    def __init__(self, make_sink: Callable[[str, int], FoxgloveSink] = FoxgloveSink,
                 **kwargs: Any) -> None:
        super().__init__('viewer', **kwargs)
        self._params = ParameterBinding(self, 'viewer', ViewerSettings.from_params,
                                        self._on_change)
        settings: ViewerSettings = self._params.config
        self.sink = make_sink(settings.host, settings.port)
        self.get_logger().info(f'Foxglove WebSocket server on ws://{settings.host}:'
                               f'{self.sink.port} ({SUBPROTOCOL}); layout: {layout_path()}')
        self._joints = {j.name: j for j in settings.joints}
        self.views: dict[str, TopicView] = {}
        for topic in LOOP_TOPICS:
            name = self.resolve_topic_name(topic)
            view = TopicView(self.sink.ros_channel(name, 'sensor_msgs/msg/JointState'),
                             settings.rate)
            self.views[topic] = view
            self.create_subscription(JointState, topic, self._forwarder(topic, view),
                                     VIEW_QOS, raw=True)
        self._diagnostics = self.sink.ros_channel('/diagnostics',
                                                  'diagnostic_msgs/msg/DiagnosticArray')
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                 DIAGNOSTICS_QOS, raw=True)
        self._transforms = self.sink.transforms_channel(self.resolve_topic_name(TRANSFORMS_TOPIC))
        self.transforms_sent = 0
        self.skipped_transforms = 0
        description = String(data=settings.urdf)
        self._description_topic = self.resolve_topic_name(DESCRIPTION_TOPIC)
        self._description_bytes = serialize_message(description)
        self._description = self.sink.ros_channel(self._description_topic,
                                                  'std_msgs/msg/String')
        self._description_sent_at = -DESCRIPTION_PERIOD
        self.descriptions_sent = 0
        self.create_publisher(String, DESCRIPTION_TOPIC, DESCRIPTION_QOS).publish(description)
        # steady clock: the view runs the same in either time mode (use_sim_time or not)
        self.create_timer(0.1, self._on_tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._diag = Diagnostics(self, self._report)

    def _on_change(self, settings: ViewerSettings, values: Mapping[str, ParamValue]) -> None:
        for view in self.views.values():
            view.decimator = Decimator(settings.rate)

    def _forwarder(self, topic: str, view: TopicView) -> Callable[[bytes], None]:
        drives_transforms = topic == TRANSFORM_SOURCE

        def on_raw(data: bytes) -> None:
            view.received += 1
            if len(data) < 12 or data[:2] != _CDR_LE:
                view.malformed += 1
                return
            sec, nanosec = _STAMP.unpack_from(data, 4)
            if not view.decimator.accept(sec * 1_000_000_000 + nanosec):
                return
            try:
                sample = decode_joint_state(data)
            except (ValueError, struct.error, UnicodeDecodeError):
                view.malformed += 1
                return
            now = time.time_ns()
            view.channel.log(data, log_time=now)
            if drives_transforms:
                self._send_transforms(sample.position, now)
        return on_raw

    def _send_transforms(self, position: Sequence[float], now: int) -> None:
        """Link poses from joint_states' positions (arm = phi, pendulum = theta)."""
        names = ('arm', 'pendulum')
        if len(position) < len(names):
            self.skipped_transforms += 1
            return
        stamp = Timestamp(sec=now // 1_000_000_000, nsec=now % 1_000_000_000)
        transforms = []
        angles = dict(zip(names, position, strict=False))
        try:
            for joint in self._joints.values():
                xyz, q = joint_transform(joint, angles.get(joint.name, 0.0))
                transforms.append(FrameTransform(
                    timestamp=stamp, parent_frame_id=joint.parent, child_frame_id=joint.child,
                    translation=Vector3(x=xyz[0], y=xyz[1], z=xyz[2]),
                    rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])))
        except InputError:      # a NaN angle: no pose for this sample
            self.skipped_transforms += 1
            return
        self._transforms.log(FrameTransforms(transforms=transforms), log_time=now)
        self.transforms_sent += 1

    def _on_diagnostics(self, data: bytes) -> None:
        self._diagnostics.log(data, log_time=time.time_ns())

    def _on_tick(self) -> None:
        """robot_description to a client that just subscribed, and once a second."""
        now = time.monotonic()
        pending = self._description_topic in self.sink.pending
        if pending or now - self._description_sent_at >= DESCRIPTION_PERIOD:
            self.sink.pending.discard(self._description_topic)
            self._description.log(self._description_bytes, log_time=time.time_ns())
            self._description_sent_at = now
            self.descriptions_sent += 1

    def _report(self) -> tuple[int, str, dict[str, object]]:
        values: dict[str, object] = {'port': self.sink.port,
                                     'clients_subscribed': sum(self.sink.subscribed.values()),
                                     'transforms_sent': self.transforms_sent,
                                     'skipped_transforms': self.skipped_transforms,
                                     'descriptions_sent': self.descriptions_sent}
        malformed = 0
        for topic, view in self.views.items():
            values[f'{topic}.received'] = view.received
            values[f'{topic}.forwarded'] = view.decimator.passed
            malformed += view.malformed
        values['malformed'] = malformed
        return (WARN if malformed else OK), 'serving', values

    def destroy_node(self) -> None:
        """Stop the server before the node goes."""
        self.sink.stop()
        super().destroy_node()  # type: ignore[no-untyped-call]


def main(args: Sequence[str] | None = None) -> int:
    """Run the viewer node (at a lower CPU priority than the loop)."""
    os.nice(VIEWER_NICE)
    return run_nodes(lambda: [ViewerNode()], args,
                     'live Foxglove view of the Furuta loop (foxglove-sdk WebSocket server)')


if __name__ == '__main__':
    raise SystemExit(main())
