"""The small rclpy helpers every node of the stack uses.

Parameters from :mod:`furuta_core.params` specs (descriptors, ranges, on-set validation),
the control-path QoS, stamp bookkeeping (drops from stamp gaps), ``/diagnostics`` at
about 1 Hz, and the Jazzy ``main()`` idiom with a loop of bounded executor calls
(EventsExecutor's ``spin()`` ignores SIGINT/SIGTERM on these wheels: see the design's
pitfalls). The loop nodes subscribe raw and decode JointState themselves
(:func:`joint_state_subscription`).
"""

from __future__ import annotations

import argparse
import atexit
import gc
import hashlib
import hmac
import inspect
import json
import math
import os
import re
import select
import signal
import struct
import sys
import threading
import traceback
import weakref
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import rclpy
import rclpy.exceptions
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from rclpy.timer import Timer
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import JointState

from furuta_control.cdr import JointSample, decode_joint_state
from furuta_control.cdr import as_sample as as_sample  # the nodes import it from here
from furuta_core.errors import FurutaError, ParameterError
from furuta_core.params import (
    NODE_SPECS,
    ParamSpec,
    ParamValue,
    check_params_file,
    paper_defaults,
)
from furuta_core.realtime import RealtimeReport, RealtimeSettings, apply_realtime

#: Control path: best effort, keep last, small depth (design: drops are counted, not hidden).
CONTROL_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                         history=HistoryPolicy.KEEP_LAST, depth=5,
                         durability=DurabilityPolicy.VOLATILE)

#: Loop publishers with ``reliable_recording``: a reliable writer also serves the loop's
#: best-effort readers (no retransmission to them), and its history lets a RELIABLE recorder
#: that fell behind get every sample again. KEEP_LAST never blocks the publisher: a reader
#: more than the depth behind loses samples (and the recorder counts them as gaps). 2 s at
#: 1 kHz: a subscriber process stopped for 1 s lost 807 of 5000 samples with depth 100
#: (Fast DDS repairs only what the writer still holds), 1 with 1000, none with 2000 (1.5 s
#: stops); the histories cost ~4 MB over the graph.
RELIABLE_DEPTH = 2000
RELIABLE_CONTROL_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                                  history=HistoryPolicy.KEEP_LAST, depth=RELIABLE_DEPTH,
                                  durability=DurabilityPolicy.VOLATILE)

#: /clock (lockstep): best effort, keep last 1, as rclcpp's ClockQoS and as every rclpy
#: TimeSource subscribes; a reliable writer costs more per sample and buys nothing here.
CLOCK_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                       history=HistoryPolicy.KEEP_LAST, depth=1,
                       durability=DurabilityPolicy.VOLATILE)

EXECUTORS = ('events', 'single')
DEFAULT_EXECUTOR = 'events'

_ROS_TYPE = {
    'bool': ParameterType.PARAMETER_BOOL,
    'int': ParameterType.PARAMETER_INTEGER,
    'float': ParameterType.PARAMETER_DOUBLE,
    'str': ParameterType.PARAMETER_STRING,
    'float_array': ParameterType.PARAMETER_DOUBLE_ARRAY,
}

Config = TypeVar('Config')
RCLError = _rclpy.RCLError


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """A ParameterDescriptor carrying the spec's description, unit, range and read-only flag."""
    unit = f' [{spec.unit}]' if spec.unit else ''
    d = ParameterDescriptor(name=spec.name, type=_ROS_TYPE[spec.kind],
                            description=spec.description + unit,
                            additional_constraints=spec.range_text(),
                            read_only=spec.read_only)
    if spec.kind == 'float' and (spec.low is not None or spec.high is not None):
        d.floating_point_range = [FloatingPointRange(
            from_value=-math.inf if spec.low is None else float(spec.low),
            to_value=math.inf if spec.high is None else float(spec.high), step=0.0)]
    elif spec.kind == 'int' and spec.low is not None and spec.high is not None:
        d.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high),
                                        step=1)]
    return d


