"""Launch-free bringup: start the node graph, wait for discovery, run, stop, summarise.

``GraphRun`` starts the nodes (one process each, or all composed in one), writes one
parameter file with the run's overrides, waits until every loop topic has matched,
starts the simulator, watches ``/diagnostics`` and the loop topics, and stops every
process it started (SIGINT, then SIGKILL after a grace period), also on error. Every
process is tied to the launcher (:class:`furuta_bringup.launcher.LauncherTie`): if the
launcher dies, by any signal, its nodes stop too.
"""

from __future__ import annotations

import hmac
import math
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import psutil
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from furuta_bringup.launcher import Interrupted, LauncherTie, signal_name
from furuta_core.contract import LOOP_TOPICS
from furuta_core.errors import FurutaError, ParameterError
from furuta_core.params import check_params_file
from furuta_ros.batch_reader import RECORDING_BATCH_S, BatchReader
from furuta_ros.dds_profile import TRANSPORTS_ENV as TRANSPORTS_ENV
from furuta_ros.dds_profile import use_stack_profiles, wants_udp_only
from furuta_ros.diagnostics import (
    MATCHED_PUBLISHERS,
    RUN_TOKEN_ENV,
    STATUS_MAC_KEY,
    STATUS_SEQ_KEY,
    status_mac,
)
from furuta_ros.joint_state import decode_sample
from furuta_ros.launcher_tie import dds_segments, remove_dds_segments
from furuta_ros.main import make_executor
from furuta_ros.qos import RECORDING_QOS
from furuta_ros.throttle import throttled_logger

#: node name -> python module of its executable
NODE_MODULES = {
    'simulator': 'furuta_sim.simulator_node',
    'driver': 'furuta_hw.driver_node',
    'theta_filter': 'furuta_control.theta_filter_node',
    'controller': 'furuta_control.controller_node',
    'friction_compensator': 'furuta_friction.compensator_node',
}
SIM_TIME_NODES = ('theta_filter', 'controller', 'friction_compensator')
#: the loop signals the monitor can collect (RunResult.samples)
WATCHED_TOPICS = ('state', 'linear_control', 'friction_estimate', 'command')
#: the live view (furuta run --foxglove): a process of the run, never waited for
VIEWER = 'viewer'

#: loop topic (furuta_core.contract.LOOP_TOPICS) -> (publishers, subscribers) the loop
#: needs before it may start; a recorder adds one subscriber to each
LOOP_ENDPOINTS: dict[str, tuple[int, int]] = {
    'joint_states': (1, 1),
    'state': (1, 2),
    'linear_control': (1, 1),
    'friction_estimate': (1, 0),
    'command': (1, 1),
    'ground_truth': (1, 0),
}


#: s the graph must stay fully matched (every writer has matched every reader, the start
#: service is there) before sampling starts: the nodes report a change of matches within
#: 0.05 s (Diagnostics.MATCH_POLL_S), so this only rides out a reader that comes and goes
MATCH_HOLD_S = 0.2

#: s the end of a run waits at most for a last status from every node (they report at
#: about 1 Hz), so the summary shows the final counts
FINAL_REPORT_WAIT_S = 1.5


class BringupError(RuntimeError):
    """The graph could not be started or did not run as asked."""


@dataclass
class RunOptions:
    """What ``furuta run`` was asked to do."""

    compensator: str = 'none'
    mode: str = 'lockstep'
    deploy: str = 'processes'
    executor: str = 'events'
    duration: float = 10.0
    params: Sequence[str] = ()
    sets: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    namespace: str = ''
    timeout: float | None = None
    log_dir: str | None = None
    bag: str | None = None
    storage: str = 'mcap'
    overwrite: bool = False
    # reliable_recording on every node (None: the parameter files decide): the publishers
    # offer RELIABLE and the recorder asks for it, so a bag holds every sample
    reliable_recording: bool | None = None
    # how a realtime run's recorder takes the loop topics: 'tap' (the loop nodes hand it
    # what they publish over a local socket, furuta_ros.tap: no subscription costs the
    # loop) or 'dds' (it subscribes: the wire, other publishers included). Lockstep: dds
    record_via: str = 'tap'
    # the tap's socket (set by GraphRun when the run records by tap)
    tap_path: str = ''
    watch_loop: bool = True     # the monitor also collects the loop signals (CPU!)
    watched_topics: tuple[str, ...] = WATCHED_TOPICS   # those it collects
    file_size_limits: Mapping[str, int] = field(default_factory=dict)  # process -> bytes
    progress: Callable[[float], None] | None = None   # called with the sim time (s), ~1 Hz
    driver: str = 'sim'         # 'sim' (simulator node) or 'hw' (driver node on ``port``)
    port: str = ''
    # the documented realtime.* preset on every node (furuta_core.realtime.preset); --set
    # still wins
    realtime: bool = False
    # the viewer node (a Foxglove WebSocket server on foxglove_host:foxglove_port)
    foxglove: bool = False
    foxglove_port: int = 8765
    foxglove_host: str = '127.0.0.1'
    # process name ('composed', 'controller', ...) -> the python module run instead of the
    # stock one: tests run test-only executables this way (tests/graph/delayed_graph.py)
    modules: Mapping[str, str] = field(default_factory=dict)


