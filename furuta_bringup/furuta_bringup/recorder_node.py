"""recorder node: writes every loop topic to a rosbag2 bag (MCAP or SQLite3) with rosbags.

Subscriptions are *raw*: the serialized CDR bytes go to the bag untouched, so recording
costs one buffered write per message and no (de)serialisation. The sample stamp is read
straight from the CDR header to count gaps per loop topic. The loop topics and /clock are
read in batches (:mod:`furuta_ros.batch_reader`, every 10 ms), not with an
executor callback per message, and each message is stored with the time DDS received it.
With ``tap_path`` the loop topics come from the loop nodes' taps (:mod:`furuta_ros.tap`)
instead, and what is still subscribed to (/diagnostics, /clock) is drained every 0.1 s.

Loss on a crash: rosbags writes an MCAP bag in chunks of 1 MiB, so SIGKILL or power loss
loses at most the chunk being filled (about 1.5 s of the loop's data at 1 kHz) plus the
metadata.yaml, which :func:`repair_bag` rebuilds from what reached the disk. SIGINT or
SIGTERM flush and close the bag completely.

The bag is written as rosbag2 on Jazzy writes it (:mod:`furuta_bringup.bagwriter`):
metadata version 9, ``ros_distro``, and per topic the QoS its publishers offer, asked of
the graph once a publisher of a loop topic has matched, or when another topic's first
message arrives (``ros2 bag play`` offers them again).
docs/recording.md describes what is recorded.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.subscription import Subscription
from rosbags.interfaces import (
    Connection,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from furuta_bringup.bagwriter import BagWriter
from furuta_bringup.reported_parameters import LOOP_NODES, ReportedParameters
from furuta_core.contract import LOOP_TOPICS, sample_steps
from furuta_core.errors import FurutaError
from furuta_core.loop import period_ns
from furuta_core.params import get_bool, get_float, get_str
from furuta_core.realtime import RealtimeReport, RealtimeSettings
from furuta_ros.batch_reader import RECORDING_BATCH_S, BatchReader, OnMessage
from furuta_ros.cdr import JointStateLayouts
from furuta_ros.diagnostics import (
    ERROR,
    MATCHED_PUBLISHERS,
    OK,
    RUN_TOKEN_ENV,
    WARN,
    Diagnostics,
    StatusCheck,
)
from furuta_ros.guard import CallbackGuard
from furuta_ros.launcher_tie import on_launcher_death
from furuta_ros.main import run_nodes
from furuta_ros.parameters import ParameterBinding
from furuta_ros.qos import RECORDING_QOS, RELIABLE_DEPTH
from furuta_ros.realtime import apply_realtime_options, apply_realtime_settings
from furuta_ros.tap import TapReceiver
from furuta_ros.throttle import throttled_logger

#: relative loop topics (stamped once per sample) and their ROS 2 type
RUN_INFO_TOPIC = '/furuta/run_info'
RUN_INFO_KEY = 'furuta.run_info'
SUMMARY_KEY = 'furuta.recorder_summary'
#: s that close() from another thread (the launcher died) waits for a write under way; a
#: write stuck longer (a hung disk) leaves the bag unclosed, for repair_if_unclosed
CLOSE_WAIT_S = 2.0
#: the recorder's verdict on every /diagnostics status (furuta_ros.diagnostics.StatusCheck.summary)
STATUS_CHECK_KEY = 'furuta.status_check'
#: what the run's nodes report as their parameters (furuta_bringup.reported_parameters)
NODE_PARAMETERS_KEY = 'furuta.node_parameters'
#: s the tap thread waits for data at most (and so to see that the recorder closes)
TAP_POLL_S = 0.1
#: statuses of one /diagnostics message checked (a flood's message is counted, not parsed)
MAX_STATUSES_CHECKED = 64

#: reliable_recording: what the publishers' writer history (furuta_ros.qos.RELIABLE_DEPTH)
#: still holds is sent again until this reader has it. The reader queue is as deep as that
#: history: Fast DDS keeps the samples that arrive after a lost one in it, undelivered, until
#: the writer's next heartbeat (every 3 s by default) brings the repair, and a KEEP_LAST
#: reader whose queue fills first gives the lost ones up. With depth 1000, a lockstep run
#: under load lost 528 consecutive samples of one writer that way (issue 14).
RELIABLE_LOOP_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                               history=HistoryPolicy.KEEP_LAST, depth=RELIABLE_DEPTH,
                               durability=DurabilityPolicy.VOLATILE)
RELIABLE_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                          history=HistoryPolicy.KEEP_LAST, depth=100,
                          durability=DurabilityPolicy.VOLATILE)

STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
_INFINITE = QosTime(9_223_372_036, 854_775_807)    # rmw's RMW_DURATION_INFINITE
RUN_INFO_QOS = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE,
                   QosDurability.TRANSIENT_LOCAL, _INFINITE, _INFINITE,
                   QosLiveliness.AUTOMATIC, _INFINITE, False)
_STAMP = struct.Struct('<iI')     # Header.stamp right after the 4-byte CDR encapsulation


class RecorderError(FurutaError):
    """The bag cannot be opened or written."""


def _run_nodes(run_info: str) -> list[str]:
    """The nodes whose parameters the bag stores: those run_info names (the run's), else
    the loop's (a recorder started by hand)."""
    try:
        params = json.loads(run_info).get('parameters') if run_info else None
    except (json.JSONDecodeError, AttributeError):
        params = None
    if isinstance(params, dict) and params:
        return [str(n) for n in params if n not in ('recorder', 'viewer')]
    return list(LOOP_NODES)


class TopicTally:
    """Messages, sample gaps and undecodable messages of one recorded topic."""

    __slots__ = ('count', 'gaps', 'last_ns', 'period_ns', 'undecodable')

    def __init__(self, period_ns_: int) -> None:
        self.period_ns = period_ns_
        self.count = 0
        self.gaps = 0
        self.last_ns = -1
        self.undecodable = 0

    def add(self, data: bytes) -> None:
        self.count += 1
        if self.period_ns <= 0 or len(data) < 12:
            return
        sec, nsec = _STAMP.unpack_from(data, 4)
        stamp = sec * 1_000_000_000 + nsec
        if self.last_ns >= 0:
            step = sample_steps(stamp - self.last_ns, self.period_ns)
            if step > 1:
                self.gaps += step - 1
        if stamp > self.last_ns:
            self.last_ns = stamp


def decodable(msg_type: Any) -> Callable[[bytes], bool]:
    """A check that serialized bytes are a ``msg_type`` message (the recorder stores what
    arrives, and counts what is not). JointState: the loop nodes' decoder (4-6 us; 1.5-2.5 us
    for a layout it has read before), exact for little-endian CDR, rclpy's only for
    big-endian CDR (its failure costs ~80 us: a flood of
    garbage must not starve the recorder); Clock: its fixed 12 bytes; anything else (the
    low-rate /diagnostics): rclpy's deserializer."""
    def by_rclpy(data: bytes) -> bool:
        try:
            deserialize_message(data, msg_type)
        except Exception:  # noqa: BLE001 - rclpy raises RMWError and others for garbage
            return False
        return True

    if msg_type is JointState:
        # each topic's messages come in a layout or two: compared to one already decoded
        layouts = JointStateLayouts()

        def joint_state(data: bytes) -> bool:
            return layouts.readable(data) or (data[:2] == b'\x00\x00' and by_rclpy(data))
        return joint_state
    if msg_type is Clock:
        return lambda data: (len(data) == 12 and data[:2] in (b'\x00\x01', b'\x00\x00')
                             ) or by_rclpy(data)
    return by_rclpy


def open_writer(path: Path, storage: str, overwrite: bool) -> BagWriter:
    """An open BagWriter at ``path``; refuses an existing path unless ``overwrite``."""
    if path.exists():
        if not overwrite:
            raise RecorderError(f'bag {path} exists already; choose another path or set '
                                'overwrite:=true')
        shutil.rmtree(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = BagWriter(path, version=9, storage_plugin=STORAGES[storage])
    writer.open()
    return writer


def _duration(duration: Any) -> QosTime:
    """An rclpy Duration as rmw's (sec, nsec) pair (infinite: 9223372036 s 854775807 ns)."""
    sec, nsec = divmod(int(duration.nanoseconds), 1_000_000_000)
    return QosTime(sec, nsec)


def _policy(enum: Any, policy: Any) -> Any:
    """The rosbags enum member named like the rclpy policy (UNKNOWN if it has none)."""
    return enum.__members__.get(getattr(policy, 'name', ''), enum.UNKNOWN)


def offered_qos(profiles: Iterable[QoSProfile]) -> list[Qos]:
    """rclpy QoS profiles (as ``get_publishers_info_by_topic`` reports them) as rosbags
    ``Qos``: the publishers' offered QoS that rosbag2 stores per topic. DDS does not
    announce a writer's history, so a remote publisher reports history UNKNOWN, depth 0;
    stored as reported, like rosbag2 does."""
    return [Qos(_policy(QosHistory, p.history), int(p.depth),
                _policy(QosReliability, p.reliability),
                _policy(QosDurability, p.durability),
                _duration(p.deadline), _duration(p.lifespan),
                _policy(QosLiveliness, p.liveliness), _duration(p.liveliness_lease_duration),
                bool(p.avoid_ros_namespace_conventions)) for p in profiles]


class RecorderNode(Node):
    """Subscribes to the loop topics, /diagnostics and /clock and writes them to a bag."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('recorder', **kwargs)
        self._params = ParameterBinding(self, 'recorder', lambda v: dict(v))
        values = self._params.values
        self.path = Path(get_str(values, 'bag_path'))
        self.typestore = get_typestore(Stores.ROS2_JAZZY)
        self.writer: BagWriter | None = open_writer(self.path, get_str(values, 'storage'),
                                                 get_bool(values, 'overwrite'))
        self.failure = ''
        self.written = 0
        #: held by each write and by close(): the launcher-death watcher closes the bag
        #: from its own thread, maybe while the main thread is in a batch
        self._bag_lock = threading.RLock()
        self._fast = self.writer.fast
        if self.writer.storage_plugin == StoragePlugin.MCAP and not self._fast:
            self.get_logger().warn(
                'the fast MCAP write path does not reproduce the installed rosbags byte for '
                "byte (furuta_bringup.bagwriter.fast_path_verified): writing with rosbags' "
                'own, slower code')
        self._guard = CallbackGuard(self)
        self._own_thread = get_bool(values, 'reader_thread')
        self._realtime = RealtimeSettings.from_params(values)
        #: reader_thread: what of realtime.* its thread got (set when the thread starts)
        self._thread_realtime = RealtimeReport()
        tap_path = get_str(values, 'tap_path')
        # tapped, the readers hold only /diagnostics (a few messages a second) and /clock
        # (none in realtime): draining them every 10 ms was 100 wake-ups a second of this
        # process for nothing (measured: docs/performance.md)
        self._batch = BatchReader(self, TAP_POLL_S if tap_path else RECORDING_BATCH_S,
                                  self._guard, own_thread=self._own_thread,
                                  thread_setup=self._set_up_reader_thread)
        # the launcher died: the process leaves at once, the bag closed first
        on_launcher_death(self.close)
        self.tallies: dict[str, TopicTally] = {}
        #: loop topic -> its subscription, whose matched publishers the diagnostics report
        self._loop_subs: dict[str, Subscription] = {}
        #: recorded topic -> its type; its bag connection is added once a publisher of it
        #: matched (a loop topic, _matched_publishers) or on its first message,
        #: when its publishers are known (rosbag2 stores their offered QoS per topic)
        self._types: dict[str, str] = {}
        self._connections: dict[str, Connection] = {}
        period = period_ns(get_float(values, 'period'))
        self.reliable = get_bool(values, 'reliable_recording')
        #: with tap_path: the loop topics come from the loop nodes' taps (furuta_ros.tap),
        #: read on a thread of this process's own, not from subscriptions
        self._tap: TapReceiver | None = None
        self._tap_handlers: list[OnMessage] = []
        for topic in LOOP_TOPICS:
            if tap_path:
                self._tap_handlers.append(self._guard(self._handler(topic, JointState, period)))
            else:
                self._record(topic, JointState,
                             RELIABLE_LOOP_QOS if self.reliable else RECORDING_QOS, period)
        if tap_path:
            try:
                self._tap = TapReceiver(tap_path, self._on_tap_frame)
            except OSError as exc:
                raise RecorderError(f'parameter tap_path: cannot listen at {tap_path}: '
                                    f'{exc.strerror or exc}') from None
        # the run's token is in this process's environment, never in the bag: each status
        # is checked as it arrives and the verdicts are stored (STATUS_CHECK_KEY)
        self.status_check = StatusCheck(os.environ.get(RUN_TOKEN_ENV, '').encode())
        self._record('/diagnostics', DiagnosticArray, RELIABLE_QOS, 0)
        self._record('/clock', Clock, RECORDING_QOS, 0)
        self._write_run_info(get_str(values, 'run_info'))
        self.reported = ReportedParameters(self, _run_nodes(get_str(values, 'run_info')),
                                           self._guard)
        if self._tap is not None:
            # started once the executor spins: after this process set its scheduling
            self._tap_start = self.create_timer(RECORDING_BATCH_S, self._start_tap_thread)
        self._diag = Diagnostics(
            self, self._guard.report(self._report),
            # on its own thread the settings are that thread's (_set_up_reader_thread)
            realtime=None if self._own_thread else apply_realtime_options(self, values),
            reader_matches=self._matched_publishers)

    def _start_tap_thread(self) -> None:
        self._tap_start.cancel()
        tap = self._tap
        if tap is not None:
            tap.start_thread('recorder-taps', TAP_POLL_S, self._tap_failed)

    def _tap_failed(self, exc: Exception) -> None:
        # a defect (the handlers are guarded): say it, keep recording
        throttled_logger(self).error(f'reading the loop taps failed: {exc!r}',
                                     throttle_duration_sec=5.0)

    def _on_tap_frame(self, index: int, published_ns: int, data: bytes) -> None:
        self._tap_handlers[index](data, published_ns)

    def _stop_taps(self) -> None:
        """Stop reading the taps (at most CLOSE_WAIT_S for the read under way), then take
        what they sent before."""
        tap = self._tap
        if tap is None or not tap.stop_thread(CLOSE_WAIT_S):
            return
        self._tap = None
        try:
            tap.drain()
        finally:
            tap.close()

    def _set_up_reader_thread(self) -> None:
        """The reader thread's first act: its own realtime.* settings (the loop's threads
        in the same process keep theirs).

        The interpreter's switch interval stays CPython's 5 ms: a shorter one (the driver's
        0.5 ms) lets this thread's requests take the GIL from the loop's callbacks in mid-run,
        and the loop then waits for the GIL behind its recorder (measured: docs/performance.md).
        """
        self._thread_realtime = apply_realtime_settings(self, self._realtime,
                                                        [threading.get_native_id()])

    def _handler(self, topic: str, msg_type: Any, period: int) -> OnMessage:
        """What takes each message of recorded ``topic``: checked, tallied, written."""
        name = self.resolve_topic_name(topic)
        ros_type = msg_type.__module__.split('.')[0] + '/msg/' + msg_type.__name__
        tally = TopicTally(period)
        self.tallies[name] = tally
        self._types[name] = ros_type
        check = decodable(msg_type)
        connections = self._connections

        def on_raw(data: bytes, received_ns: int) -> None:
            if check(data):
                tally.add(data)
            else:   # recorded as it came (the bag is the record of the wire), not tallied
                tally.undecodable += 1
                throttled_logger(self).warn(f'{name}: a message that is not valid '
                                            f'{ros_type} CDR (counted)', throttle_duration_sec=5.0)
            self._write(connections.get(name) or self._connect(name), data, received_ns)
            if msg_type is DiagnosticArray:
                self._check_statuses(data)
        return on_raw

    def _record(self, topic: str, msg_type: Any, qos: QoSProfile, period: int) -> None:
        """Subscribe to ``topic`` (read in batches) and record what arrives."""
        on_raw = self._handler(topic, msg_type, period)
        name = self.resolve_topic_name(topic)
        # a RELIABLE reader and a best-effort writer do not match: nothing would arrive on
        # the topic, silently; say so as a failure (furuta run reports it)
        events = SubscriptionEventCallbacks(
            incompatible_qos=self._guard(lambda info: self._incompatible(name, info)))
        # /diagnostics too, though it brings only a few messages a second: one executor
        # callback each (a deserialisation and a MAC check, 0.4-0.7 ms) came in the middle of
        # the loop's samples on its thread, composed
        sub = self._batch.subscribe(msg_type, topic, qos, self._guard(on_raw),
                                    event_callbacks=events)
        if period:
            self._loop_subs[name] = sub

    def _connect(self, name: str) -> Connection | None:
        """Add the bag connection of recorded topic ``name`` with the QoS its publishers
        offer now (None once the writer is gone)."""
        with self._bag_lock:
            writer = self.writer
            if writer is None:
                return None
            made = self._connections.get(name)
            if made is not None:        # by the other thread, while this one waited
                return made
            try:
                profiles = [info.qos_profile
                            for info in self.get_publishers_info_by_topic(name)]
            except Exception:  # noqa: BLE001 - the context is gone (closing after a signal)
                profiles = []
            conn = writer.add_connection(name, self._types[name], typestore=self.typestore,
                                         offered_qos_profiles=offered_qos(profiles))
            self._connections[name] = conn
            return conn

    def recorded_qos(self, name: str) -> list[Qos]:
        """The publishers' QoS recorded for topic ``name`` (empty before a publisher of it
        matched)."""
        conn = self._connections.get(name)
        ext = getattr(conn, 'ext', None)
        return list(getattr(ext, 'offered_qos_profiles', []))

    def _check_statuses(self, data: bytes) -> None:
        try:
            msg = deserialize_message(data, DiagnosticArray)
        except Exception:  # noqa: BLE001 - undecodable: counted as such already
            return
        for status in msg.status[:MAX_STATUSES_CHECKED]:
            self.status_check.check(status)

    def _incompatible(self, topic: str, info: Any) -> None:
        policy = getattr(info.last_policy_kind, 'name', str(info.last_policy_kind))
        self.failure = (f'{topic}: a publisher offers QoS incompatible with the recorder '
                        f'({policy}); reliable_recording must be the same on every node')
        throttled_logger(self).error(self.failure, throttle_duration_sec=5.0)

    def _write_run_info(self, text: str) -> None:
        if not text:
            return
        try:
            json.loads(text)
        except json.JSONDecodeError as exc:
            raise RecorderError(f'parameter run_info is not JSON: {exc}') from None
        assert self.writer is not None
        self.writer.set_custom_data(RUN_INFO_KEY, text)
        # no publisher offers it (the recorder writes it itself): the QoS a replay should
        # offer it with, latched, so that a late subscriber of `ros2 bag play` gets it
        conn = self.writer.add_connection(RUN_INFO_TOPIC, 'std_msgs/msg/String',
                                          typestore=self.typestore,
                                          offered_qos_profiles=[RUN_INFO_QOS])
        msg = self.typestore.types['std_msgs/msg/String'](data=text)
        self._write(conn, bytes(self.typestore.serialize_cdr(msg, 'std_msgs/msg/String')),
                    time.time_ns())

    def _write(self, conn: Connection | None, data: bytes, log_ns: int) -> None:
        with self._bag_lock:
            writer = self.writer
            if writer is None or conn is None:
                return
            try:
                writer.write(conn, log_ns, data)
                self.written += 1
            except OSError as exc:
                # disk full or gone: stop recording, say why, leave the control loop alone
                self.failure = f'recording stopped: {exc.strerror or exc}'
                self.get_logger().error(self.failure)
                self.writer = None
                try:
                    writer.close()
                except OSError:
                    pass

    def close(self) -> None:
        """Take what the readers still hold, flush and close the bag (idempotent, and safe
        from another thread: it waits for a write under way, at most CLOSE_WAIT_S)."""
        # the reader thread's batch under way ends first (it writes under the lock too)
        self._batch.stop_thread(CLOSE_WAIT_S)
        try:
            self._stop_taps()
        except Exception as exc:  # noqa: BLE001 - closing after a signal: keep what is in
            print(f'[recorder] the taps were not read to the end: {exc!r}', file=sys.stderr)
        if not self._bag_lock.acquire(timeout=CLOSE_WAIT_S):
            print(f'[recorder] a write did not end within {CLOSE_WAIT_S:g} s: the bag '
                  f'{self.path} is left unclosed (furuta run repairs it)', file=sys.stderr)
            return
        try:
            self._close()
        finally:
            self._bag_lock.release()

    def _close(self) -> None:
        if self.writer is not None:
            try:
                self._batch.drain()
            except Exception as exc:  # noqa: BLE001 - closing after a signal: keep what is in
                print(f'[recorder] the last batch was not read: {exc!r}', file=sys.stderr)
            for name in self._types:       # a topic nobody sent: in the bag, no messages
                if name not in self._connections:
                    self._connect(name)
        writer, self.writer = self.writer, None
        if writer is not None:
            summary = {name: {'messages': t.count, 'sample_gaps': t.gaps,
                              'undecodable': t.undecodable}
                       for name, t in self.tallies.items()}
            writer.set_custom_data(SUMMARY_KEY, json.dumps(summary))
            writer.set_custom_data(STATUS_CHECK_KEY, json.dumps(self.status_check.summary()))
            writer.set_custom_data(NODE_PARAMETERS_KEY, json.dumps(self.reported.summary()))
            writer.close()
            text = f'bag closed: {self.path} ({self.written} messages, {self.gaps()} sample gaps)'
            if self.context.ok():
                self.get_logger().info(text)
            else:  # after SIGINT/SIGTERM the context is gone and /rosout with it
                print(f'[recorder] {text}', file=sys.stderr)

    def gaps(self) -> int:
        """Samples missing from the loop topics, summed over topics."""
        return sum(t.gaps for t in self.tallies.values())

    def destroy_node(self) -> None:
        """Close the bag before the node goes."""
        self.close()
        self._batch.destroy()
        super().destroy_node()  # type: ignore[no-untyped-call]

    def _report(self) -> tuple[int, str, dict[str, object]]:
        state = 'failed' if self.failure else ('recording' if self.writer else 'closed')
        level = ERROR if self.failure else (WARN if self.gaps() else OK)
        values: dict[str, object] = {'state': state, 'bag': str(self.path),
                                     'written': self.written, 'gaps': self.gaps(),
                                     'undecodable': sum(t.undecodable
                                                        for t in self.tallies.values()),
                                     'failure': self.failure, 'reliable': self.reliable,
                                     'fast_writer': self._fast}
        tap = self._tap
        if tap is not None:
            values['taps'] = len(tap.peers())
            values['tap_malformed'] = tap.malformed
            values['tap_refused'] = tap.refused
        if self._own_thread:
            values.update(self._thread_realtime.diagnostics())
            values['reader_thread_cpu_s'] = f'{self._batch.thread_cpu_s:.3f}'
        for name, tally in self.tallies.items():
            values[f'{name}.count'] = tally.count
            values[f'{name}.undecodable'] = tally.undecodable
            if tally.period_ns:
                values[f'{name}.gaps'] = tally.gaps
        return level, state, values

    def _matched_publishers(self) -> dict[str, int]:
        """Per loop topic, the publishers this recorder's reader has matched; a topic's
        bag connection is made as soon as it has one, before it is reported matched.

        ``furuta run`` starts the loop once every reader has matched, so the connections
        (2-11 ms each: rosbags writes the QoS as YAML and the type's definition) are made
        before the loop's first sample. Made at the first message instead, the loop topics'
        came in the loop's first batches and held the GIL from the loop's callbacks for
        tens of ms: the hardware loop's state went stale (over 20 ms) at the start.

        With ``reader_thread``, 0 until that thread runs, so that the loop's start waits
        for it too: it starts on the executor's first timer tick, and it had set itself up
        (its scheduling) only in the loop's first samples, then took 0.3 s of the driver's
        stream at once.
        """
        ready = not self._own_thread or self._batch.thread_running
        counts = {name: sub.get_publisher_count() for name, sub in self._loop_subs.items()}
        tap = self._tap
        if tap is not None:
            # a tap is connected: what its node publishes reaches the bag. Reported once
            # this node's graph shows the publisher too, whose QoS the bag stores
            ready = tap.reading
            tapped = tap.tapped()
            counts = {}
            for i, topic in enumerate(LOOP_TOPICS):
                name = self.resolve_topic_name(topic)
                counts[name] = tapped.get(i, 0) if self.count_publishers(name) else 0
        matched: dict[str, int] = {}
        for name, count in counts.items():
            matched[f'{name}{MATCHED_PUBLISHERS}'] = count if ready else 0
            if count and name not in self._connections:
                self._connect(name)
        return matched


def repair_bag(path: str | Path) -> int:
    """Make a bag readable after the recorder was killed; return the messages recovered.

    A killed MCAP bag has its complete chunks on disk but no summary and no
    metadata.yaml. This reads every record up to the first incomplete one and writes
    a complete bag in its place (the damaged file is kept as ``*.mcap.damaged``).
    A bag that has its metadata.yaml is left alone and 0 is returned.
    """
    bag = Path(path)
    if (bag / 'metadata.yaml').exists():
        return 0
    files = sorted(bag.glob('*.mcap'))
    if not files and any(bag.glob('*.db3')):
        raise RecorderError(f'{bag} is a SQLite3 bag: rosbags commits its messages only when '
                            'it closes it, so none reached the disk')
    if not files:
        raise RecorderError(f'{bag} holds no metadata.yaml and no .mcap file to repair')
    typestore = get_typestore(Stores.ROS2_JAZZY)
    damaged = files[0].with_suffix('.mcap.damaged')
    files[0].rename(damaged)
    try:
        count = _rewrite(damaged, bag, files[0].name, typestore)
    except BaseException:
        damaged.rename(files[0])
        shutil.rmtree(bag.with_name(bag.name + '.repairing'), ignore_errors=True)
        raise
    return count


def repair_if_unclosed(path: str | Path) -> int | None:
    """Repair a bag its recorder could not close; the messages recovered, None if closed.

    rosbags writes metadata.yaml when it closes a bag, MCAP or SQLite3 alike: a bag folder
    without one was not closed (the recorder killed, or its disk full) and goes to
    :func:`repair_bag`. No folder: nothing was recorded, None. Raises RecorderError (or
    OSError) if the bag cannot be repaired, a SQLite3 one among them.
    """
    bag = Path(path)
    if not bag.is_dir() or (bag / 'metadata.yaml').exists():
        return None
    return repair_bag(bag)


def _channel_qos(metadata: Mapping[str, str]) -> list[Qos]:
    """The offered QoS an MCAP channel record carries (none if it carries none readable)."""
    from rosbags.rosbag2 import ReaderError
    from rosbags.rosbag2.metadata import parse_qos

    try:
        return parse_qos(metadata.get('offered_qos_profiles', ''))
    except (ReaderError, KeyError, TypeError, ValueError):
        return []


def _rewrite(damaged: Path, bag: Path, name: str, typestore: Any) -> int:
    """Copy every complete record of ``damaged`` into a new complete bag at ``bag``."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    connections: dict[int, Any] = {}
    count = 0
    tmp = bag.with_name(bag.name + '.repairing')
    writer = BagWriter(tmp, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        with damaged.open('rb') as stream:
            try:
                for record in StreamReader(stream).records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = record
                    elif isinstance(record, Message) and record.channel_id in channels:
                        if record.channel_id not in connections:
                            ch = channels[record.channel_id]
                            connections[record.channel_id] = writer.add_connection(
                                ch.topic, schemas[ch.schema_id].name, typestore=typestore,
                                serialization_format=ch.message_encoding,
                                offered_qos_profiles=_channel_qos(ch.metadata))
                        writer.write(connections[record.channel_id], record.log_time,
                                     record.data)
                        count += 1
            except (McapError, EOFError, ValueError, struct.error):
                pass  # the record the kill cut short, and everything after it
    finally:
        writer.close()
    for produced in tmp.iterdir():
        target = bag / (name if produced.suffix == '.mcap' else produced.name)
        produced.rename(target)
    tmp.rmdir()
    if (bag / 'metadata.yaml').exists():
        meta = (bag / 'metadata.yaml').read_text()
        (bag / 'metadata.yaml').write_text(meta.replace(f'{tmp.name}.mcap', name))
    return count


def main(args: Sequence[str] | None = None) -> int:
    """Run the recorder node."""
    return run_nodes(lambda: [RecorderNode()], args, 'rosbag2 recorder for the Furuta loop')


if __name__ == '__main__':
    raise SystemExit(main())