class ParameterBinding:
    """Declares a node's parameters once and keeps a validated, frozen snapshot of them.

    ``build(values)`` turns the full value dict into the node's typed config and raises
    ParameterError for combinations that are wrong together. A runtime change is validated
    and built in the on-set callback, which refuses it with that reason (nothing of it is
    applied); an accepted one is applied in the post-set callback, once rclpy has stored
    the values, and reaches ``on_change`` there (as ros2/demos: validate in on-set, act in
    post-set).
    """

    def __init__(self, node: Node, kind: str, build: Callable[[Mapping[str, ParamValue]], Any],
                 on_change: Callable[[Any, Mapping[str, ParamValue]], None] | None = None
                 ) -> None:
        self._node = node
        self._specs = {s.name: s for s in NODE_SPECS[kind]}
        self._build = build
        self._on_change = on_change
        defaults = paper_defaults()[kind]
        values: dict[str, ParamValue] = {}
        for name, spec in self._specs.items():
            default = defaults[name]
            if spec.kind == 'float_array' and not default:
                declared = node.declare_parameter(name, Parameter.Type.DOUBLE_ARRAY,
                                                  descriptor(spec))
            else:
                declared = node.declare_parameter(name, default, descriptor(spec))
            raw = declared.value
            values[name] = spec.validate([] if raw is None else _plain(raw))
        self.values: Mapping[str, ParamValue] = values
        self.config = self._checked_build(values)
        self._accepted: tuple[dict[str, ParamValue], Any] | None = None
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)
        if kind in FOLLOWS_SIMULATOR_CLOCK:
            follow_simulator_clock(node)

    def _checked_build(self, values: Mapping[str, ParamValue]) -> Any:
        """``build(values)``; any exception other than a FurutaError (a defect of the core:
        numpy on a degenerate input, say) is raised as a ParameterError, so a start exits 2
        with one line and a runtime change is refused, with the reason."""
        try:
            return self._build(values)
        except FurutaError:
            raise
        except Exception as exc:  # noqa: BLE001 - every failure to build is a refusal
            raise ParameterError(f'these values cannot be used together: building the '
                                 f'configuration failed ({type(exc).__name__}: {exc})') from exc

    def publisher_qos(self) -> QoSProfile:
        """The QoS of the node's loop publishers: CONTROL_QOS, or reliable with
        ``reliable_recording`` (read-only, so fixed for the publishers' lifetime)."""
        return RELIABLE_CONTROL_QOS if self.values.get('reliable_recording') else CONTROL_QOS

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        candidate = dict(self.values)
        try:
            for p in params:
                spec = self._specs.get(p.name)
                if spec is None:
                    continue  # use_sim_time and other rclpy-owned parameters
                candidate[p.name] = spec.validate(_plain(p.value))
            config = self._checked_build(candidate)
        except FurutaError as exc:
            cause = exc.__cause__
            if cause is not None and not isinstance(cause, FurutaError):
                # a defect of the core, refused all the same: keep where it came from
                self._node.get_logger().error(
                    f'parameter change refused: {exc}\n' + ''.join(
                        traceback.format_exception(cause)))
            else:
                self._node.get_logger().warn(f'parameter change refused: {exc}')
            self._accepted = None
            return SetParametersResult(successful=False, reason=str(exc))
        self._accepted = (candidate, config)
        return SetParametersResult(successful=True)

    def _post_set(self, _params: list[Parameter]) -> None:
        accepted, self._accepted = self._accepted, None
        if accepted is None:
            return
        self.values, self.config = accepted
        if self._on_change is not None:
            self._on_change(self.config, self.values)


def _plain(value: Any) -> ParamValue:
    if isinstance(value, (bool, int, float, str)):
        return value
    return [float(v) for v in value]


# --- stamps -------------------------------------------------------------------------

def stamp_to_ns(stamp: TimeMsg) -> int:
    """builtin_interfaces/Time -> integer ns."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(ns: int) -> TimeMsg:
    """Integer ns -> builtin_interfaces/Time."""
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


# --- JointState from its CDR bytes ---------------------------------------------------

# JointSample, as_sample and decode_joint_state live in the ROS-free furuta_control.cdr
# (the one CDR decoder: the bag reader uses it too); imported here for the nodes

_U32 = struct.Struct('<I')
_ENCAPSULATION = b'\x00\x01\x00\x00'      # XCDR1 little endian, options 0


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
        return packer.pack(_ENCAPSULATION, sec, nanosec, head, *position, nv, *velocity,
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
    follower = _CLOCK_FOLLOWERS.get(node)

    def on_raw(data: bytes) -> None:
        try:
            sample = decode_joint_state(data)
        except (ValueError, struct.error, UnicodeDecodeError):
            try:
                sample = JointSample.from_msg(deserialize_message(data, JointState))
            except Exception:  # noqa: BLE001 - undecodable: dropped, like rmw would
                node.get_logger().warn(f'undecodable message on {topic} dropped',
                                       throttle_duration_sec=1.0)
                return
        if follower is not None and follower.pending and not follower.admit(sample):
            return
        callback(sample)
    return node.create_subscription(JointState, topic, on_raw, qos, raw=True)


def apply_realtime_options(node: Node, values: Mapping[str, ParamValue]) -> RealtimeReport:
    """Apply the node's ``realtime.*`` parameters to its process and log the outcome."""
    report = apply_realtime(RealtimeSettings.from_params(values))
    for warning in report.warnings:
        node.get_logger().warn(f'realtime: {warning}')
    if report.applied:
        node.get_logger().info('realtime: ' + ', '.join(
            f'{k}={v}' for k, v in report.applied.items()))
    return report


