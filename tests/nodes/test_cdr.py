"""The loop nodes' raw JointState decoder reads exactly what rclpy's deserializer reads."""

from __future__ import annotations

import math
import random
import struct
from types import SimpleNamespace

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from furuta_ros.cdr import (
    JointSample,
    JointStateLayouts,
    StatusFields,
    as_sample,
    decode_joint_state,
    encode_diagnostic_array,
)
from furuta_ros.joint_state import JointStateWriter

_finite = st.floats(allow_nan=False)


def random_joint_state(rnd: random.Random) -> JointState:
    msg = JointState()
    msg.header.stamp.sec = rnd.randint(-2**31, 2**31 - 1)
    msg.header.stamp.nanosec = rnd.randint(0, 999_999_999)
    msg.header.frame_id = ''.join(rnd.choice('abz\u00e9') for _ in range(rnd.randint(0, 12)))
    msg.name = [''.join(rnd.choice('xy') for _ in range(rnd.randint(0, 9)))
                for _ in range(rnd.randint(0, 4))]
    specials = (math.nan, math.inf, -math.inf, -0.0, 5e-324, 1.7976931348623157e308)

    def values() -> list[float]:
        return [rnd.choice((rnd.uniform(-1e3, 1e3), *specials))
                for _ in range(rnd.randint(0, 12))]
    msg.position, msg.velocity, msg.effort = values(), values(), values()
    return msg


def bits(values: object) -> bytes:
    seq = list(values)  # type: ignore[call-overload]
    return struct.pack(f'<{len(seq)}d', *seq)


def test_decoder_matches_rclpy_for_random_messages() -> None:
    rnd = random.Random(7)
    for _ in range(3000):
        msg = random_joint_state(rnd)
        sample = decode_joint_state(serialize_message(msg))
        assert (sample.sec, sample.nanosec, sample.frame_id) == (
            msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id)
        assert sample.stamp_ns == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        for got, want in ((sample.position, msg.position), (sample.velocity, msg.velocity),
                          (sample.effort, msg.effort)):
            assert bits(got) == bits(want)          # bit for bit, NaN payloads included


def test_other_encodings_and_garbage_are_refused() -> None:
    data = serialize_message(JointState(position=[1.0]))
    with pytest.raises(ValueError):
        decode_joint_state(b'\x00\x00' + data[2:])          # big-endian CDR
    with pytest.raises((ValueError, struct.error)):
        decode_joint_state(data[:10])


def test_as_sample_accepts_both_forms() -> None:
    msg = JointState(effort=[2.5])
    msg.header.frame_id = 'balancing'
    sample = as_sample(msg)
    assert isinstance(sample, JointSample) and sample.effort == (2.5,)
    assert as_sample(sample) is sample


@settings(max_examples=300, deadline=None)
@given(frame_id=st.text(max_size=12), names=st.lists(st.text(max_size=9), max_size=3),
       position=st.lists(_finite, max_size=4), velocity=st.lists(st.floats(), max_size=3),
       effort=st.lists(_finite, max_size=3), sec=st.integers(-2**31, 2**31 - 1),
       nanosec=st.integers(0, 2**32 - 1))
def test_the_writer_encodes_what_rclpy_reads_back_as_the_same_message(
        frame_id: str, names: list[str], position: list[float], velocity: list[float],
        effort: list[float], sec: int, nanosec: int) -> None:
    frame_id = frame_id.replace('\x00', '')
    names = [n.replace('\x00', '') for n in names]
    writer = JointStateWriter(None, names, len(position), len(velocity), len(effort))
    data = writer.encode(sec, nanosec, frame_id, position, velocity, effort)
    # rclpy's own serializer leaves its padding bytes unset (heap garbage), so its bytes
    # are no reference; its deserializer is
    msg = deserialize_message(data, JointState)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (sec, nanosec)
    assert (msg.header.frame_id, list(msg.name)) == (frame_id, names)
    assert list(msg.position) == position and list(msg.effort) == effort
    assert [struct.pack('<d', v) for v in msg.velocity] == [struct.pack('<d', v)
                                                            for v in velocity]  # NaN too
    back = decode_joint_state(data)
    assert (back.sec, back.nanosec, back.frame_id) == (sec, nanosec, frame_id)
    assert back.effort == tuple(effort)


def test_the_writer_publishes_bytes_and_republishes_the_last() -> None:
    sent: list[bytes] = []
    writer = JointStateWriter(SimpleNamespace(publish=sent.append), ['arm'], 0, 0, 1)
    writer.republish()                 # nothing published yet: nothing to repeat
    writer.publish(1, 2, 'balancing', effort=(0.5,))
    writer.publish(1, 3, 'fault', effort=(0.0,))
    writer.republish()
    assert [decode_joint_state(d).frame_id for d in sent] == ['balancing', 'fault', 'fault']
    with pytest.raises(struct.error):
        writer.encode(1, 2, 'balancing', effort=(0.5, 0.6))   # not the declared length


