"""sensor_msgs/JointState from its CDR bytes: the one decoder of the stack (no rclpy).

The loop nodes decode what their raw subscriptions deliver
(:func:`furuta_ros.joint_state.joint_state_subscription`), the recorder checks what it
stores, and the bag reader (furuta_bringup.bagio) reads the recorded loop topics, all with
:func:`decode_joint_state`. It imports no ROS (nor does ``furuta_ros/__init__``), so
``furuta analyze`` and other tools load it without rclpy; it is part of furuta_ros, not
furuta_bringup, because the simulator, driver and compensator use it and must not depend on
the bringup package. :func:`encode_diagnostic_array` writes every node's status the same
way, as CDR bytes.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sensor_msgs.msg import JointState


class JointSample:
    """What is read from a sensor_msgs/JointState: stamp, frame_id, arrays (and names).

    position, velocity and effort are tuples of float (rad, rad/s, V); ``name`` is a tuple
    of str, empty unless asked for (no loop node reads it).
    """

    __slots__ = ('sec', 'nanosec', 'frame_id', 'position', 'velocity', 'effort', 'name')

    def __init__(self, sec: int, nanosec: int, frame_id: str, position: Sequence[float],
                 velocity: Sequence[float], effort: Sequence[float],
                 name: Sequence[str] = ()) -> None:
        self.sec = sec
        self.nanosec = nanosec
        self.frame_id = frame_id
        self.position = position
        self.velocity = velocity
        self.effort = effort
        self.name = name

    @property
    def stamp_ns(self) -> int:
        """header.stamp as integer ns."""
        return self.sec * 1_000_000_000 + self.nanosec

    @classmethod
    def from_msg(cls, msg: JointState) -> JointSample:
        """From a deserialized message."""
        return cls(msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id,
                   tuple(msg.position), tuple(msg.velocity), tuple(msg.effort),
                   tuple(msg.name))


def as_sample(msg: JointSample | JointState) -> JointSample:
    """A JointSample from either a JointSample (as is) or a deserialized JointState."""
    return msg if isinstance(msg, JointSample) else JointSample.from_msg(msg)


_CDR_LE = b'\x00\x01'                      # XCDR1 little endian, what Fast DDS sends
_HEAD = struct.Struct('<iII')               # stamp.sec, stamp.nanosec, len(frame_id)
_U32 = struct.Struct('<I')
_DOUBLES = [struct.Struct(f'<{n}d') for n in range(9)]


def decode_joint_state(data: bytes, *, names: bool = False, strict: bool = False,
                       spans: list[tuple[int, int]] | None = None) -> JointSample:
    """A JointState's fields from its serialized bytes (XCDR1 little endian).

    Reads exactly what rclpy's deserializer would (doubles bit for bit) at a tenth of the
    cost of building the Python message. ``names``: decode ``name`` too. ``strict``: also
    refuse what rosbags' deserializer refuses (a string without its NUL, more than 7 bytes
    after the last field), so that a bag reader falling back to rosbags counts the same
    messages as undecodable. ``spans``: a list the (start, end) byte spans of the non-empty
    arrays are appended to. ValueError (or struct.error) for another encoding or bad data.
    """
    if data[:2] != _CDR_LE:
        raise ValueError('not little-endian XCDR1')
    end = len(data)
    sec, nanosec, n = _HEAD.unpack_from(data, 4)
    off = 16 + n
    if off > end or (strict and n < 1):
        raise ValueError('truncated frame_id')
    frame_id = data[16:off - 1].decode() if n else ''
    off = (off + 3) & ~3                    # body offsets are relative to byte 4: 4-aligned
    (count,) = _U32.unpack_from(data, off)  # name: sequence<string>
    off += 4
    decoded: list[str] = []
    for _ in range(count):
        off = (off + 3) & ~3
        (n,) = _U32.unpack_from(data, off)
        if names or strict:
            if off + 4 + n > end or (strict and n < 1):
                raise ValueError('truncated name')
            if names:
                decoded.append(data[off + 4:off + 3 + n].decode())
        off += 4 + n
    arrays: list[tuple[float, ...]] = []
    for _ in range(3):                      # position, velocity, effort: sequence<double>
        off = (off + 3) & ~3
        (count,) = _U32.unpack_from(data, off)
        off += 4
        if count:
            off = 4 + ((off - 4 + 7) & ~7)  # doubles are 8-aligned (relative to the body)
            if off + 8 * count > end:
                raise ValueError('truncated JointState')
            fmt = _DOUBLES[count] if count < len(_DOUBLES) else struct.Struct(f'<{count}d')
            arrays.append(fmt.unpack_from(data, off))
            if spans is not None:
                spans.append((off, off + 8 * count))
            off += 8 * count
        else:
            arrays.append(())
    if off > end or (strict and end - off > 7):
        raise ValueError('truncated JointState' if off > end else 'bytes after JointState')
    return JointSample(sec, nanosec, frame_id, arrays[0], arrays[1], arrays[2],
                       tuple(decoded))


class JointStateLayouts:
    """Whether bytes are a JointState :func:`decode_joint_state` reads, for a reader of
    many messages of a few layouts (the recorder: one per topic and frame_id).

    Any bits are a double and any stamp is valid, so a message whose every other byte (and
    its length) equals that of a message already decoded is read alike: compared, not
    decoded (about 1.5 us against 5). At most ``size`` layouts are kept; more are decoded.
    """

    def __init__(self, size: int = 8) -> None:
        self._size = size
        #: length -> [(the spans compared, their bytes joined)]
        self._known: dict[int, list[tuple[tuple[tuple[int, int], ...], bytes]]] = {}
        self._count = 0

    def readable(self, data: bytes) -> bool:
        """Whether :func:`decode_joint_state` reads ``data`` (ValueError, struct.error or
        UnicodeDecodeError: False)."""
        for spans, skeleton in self._known.get(len(data), ()):
            if b''.join([data[a:b] for a, b in spans]) == skeleton:
                return True
        doubles: list[tuple[int, int]] = []
        try:
            decode_joint_state(data, spans=doubles)
        except (ValueError, struct.error, UnicodeDecodeError):
            return False
        if self._count < self._size:
            edges = [0, 4, 12]               # the encapsulation, then the stamp (any)
            for a, b in doubles:
                edges += [a, b]
            edges.append(len(data))
            spans = tuple((edges[i], edges[i + 1]) for i in range(0, len(edges), 2)
                          if edges[i + 1] > edges[i])
            self._known.setdefault(len(data), []).append(
                (spans, b''.join([data[a:b] for a, b in spans])))
            self._count += 1
        return True


#: XCDR1 little endian, options 0: what every message this module writes begins with
ENCAPSULATION = b'\x00\x01\x00\x00'
#: zero bytes that bring a body offset to the next multiple of 4, by ``offset & 3``
_PAD4 = (b'', b'\x00\x00\x00', b'\x00\x00', b'\x00')
_TIME = struct.Struct('<iI')

#: one DiagnosticStatus: level (0..255), name, message, hardware_id, (key, value) pairs
StatusFields = tuple[int, str, str, str, Sequence[tuple[str, str]]]


def encode_diagnostic_array(sec: int, nanosec: int, frame_id: str,
                            statuses: Sequence[StatusFields]) -> bytes:
    """A diagnostic_msgs/DiagnosticArray as its CDR bytes (XCDR1 little endian): what
    rclpy deserializes as the same message (tested; the padding zeroed, where rclpy leaves
    whatever its buffer held), without building the Python message field by field (90 us
    for a node's status of 30 values) and converting it again to publish it (100 us).

    ValueError for a level outside 0..255, struct.error for a stamp out of range.
    """
    parts: list[bytes] = [ENCAPSULATION, _TIME.pack(sec, nanosec)]
    append = parts.append
    pack_u32 = _U32.pack
    offset = 8                      # body offset (after the encapsulation), 4-aligned here
    # each u32 (a length or a count) 4-aligned; the strings and the level byte as they come
    raw = frame_id.encode()
    append(pack_u32(len(raw) + 1) + raw + b'\x00')
    offset += 5 + len(raw)
    pad = _PAD4[offset & 3]
    append(pad + pack_u32(len(statuses)))
    offset += len(pad) + 4
    for level, name, message, hardware_id, pairs in statuses:
        if not 0 <= level <= 255:
            raise ValueError(f'status level {level} is not a byte (0..255)')
        append(bytes((level,)))
        offset += 1
        for text in (name, message, hardware_id):
            raw = text.encode()
            pad = _PAD4[offset & 3]
            append(pad + pack_u32(len(raw) + 1) + raw + b'\x00')
            offset += len(pad) + 5 + len(raw)
        pad = _PAD4[offset & 3]
        append(pad + pack_u32(len(pairs)))
        offset += len(pad) + 4
        for pair in pairs:
            for text in pair:
                raw = text.encode()
                pad = _PAD4[offset & 3]
                append(pad + pack_u32(len(raw) + 1) + raw + b'\x00')
                offset += len(pad) + 5 + len(raw)
    return b''.join(parts)