# --- which clock: the simulator's mode, followed --------------------------------------

#: The loop nodes whose clock follows the simulator's time mode when use_sim_time is unset.
FOLLOWS_SIMULATOR_CLOCK = frozenset(('theta_filter', 'controller', 'friction_compensator'))
#: A first sample stamped this long before the wall clock is sim time (lockstep stamps are
#: t_k = 1 s + k h): with no /clock publisher seen yet, it is held back, never judged stale.
SIM_STAMP_AGE_NS = 60 * 1_000_000_000


class ClockFollower:
    """Chooses a loop node's clock at its first input sample when use_sim_time is unset.

    A lockstep simulator publishes /clock (from its start, before sample 0), the driver and
    a realtime simulator do not. So: a /clock publisher in the graph at the first sample:
    use_sim_time becomes true (the lockstep graph: its stale check measures sim time); none:
    wall time stays (the rig: its stale check measures wall time, as furuta run sets it).
    A first sample stamped minutes before the wall clock with no /clock publisher seen yet
    (a lockstep sample that beat the discovery of /clock) is dropped, not judged: the
    simulator sends it again with its /clock. Decided once; a use_sim_time given as a
    parameter (file, ``-p``) is kept as is, and nothing is followed.
    """

    def __init__(self, node: Node) -> None:
        self._node = node
        self.pending = True
        self.held_back = 0

    def admit(self, sample: JointSample) -> bool:
        """Decide on this first sample; False: drop it (sim-time stamp, no /clock yet)."""
        node = self._node
        if node.count_publishers('/clock') > 0:
            self.pending = False
            node.set_parameters([Parameter('use_sim_time', value=True)])
            node.get_logger().info('a /clock publisher is up (a lockstep simulator): on sim '
                                   'time (use_sim_time true; set use_sim_time to choose)')
            return True
        age_ns = node.get_clock().now().nanoseconds - sample.stamp_ns
        if age_ns > SIM_STAMP_AGE_NS:
            self.held_back += 1
            node.get_logger().warn(
                f'sample stamped {age_ns * 1e-9:.0f} s ago and no /clock publisher yet: '
                "waiting for a lockstep simulator's /clock (or set use_sim_time)",
                throttle_duration_sec=2.0)
            return False
        self.pending = False
        node.get_logger().info('no /clock publisher: on wall time (use_sim_time false; set '
                               'use_sim_time to choose)')
        return True


_CLOCK_FOLLOWERS: weakref.WeakKeyDictionary[Node, ClockFollower] = weakref.WeakKeyDictionary()


def use_sim_time_given(node: Node) -> bool:
    """Whether use_sim_time came as a parameter (file, ``-p``, parameter_overrides)."""
    overrides = getattr(node, '_parameter_overrides', None)   # rclpy keeps them there
    return overrides is None or 'use_sim_time' in overrides


def follow_simulator_clock(node: Node) -> ClockFollower | None:
    """Let ``node``'s clock follow the simulator's time mode (:class:`ClockFollower`)
    unless use_sim_time was given; call before its joint_state_subscription calls."""
    if use_sim_time_given(node):
        return None
    follower = _CLOCK_FOLLOWERS[node] = ClockFollower(node)
    return follower


# --- diagnostics --------------------------------------------------------------------

#: The per-run secret ``furuta run`` gives the nodes it starts, in their environment (not a
#: parameter: any process on the domain can read parameters through the parameter services).
RUN_TOKEN_ENV = 'FURUTA_RUN_TOKEN'
#: DiagnosticStatus keys of the run's authentication: a per-node sequence number and
#: the HMAC-SHA256 (keyed by the run token) of the status's name, level, message and values
STATUS_SEQ_KEY = 'run.seq'
STATUS_MAC_KEY = 'run.mac'


def status_mac(token: bytes, name: str, level: int, message: str,
               values: Sequence[tuple[str, str]]) -> str:
    """The hex HMAC-SHA256 of one status (every field but the MAC itself) under ``token``."""
    body = json.dumps([name, level, message, [[k, v] for k, v in values if k != STATUS_MAC_KEY]],
                      separators=(',', ':'))
    return hmac.new(token, body.encode(), hashlib.sha256).hexdigest()


#: What a recording keeps of each status that passed the run's check: the MAC's first 16
#: hex digits (64 bits), enough to tell it from any other status of the bag.
MAC_TAG_LENGTH = 16