def parse_sets(items: Sequence[str]) -> dict[str, dict[str, Any]]:
    """['controller.arm_hold=0.1', ...] -> {'controller': {'arm_hold': 0.1}}.

    Values are YAML-typed, then checked and converted by the parameter's spec (``1`` for a
    double becomes 1.0). ParameterError (one line) for a malformed item, an unknown node or
    parameter, or a value the parameter does not allow.
    """
    from furuta_core.params import NODE_SPECS, ROS_OWNED, ParamSpec

    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, text = item.partition('=')
        node, dot, name = key.partition('.')
        where = f'--set {item!r}'
        if not sep or not dot or not name:
            raise ParameterError(f'{where}: expected node.param=value, e.g. '
                                 'controller.arm_hold=0.1')
        if node not in NODE_SPECS:
            raise ParameterError(f'{where}: unknown node {node!r}; the nodes are '
                                 f'{", ".join(NODE_SPECS)}')
        specs = {s.name: s for s in NODE_SPECS[node]}
        specs |= {n: ParamSpec(n, kind, 'rclpy') for n, kind in ROS_OWNED.items()}
        if name not in specs:
            raise ParameterError(f'{where}: node {node!r} has no parameter {name!r}; its '
                                 f'parameters are {", ".join(sorted(specs))}')
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            raise ParameterError(f'{where}: the value is not valid YAML') from None
        try:
            out.setdefault(node, {})[name] = specs[name].validate(value)
        except ParameterError as exc:
            raise ParameterError(f'{where}: {exc}; allowed: {specs[name].range_text()}'
                                 ) from None
    return out


def run_namespace(text: str) -> str:
    """``--namespace`` as a fully qualified ROS namespace: '' (none), or '/rig1'.

    A leading slash is added ('rig1' is '/rig1'), a trailing one dropped; ParameterError
    (one line) for a namespace ROS does not allow.
    """
    from rclpy.exceptions import InvalidNamespaceException
    from rclpy.validate_namespace import validate_namespace

    stripped = text.strip()
    if stripped in ('', '/'):
        return ''
    ns = '/' + stripped.strip('/')
    try:
        validate_namespace(ns)
    except InvalidNamespaceException as exc:
        reason = str(exc).splitlines()[0].removeprefix('Invalid namespace: ').rstrip(':')
        raise ParameterError(f'--namespace {text!r} is not a valid ROS namespace ({reason}): '
                             'use letters, digits and underscores, e.g. rig1 or /lab/rig1'
                             ) from None
    return ns


def namespaced_params_file(source: str | Path, target: Path, namespace: str) -> Path:
    """A copy of parameter file ``source`` whose node keys address ``namespace``.

    ROS matches a key to a node's fully qualified name: 'controller' is '/controller' and
    misses '/rig1/controller'. Bare keys become '<namespace>/<key>'; keys with a
    namespace of their own and wildcards ('/**') are kept.
    """
    from furuta_core.params import _load_params_yaml

    doc = _load_params_yaml(source)      # read as ROS reads it (1e-3 is a float)
    out = {}
    for key, body in doc.items():
        name = str(key)
        out[name if name.startswith('/') or '*' in name else f'{namespace}/{name}'] = body
    target.write_text(yaml.safe_dump(out, sort_keys=False))
    return target


def check_params_files(paths: Sequence[str]) -> None:
    """Every ``--params`` file of a run checked before anything starts (ParameterError)."""
    for path in paths:
        check_params_file(path)


def _nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    tree: dict[str, Any] = {}
    for name, value in flat.items():
        *parents, leaf = name.split('.')
        branch = tree
        for p in parents:
            branch = branch.setdefault(p, {})
        branch[leaf] = value
    return tree


def records_by_tap(opts: RunOptions) -> bool:
    """Whether the run's recorder takes the loop topics from the loop nodes' taps: in
    realtime, unless asked to subscribe (``record_via``, or ``reliable_recording``: every
    sample, which a tap that drops rather than waits does not promise)."""
    return (bool(opts.bag) and opts.mode == 'realtime' and opts.record_via == 'tap'
            and not opts.reliable_recording)


def run_overrides(opts: RunOptions) -> dict[str, dict[str, Any]]:
    """The per-node parameter values this run sets on top of the parameter files."""
    lockstep = opts.mode == 'lockstep'
    nodes: dict[str, dict[str, Any]] = {'friction_compensator': {'method': opts.compensator}}
    if opts.driver == 'hw':
        nodes['driver'] = {'port': opts.port}
    else:
        nodes['simulator'] = {'mode': opts.mode, 'duration': float(opts.duration),
                              'autostart': False}
    for node in SIM_TIME_NODES:
        nodes.setdefault(node, {})['use_sim_time'] = lockstep
    if opts.bag:
        nodes['recorder'] = {'bag_path': str(Path(opts.bag).resolve()), 'storage': opts.storage,
                             'overwrite': opts.overwrite, 'run_info': run_info(opts),
                             # in the loop's process (GraphRun.start_processes): realtime,
                             # on a thread of its own
                             'reader_thread': (opts.deploy == 'composed' and not lockstep
                                               and not opts.tap_path),
                             'tap_path': opts.tap_path}
        if opts.tap_path:
            for node in (source_node(opts), *SIM_TIME_NODES):
                nodes.setdefault(node, {})['record_tap'] = opts.tap_path
    if opts.foxglove:
        nodes[VIEWER] = {'port': opts.foxglove_port, 'host': opts.foxglove_host}
    if opts.reliable_recording is not None:
        # on every node at once: a reliable recorder does not match a best-effort writer
        for node in (*NODE_MODULES, 'recorder'):
            nodes.setdefault(node, {})['reliable_recording'] = opts.reliable_recording
    if opts.realtime:
        from furuta_core.realtime import as_params, preset

        for node in (source_node(opts), *SIM_TIME_NODES, *(('recorder',) if opts.bag else ())):
            nodes.setdefault(node, {}).update(as_params(preset(node, opts.deploy)))
    nodes.setdefault('theta_filter', {}).update(derived_reading_limits(opts))
    for node, values in opts.sets.items():
        nodes.setdefault(node, {}).update(values)
    return nodes


