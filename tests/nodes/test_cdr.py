"""The loop nodes' raw JointState decoder reads exactly what rclpy's deserializer reads."""

from __future__ import annotations

import math
import random
import struct

import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from furuta_control.node_support import JointSample, as_sample, decode_joint_state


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
