"""The loop tap (furuta_ros.tap): what the loop's nodes publish reaches the recorder over a
local socket, in order; a tap never blocks and counts what it could not hand over; a peer
that breaks the stream's format is disconnected and counted, the others go on; the
recorder with ``tap_path`` writes the taps' messages to its bag, and a loop node with
``record_tap`` taps its loop publishers."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState

from furuta_bringup.recorder_node import TAP_POLL_S, RecorderNode
from furuta_core.contract import JOINTS, LOOP_TOPICS
from furuta_ros import tap as tap_module
from furuta_ros.diagnostics import MATCHED_PUBLISHERS
from furuta_ros.joint_state import JointStateWriter
from furuta_ros.qos import CONTROL_QOS
from furuta_ros.tap import MAX_UNSENT, LoopTap, TapError, TapReceiver

from .conftest import Harness


class _Publisher:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def publish(self, data: bytes) -> None:
        self.sent.append(data)


class _Clock:
    def __init__(self) -> None:
        self.ns = 1_000_000_000_000

    def __call__(self) -> int:
        return self.ns


@pytest.fixture
def sock_path() -> Iterator[str]:
    # a short directory: a Unix socket path has at most 107 bytes
    import tempfile
    with tempfile.TemporaryDirectory(prefix='tap-', dir='/tmp') as d:
        yield str(Path(d) / 'tap.sock')


def _poll_until(receiver: TapReceiver, condition: Callable[[], bool],
                timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        receiver.poll(0.01)
    return condition()


def _message(k: int) -> bytes:
    return JointStateWriter(None, JOINTS, 2, 2, 0).encode(1, k * 1_000_000, '', (0.0, 0.01 * k),
                                                        (0.0, 0.0))


def test_frames_arrive_in_order_after_the_flush_period_with_publish_time(sock_path: str) -> None:
    got: list[tuple[int, int, bytes]] = []
    receiver = TapReceiver(sock_path, lambda i, ns, data: got.append((i, ns, data)))
    clock = _Clock()
    try:
        tap = LoopTap(sock_path, '/theta_filter', flush_ns=10_000_000, clock_ns=clock)
        pub = _Publisher()
        tapped = tap.publisher(pub, 'state')
        assert tap.connect()
        assert _poll_until(receiver, lambda: receiver.tapped() == {LOOP_TOPICS.index('state'): 1})
        assert receiver.peers() == ['/theta_filter']
        messages = [_message(k) for k in range(12)]
        for k, data in enumerate(messages[:11]):
            clock.ns = 1_000_000_000_000 + k * 1_000_000
            tapped.publish(data)
        # published at once over DDS; queued for the tap until the oldest is 10 ms old
        assert pub.sent == messages[:11]
        receiver.poll(0.05)
        assert len(got) == 11
        clock.ns += 1_000_000
        tapped.publish(messages[11])
        tap.close()
        assert _poll_until(receiver, lambda: len(got) == 12)
        index = LOOP_TOPICS.index('state')
        assert [(i, d) for i, _ns, d in got] == [(index, d) for d in messages]
        assert [ns for _i, ns, _d in got][:2] == [1_000_000_000_000, 1_000_001_000_000]
        assert tap.taken == 12 and tap.dropped == 0
        # the tap closed: the recorder no longer counts it
        assert _poll_until(receiver, lambda: receiver.tapped() == {})
    finally:
        receiver.close()
    assert not Path(sock_path).exists()


def test_without_a_recorder_messages_are_dropped_and_counted_then_delivered_once_it_listens(
        sock_path: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(tap_module, 'RECONNECT_S', 0.0)
    tap = LoopTap(sock_path, '/controller', flush_ns=0)
    tapped = tap.publisher(_Publisher(), 'linear_control')
    for k in range(3):
        tapped.publish(_message(k))
    assert tap.dropped == 3 and not tap.connected
    assert 'no recorder' in tap.last_error
    got: list[bytes] = []
    receiver = TapReceiver(sock_path, lambda _i, _ns, data: got.append(data))
    try:
        tapped.publish(_message(3))
        assert _poll_until(receiver, lambda: got == [_message(3)])
        assert tap.dropped == 3
    finally:
        tap.close()
        receiver.close()


def test_a_recorder_that_stops_reading_never_blocks_the_tap(sock_path: str) -> None:
    receiver = TapReceiver(sock_path, lambda *_: None)
    try:
        tap = LoopTap(sock_path, '/simulator', flush_ns=0)
        tapped = tap.publisher(_Publisher(), 'joint_states')
        data = _message(1)
        started = time.monotonic()
        # the receiver never reads: the kernel's buffers fill, then the unsent bytes
        n = 4 * MAX_UNSENT // len(data) + 20_000
        for _ in range(n):
            tapped.publish(data)
        elapsed = time.monotonic() - started
        assert tap.dropped > 0
        assert tap.taken + tap.dropped == n
        assert 'does not read' in tap.last_error
        # each publish returned (nothing waited for the recorder): a bound far above the
        # cost of n appends, so only a blocking send fails it
        assert elapsed < 60.0
        # the recorder reads again: the backlog goes out, and so do new messages
        dropped = tap.dropped
        for _ in range(200):
            receiver.poll(0.01)
            tapped.publish(data)
        assert tap.dropped - dropped < 200
        assert receiver.frames > 0
        tap.close()
    finally:
        receiver.close()


def test_a_closed_tap_drops_and_counts_and_never_reconnects(sock_path: str) -> None:
    got: list[bytes] = []
    receiver = TapReceiver(sock_path, lambda _i, _ns, data: got.append(data))
    try:
        tap = LoopTap(sock_path, '/simulator', flush_ns=0)
        tapped = tap.publisher(_Publisher(), 'joint_states')
        tapped.publish(_message(1))
        tap.close()
        tapped.publish(_message(2))     # a publish racing the shutdown
        assert tap.dropped == 1 and not tap.connected
        assert _poll_until(receiver, lambda: receiver.tapped() == {} and got == [_message(1)])
    finally:
        receiver.close()


def test_idle_and_surplus_connections_are_dropped_and_counted(
        sock_path: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(tap_module, 'HELLO_TIMEOUT_S', 0.2)
    monkeypatch.setattr(tap_module, 'MAX_PEERS', 3)
    receiver = TapReceiver(sock_path, lambda *_: None)
    idle = []
    try:
        for _ in range(5):
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.connect(sock_path)
            idle.append(s)
        assert _poll_until(receiver, lambda: receiver.refused == 2)
        # they never said hello: gone, and a tap gets in
        assert _poll_until(receiver, lambda: receiver.malformed == 3)
        tap = LoopTap(sock_path, '/controller', flush_ns=0)
        tap.publisher(_Publisher(), 'linear_control')
        assert tap.connect()
        assert _poll_until(receiver, lambda: receiver.peers() == ['/controller'])
        tap.close()
    finally:
        for s in idle:
            s.close()
        receiver.close()


def test_a_stale_socket_file_is_replaced_and_anything_else_is_left(sock_path: str) -> None:
    TapReceiver(sock_path, lambda *_: None)._server.close()    # left behind: a killed run
    TapReceiver(sock_path, lambda *_: None).close()
    Path(sock_path).write_text('not a socket')
    with pytest.raises(OSError):
        TapReceiver(sock_path, lambda *_: None)
    assert Path(sock_path).read_text() == 'not a socket'


@pytest.mark.parametrize('garbage', [
    b'HTTP/1.1 200 OK\r\n\r\n',                     # not a tap
    tap_module._HELLO.pack(b'FTAP', 1, 0, 1) + bytes([200]),   # topic index out of range
    tap_module._HELLO.pack(b'FTAP', 1, 0, 1) + bytes([0])
    + tap_module._FRAME.pack(3, 0, 0),              # a frame of a topic it did not announce
    tap_module._HELLO.pack(b'FTAP', 1, 0, 1) + bytes([0])
    + tap_module._FRAME.pack(0, 0, tap_module.MAX_FRAME + 1),   # longer than any message
])
def test_a_peer_that_breaks_the_format_is_disconnected_and_counted_others_go_on(
        sock_path: str, garbage: bytes) -> None:
    got: list[bytes] = []
    receiver = TapReceiver(sock_path, lambda _i, _ns, data: got.append(data))
    try:
        hostile = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        hostile.connect(sock_path)
        hostile.sendall(garbage)
        assert _poll_until(receiver, lambda: receiver.malformed == 1)
        hostile.close()
        tap = LoopTap(sock_path, '/simulator', flush_ns=0)
        tapped = tap.publisher(_Publisher(), 'joint_states')
        assert tap.connect()
        tapped.publish(_message(7))
        assert _poll_until(receiver, lambda: got == [_message(7)])
        assert receiver.malformed == 1
        tap.close()
    finally:
        receiver.close()


def test_a_tap_refuses_a_topic_that_is_not_a_loop_topic_and_a_path_too_long() -> None:
    with pytest.raises(TapError, match='not a loop topic'):
        LoopTap('/tmp/x.sock', '/n').publisher(_Publisher(), 'chatter')
    with pytest.raises(TapError, match='1-107 bytes'):
        LoopTap('/tmp/' + 'x' * 120, '/n')


def test_the_recorder_writes_what_the_taps_send_and_reports_them_matched(
        harness: Harness, tmp_path: Path, sock_path: str) -> None:
    recorder: RecorderNode = harness.add(RecorderNode, parameter_overrides=[
        Parameter('bag_path', value=str(tmp_path / 'bag')),
        Parameter('tap_path', value=sock_path)])
    # the loop topics are not subscribed to: no DDS reader costs the loop's publishers
    assert not [s for s in recorder.subscriptions if s.topic_name == '/state']
    assert recorder.get_subscriptions_info_by_topic('/state') == []
    key = '/state' + MATCHED_PUBLISHERS
    assert recorder._matched_publishers()[key] == 0
    tap = LoopTap(sock_path, '/theta_filter', flush_ns=0)
    tapped = tap.publisher(_Publisher(), 'state')
    assert harness.spin_until(lambda: tap.connect() and recorder._tap.peers() != [])
    # reported once the graph shows the publisher as well, whose QoS the bag stores
    harness.spin_for(0.3)
    assert recorder._matched_publishers()[key] == 0
    harness.node.create_publisher(JointState, 'state', CONTROL_QOS)
    assert harness.spin_until(lambda: recorder._matched_publishers()[key] == 1)
    assert recorder.recorded_qos('/state')[0].reliability.name == 'BEST_EFFORT'
    for k in range(20):
        tapped.publish(_message(k))
    tally = recorder.tallies['/state']
    assert harness.spin_until(lambda: tally.count == 20)
    assert tally.gaps == 0
    tapped.publish(JointStateWriter(None, JOINTS, 2, 2, 0).encode(1, 25_000_000, '', (0, 0),
                                                                  (0, 0)))
    tapped.publish(b'\x00\x01garbage')
    assert harness.spin_until(lambda: tally.count == 21 and tally.undecodable == 1)
    assert tally.gaps == 5      # stamps 20-24 ms never came
    tap.close()
    recorder.close()
    with AnyReader([tmp_path / 'bag']) as reader:
        state = [c for c in reader.connections if c.topic == '/state']
        assert len(state) == 1 and state[0].msgtype == 'sensor_msgs/msg/JointState'
        stored = [raw for _c, _t, raw in reader.messages(connections=state)]
    assert stored[:20] == [_message(k) for k in range(20)]
    assert len(stored) == 22


def test_a_tapped_recorder_drains_its_few_dds_readers_every_tap_poll_period(
        harness: Harness, tmp_path: Path, sock_path: str) -> None:
    # tapped, only /diagnostics and /clock are subscribed: a 10 ms drain would wake the
    # recorder's process 100 times a second for a few messages
    tapped: RecorderNode = harness.add(RecorderNode, parameter_overrides=[
        Parameter('bag_path', value=str(tmp_path / 'tapped')),
        Parameter('tap_path', value=sock_path)])
    subscribing: RecorderNode = harness.add(RecorderNode, parameter_overrides=[
        Parameter('bag_path', value=str(tmp_path / 'subscribing'))])
    drains = {'tapped': 0, 'subscribing': 0}
    for name, node in (('tapped', tapped), ('subscribing', subscribing)):
        def counted(most: int = 0, _name: str = name, _drain: Any = node._batch.drain) -> int:
            drains[_name] += 1
            return _drain(most)
        node._batch.drain = counted  # type: ignore[method-assign]
    diagnostics = harness.node.create_publisher(DiagnosticArray, '/diagnostics', 10)
    assert harness.spin_until(lambda: diagnostics.get_subscription_count() == 2)
    diagnostics.publish(DiagnosticArray())
    start = time.monotonic()
    drains.update(tapped=0, subscribing=0)
    harness.spin_for(1.0)
    elapsed = time.monotonic() - start
    # load can only make the drains fewer: at most one per TAP_POLL_S, the message taken
    assert 0 < drains['tapped'] <= elapsed / TAP_POLL_S + 1
    assert drains['subscribing'] > elapsed / TAP_POLL_S + 1
    assert tapped.tallies['/diagnostics'].count >= 1     # (the recorders' own as well)
    tapped.close()
    subscribing.close()


def test_a_loop_node_with_record_tap_taps_its_loop_publishers(
        harness: Harness, sock_path: str) -> None:
    from furuta_control.theta_filter_node import ThetaFilterNode

    got: list[tuple[int, bytes]] = []
    receiver = TapReceiver(sock_path, lambda i, _ns, data: got.append((i, data)))
    try:
        node = harness.add(ThetaFilterNode, parameter_overrides=[
            Parameter('record_tap', value=sock_path)])
        # its connection timer reaches the recorder before the loop's first message
        assert harness.spin_until(lambda: receiver.poll(0) >= 0 and receiver.peers() != [])
        assert receiver.tapped() == {LOOP_TOPICS.index('state'): 1}
        pub = harness.node.create_publisher(JointState, 'joint_states', 10)
        assert harness.spin_until(lambda: pub.get_subscription_count() > 0)
        start = time.time_ns() // 1_000_000 * 1_000_000
        for k in range(15):
            msg = JointState(name=list(JOINTS), position=[0.0, 0.001 * k], velocity=[0.0, 0.0])
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(start + k * 1_000_000,
                                                                    1_000_000_000)
            pub.publish(msg)
            harness.spin_for(0.002)
        assert node.filter is not None
        assert _poll_until(receiver, lambda: len(got) >= 10, timeout=3.0)
        assert {i for i, _d in got} == {LOOP_TOPICS.index('state')}
    finally:
        receiver.close()


def test_the_receiver_reads_on_its_own_thread_until_stopped(sock_path: str) -> None:
    got: list[bytes] = []
    receiver = TapReceiver(sock_path, lambda _i, _ns, data: got.append(data))
    try:
        receiver.start_thread('test-taps', poll_s=0.02)
        assert receiver.reading
        tap = LoopTap(sock_path, '/simulator', flush_ns=0)
        tapped = tap.publisher(_Publisher(), 'joint_states')
        assert tap.connect()
        tapped.publish(_message(3))
        deadline = time.monotonic() + 5.0
        while got != [_message(3)] and time.monotonic() < deadline:
            time.sleep(0.01)
        assert got == [_message(3)]
        assert receiver.stop_thread(2.0)
        # stopped: what comes now waits for the caller's drain, and no thread starts again
        tapped.publish(_message(4))
        tap.close()
        time.sleep(0.1)
        assert got == [_message(3)]
        receiver.start_thread('test-taps-again')
        assert receiver.drain() == 1 and got == [_message(3), _message(4)]
    finally:
        receiver.close()