def reading_limits(opts: RunOptions) -> dict[str, float]:
    """theta_filter's ``limits.*_reading`` for this run's rig: derived from the source's
    calibration (driver) or sensors (simulator) and the controller's phi_limit."""
    from furuta_core.sensors import bounds_as_params, bounds_from_params

    values = resolved_parameters(opts)
    source = source_node(opts)
    return bounds_as_params(bounds_from_params(source, values[source], values['controller']))


def derived_reading_limits(opts: RunOptions) -> dict[str, float]:
    """The :func:`reading_limits` the run gives theta_filter: those its --params files or
    --set do not give."""
    explicit = explicit_parameters(opts, 'theta_filter')
    return {k: v for k, v in reading_limits(opts).items() if k not in explicit}


def explicit_parameters(opts: RunOptions, node: str) -> set[str]:
    """The parameters of ``node`` this run's --params files or --set give a value."""
    from furuta_core.params import ALL_NODES, read_params_file

    names = set(opts.sets.get(node, {}))
    for path in opts.params:
        for key, values in read_params_file(path).items():
            if key in (node, ALL_NODES):
                names.update(values)
    return names


def resolved_parameters(opts: RunOptions) -> dict[str, dict[str, Any]]:
    """Every node's parameter values for this run: declared defaults, --params, --set."""
    from furuta_core.params import NODE_SPECS, node_overrides, resolve

    merged = node_overrides(opts.params)
    base: dict[str, dict[str, Any]] = {
        'simulator': {'mode': opts.mode, 'duration': float(opts.duration)},
        'driver': {'port': opts.port},
        'friction_compensator': {'method': opts.compensator}}
    out = {}
    for node in (*SIM_TIME_NODES, source_node(opts)):
        names = {s.name for s in NODE_SPECS[node]}
        if opts.realtime:
            from furuta_core.realtime import as_params, preset
            base.setdefault(node, {}).update(as_params(preset(node, opts.deploy)))
        values = {**merged.get(node, {}), **base.get(node, {}),
                  **opts.sets.get(node, {})}
        if opts.reliable_recording is not None:
            values['reliable_recording'] = opts.reliable_recording
        out[node] = resolve(node, {k: v for k, v in values.items() if k in names})
    return out


def check_compensator(opts: RunOptions) -> None:
    """A plugin compensator built once from this run's parameters, before anything starts:
    PluginError (one line naming it) if it is unknown, unusable or its from_params raises.
    The built-ins are checked by their nodes as before."""
    from furuta_core.plugins import check_method

    plugin = check_method(opts.compensator)
    if plugin.builtin:
        return
    import numpy as np

    from furuta_core.design import gain_from_params

    values = resolved_parameters(opts)['friction_compensator']
    plugin.build(values, np.asarray(gain_from_params(values), dtype=float))


def run_info(opts: RunOptions) -> str:
    """The JSON description of a run that the recorder stores in its bag."""
    import datetime
    import json

    from furuta_core import __version__
    from furuta_core.plugins import check_method

    parameters = resolved_parameters(opts)
    # what the launcher gives the nodes over those (run_overrides), or every bag's analysis
    # notes that the nodes ran with other values than run_info says
    if opts.driver != 'hw':
        parameters['simulator']['autostart'] = False
    parameters['theta_filter'].update(derived_reading_limits(opts))
    return json.dumps({
        'compensator': opts.compensator, 'mode': opts.mode, 'deploy': opts.deploy,
        'executor': opts.executor, 'duration': opts.duration, 'driver': opts.driver,
        'project_version': __version__,
        'start_time': datetime.datetime.now(datetime.UTC).isoformat(),
        'parameters': parameters,
        # which code computed F_hat: entry point, distribution, version, own parameters
        'compensator_plugin': check_method(opts.compensator).describe(
            parameters['friction_compensator']),
    })


def source_node(opts: RunOptions) -> str:
    """The node that stands for the rig in this run: 'simulator' or 'driver'."""
    return 'driver' if opts.driver == 'hw' else 'simulator'


def write_params_file(path: Path, overrides: Mapping[str, Mapping[str, Any]]) -> None:
    """Write ``overrides`` as a ROS 2 parameter file."""
    doc = {node: {'ros__parameters': _nest(values)} for node, values in overrides.items()}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))


@dataclass
class NodeReport:
    """The last diagnostics a node published."""

    name: str
    level: int = -1
    message: str = ''
    values: dict[str, str] = field(default_factory=dict)


#: Fast DDS's choice of builtin transports (Fast DDS >= 2.13), and the run's default
DEFAULT_TRANSPORTS = 'UDPv4'


def node_environment(base: Mapping[str, str]) -> dict[str, str]:
    """``base`` with the transports the stack's node processes use: UDP unless ``base``
    chooses. A process killed while its Fast DDS shared-memory listener holds its port's
    mutex (a plain process-shared mutex) leaves every writer to that port blocked in publish
    (docs/safety.md)."""
    env = dict(base)
    env.setdefault(TRANSPORTS_ENV, DEFAULT_TRANSPORTS)
    return env

#: the largest status the monitor reads: more values, or longer texts, are refused unread
MAX_STATUS_VALUES = 512
MAX_STATUS_TEXT = 4096


#: s between the run loop's looks at the processes and the reports (a death is seen
#: within this time)
SUPERVISE_PERIOD_S = 0.05