class StatusCheck:
    """Checks statuses under a run's token as ``furuta run``'s monitor does: a MAC that
    matches, and a sequence number above the last one of that status's name.

    For a recorder, which has the token but cannot keep it in the bag: ``authentic`` holds
    the MAC tags (MAC_TAG_LENGTH hex digits) of the statuses that passed, ``refused`` the
    count of the others by reason and ``refused_names`` by status name (at most
    MAX_NAMES names); :meth:`summary` is what goes into the bag.
    """

    MAX_NAMES = 100

    def __init__(self, token: bytes) -> None:
        self.token = token
        self.authentic: list[str] = []
        self.refused: dict[str, int] = {}
        self.refused_names: dict[str, int] = {}
        self._last_seq: dict[str, int] = {}

    def check(self, status: DiagnosticStatus) -> str | None:
        """None if ``status`` is authentic (its tag kept), else the reason (counted)."""
        reason = self._reason(status)
        if reason is None:
            return None
        self.refused[reason] = self.refused.get(reason, 0) + 1
        name = status.name[:200]
        if name in self.refused_names or len(self.refused_names) < self.MAX_NAMES:
            self.refused_names[name] = self.refused_names.get(name, 0) + 1
        return reason

    def _reason(self, status: DiagnosticStatus) -> str | None:
        if not self.token:
            return 'no run token to check it with'
        if len(status.level) != 1:
            return 'bad level'
        pairs = [(kv.key, kv.value) for kv in status.values]
        values = dict(pairs)
        given = values.get(STATUS_MAC_KEY, '')
        expected = status_mac(self.token, status.name, status.level[0], status.message, pairs)
        if not hmac.compare_digest(given, expected):
            return 'bad or missing MAC'
        seq_text = values.get(STATUS_SEQ_KEY, '')
        seq = int(seq_text) if seq_text.isdigit() and len(seq_text) <= 20 else -1
        if seq <= self._last_seq.get(status.name, 0):
            return 'replayed or bad sequence number'
        self._last_seq[status.name] = seq
        self.authentic.append(expected[:MAC_TAG_LENGTH])
        return None

    def summary(self) -> dict[str, Any]:
        """The JSON-able verdicts of a recording (``checked`` False without a token)."""
        return {'checked': bool(self.token), 'authentic': len(self.authentic),
                'authentic_tags': self.authentic, 'refused': dict(self.refused),
                'refused_names': dict(self.refused_names)}


class Diagnostics:
    """Publishes one DiagnosticStatus on /diagnostics at about 1 Hz (steady clock).

    Under ``furuta run`` (RUN_TOKEN_ENV set) each status carries a sequence number and the
    MAC of its content, so the launcher can tell its own nodes from anyone else on the
    domain: a copied status cannot be altered or replayed, and the token is never sent.
    """

    def __init__(self, node: Node, report: Callable[[], tuple[int, str, Mapping[str, Any]]],
                 period: float = 1.0, realtime: RealtimeReport | None = None) -> None:
        self._node = node
        self._report = report
        # the process's realtime.* outcome, reported with every status
        self._static = realtime.diagnostics() if realtime is not None else {}
        self._pub = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._name = node.get_fully_qualified_name()
        self._token = os.environ.get(RUN_TOKEN_ENV, '').encode()
        self._seq = 0
        self._timer = node.create_timer(period, self.publish,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    def publish(self) -> None:
        """Publish the current report now, with ``<topic>.matched`` per publisher."""
        level, message, values = self._report()
        # the subscriptions each writer has matched (not the graph's view): a run starts
        # only once every writer has matched every reader, or a reliable recorder misses
        # the first samples of a writer that had not matched it yet
        matched = {f'{pub.topic_name}.matched': pub.get_subscription_count()
                   for pub in self._node.publishers if pub.topic_name not in _UNREPORTED}
        pairs = [(k, _fmt(v)) for k, v in {**values, **self._static, **matched}.items()]
        if self._token:
            self._seq += 1
            pairs.append((STATUS_SEQ_KEY, str(self._seq)))
            pairs.append((STATUS_MAC_KEY,
                          status_mac(self._token, self._name, level, message, pairs)))
        status = DiagnosticStatus(level=bytes([level]), name=self._name, message=message,
                                  hardware_id=self._name,
                                  values=[KeyValue(key=k, value=v) for k, v in pairs])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self._node.get_clock().now().to_msg()
        self._pub.publish(msg)


#: publishers every node has, left out of the ``.matched`` counts
_UNREPORTED = frozenset(('/rosout', '/parameter_events', '/diagnostics'))


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)


OK = 0
WARN = 1
ERROR = 2


# --- main -----------------------------------------------------------------------------

def make_executor(kind: str, context: rclpy.context.Context | None = None
                  ) -> rclpy.executors.Executor:
    """'events' (rclpy.experimental.EventsExecutor, the default) or 'single'."""
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        executor: rclpy.executors.Executor = EventsExecutor(context=context)
        return executor
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    raise ParameterError(f'executor {kind!r} is not one of {EXECUTORS}')


