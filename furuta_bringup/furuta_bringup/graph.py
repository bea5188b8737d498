"""Launch-free bringup: start the node graph, wait for discovery, run, stop, summarise.

``GraphRun`` starts the nodes (one process each, or all composed in one), writes one
parameter file with the run's overrides, waits until every loop topic has matched,
starts the simulator, watches ``/diagnostics`` and the loop topics, and stops every
process it started (SIGINT, then SIGKILL after a grace period), also on error.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from furuta_control.node_support import JointSample, joint_state_subscription, make_executor
from furuta_core.params import paper_yaml_path

#: node name -> python module of its executable
NODE_MODULES = {
    'simulator': 'furuta_sim.simulator_node',
    'driver': 'furuta_hw.driver_node',
    'theta_filter': 'furuta_control.theta_filter_node',
    'controller': 'furuta_control.controller_node',
    'friction_compensator': 'furuta_friction.compensator_node',
}
SIM_TIME_NODES = ('theta_filter', 'controller', 'friction_compensator')

#: topic -> (publishers, subscribers) the loop needs before it may start
LOOP_TOPICS = {
    'joint_states': (1, 1),
    'state': (1, 2),
    'linear_control': (1, 1),
    'command': (1, 1),
    'friction_estimate': (1, 0),
    'ground_truth': (1, 0),
}


#: The monitor listens best effort (as the loop publishes) with a deep queue for bursts.
MONITOR_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                         history=HistoryPolicy.KEEP_LAST, depth=1000)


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
    watch_loop: bool = True     # the monitor also collects the loop signals (CPU!)
    file_size_limits: Mapping[str, int] = field(default_factory=dict)  # process -> bytes
    progress: Callable[[float], None] | None = None   # called with the sim time (s), ~1 Hz
    driver: str = 'sim'         # 'sim' (simulator node) or 'hw' (driver node on ``port``)
    port: str = ''


def parse_sets(items: Sequence[str]) -> dict[str, dict[str, Any]]:
    """['controller.arm_hold=0.1', ...] -> {'controller': {'arm_hold': 0.1}} (YAML-typed)."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, text = item.partition('=')
        node, dot, name = key.partition('.')
        if not sep or not dot or not name:
            raise BringupError(f'--set {item!r}: expected node.param=value, e.g. '
                               'controller.arm_hold=0.1')
        if node not in NODE_MODULES:
            raise BringupError(f'--set {item!r}: unknown node {node!r}; nodes are '
                               f'{", ".join(NODE_MODULES)}')
        out.setdefault(node, {})[name] = yaml.safe_load(text)
    return out


def _nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    tree: dict[str, Any] = {}
    for name, value in flat.items():
        *parents, leaf = name.split('.')
        branch = tree
        for p in parents:
            branch = branch.setdefault(p, {})
        branch[leaf] = value
    return tree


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
                             'overwrite': opts.overwrite, 'run_info': run_info(opts)}
    if opts.reliable_recording is not None:
        # on every node at once: a reliable recorder does not match a best-effort writer
        for node in (*NODE_MODULES, 'recorder'):
            nodes.setdefault(node, {})['reliable_recording'] = opts.reliable_recording
    for node, values in opts.sets.items():
        nodes.setdefault(node, {}).update(values)
    return nodes


def resolved_parameters(opts: RunOptions) -> dict[str, dict[str, Any]]:
    """Every node's parameter values for this run (paper.yaml, --params files, --set)."""
    from furuta_core.params import NODE_SPECS, read_params_file, resolve

    merged: dict[str, dict[str, Any]] = {}
    for path in opts.params:
        for node, values in read_params_file(path).items():
            targets = NODE_MODULES if node == '/**' else (node,)
            for target in targets:
                merged.setdefault(target, {}).update(values)
    base = {'simulator': {'mode': opts.mode, 'duration': float(opts.duration)},
            'driver': {'port': opts.port},
            'friction_compensator': {'method': opts.compensator}}
    out = {}
    for node in (*SIM_TIME_NODES, source_node(opts)):
        names = {s.name for s in NODE_SPECS[node]}
        values = {**merged.get(node, {}), **base.get(node, {}), **opts.sets.get(node, {})}
        if opts.reliable_recording is not None:
            values['reliable_recording'] = opts.reliable_recording
        out[node] = resolve(node, {k: v for k, v in values.items() if k in names})
    return out