class SpinSlices:
    """Spins an executor for about ``period`` s per call, running every callback due
    meanwhile in that one call.

    A spin_once() call per callback costs the launcher its CPU when it watches the loop:
    4 topics at 1 kHz (a lockstep graph: several times that) meant thousands of rounds a
    second of the run loop's checks (a waitpid per process, the reports) beside the
    callbacks: with py-spy, 25 % of the launcher's samples in a --driver hw run were in the
    waitpid calls alone. A steady timer on ``node`` completes the call's future (the events
    executor's bounded call returns only once it runs out of events: beside a lockstep
    graph it never does).
    """

    def __init__(self, node: Node, executor: Any, period: float = SUPERVISE_PERIOD_S
                 ) -> None:
        self._executor = executor
        self._period = period
        self._future: Future = Future()
        self._timer = node.create_timer(period, self._complete,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _complete(self) -> None:
        if not self._future.done():
            self._future.set_result(None)

    def spin(self) -> None:
        """Run callbacks until the next tick of the timer (at most two periods)."""
        self._future = Future()
        self._executor.spin_until_future_complete(self._future, timeout_sec=2 * self._period)


class Monitor(Node):
    """The bringup's own node: graph checks, /diagnostics, and the loop signals.

    /diagnostics is open to anyone on the domain: a status counts only if it names one of
    ``nodes`` (under the run's namespace), carries a MAC under the run's ``token`` and a
    sequence number above the last one of that node (no replay); every other status is
    counted in ``rejected`` by reason, and never read further.
    """

    def __init__(self, namespace: str, context: rclpy.context.Context,
                 watch_loop: bool = True, token: bytes = b'',
                 nodes: Sequence[str] = (*NODE_MODULES, 'recorder'),
                 watched_topics: Sequence[str] = WATCHED_TOPICS) -> None:
        unknown = set(watched_topics) - set(WATCHED_TOPICS)
        if unknown:
            raise BringupError(f'cannot watch {", ".join(sorted(unknown))}: one of '
                               f'{", ".join(WATCHED_TOPICS)}')
        super().__init__('furuta_run', namespace=namespace or None, context=context)
        self.reports: dict[str, NodeReport] = {}
        self.rejected: dict[str, int] = {}
        self._token = token
        prefix = self.get_namespace().rstrip('/')
        self._nodes = {f'{prefix}/{n}': n for n in nodes}
        #: the run's /clock: remapped into the namespace (GraphRun.ros_args)
        self.clock_topic = f'{prefix}/clock'
        self._last_seq: dict[str, int] = {}
        self.samples: dict[str, list[tuple[int, list[float]]]] = {
            t: [] for t in WATCHED_TOPICS if t in watched_topics}
        self.supervisor_states: list[tuple[int, str]] = []
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)
        self._batch: BatchReader | None = None
        if watch_loop:
            self.watch_loop()
        self.start_client = self.create_client(Trigger, 'simulator/start')

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            refusal = self._refusal(status)
            if refusal is not None:
                self.rejected[refusal] = self.rejected.get(refusal, 0) + 1
                throttled_logger(self).warn(f'/diagnostics: refused a status ({refusal})',
                                            throttle_duration_sec=5.0)

    def _refusal(self, status: DiagnosticStatus) -> str | None:
        """Why ``status`` is refused, or None after storing it in ``reports``."""
        name = self._nodes.get(status.name)
        if name is None:
            return 'not a node of this run'
        if (len(status.values) > MAX_STATUS_VALUES or len(status.message) > MAX_STATUS_TEXT
                or any(len(kv.key) > MAX_STATUS_TEXT or len(kv.value) > MAX_STATUS_TEXT
                       for kv in status.values)):
            return 'too large'
        if len(status.level) != 1 or status.level[0] > DiagnosticStatus.STALE[0]:
            return 'bad level'
        pairs = [(kv.key, kv.value) for kv in status.values]
        values = dict(pairs)
        given = values.pop(STATUS_MAC_KEY, '')
        expected = status_mac(self._token, status.name, status.level[0], status.message,
                              pairs)
        if not self._token or not hmac.compare_digest(given, expected):
            return 'bad or missing MAC'
        seq = count_value(values.pop(STATUS_SEQ_KEY, None))
        if seq is None or seq <= self._last_seq.get(name, 0):
            return 'replayed or bad sequence number'
        self._last_seq[name] = seq
        self.reports[name] = NodeReport(name, status.level[0], status.message, values)
        return None

    def sequence_numbers(self) -> dict[str, int]:
        """The sequence number of each node's newest accepted status."""
        return dict(self._last_seq)

    def all_reported_since(self, seen: Mapping[str, int]) -> bool:
        """Whether every node in ``seen`` has a newer status than its number there."""
        return all(self._last_seq.get(name, 0) > seq for name, seq in seen.items())

    def watch_loop(self) -> None:
        """Subscribe to the loop signals (once)."""
        if self._batch is not None:
            return
        # raw, decoded without a Python JointState, and read in batches (no executor
        # callback per message): the monitor keeps up with a fast lockstep graph on a
        # loaded machine, and costs a realtime one little. As the recorder's, the readers'
        # depth (RECORDING_QOS) must hold a batch period's samples
        self._batch = BatchReader(self, RECORDING_BATCH_S)
        for topic in self.samples:
            self._batch.subscribe(JointState, topic, RECORDING_QOS, self._recorder(topic))

    def drain_loop(self) -> None:
        """Take the loop signals the monitor's readers still hold (at the end of a run)."""
        if self._batch is not None:
            self._batch.drain()

    def destroy_node(self) -> None:
        """Destroy the loop readers too (the node does not hold them)."""
        if self._batch is not None:
            self._batch.destroy()
        super().destroy_node()  # type: ignore[no-untyped-call]

    def _recorder(self, topic: str) -> Any:
        store = self.samples[topic]

        def on_msg(data: bytes, _received_ns: int) -> None:
            msg = decode_sample(self, topic, data)
            if msg is None:
                return
            stamp_ns = msg.stamp_ns
            store.append((stamp_ns, [*msg.position, *msg.velocity, *msg.effort]))
            if topic == 'linear_control':
                self.supervisor_states.append((stamp_ns, msg.frame_id))
        return on_msg

    def unmatched(self, lockstep: bool, recording: bool, hardware: bool = False,
                  tapped: bool = False) -> list[str]:
        """Loop topics that do not yet have their publishers and subscribers (``tapped``:
        the recorder takes them from the loop nodes' taps, not by subscribing)."""
        missing = []
        for topic, (pubs, subs) in LOOP_ENDPOINTS.items():
            if hardware and topic == 'ground_truth':
                continue
            subs += 1 if recording and not tapped else 0
            name = self.resolve_topic_name(topic)
            have_p, have_s = self.count_publishers(name), self.count_subscribers(name)
            own = self._own_readers(name)
            if have_p < pubs or have_s - own < subs:
                missing.append(f'{name} ({have_p}/{pubs} publishers, '
                               f'{have_s - own}/{subs} subscribers)')
        missing += self._unmatched_writers(hardware)
        if recording:
            missing += self._unmatched_recorder(hardware, tapped)
        clock = self.clock_topic
        if lockstep and self.count_subscribers(clock) < len(SIM_TIME_NODES):
            missing.append(f'{clock} ({self.count_subscribers(clock)}/'
                           f'{len(SIM_TIME_NODES)} subscribers)')
        return missing

    def _own_readers(self, name: str) -> int:
        """The monitor's own subscriptions on the resolved topic ``name`` (0 or 1)."""
        watched = self._batch is not None and any(self.resolve_topic_name(t) == name
                                         for t in self.samples)
        return 1 if watched else 0

    def _unmatched_writers(self, hardware: bool) -> list[str]:
        """Loop writers that have not matched every reader the graph shows yet.

        The graph's counts say a subscription exists, not that each publisher has matched
        it; the nodes report ``<topic>.matched`` per publisher in their diagnostics.
        """
        missing = []
        writers = ('driver' if hardware else 'simulator', *SIM_TIME_NODES)
        loop = {self.resolve_topic_name(t) for t in LOOP_TOPICS}
        for node in writers:
            report = self.reports.get(node)
            if report is None:
                missing.append(f'{node} (no diagnostics yet)')
                continue
            for key, value in report.values.items():
                topic = key.removesuffix('.matched')
                if topic != key and topic in loop:
                    # the graph's readers but the monitor's own and the viewer's: they only
                    # observe. Counting the monitor made a hardware run wait for a writer to
                    # match a monitor that, flooded by the already streaming loop on a loaded
                    # machine, held an old report of it: 'has matched 1/2 subscriptions'.
                    readers = self._loop_readers(topic)
                    have = count_value(value)
                    if have is None or have < readers:
                        missing.append(f'{topic} ({node} has matched {value}/{readers} '
                                       'subscriptions)')
        return missing

    def _unmatched_recorder(self, hardware: bool = False, tapped: bool = False) -> list[str]:
        """Loop topics whose recorder subscription has not matched every publisher yet.

        Matching is one-sided: a writer may have matched the recorder's reader while that
        reader has not matched the writer. Fast DDS drops what reaches a reader from a
        writer it does not know, and a volatile reader that matches later starts after it:
        a reliable bag then lacked sample 0 of one topic (issue 14).

        ``tapped``: the recorder counts the connected taps of each topic, to equal the
        loop's own publishers (LOOP_ENDPOINTS: another process that publishes on a loop
        topic has no tap, and must not hold up the start).
        """
        report = self.reports.get('recorder')
        if report is None:
            return ['recorder (no diagnostics yet)']
        missing = []
        for topic in LOOP_TOPICS:
            if tapped and hardware and topic == 'ground_truth':
                continue
            name = self.resolve_topic_name(topic)
            writers = LOOP_ENDPOINTS[topic][0] if tapped else self.count_publishers(name)
            have = count_value(report.values.get(name + MATCHED_PUBLISHERS))
            if have is None or have < writers:
                missing.append(f'{name} (recorder has matched {have}/{writers} publishers)')
        return missing

    def _loop_readers(self, topic: str) -> int:
        """Subscriptions of ``topic`` a writer must have matched: all but the viewer's and
        the monitor's own.

        Both only watch; the run does not wait for the viewer (it may still be importing).
        """
        own = self.get_name()
        return sum(1 for info in self.get_subscriptions_info_by_topic(topic)
                   if info.node_name not in (VIEWER, own))


