"""JointState on the loop topics without rclpy's per-field conversion: a CDR decoder, a writer of
CDR bytes, raw subscriptions.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from typing import Any

from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from furuta_ros.cdr import ENCAPSULATION, JointSample, decode_joint_state
from furuta_ros.clock import CLOCK_FOLLOWERS
from furuta_ros.throttle import throttled_logger

_U32 = struct.Struct('<I')


def _joint_state_layout(frame_id: str, names: Sequence[str], counts: Sequence[int]
                        ) -> tuple[struct.Struct, bytes]:
    """The Struct that packs one JointState layout, and its constant head.

    Packed as (encapsulation, sec, nanosec, head, *position, len(velocity), *velocity,
    len(effort), *effort): ``head`` holds frame_id, the names and the position count with
    their alignment, so only the stamp and the doubles change from message to message.
    """
    fmt = ['<4siI']
    head = bytearray()
    offset = 8                      # body offsets (after the encapsulation): stamp is 0..8

    def pad(align: int) -> bytes:
        nonlocal offset
        n = (-offset) % align
        offset += n
        return b'\x00' * n

    def string(text: str) -> bytes:
        nonlocal offset
        raw = text.encode() + b'\x00'
        offset += 4 + len(raw)
        return _U32.pack(len(raw)) + raw

    head += string(frame_id)
    head += pad(4)
    head += _U32.pack(len(names))
    offset += 4
    for name in names:
        head += pad(4)
        head += string(name)
    for i, count in enumerate(counts):
        padding = pad(4)
        offset += 4
        if i == 0:
            head += padding + _U32.pack(count)
        else:
            fmt.append(f'{len(padding)}xI')
        if count:
            padding = pad(8)
            if i == 0:
                head += padding
            else:
                fmt.append(f'{len(padding)}x')
            fmt.append(f'{count}d')
            offset += 8 * count
        if i == 0:
            fmt.insert(1, f'{len(head)}s')
    return struct.Struct(''.join(fmt)), bytes(head)


class JointStateWriter:
    """Publishes JointState messages of fixed names and array lengths as their CDR bytes.

    What :func:`decode_joint_state` is to a subscription: bytes that rclpy's deserializer
    reads as the same message (tested; padding zeroed), made without building a Python
    message: publishing the bytes
    costs a fraction of publishing the message (rclpy converts a message field by field).
    One layout per frame_id, made on first use.
    """

    def __init__(self, publisher: Any, names: Sequence[str], n_position: int, n_velocity: int,
                 n_effort: int) -> None:
        self._pub = publisher
        self._names = tuple(names)
        self._counts = (n_position, n_velocity, n_effort)
        self._layouts: dict[str, tuple[struct.Struct, bytes]] = {}
        self.last: bytes | None = None

    def encode(self, sec: int, nanosec: int, frame_id: str, position: Sequence[float] = (),
               velocity: Sequence[float] = (), effort: Sequence[float] = ()) -> bytes:
        """The serialized message; struct.error for arrays of other lengths than declared."""
        layout = self._layouts.get(frame_id)
        if layout is None:
            layout = self._layouts[frame_id] = _joint_state_layout(
                frame_id, self._names, self._counts)
        packer, head = layout
        _, nv, ne = self._counts
        return packer.pack(ENCAPSULATION, sec, nanosec, head, *position, nv, *velocity,
                           ne, *effort)

    def publish(self, sec: int, nanosec: int, frame_id: str, position: Sequence[float] = (),
                velocity: Sequence[float] = (), effort: Sequence[float] = ()) -> None:
        """Publish one message (stamp sec/nanosec) and keep it for :meth:`republish`."""
        self.last = self.encode(sec, nanosec, frame_id, position, velocity, effort)
        self._pub.publish(self.last)

    def republish(self) -> None:
        """Publish the last message again (lockstep: a sample already answered was resent)."""
        if self.last is not None:
            self._pub.publish(self.last)


def joint_state_subscription(node: Node, topic: str, callback: Callable[[JointSample], None],
                             qos: QoSProfile) -> Any:
    """Subscribe to a JointState topic; ``callback`` gets a JointSample per message.

    The subscription is raw: the CDR bytes are decoded by :func:`decode_joint_state`
    instead of being turned into a Python JointState (the costliest step of a
    subscription callback in rclpy). Another encoding falls back to rclpy's deserializer.
    """
    follower = CLOCK_FOLLOWERS.get(node)

    def on_raw(data: bytes) -> None:
        sample = decode_sample(node, topic, data)
        if sample is None:
            return
        if follower is not None and follower.pending and not follower.admit(sample):
            return
        callback(sample)
    return node.create_subscription(JointState, topic, on_raw, qos, raw=True)


def decode_sample(node: Node, topic: str, data: bytes) -> JointSample | None:
    """The JointSample in CDR ``data`` received on ``topic``; None (logged, throttled) if
    it is not a JointState."""
    try:
        return decode_joint_state(data)
    except (ValueError, struct.error, UnicodeDecodeError):
        try:
            return JointSample.from_msg(deserialize_message(data, JointState))
        except Exception:  # noqa: BLE001 - undecodable: dropped, like rmw would
            throttled_logger(node).warn(f'undecodable message on {topic} dropped',
                                        throttle_duration_sec=1.0)
            return None