def test_one_decoder_for_nodes_and_bags_names_and_strictness() -> None:
    import numpy as np
    from rosbags.typesys import Stores, get_typestore

    from furuta_bringup import bagio
    from furuta_ros import cdr

    assert decode_joint_state is cdr.decode_joint_state        # the loop nodes' is cdr's
    ts = get_typestore(Stores.ROS2_JAZZY)
    m = ts.types

    def by_rosbags(msg: JointState) -> bytes:
        return bytes(ts.serialize_cdr(m['sensor_msgs/msg/JointState'](
            header=m['std_msgs/msg/Header'](stamp=m['builtin_interfaces/msg/Time'](
                sec=msg.header.stamp.sec, nanosec=msg.header.stamp.nanosec),
                frame_id=msg.header.frame_id),
            name=list(msg.name), position=np.array(msg.position, dtype=np.float64),
            velocity=np.array(msg.velocity, dtype=np.float64),
            effort=np.array(msg.effort, dtype=np.float64)), 'sensor_msgs/msg/JointState'))

    rnd = random.Random(11)
    for _ in range(300):
        msg = random_joint_state(rnd)
        data = bytes(serialize_message(msg))
        assert cdr.decode_joint_state(data, names=True).name == tuple(msg.name)
        assert cdr.decode_joint_state(data).name == ()          # the loop nodes skip names
        got = bagio.decode_joint_state(by_rosbags(msg))         # what a bag holds
        assert got is not None
        assert got[:3] == (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                           msg.header.frame_id, list(msg.name))
        assert bits(got[3]) == bits(msg.position) and bits(got[5]) == bits(msg.effort)
    data = by_rosbags(JointState(position=[1.0]))
    # the loop nodes take trailing bytes as they always did; the bag reader refuses them
    # as rosbags' deserializer does (and then counts the message as undecodable)
    assert cdr.decode_joint_state(data + bytes(16)).position == (1.0,)
    with pytest.raises(ValueError, match='bytes after'):
        cdr.decode_joint_state(data + bytes(16), strict=True)
    assert bagio.decode_joint_state(data + bytes(16)) is None
    huge = bytearray(data)
    huge[24:28] = struct.pack('<I', 2**31)                      # position count past the end
    with pytest.raises(ValueError, match='truncated'):
        cdr.decode_joint_state(bytes(huge))
    empty = by_rosbags(JointState())
    no_nul = empty[:12] + bytes(4) + empty[20:]                 # frame_id '' without its NUL
    assert cdr.decode_joint_state(no_nul).frame_id == ''
    with pytest.raises(ValueError):
        cdr.decode_joint_state(no_nul, strict=True)


def _reads(data: bytes) -> bool:
    try:
        decode_joint_state(data)
    except (ValueError, struct.error, UnicodeDecodeError):
        return False
    return True


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_known_layouts_give_the_decoders_verdict_on_every_variant_of_a_message(
        seed: int) -> None:
    rnd = random.Random(seed)
    layouts = JointStateLayouts(size=4)
    originals = [serialize_message(random_joint_state(rnd)) for _ in range(6)]
    for data in originals:           # each read once: the first four are remembered
        assert layouts.readable(data)
    for _ in range(60):
        data = bytearray(rnd.choice(originals))
        how = rnd.randrange(4)
        if how == 0:                 # any byte changed: a stamp, a double, a count, a name
            for _ in range(rnd.randint(1, 3)):
                data[rnd.randrange(len(data))] = rnd.randrange(256)
        elif how == 1:
            del data[rnd.randrange(len(data)):]
        elif how == 2:
            data += bytes(rnd.randrange(256) for _ in range(rnd.randint(1, 12)))
        variant = bytes(data)
        assert layouts.readable(variant) == _reads(variant), variant.hex()


_text = st.text(st.characters(blacklist_characters='\x00', blacklist_categories=('Cs',)),
                max_size=9)
_status = st.tuples(st.integers(0, 255), _text, _text, _text,
                    st.lists(st.tuples(_text, _text), max_size=5))


@settings(max_examples=300, deadline=None)
@given(sec=st.integers(-2**31, 2**31 - 1), nanosec=st.integers(0, 2**32 - 1),
       frame_id=_text, statuses=st.lists(_status, max_size=4))
def test_the_diagnostics_encoder_writes_what_rclpy_reads_back_as_the_same_array(
        sec: int, nanosec: int, frame_id: str, statuses: list[StatusFields]) -> None:
    data = encode_diagnostic_array(sec, nanosec, frame_id, statuses)
    msg = DiagnosticArray(status=[
        DiagnosticStatus(level=bytes((level,)), name=name, message=message,
                         hardware_id=hardware_id,
                         values=[KeyValue(key=k, value=v) for k, v in pairs])
        for level, name, message, hardware_id, pairs in statuses])
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    msg.header.frame_id = frame_id
    assert deserialize_message(data, DiagnosticArray) == msg
    # the same length as rclpy's (whose padding bytes are garbage, so no reference)
    assert len(data) == len(serialize_message(msg))


def test_the_diagnostics_encoder_refuses_a_level_that_is_no_byte() -> None:
    with pytest.raises(ValueError, match='0..255'):
        encode_diagnostic_array(0, 0, '', [(256, 'n', 'm', 'h', [])])


def test_the_decoder_the_writer_and_the_bag_reader_load_without_rclpy() -> None:
    import subprocess
    import sys

    code = ('import sys, furuta_ros.cdr, furuta_bringup.bagwriter, furuta_bringup.bagio; '
            'print(sorted(m for m in sys.modules if m.split(".")[0] in '
            '("rclpy", "furuta_control") or m in ("furuta_ros.parameters", '
            '"furuta_ros.main", "furuta_ros.joint_state")))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True, timeout=120).stdout.strip()
    assert out == '[]'          # neither rclpy nor the rclpy layer came with them