def split_args(args: Sequence[str] | None, description: str,
               add_arguments: Callable[[argparse.ArgumentParser], None] | None = None
               ) -> tuple[argparse.Namespace, list[str] | None]:
    """Parse this stack's own options (before --ros-args); ROS arguments pass through."""
    import sys
    argv = list(sys.argv if args is None else args)
    exit_on_bad_params_files(argv)
    parser = argparse.ArgumentParser(prog=argv[0] if argv else None, description=description)
    parser.add_argument('--executor', choices=EXECUTORS, default=DEFAULT_EXECUTOR,
                        help='rclpy executor (default: %(default)s)')
    if add_arguments is not None:
        add_arguments(parser)
    options = parser.parse_args(remove_ros_args(argv)[1:])
    return options, argv


def ros_params_files(argv: Sequence[str]) -> list[str]:
    """The ``--params-file`` paths among the ROS arguments (``--ros-args ... [--]``)."""
    files: list[str] = []
    inside = False
    for i, arg in enumerate(argv):
        if arg == '--ros-args':
            inside = True
        elif arg == '--':
            inside = False
        elif inside and arg == '--params-file' and i + 1 < len(argv):
            files.append(argv[i + 1])
    return files


def exit_on_bad_params_files(argv: Sequence[str]) -> None:
    """Check every parameter file of the ROS arguments before rclpy reads them.

    rclpy ignores unknown nodes and parameters, and fails on bad YAML with a traceback;
    here either is one line on stderr (naming file, node, parameter and what is allowed)
    and exit code 2 (as for a bad option), before anything starts.
    """
    try:
        for path in ros_params_files(argv):
            check_params_file(path)
    except ParameterError as exc:
        _startup_error(exc)
        raise SystemExit(2) from None


def freeze_startup_objects() -> None:
    """Move every object alive now out of the cyclic garbage collector's sight (gc.freeze).

    A node process holds ~130k objects after its imports (rclpy, numpy, scipy); a full
    collection scans all of them: 40 ms on an idle 2-core machine, over 100 ms on a busy
    one, a stall of the 1 kHz loop (and in lockstep of the whole graph) every few seconds.
    Frozen, they are never scanned again; what the loop allocates later is collected as
    before (reference counting frees almost all of it at once).
    """
    gc.collect()
    gc.freeze()


class _ShutdownFlag:
    """Set by the context's on_shutdown callback: a cheap stand-in for rclpy.ok()."""

    def __init__(self) -> None:
        self.down = False

    def set(self) -> None:
        self.down = True


#: The signals a node process stops on (SIGHUP becomes SIGTERM: stop_with_launcher).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: s: how often the spin loop looks for a stop signal (a node stops within about this)
STOP_POLL_S = 0.1


class StopSignals:
    """SIGINT and SIGTERM of a node process, in three phases, so that every stop is quiet.

    rclpy's own handlers shut the context down the moment the signal lands: a callback
    still running then fails to publish (the executor logs ``[FATAL] Exception in
    'subscriptions' callback``, and rosout ``publisher's context is invalid``), and a node
    still being built could fail inside ``create_node``. Here the context stays valid until
    every node is destroyed:

    * starting (the nodes are being built; a driver may be retrying its port): a signal
      raises KeyboardInterrupt there, which run_nodes takes as a clean stop;
    * spinning: a signal only sets ``down``; within STOP_POLL_S the spin loop ends (see
      :func:`spin`), the nodes are destroyed (the driver commands 0 V, the recorder closes
      its bag), then the context is shut down;
    * stopping: further signals are ignored, so that the destruction completes.
    """

    def __init__(self) -> None:
        self.phase = 'starting'
        self.down = False
        self.signum = 0

    def install(self) -> None:
        """Install the handlers (main thread only; elsewhere a no-op)."""
        if threading.current_thread() is threading.main_thread():
            for signum in STOP_SIGNALS:
                signal.signal(signum, self._handle)

    def _handle(self, signum: int, _frame: object) -> None:
        self.signum = self.signum or signum
        if self.phase == 'starting':
            raise KeyboardInterrupt
        self.down = True