def count_value(text: str | None) -> int | None:
    """A diagnostics value that should be a count (a non-negative integer), else None."""
    if text is None or not 0 < len(text) <= 20 or not text.isdigit() or not text.isascii():
        return None
    return int(text)


def number_value(text: str | None, default: float = math.nan) -> float:
    """A diagnostics value as a finite float, else ``default``."""
    try:
        value = float(text) if text is not None and len(text) <= 64 else default
    except ValueError:
        return default
    return value if math.isfinite(value) else default


def _file_size_limit(limit: int) -> Callable[[], None]:
    """preexec_fn: cap the files a process may write (a full disk, for fault tests)."""
    def apply() -> None:
        import resource
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # EFBIG from write(), not death
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


def process_cpu_seconds(pid: int) -> float:
    """User + system CPU time (s) of a process and its reaped children; NaN once it is gone."""
    try:
        times = psutil.Process(pid).cpu_times()
    except psutil.Error:
        return math.nan
    return float(times.user + times.system + times.children_user + times.children_system)


def process_rss_mb(pid: int) -> float:
    """Resident memory (MiB) of a process; NaN once it is gone."""
    try:
        return float(psutil.Process(pid).memory_info().rss) / 2**20
    except psutil.Error:
        return math.nan


@dataclass
class RunResult:
    """What a run produced: the reports, the loop signals, and what went wrong."""

    reports: dict[str, NodeReport]
    samples: dict[str, list[tuple[int, list[float]]]]
    supervisor_states: list[tuple[int, str]]
    dead: list[str]
    problems: list[str]
    wall_time: float
    log_dir: Path
    cpu_percent: dict[str, float] = field(default_factory=dict)   # of one core, while running
    rss_mb: dict[str, float] = field(default_factory=dict)        # at the end of the run
    rejected_statuses: dict[str, int] = field(default_factory=dict)  # /diagnostics, by reason
    bag_repaired: int | None = None     # messages recovered into a bag left unreadable
    interrupted: int = 0     # the stop signal (SIGINT, SIGTERM, SIGHUP) that ended it, or 0

    @property
    def ok(self) -> bool:
        """No node died, nothing faulted, the run finished."""
        return not self.dead and not self.problems