def run_info(opts: RunOptions) -> str:
    """The JSON description of a run that the recorder stores in its bag."""
    import datetime
    import json

    from furuta_core import __version__

    return json.dumps({
        'compensator': opts.compensator, 'mode': opts.mode, 'deploy': opts.deploy,
        'executor': opts.executor, 'duration': opts.duration, 'driver': opts.driver,
        'project_version': __version__,
        'start_time': datetime.datetime.now(datetime.UTC).isoformat(),
        'parameters': resolved_parameters(opts),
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


class Monitor(Node):
    """The bringup's own node: graph checks, /diagnostics, and the loop signals."""

    def __init__(self, namespace: str, context: rclpy.context.Context,
                 watch_loop: bool = True) -> None:
        super().__init__('furuta_run', namespace=namespace or None, context=context)
        self.reports: dict[str, NodeReport] = {}
        self.samples: dict[str, list[tuple[int, list[float]]]] = {
            'state': [], 'linear_control': [], 'friction_estimate': [], 'command': []}
        self.supervisor_states: list[tuple[int, str]] = []
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)
        self._watching = False
        if watch_loop:
            self.watch_loop()
        self.start_client = self.create_client(Trigger, 'simulator/start')

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            name = status.name.rsplit('/', 1)[-1]
            self.reports[name] = NodeReport(name, status.level[0] if status.level else -1,
                                            status.message,
                                            {kv.key: kv.value for kv in status.values})

    def watch_loop(self) -> None:
        """Subscribe to the loop signals (once)."""
        if self._watching:
            return
        for topic in self.samples:
            # raw + decoded (no Python JointState per message): the monitor keeps up with
            # a fast lockstep graph on a loaded machine
            joint_state_subscription(self, topic, self._recorder(topic), MONITOR_QOS)
        self._watching = True

    def _recorder(self, topic: str) -> Any:
        store = self.samples[topic]

        def on_msg(msg: JointSample) -> None:
            stamp_ns = msg.stamp_ns
            store.append((stamp_ns, [*msg.position, *msg.velocity, *msg.effort]))
            if topic == 'linear_control':
                self.supervisor_states.append((stamp_ns, msg.frame_id))
        return on_msg

    def unmatched(self, lockstep: bool, recording: bool, hardware: bool = False) -> list[str]:
        """Loop topics that do not yet have their publishers and subscribers."""
        missing = []
        for topic, (pubs, subs) in LOOP_TOPICS.items():
            if hardware and topic == 'ground_truth':
                continue
            subs += 1 if recording else 0
            name = self.resolve_topic_name(topic)
            have_p, have_s = self.count_publishers(name), self.count_subscribers(name)
            own = self._own_readers(name)
            if have_p < pubs or have_s - own < subs:
                missing.append(f'{name} ({have_p}/{pubs} publishers, '
                               f'{have_s - own}/{subs} subscribers)')
        missing += self._unmatched_writers(hardware)
        if lockstep and self.count_subscribers('/clock') < len(SIM_TIME_NODES):
            missing.append(f'/clock ({self.count_subscribers("/clock")}/'
                           f'{len(SIM_TIME_NODES)} subscribers)')
        return missing

    def _own_readers(self, name: str) -> int:
        """The monitor's own subscriptions on the resolved topic ``name`` (0 or 1)."""
        watched = self._watching and any(self.resolve_topic_name(t) == name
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
                    # the graph's readers, not the monitor's own: it only observes (and may
                    # miss samples). Counting it made a hardware run wait for a writer to
                    # match a monitor that, flooded by the already streaming loop on a loaded
                    # machine, held an old report of it: 'has matched 1/2 subscriptions'.
                    readers = self.count_subscribers(topic) - self._own_readers(topic)
                    if int(value) < readers:
                        missing.append(f'{topic} ({node} has matched {value}/{readers} '
                                       'subscriptions)')
        return missing


def _file_size_limit(limit: int) -> Callable[[], None]:
    """preexec_fn: cap the files a process may write (a full disk, for fault tests)."""
    def apply() -> None:
        import resource
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # EFBIG from write(), not death
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


def process_cpu_seconds(pid: int) -> float:
    """User + system CPU time (s) of a process and its reaped children, from /proc."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return math.nan
    ticks = os.sysconf('SC_CLK_TCK')
    return sum(int(f) for f in fields[11:15]) / ticks


def process_rss_mb(pid: int) -> float:
    """Resident memory (MiB) of a process, from /proc."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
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

    @property
    def ok(self) -> bool:
        """No node died, nothing faulted, the run finished."""
        return not self.dead and not self.problems


class GraphRun:
    """One run of the graph; use as a context manager so every process is stopped."""

    def __init__(self, opts: RunOptions) -> None:
        self.opts = opts
        self._tmp = tempfile.TemporaryDirectory(prefix='furuta-run-')
        self.log_dir = Path(opts.log_dir) if opts.log_dir else Path(self._tmp.name)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self._logs: list[Any] = []

    def __enter__(self) -> GraphRun:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self._tmp.cleanup()

    def ros_args(self) -> list[str]:
        """The ROS arguments every process of this run gets."""
        overrides = Path(self._tmp.name) / 'run_overrides.yaml'
        write_params_file(overrides, run_overrides(self.opts))
        args = ['--ros-args', '--params-file', str(paper_yaml_path())]
        for f in self.opts.params:
            if not Path(f).is_file():
                raise BringupError(f'parameter file {f} does not exist')
            args += ['--params-file', str(f)]
        args += ['--params-file', str(overrides)]
        if self.opts.namespace:
            args += ['-r', f'__ns:={self.opts.namespace}']
        return args

    def start_processes(self) -> None:
        """Start the node processes (stdout/stderr to log files in log_dir)."""
        ros_args = self.ros_args()
        extra: dict[str, list[str]] = {}
        if self.opts.deploy == 'composed':
            targets = {'composed': 'furuta_bringup.composed'}
            extra['composed'] = ['--driver', self.opts.driver]
            if self.opts.bag:
                extra['composed'].append('--record')
        else:
            unused = 'simulator' if self.opts.driver == 'hw' else 'driver'
            targets = {n: m for n, m in NODE_MODULES.items() if n != unused}
            if self.opts.bag:
                targets['recorder'] = 'furuta_bringup.recorder_node'
        if self.opts.bag and Path(self.opts.bag).exists() and not self.opts.overwrite:
            raise BringupError(f'bag {self.opts.bag} exists already; choose another --bag or '
                               'pass --overwrite')
        for name, module in targets.items():
            log = open(self.log_dir / f'{name}.log', 'wb')  # noqa: SIM115 - closed in stop()
            self._logs.append(log)
            cmd = [sys.executable, '-m', module, '--executor', self.opts.executor,
                   *extra.get(name, []), *ros_args]
            limit = self.opts.file_size_limits.get(name)
            self.procs[name] = subprocess.Popen(
                cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                preexec_fn=None if limit is None else _file_size_limit(limit))

    def dead(self) -> list[str]:
        """Processes that have exited (while they should be running)."""
        return [n for n, p in self.procs.items() if p.poll() is not None]

    def stop(self, grace: float = 5.0) -> dict[str, int | None]:
        """SIGINT every process, SIGKILL what is left after ``grace`` s; return codes."""
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + grace
        for p in self.procs.values():
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        for log in self._logs:
            log.close()
        self._logs.clear()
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
                              opts.watch_loop and opts.driver != 'hw')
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
        while True:
            executor.spin_once(timeout_sec=0.05)
            if self.dead():
                raise BringupError(self._death_text('before the loop started'))
            recorder = monitor.reports.get('recorder')
            if recorder is not None and recorder.message == 'failed':
                # e.g. QoS that can never match: the writers would never match it either
                raise BringupError('recorder: ' + recorder.values.get('failure', '?'))
            missing = monitor.unmatched(lockstep, bool(opts.bag), hardware)
            if not missing and (hardware or monitor.start_client.service_is_ready()):
                matched_at = matched_at or time.monotonic()
                if time.monotonic() - matched_at > 1.0:
                    break
            else:
                matched_at = None
            if time.monotonic() > deadline:
                raise BringupError('discovery did not complete in 30 s: ' + '; '.join(
                    missing or ['simulator/start service not available']))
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
        at_finish: NodeReport | None = None
        last_report: NodeReport | None = None
        try:
            while time.monotonic() < run_deadline:
                executor.spin_once(timeout_sec=0.05)
                if self.dead():
                    break
                sim = monitor.reports.get(source)
                if sim is not None and sim.message == 'finished':
                    finished = True
                    at_finish = monitor.reports.get('controller')
                    break
                if sim is not None and opts.progress is not None and sim is not last_report:
                    last_report = sim
                    opts.progress(float(sim.values.get('sim_time', 0.0)))
        except KeyboardInterrupt:
            problems.append('interrupted (Ctrl-C)')
        dead = self.dead()
        wall = max(time.monotonic() - wall_start, 1e-9)
        cpu = {n: 100.0 * (process_cpu_seconds(p.pid) - cpu_start[n]) / wall
               for n, p in self.procs.items() if n not in dead}
        rss = {n: process_rss_mb(p.pid) for n, p in self.procs.items() if n not in dead}
        # a last round of diagnostics so the summary shows final counts, and how the
        # surviving nodes reacted to a death
        final_wait = time.monotonic() + 1.5
        while time.monotonic() < final_wait:
            executor.spin_once(timeout_sec=0.05)
        codes = self.stop()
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
        return RunResult(reports=monitor.reports, samples=monitor.samples,
                         supervisor_states=monitor.supervisor_states, dead=dead,
                         problems=problems, wall_time=time.monotonic() - started,
                         log_dir=self.log_dir, cpu_percent=cpu, rss_mb=rss)

    def _death_text(self, when: str, name: str | None = None, code: int | None = None) -> str:
        names = [name] if name else self.dead()
        parts = []
        for n in names:
            rc = code if code is not None else self.procs[n].returncode
            parts.append(f'node process {n!r} exited {when} (code {rc}):\n'
                         + self.log_tail(n))
        return '\n'.join(parts)