def spin(nodes: Iterable[Node], executor_kind: str, stop: StopSignals | None = None) -> None:
    """Spin until shutdown (SIGINT, SIGTERM, rclpy.shutdown, or ``stop.down``).

    Not EventsExecutor.spin(), which ignores both signals on these wheels: a loop of
    bounded (0.1 s) executor calls that tests a flag the context's shutdown sets, not
    rclpy.ok() (a lock and a C call per callback: ~8 % of a composed graph's CPU).
    """
    nodes = list(nodes)
    executor = make_executor(executor_kind)
    for node in nodes:
        executor.add_node(node)
    flag = _ShutdownFlag()
    context = rclpy.get_default_context()
    context.on_shutdown(flag.set)      # called at once if already shut down
    pending = [Future()]
    watch: Timer | None = None
    if stop is not None and nodes:
        # The events executor's bounded call returns after its timeout only once it runs
        # out of events: a lockstep graph never does (measured: composed, still spinning
        # 20 s after SIGINT). So a steady 10 Hz timer completes the call's future once a
        # stop signal came; from a callback, never from the signal handler, which may
        # interrupt the executor while it holds the future's lock.
        def complete_on_stop() -> None:
            if stop.down and not pending[0].done():
                pending[0].set_result(None)
        watch = nodes[0].create_timer(STOP_POLL_S, complete_on_stop,
                                      clock=Clock(clock_type=ClockType.STEADY_TIME))
    freeze_startup_objects()
    if executor_kind == 'events':
        # Many callbacks per call into the executor: each spin_once() call also runs
        # Context.ok() in Python, 6-8 % of a composed graph's CPU. The future completes
        # only on a stop signal (a new one each time: nothing piles up on it); the call
        # returns after 0.1 s without events, at shutdown, or then. Lockstep, composed:
        # 2.9x -> 3.4x real time.
        def step() -> None:
            pending[0] = Future()
            executor.spin_until_future_complete(pending[0], timeout_sec=STOP_POLL_S)
    else:
        def step() -> None:
            executor.spin_once(timeout_sec=STOP_POLL_S)
    if stop is not None:
        stop.phase = 'spinning'
    try:
        while not flag.down and not (stop is not None and stop.down):
            step()
    finally:
        # the launcher's death: its safety actions, then gone at once (no teardown)
        leave_if_orphaned()
        if stop is not None:
            stop.phase = 'stopping'
        if watch is not None:
            nodes[0].destroy_timer(watch)
        executor.shutdown(timeout_sec=1.0)


#: A launcher sets this to the number of an inherited file descriptor: the read end of a
#: pipe whose write end only the launcher holds. EOF on it means the launcher has gone,
#: however it died (SIGKILL too).
LAUNCHER_FD_ENV = 'FURUTA_LAUNCHER_FD'

#: After EOF on the launcher pipe the main thread has this long (s) to leave by itself
#: (it is woken by the SIGTERM the watcher sends); then the watcher leaves in its place.
MAIN_THREAD_GRACE_S = 0.1

#: Fast DDS's shared-memory segment of one participant: a random name, and a lock file
#: ``<name>_el`` its owner holds locked (flock) while it lives. Port segments
#: (``fastrtps_port<N>``) are shared by every participant that uses the port and kept
#: by Fast DDS across participants, also after a clean exit: never touched here.
_PARTICIPANT_SEGMENT = re.compile(r'/dev/shm/(fastrtps_[0-9a-f]{16})_el')


def dds_segments(pid: int | str = 'self') -> list[str]:
    """The Fast DDS participant segments (paths in /dev/shm) process ``pid`` owns now.

    Found through the lock files it holds open. Port segments are not included.
    """
    names = []
    fd_dir = Path(f'/proc/{pid}/fd')
    try:
        entries = list(fd_dir.iterdir())
    except OSError:
        return []
    for entry in entries:
        try:
            target = os.readlink(entry)
        except OSError:
            continue
        match = _PARTICIPANT_SEGMENT.fullmatch(target)
        if match:
            names.append(f'/dev/shm/{match.group(1)}')
    return sorted(set(names))


def remove_dds_segments(segments: Iterable[str], only_unowned: bool = True) -> list[str]:
    """Unlink participant segments and their lock files; the segments removed.

    ``only_unowned``: only a segment whose lock file nobody holds (its participant has
    gone: the test Fast DDS itself uses for zombie segments). False: remove them anyway
    (the caller owns them and is about to exit). Peers that mapped a segment keep their
    mapping; only the name goes.
    """
    removed = []
    for segment in segments:
        lock = segment + '_el'
        if only_unowned and not _lock_is_free(lock):
            continue
        gone = False
        for path in (segment, lock):
            try:
                os.unlink(path)
                gone = True
            except FileNotFoundError:
                pass
            except OSError:
                break
        if gone:
            removed.append(segment)
    return removed


def _lock_is_free(path: str) -> bool:
    """Whether nobody holds the flock of ``path`` (False if it cannot be opened)."""
    import fcntl

    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False
    finally:
        os.close(fd)            # also releases the lock just taken
    return True