class GraphRun:
    """One run of the graph; use as a context manager so every process is stopped."""

    def __init__(self, opts: RunOptions) -> None:
        self._tmp = tempfile.TemporaryDirectory(prefix='furuta-run-')
        # the tap's socket in the run's private directory (0700): only this user's
        # processes can hand the recorder frames
        tap = str(Path(self._tmp.name) / 'tap.sock') if records_by_tap(opts) else ''
        self.opts = opts = replace(opts, namespace=run_namespace(opts.namespace), tap_path=tap)
        # without --log-dir, a directory of their own: kept when a node failed (__exit__)
        self.log_dir = (Path(opts.log_dir) if opts.log_dir
                        else Path(tempfile.mkdtemp(prefix='furuta-run-logs-')))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self._logs: list[Any] = []
        # the nodes' diagnostics are authenticated with it (Monitor); it reaches them in
        # their environment, which other users cannot read (/proc/PID/environ is 0400)
        self.token = secrets.token_hex(32)
        self._tie: LauncherTie | None = None
        #: the Fast DDS participant segments (/dev/shm) the node processes own: a process
        #: that is killed leaves its own behind, and stop() removes them
        self.segments: set[str] = set()
        self.removed_segments: list[str] = []
        #: a node process failed (died, exited non-zero, the run failed): its logs are kept
        self.failed = False
        #: where the node logs are once the run is over (--log-dir, or the temporary
        #: directory kept because a node failed); None: removed with the run
        self.kept_log_dir: Path | None = None
        self._interrupted = False

    def __enter__(self) -> GraphRun:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        codes = self.stop()
        if self._tie is not None:
            self._tie.close()
            self._tie = None
        interrupted = self._interrupted or (
            exc_type is not None and issubclass(exc_type, KeyboardInterrupt))
        if exc_type is not None and not interrupted:
            self.failed = True      # BringupError: a node died, discovery failed, ...
        if not interrupted and any(code not in (None, 0) for code in codes.values()):
            self.failed = True      # a node that did not stop cleanly on SIGINT
        self._tmp.cleanup()
        if self.opts.log_dir or self.failed:
            self.kept_log_dir = self.log_dir    # what went wrong is read there
        else:
            shutil.rmtree(self.log_dir, ignore_errors=True)

    def node_names(self) -> list[str]:
        """The nodes this run starts (whatever process hosts them)."""
        return [source_node(self.opts), *SIM_TIME_NODES, *(['recorder'] if self.opts.bag else [])]

    def ros_args(self) -> list[str]:
        """The ROS arguments every process of this run gets."""
        check_params_files(self.opts.params)
        overrides = Path(self._tmp.name) / 'run_overrides.yaml'
        write_params_file(overrides, run_overrides(self.opts))
        # the nodes declare the defaults themselves: parameter files only override them
        files = [*map(str, self.opts.params), str(overrides)]
        ns = self.opts.namespace
        if ns:
            tmp = Path(self._tmp.name)
            files = [str(namespaced_params_file(f, tmp / f'ns{i}_{Path(f).name}', ns))
                     for i, f in enumerate(files)]
        args = ['--ros-args']
        for f in files:
            args += ['--params-file', f]
        if ns:
            # /clock too: two lockstep runs on one domain would each follow both clocks
            args += ['-r', f'__ns:={ns}', '-r', f'/clock:={ns}/clock']
        return args

    def start_processes(self) -> None:
        """Start the node processes (stdout/stderr to log files in log_dir).

        Call from the main thread: the children are tied to the thread that forks them.
        """
        ros_args = self.ros_args()
        extra: dict[str, list[str]] = {}
        # Composed, the recorder is in the loop's process. Realtime, on a thread of its own
        # (reader_thread): the loop never waits for its batches, and it takes the loop
        # topics by intraprocess delivery, where in a process of its own each loop publish
        # sent it a UDP datagram on the loop's path (the composed process then took ~180 us
        # more per sample; docs/performance.md). Lockstep, on the loop's executor: the loop
        # then waits for it, and a reliable bag is complete however far ahead a separate
        # recorder would fall (930 of 5000 samples lost at load 17 with 2000 in history).
        # By tap (realtime), in a process of its own in both deployments: the loop's
        # processes only hand it bytes, once per 10 ms each (furuta_ros.tap).
        tapped = bool(self.opts.tap_path)
        if self.opts.deploy == 'composed':
            targets = {'composed': 'furuta_bringup.composed'}
            extra['composed'] = ['--driver', self.opts.driver]
            if self.opts.driver == 'hw':
                # the driver's serial reader thread would share the GIL with the loop's
                # executor thread: in its own process, the 1 kHz hardware loop zeroed
                # 53-219 commands in 30 s where it zeroed 1698-9876 (docs/performance.md)
                targets = {'driver': NODE_MODULES['driver'], **targets}
                extra['composed'] = ['--driver', 'none']
            if self.opts.bag and not tapped:
                extra['composed'].append('--record')
        else:
            unused = 'simulator' if self.opts.driver == 'hw' else 'driver'
            targets = {n: m for n, m in NODE_MODULES.items() if n != unused}
        if self.opts.bag and (tapped or self.opts.deploy != 'composed'):
            targets['recorder'] = 'furuta_bringup.recorder_node'
        if self.opts.foxglove:   # its own process in both deployments: never in the loop's
            targets[VIEWER] = 'furuta_bringup.viewer_node'
        if self.opts.bag and Path(self.opts.bag).exists() and not self.opts.overwrite:
            raise BringupError(f'bag {self.opts.bag} exists already; choose another --bag or '
                               'pass --overwrite')
        tie = self._tie = self._tie or LauncherTie()
        env = node_environment({**tie.child_env(), RUN_TOKEN_ENV: self.token})
        for name, module in targets.items():
            module = self.opts.modules.get(name, module)
            log = open(self.log_dir / f'{name}.log', 'wb')  # noqa: SIM115 - closed in stop()
            self._logs.append(log)
            # through the entry module: quiet on a stop signal while it still imports
            cmd = [sys.executable, '-m', 'furuta_ros.entry', module,
                   '--executor', self.opts.executor,
                   *extra.get(name, []), *ros_args]
            limit = self.opts.file_size_limits.get(name)
            # own session: a Ctrl-C in the terminal reaches only the launcher, which stops
            # the nodes in order; the tie stops them if the launcher cannot
            self.procs[name] = subprocess.Popen(
                cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=env,
                pass_fds=(tie.read_fd,),
                preexec_fn=tie.preexec(None if limit is None else _file_size_limit(limit)))

    def dead(self) -> list[str]:
        """Processes that have exited (while they should be running)."""
        return [n for n, p in self.procs.items() if p.poll() is not None]

    def note_segments(self) -> None:
        """Remember the Fast DDS participant segments the live node processes own now."""
        for p in self.procs.values():
            if p.poll() is None:
                self.segments.update(dds_segments(p.pid))

    def stop(self, grace: float = 5.0) -> dict[str, int | None]:
        """SIGINT every process, SIGKILL what is left after ``grace`` s; return codes.

        Then the participant segments of processes that died without Fast DDS's cleanup
        (killed, crashed) are removed from /dev/shm: only those no live process holds.
        """
        self.note_segments()
        # the recorder last: what the loop's nodes still send (their taps flush as they
        # stop) reaches the bag
        recorder = self.procs.get('recorder')
        waves = [[p for n, p in self.procs.items() if n != 'recorder'],
                 [recorder] if recorder is not None else []]
        for wave in waves:
            for p in wave:
                if p.poll() is None:
                    p.send_signal(signal.SIGINT)
            deadline = time.monotonic() + grace
            for p in wave:
                try:
                    p.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait()
        for log in self._logs:
            log.close()
        self._logs.clear()
        self.removed_segments += remove_dds_segments(sorted(self.segments))
        self.segments.clear()
        return {n: p.returncode for n, p in self.procs.items()}

    def log_tail(self, name: str, lines: int = 15) -> str:
        """The last lines a process wrote."""
        path = self.log_dir / f'{name}.log'
        if not path.exists():
            return ''
        return '\n'.join(path.read_text(errors='replace').splitlines()[-lines:])

    def run(self) -> RunResult:
        """Start, wait for discovery, run for the duration, stop; never leaves a process."""
        opts = self.opts
        started = time.monotonic()
        # the monitor's participant talks as the nodes do (UDP only unless the environment
        # chooses): a node must not send to a shared-memory port of the launcher either
        use_stack_profiles(wants_udp_only(node_environment(os.environ)))
        self.start_processes()
        context = rclpy.Context()
        rclpy.init(context=context, args=['furuta_run'])
        monitor: Monitor | None = None
        try:
            # the rig streams from the moment the driver connects: the monitor watches the
            # loop only once it runs, or a loaded machine leaves its executor so far behind
            # the 4 kHz of loop samples that the diagnostics it judges discovery by are
            # seconds old (measured: 12 s at load 11, and discovery failed)
            monitor = Monitor(opts.namespace, context,
                              opts.watch_loop and opts.driver != 'hw',
                              self.token.encode(), self.node_names(), opts.watched_topics)
            executor = make_executor(self.opts.executor, context)
            executor.add_node(monitor)
            try:
                return self._supervise(monitor, executor, started)
            finally:
                executor.shutdown()
        finally:
            if monitor is not None:
                monitor.destroy_node()
            rclpy.try_shutdown(context=context)

    def _supervise(self, monitor: Monitor, executor: Any, started: float) -> RunResult:
        opts = self.opts
        lockstep = opts.mode == 'lockstep'
        problems: list[str] = []
        deadline = time.monotonic() + 30.0
        matched_at: float | None = None
        hardware = opts.driver == 'hw'
        source = source_node(opts)
        noted = 0.0
        while True:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() - noted > 0.5:
                # a process killed while the graph discovers leaves its segments too
                self.note_segments()
                noted = time.monotonic()
            if self.dead():
                raise BringupError(self._death_text('before the loop started'))
            recorder = monitor.reports.get('recorder')
            if recorder is not None and recorder.message == 'failed':
                # e.g. QoS that can never match: the writers would never match it either
                raise BringupError('recorder: ' + recorder.values.get('failure', '?'))
            missing = monitor.unmatched(lockstep, bool(opts.bag), hardware, bool(opts.tap_path))
            if not missing and (hardware or monitor.start_client.service_is_ready()):
                matched_at = matched_at or time.monotonic()
                if time.monotonic() - matched_at > MATCH_HOLD_S:
                    break
            else:
                matched_at = None
            if time.monotonic() > deadline:
                raise BringupError('discovery did not complete in 30 s: ' + '; '.join(
                    missing or ['simulator/start service not available']))
        self.note_segments()
        if hardware and opts.watch_loop:
            monitor.watch_loop()
        if not hardware:
            future = monitor.start_client.call_async(Trigger.Request())
            executor.spin_until_future_complete(future, timeout_sec=5.0)
            if not future.done() or not future.result().success:
                raise BringupError('the simulator did not start')
        timeout = opts.timeout if opts.timeout is not None else max(60.0, 30.0 * opts.duration)
        if hardware:   # the rig streams on its own: the duration is wall time
            timeout = opts.duration
        run_deadline = time.monotonic() + timeout
        cpu_start = {n: process_cpu_seconds(p.pid) for n, p in self.procs.items()}
        wall_start = time.monotonic()
        finished = False
        interrupted = 0
        at_finish: NodeReport | None = None
        last_report: NodeReport | None = None
        slices = SpinSlices(monitor, executor)
        try:
            while time.monotonic() < run_deadline:
                slices.spin()
                if self.dead():
                    break
                sim = monitor.reports.get(source)
                if sim is not None and sim.message == 'finished':
                    finished = True
                    at_finish = monitor.reports.get('controller')
                    break
                if sim is not None and opts.progress is not None and sim is not last_report:
                    last_report = sim
                    opts.progress(number_value(sim.values.get('sim_time'), 0.0))
        except KeyboardInterrupt as exc:
            interrupted = exc.signum if isinstance(exc, Interrupted) else signal.SIGINT
            problems.append(f'interrupted ({signal_name(interrupted)})')
        dead = self.dead()
        wall = max(time.monotonic() - wall_start, 1e-9)
        cpu = {n: 100.0 * (process_cpu_seconds(p.pid) - cpu_start[n]) / wall
               for n, p in self.procs.items() if n not in dead}
        rss = {n: process_rss_mb(p.pid) for n, p in self.procs.items() if n not in dead}
        # a last round of diagnostics so the summary shows final counts, and how the
        # surviving nodes reacted to a death: a status from every node that has reported,
        # published after this moment (the period is 1 s)
        reported = monitor.sequence_numbers()
        final_wait = time.monotonic() + FINAL_REPORT_WAIT_S
        while time.monotonic() < final_wait and not monitor.all_reported_since(reported):
            slices.spin()
        codes = self.stop()
        monitor.drain_loop()
        bag_repaired = self._repair_bag(problems)
        if not finished and not dead and not problems and not hardware:
            problems.append(f'the run did not finish within {timeout:g} s')
        driver = monitor.reports.get('driver')
        if hardware and driver is not None and driver.message in ('disconnected', 'fault'):
            problems.append(f'driver ended {driver.message}: '
                            + driver.values.get('output_inhibited', ''))
        controller = monitor.reports.get('controller')
        if controller is not None and controller.message == 'fault':
            reason = controller.values.get('fault_reason', '?')
            # in realtime the controller goes stale once the simulator has finished: that
            # is the end of the run, not a fault of it
            after_the_end = (finished and 'stale' in reason and at_finish is not None
                             and at_finish.message != 'fault')
            if not after_the_end:
                problems.append('controller fault: ' + reason)
        recorder = monitor.reports.get('recorder')
        if recorder is not None and recorder.message == 'failed':
            problems.append('recorder: ' + recorder.values.get('failure', '?'))
        for name in dead:
            problems.append(self._death_text('during the run', name, codes.get(name)))
        self._interrupted = bool(interrupted)
        interruption = f'interrupted ({signal_name(interrupted)})' if interrupted else None
        if dead or any(p != interruption for p in problems):
            self.failed = True
        return RunResult(reports=monitor.reports, samples=monitor.samples,
                         supervisor_states=monitor.supervisor_states, dead=dead,
                         problems=problems, wall_time=time.monotonic() - started,
                         log_dir=self.log_dir, cpu_percent=cpu, rss_mb=rss,
                         rejected_statuses=dict(monitor.rejected), bag_repaired=bag_repaired,
                         interrupted=interrupted)

    def _repair_bag(self, problems: list[str]) -> int | None:
        """Make the run's bag readable if the recorder could not close it (killed, or its
        disk full); the messages recovered, None if it needed nothing or cannot be (why
        goes into ``problems``)."""
        from furuta_bringup.recorder_node import repair_if_unclosed

        bag = self.opts.bag
        if not bag:
            return None
        try:
            return repair_if_unclosed(bag)
        except (FurutaError, OSError) as exc:
            problems.append(f'the bag {bag} was not closed and cannot be repaired: {exc}')
            return None

    def _death_text(self, when: str, name: str | None = None, code: int | None = None) -> str:
        names = [name] if name else self.dead()
        parts = []
        for n in names:
            rc = code if code is not None else self.procs[n].returncode
            parts.append(f'node process {n!r} exited {when} (code {rc}):\n'
                         + self.log_tail(n))
        return '\n'.join(parts)
