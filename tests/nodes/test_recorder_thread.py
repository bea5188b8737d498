"""The recorder reading on a thread of its own (composed realtime): it records there, every
topic /diagnostics included, and leaves the interpreter's switch interval as it found it (a
short one let its GIL requests interrupt the loop's callbacks: more misses and more CPU,
docs/performance.md)."""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from furuta_bringup.recorder_node import RecorderNode
from furuta_ros.qos import CONTROL_QOS
from furuta_ros.stamps import ns_to_stamp

from .conftest import Harness


@pytest.fixture
def cpython_switch_interval() -> Iterator[float]:
    before = sys.getswitchinterval()
    sys.setswitchinterval(0.005)
    yield 0.005
    sys.setswitchinterval(before)


def test_the_reader_thread_records_and_keeps_the_switch_interval(
        harness: Harness, tmp_path: Path, cpython_switch_interval: float) -> None:
    recorder: RecorderNode = harness.add(RecorderNode, parameter_overrides=[
        Parameter('bag_path', value=str(tmp_path / 'bag')),
        Parameter('reader_thread', value=True)])
    pub = harness.node.create_publisher(JointState, 'state', CONTROL_QOS)
    assert harness.spin_until(lambda: pub.get_subscription_count() > 0)
    tally = recorder.tallies['/state']
    for k in range(5):
        msg = JointState(name=['arm', 'pendulum'], position=[0.0, 0.01 * k],
                         velocity=[0.0, 0.0])
        msg.header.stamp = ns_to_stamp(1_000_000_000 + k * 1_000_000)
        pub.publish(msg)
    assert harness.spin_until(lambda: tally.count == 5)
    readers = [t for t in threading.enumerate() if t.name == 'recorder-batches']
    assert readers and readers[0] is not threading.current_thread()
    assert sys.getswitchinterval() == cpython_switch_interval


def test_diagnostics_are_read_in_the_batches_not_on_the_executor(
        harness: Harness, tmp_path: Path) -> None:
    # composed, an executor callback per status (0.4-0.7 ms) came between the loop's samples
    recorder: RecorderNode = harness.add(RecorderNode, parameter_overrides=[
        Parameter('bag_path', value=str(tmp_path / 'bag')),
        Parameter('reader_thread', value=True)])
    assert '/diagnostics' not in [sub.topic_name for sub in recorder.subscriptions]
    pub = harness.node.create_publisher(DiagnosticArray, '/diagnostics', 10)
    assert harness.spin_until(lambda: pub.get_subscription_count() > 0)
    msg = DiagnosticArray(status=[DiagnosticStatus(name='/someone', message='ok')])
    tally = recorder.tallies['/diagnostics']

    def published_and_recorded() -> bool:
        # the writer may match the reader before the reader matches the writer: a status
        # sent in between is lost (volatile), so send one until it arrives
        pub.publish(msg)
        return tally.count > 0
    assert harness.spin_until(published_and_recorded)


def test_with_a_reader_thread_the_readers_are_reported_matched_once_it_runs(
        harness: Harness, tmp_path: Path) -> None:
    # furuta run starts the loop once they are: a thread that started with the loop took
    # the driver's stream of before in one long batch, and the loop's state went stale
    recorder: RecorderNode = harness.add(RecorderNode, parameter_overrides=[
        Parameter('bag_path', value=str(tmp_path / 'bag')),
        Parameter('reader_thread', value=True)])
    harness.node.create_publisher(JointState, 'state', CONTROL_QOS)
    reader = recorder._loop_subs['/state']
    deadline = time.monotonic() + 10.0
    while reader.get_publisher_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.01)                # matched by DDS; the executor has not spun yet
    assert reader.get_publisher_count() == 1 and not recorder._batch.thread_running
    assert recorder._matched_publishers()['/state.matched_publishers'] == 0
    assert harness.spin_until(
        lambda: recorder._matched_publishers()['/state.matched_publishers'] == 1)
    assert recorder._batch.thread_running