class _LauncherDeath:
    """This process's tie to its launcher, and what it does when the launcher has gone.

    The launcher has gone when the pipe is at EOF, or when the launcher process (the
    parent at start) is a zombie or gone. The pipe alone is not enough: after a SIGKILL,
    the launcher's main thread dies first (PR_SET_PDEATHSIG fires, SIGTERM here) and its
    other threads (Fast DDS's) close the pipe only when the last of them has died, 20-150
    ms later on a busy machine; the launcher shows as a zombie from the first moment.
    """

    def __init__(self, fd: int, launcher_pid: int) -> None:
        self.fd = fd
        self.launcher_pid = launcher_pid
        self.actions: list[weakref.WeakMethod[Callable[[], None]] | Callable[[], None]] = []
        self.spin_ended = threading.Event()
        self._leaving = threading.Lock()

    def gone(self) -> bool:
        """Whether the launcher has died (cheap: a /proc read and a select)."""
        if os.getppid() != self.launcher_pid:
            return True
        try:
            state = Path(f'/proc/{self.launcher_pid}/stat').read_text().rsplit(')', 1)[1]
        except (OSError, IndexError):
            return True
        return state.split()[0] in ('Z', 'X') or _at_eof(self.fd)

    def leave(self, blocking: bool = True) -> None:
        """Run the safety actions, remove our DDS segments, and exit now (os._exit(0)).

        Skips every destroy_node, the DDS teardown and the interpreter's: 100-300 ms on
        a busy machine, all of it after the actions that matter. Returns only if another
        thread is leaving already (``blocking`` False).
        """
        if not self._leaving.acquire(blocking=blocking):
            return
        for entry in list(self.actions):
            action = entry() if isinstance(entry, weakref.WeakMethod) else entry
            if action is None:
                continue
            try:
                action()
            except BaseException as exc:  # noqa: BLE001 - the next action must still run
                print(f'warning: launcher gone: {getattr(action, "__qualname__", action)} '
                      f'failed: {exc!r}', file=sys.stderr)
        # nobody runs Fast DDS's own cleanup now: the participant segments of this process
        # (0.5 MB each) would stay in /dev/shm until the next reboot
        remove_dds_segments(dds_segments(), only_unowned=False)
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(0)


_launcher_death: _LauncherDeath | None = None


def on_launcher_death(action: Callable[[], None], first: bool = False) -> None:
    """Run ``action`` when this process leaves because its launcher died.

    Such a process runs the registered actions (``first`` ones before the others), then
    exits at once, without destroy_node: put there what must happen (the driver: 0 V with
    the amplifier off, on the wire; the recorder: close the bag). A bound method is held
    weakly (a node that is gone is skipped). Without a launcher tie, nothing is kept.
    """
    if _launcher_death is None:
        return
    entry: weakref.WeakMethod[Callable[[], None]] | Callable[[], None] = (
        weakref.WeakMethod(action) if inspect.ismethod(action) else action)
    if first:
        _launcher_death.actions.insert(0, entry)
    else:
        _launcher_death.actions.append(entry)


def leave_if_orphaned() -> None:
    """If this process's launcher has died: its launcher-death actions, then exit now.

    Called where the main thread's spin loop ends (SIGTERM from PR_SET_PDEATHSIG or from
    the pipe watcher); a no-op without a launcher tie or while the launcher lives.
    """
    death = _launcher_death
    if death is None:
        return
    death.spin_ended.set()
    if death.gone():
        death.leave()


def stop_with_launcher(context: rclpy.context.Context) -> None:
    """Stop this process when its launcher goes (a fast exit), or cleanly on SIGHUP.

    SIGHUP (a closed terminal) is turned into SIGTERM: rclpy's clean shutdown, every
    node's destroy_node runs. With LAUNCHER_FD_ENV set, the launcher's death (pipe EOF,
    or the launcher a zombie) ends the process at once through :func:`leave_if_orphaned`:
    the registered :func:`on_launcher_death` actions, then os._exit(0). It is noticed
    where the spin loop ends (woken by PR_SET_PDEATHSIG's SIGTERM, or by the SIGTERM a
    thread watching the pipe sends), or by that thread itself if the main thread has not
    left within MAIN_THREAD_GRACE_S (stuck in a callback), and at exit (a launcher that
    died before this process got this far). Call after rclpy.init (it installs the
    SIGTERM handler).
    """
    global _launcher_death

    def hangup(_signum: int, _frame: object) -> None:
        os.kill(os.getpid(), signal.SIGTERM)

    signal.signal(signal.SIGHUP, hangup)
    text = os.environ.pop(LAUNCHER_FD_ENV, '')
    if not text:
        return
    try:
        fd = int(text)
        os.fstat(fd)
    except (ValueError, OSError):
        print(f'warning: {LAUNCHER_FD_ENV}={text!r} is not an open file descriptor: this '
              'process does not stop with its launcher', file=sys.stderr)
        return
    death = _launcher_death = _LauncherDeath(fd, os.getppid())

    def watch() -> None:
        try:
            while os.read(fd, 512):
                pass
        except OSError:
            pass
        if context.ok():
            os.kill(os.getpid(), signal.SIGTERM)
        if not death.spin_ended.wait(MAIN_THREAD_GRACE_S):
            death.leave(blocking=False)     # the main thread is stuck: leave in its place

    def leave_at_exit() -> None:
        # a launcher that died while this process started, or a shutdown that did not
        # pass the spin loop's end: the nodes are destroyed; skip the interpreter's
        # teardown (module and DDS finalisers, about 0.2 s on a busy machine)
        if death.gone():
            death.leave(blocking=False)

    atexit.register(leave_at_exit)
    threading.Thread(target=watch, name='furuta-launcher-watch', daemon=True).start()


