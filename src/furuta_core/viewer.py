"""What the live viewer computes, without ROS: sample decimation and the rig's transforms.

The viewer forwards the 1 kHz loop at a lower rate (:class:`Decimator`, on the samples'
stamps, so every topic keeps the same samples k) and turns the joint angles into the
transforms of the rig's links (:func:`urdf_joints`, :func:`joint_transform`), read from
the same URDF it serves, so the 3D view and the model cannot disagree.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

from .errors import InputError, ParameterError, check_range

Vector = tuple[float, float, float]
#: unit quaternion (x, y, z, w)
Quaternion = tuple[float, float, float, float]


class Decimator:
    """Passes the first sample of every ``1 / rate_hz`` interval of sample time.

    Decided on the stamp alone, so it costs nothing per dropped sample and two topics
    carrying the same samples keep the same ones. A stamp that falls in the interval
    already passed is dropped; any other (later, or earlier: a restarted graph, a sample
    stamped in the future by someone else) passes and becomes the interval to compare with,
    so no stamp can silence the viewer.
    """

    def __init__(self, rate_hz: float) -> None:
        rate = check_range('rate', rate_hz, low=0.0, low_open=True)
        self.interval_ns = max(1, round(1e9 / rate))
        self._bucket: int | None = None
        self.passed = 0
        self.dropped = 0

    def accept(self, stamp_ns: int) -> bool:
        """True if the sample stamped ``stamp_ns`` (ns) is to be forwarded."""
        bucket = stamp_ns // self.interval_ns
        if bucket == self._bucket:
            self.dropped += 1
            return False
        self._bucket = bucket
        self.passed += 1
        return True


@dataclass(frozen=True)
class UrdfJoint:
    """One joint of a URDF: its frames, origin (m, rad) and axis (unit vector)."""

    name: str
    kind: str
    parent: str
    child: str
    xyz: Vector
    rpy: Vector
    axis: Vector


_MOVING = ('revolute', 'continuous')


def _triple(text: str | None, default: Vector, where: str) -> Vector:
    if text is None:
        return default
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        raise ParameterError(f'{where}: {text!r} is not three numbers') from None
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise ParameterError(f'{where}: {text!r} is not three finite numbers')
    return values[0], values[1], values[2]


def urdf_joints(text: str) -> list[UrdfJoint]:
    """The joints of a URDF document (fixed, revolute or continuous ones only)."""
    try:
        robot = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ParameterError(f'URDF is not valid XML: {exc}') from None
    if robot.tag != 'robot':
        raise ParameterError(f'URDF root element is <{robot.tag}>, not <robot>')
    joints = []
    for element in robot.iter('joint'):
        name = element.get('name', '')
        kind = element.get('type', '')
        where = f'URDF joint {name!r}'
        if kind not in ('fixed', *_MOVING):
            raise ParameterError(f'{where}: type {kind!r} is not fixed, revolute or continuous')
        parent, child = element.find('parent'), element.find('child')
        if parent is None or child is None or not parent.get('link') or not child.get('link'):
            raise ParameterError(f'{where} needs <parent link=...> and <child link=...>')
        origin, axis_element = element.find('origin'), element.find('axis')
        xyz = _triple(None if origin is None else origin.get('xyz'), (0.0, 0.0, 0.0), where)
        rpy = _triple(None if origin is None else origin.get('rpy'), (0.0, 0.0, 0.0), where)
        axis = _triple(None if axis_element is None else axis_element.get('xyz'),
                       (1.0, 0.0, 0.0), where)
        norm = math.sqrt(sum(a * a for a in axis))
        if norm == 0.0:
            raise ParameterError(f'{where}: axis is the zero vector')
        joints.append(UrdfJoint(name, kind, str(parent.get('link')), str(child.get('link')),
                                xyz, rpy, (axis[0] / norm, axis[1] / norm, axis[2] / norm)))
    return joints


def quaternion_multiply(a: Quaternion, b: Quaternion) -> Quaternion:
    """Hamilton product a * b: rotation b, expressed in the frame rotated by a."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def axis_angle(axis: Vector, angle: float) -> Quaternion:
    """Rotation by ``angle`` (rad) about the unit vector ``axis``."""
    s = math.sin(0.5 * angle)
    return axis[0] * s, axis[1] * s, axis[2] * s, math.cos(0.5 * angle)


def rpy_quaternion(rpy: Vector) -> Quaternion:
    """URDF's fixed-axis roll, pitch, yaw (rad): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll = axis_angle((1.0, 0.0, 0.0), rpy[0])
    pitch = axis_angle((0.0, 1.0, 0.0), rpy[1])
    yaw = axis_angle((0.0, 0.0, 1.0), rpy[2])
    return quaternion_multiply(yaw, quaternion_multiply(pitch, roll))


def joint_transform(joint: UrdfJoint, position: float) -> tuple[Vector, Quaternion]:
    """Pose of the joint's child frame in its parent frame at joint ``position`` (rad).

    Translation (m) and rotation (x, y, z, w), as robot_state_publisher computes them:
    the joint origin, then the rotation about the axis (ignored for a fixed joint).
    """
    rotation = rpy_quaternion(joint.rpy)
    if joint.kind in _MOVING:
        if not math.isfinite(position):
            raise InputError(f'joint {joint.name!r}: position {position} is not finite')
        rotation = quaternion_multiply(rotation, axis_angle(joint.axis, position))
    return joint.xyz, rotation