def _at_eof(fd: int) -> bool:
    """Whether a pipe's writers have all gone (EOF now, without blocking)."""
    try:
        readable, _, _ = select.select([fd], [], [], 0.0)
        return bool(readable) and not os.read(fd, 512)
    except OSError:
        return True


def run_nodes(factory: Callable[..., Sequence[Node]], args: Sequence[str] | None,
              description: str,
              add_arguments: Callable[[argparse.ArgumentParser], None] | None = None) -> int:
    """The Jazzy main() idiom around ``factory``; returns the process exit code.

    A bad parameter or another FurutaError during construction exits with code 2 and
    one line naming what was wrong, never a traceback. With ``add_arguments`` the factory
    is called with the parsed options.
    """
    options, argv = split_args(args, description, add_arguments)
    stop = StopSignals()
    nodes: Sequence[Node] = ()
    code = 0
    try:
        # rclpy's handlers would shut the context down under a running callback
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
        stop.install()
        stop_with_launcher(rclpy.get_default_context())
        nodes = factory(options) if add_arguments is not None else factory()
        spin(nodes, options.executor, stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (FurutaError, rclpy.exceptions.ParameterException) as exc:
        _startup_error(exc)
        code = 2
    except RCLError:
        if rclpy.ok():
            raise
        # SIGINT/SIGTERM shut the context down while a callback was still publishing
        # (composed: the signal lands mid-chain): that is a clean exit, not a crash
    finally:
        stop.phase = 'stopping'
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def _startup_error(exc: Exception) -> None:
    import sys
    text = str(exc)
    if isinstance(exc, rclpy.exceptions.InvalidParameterTypeException):
        text += ' (a double parameter needs a decimal point, e.g. 100.0)'
    print(f'error: {text}', file=sys.stderr)


# --- callback guard -------------------------------------------------------------------

Callback = TypeVar('Callback', bound=Callable[..., Any])


class CallbackGuard:
    """Keeps a node alive when one of its callbacks raises: hostile input is normal input.

    ``guard(callback)`` returns a wrapper that catches any Exception, counts it
    (``errors``, the ``callback_errors`` diagnostics key), logs it at most once a second,
    and calls ``on_error`` (the node's safe reaction: e.g. drop the held command). A
    wrapped service callback answers with its response object, ``success`` False where it
    has one. KeyboardInterrupt, SystemExit, and anything raised once the context has shut
    down (a publish racing SIGINT) pass: shutdown is not an error (run_nodes handles it).
    """

    def __init__(self, node: Node, on_error: Callable[[], None] | None = None) -> None:
        self._node = node
        self._on_error = on_error
        self.errors = 0
        self.last_error = ''

    def __call__(self, callback: Callback) -> Callback:
        name = getattr(callback, '__name__', 'callback')

        def guarded(*args: Any) -> Any:
            try:
                return callback(*args)
            except Exception as exc:  # noqa: BLE001 - counted and logged, the node lives on
                if not self._node.context.ok():
                    raise
                self._failed(name, exc)
                response = args[1] if len(args) == 2 else None   # a service: (request, resp)
                if hasattr(response, 'success'):
                    response.success = False
                if hasattr(response, 'message'):
                    response.message = f'internal error: {exc!r}'
                return response
        return guarded  # type: ignore[return-value]

    def _failed(self, name: str, exc: Exception) -> None:
        self.errors += 1
        self.last_error = f'{name}: {exc!r}'
        self._node.get_logger().error(
            f'callback {name} raised {exc!r}: counted (callback_errors), the node goes on',
            throttle_duration_sec=1.0)
        if self._on_error is not None:
            try:
                self._on_error()
            except Exception as inner:  # noqa: BLE001 - the safe reaction must not kill it
                self._node.get_logger().error(f'safe reaction after {name} failed: {inner!r}',
                                              throttle_duration_sec=1.0)

    def report(self, report: Callable[[], tuple[int, str, Mapping[str, Any]]]
               ) -> Callable[[], tuple[int, str, Mapping[str, Any]]]:
        """A diagnostics report function that adds ``callback_errors`` and ``last_error``
        and, should the report itself raise, still answers (ERROR, with the reason)."""
        def guarded() -> tuple[int, str, Mapping[str, Any]]:
            try:
                level, message, values = report()
            except Exception as exc:  # noqa: BLE001 - diagnostics must keep coming
                self._failed('report', exc)
                return ERROR, 'report failed', self._values()
            if self.errors:
                level = max(level, WARN)
            return level, message, {**values, **self._values()}
        return guarded

    def _values(self) -> dict[str, Any]:
        return {'callback_errors': self.errors, 'last_callback_error': self.last_error}
