"""The bare relay chain: the loop's topology with nodes that do no work (a floor for bench).

The same publishers, subscriptions, message type, QoS, executor and deployment as the
graph, and nothing else: a 1 kHz ``source`` (the simulator's place) publishes JointState
on ``joint_states`` and ``ground_truth``; ``filter`` relays joint_states to ``state``;
``controller`` relays state to ``linear_control``; ``compensator`` takes state and
linear_control and publishes ``command`` and ``friction_estimate``; the source takes
``command`` for sample k as its command; a ``sink`` reads all six topics in the
recorder's place (raw, in batches, with the recorder's QoS). Each relay decodes its input
(raw CDR, as the loop nodes do) and publishes the CDR bytes of one message (as the loop
nodes do: JointStateWriter) with the stamp of the sample it came from.

The parts are grouped into processes as the graph's nodes are (:func:`chain_processes`):
composed, the relays share the source's process (the driver's: a process of its own) and
the sink is in the relays' process on a thread of its own, as the recorder subscribing in
realtime is; one process per node, the sink has one of its own; without a recorder there
is no sink. With ``--tap`` (a recorder taking the loop nodes' taps, furuta_ros.tap) the
source and relays tap what they publish and the sink reads the taps in a process of its
own, as that recorder does.

The source measures what the simulator measures: latency (stamp t_k -> the command for
t_k received), misses (that command arrived after t_k + h, or not before sample k + 1
was due) and overruns (whole periods the timer slept through). What the graph costs above
these figures is the graph's own work. ``furuta bench`` runs the chain beside every
configuration (:func:`run_chain`); ``python -m furuta_bench.relay_chain --help`` runs
one part by hand.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState

from furuta_core.contract import JOINTS
from furuta_core.realtime import RealtimeSettings, apply_realtime, preset
from furuta_core.timing import Histogram
from furuta_ros.batch_reader import RECORDING_BATCH_S, BatchReader
from furuta_ros.cdr import JointSample
from furuta_ros.clock import now_ns_reader
from furuta_ros.joint_state import JointStateWriter, joint_state_subscription
from furuta_ros.main import run_nodes
from furuta_ros.qos import CONTROL_QOS, RECORDING_QOS
from furuta_ros.realtime import apply_realtime_settings
from furuta_ros.tap import LoopTap, TapReceiver, node_tap

PERIOD_NS = 1_000_000
#: part -> (inputs, outputs): the loop's topology
PARTS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    'filter': (('joint_states',), ('state',)),
    'controller': (('state',), ('linear_control',)),
    'compensator': (('state', 'linear_control'), ('command', 'friction_estimate')),
}
SINK_TOPICS = ('joint_states', 'ground_truth', 'state', 'linear_control', 'friction_estimate',
               'command')
#: what the source waits for before it samples: topic -> (publishers, subscribers), the
#: sink's subscription included
EXPECTED = {'joint_states': (1, 2), 'ground_truth': (1, 1), 'state': (1, 3),
            'linear_control': (1, 2), 'command': (1, 2), 'friction_estimate': (1, 1)}
#: the parts in the order a process builds them: subscribers before their publishers
BUILD_ORDER = ('sink', *PARTS, 'source')
SETTLE_S = 1.0          # after the graph counts match: let every writer match its readers
STARTED = 'chain: sampling started'


ZEROS = (0.0, 0.0)


def _writer(node: Node, topic: str, tap: LoopTap | None = None) -> JointStateWriter:
    """A publisher of JointState bytes, as the loop nodes publish theirs (through their
    tap, as a recording loop node's with record_tap)."""
    pub = node.create_publisher(JointState, topic, CONTROL_QOS)
    return JointStateWriter(pub if tap is None else tap.publisher(pub, topic), JOINTS,
                            2, 2, 2)


class RelayNode(Node):
    """Copies the newest sample of its last input to each of its outputs (no other work)."""

    def __init__(self, part: str, tap_path: str = '') -> None:
        super().__init__(f'chain_{part}')
        inputs, outputs = PARTS[part]
        tap = node_tap(self, tap_path) if tap_path else None
        self._outs = [_writer(self, topic, tap) for topic in outputs]
        for topic in inputs[:-1]:       # held inputs (the compensator's state)
            joint_state_subscription(self, topic, self._hold, CONTROL_QOS)
        joint_state_subscription(self, inputs[-1], self._relay, CONTROL_QOS)
        self.held: JointSample | None = None

    def _hold(self, sample: JointSample) -> None:
        self.held = sample

    def _relay(self, sample: JointSample) -> None:
        for out in self._outs:
            out.publish(sample.sec, sample.nanosec, sample.frame_id, ZEROS, ZEROS, ZEROS)


class SinkNode(Node):
    """Reads every chain topic raw and in batches, as the recorder does, and counts.

    ``own_thread``: on a thread of its own, with ``realtime`` settings for that thread
    only (the recorder's reader_thread).
    """

    def __init__(self, own_thread: bool = False,
                 realtime: RealtimeSettings | None = None) -> None:
        super().__init__('chain_sink')
        self.received = 0

        def set_up() -> None:
            if realtime is not None:
                apply_realtime_settings(self, realtime, [threading.get_native_id()])
        self._batch = BatchReader(self, RECORDING_BATCH_S, own_thread=own_thread,
                                  thread_setup=set_up)
        for topic in SINK_TOPICS:
            self._batch.subscribe(JointState, topic, RECORDING_QOS, self._count)

    def _count(self, _data: bytes, _received_ns: int) -> None:
        self.received += 1

    def destroy_node(self) -> None:
        """Destroy the batch readers too (the node does not hold them)."""
        self._batch.destroy()
        super().destroy_node()  # type: ignore[no-untyped-call]


class TapSinkNode(Node):
    """Reads the chain's taps in the recorder's place (its tap_path), on a thread of its
    own, as the recorder does, and counts."""

    def __init__(self, path: str) -> None:
        super().__init__('chain_sink')
        self.received = 0
        self._receiver = TapReceiver(path, self._count)
        self._receiver.start_thread('chain-taps')

    def _count(self, _index: int, _ns: int, _data: bytes) -> None:
        self.received += 1

    def destroy_node(self) -> None:
        """Stop reading and close the socket."""
        if self._receiver.stop_thread(1.0):
            self._receiver.close()
        super().destroy_node()  # type: ignore[no-untyped-call]


class SourceNode(Node):
    """The 1 kHz source: publishes sample k stamped t_k, times the command for t_k."""

    def __init__(self, duration_s: float, report: Callable[[str], None] = print,
                 sink: bool = True, tap_path: str = '', exit_when_done: bool = False) -> None:
        """``sink``: wait for the sink's subscriptions; ``tap_path``: hand the sink what it
        publishes through a tap instead (the sink does not subscribe); ``exit_when_done``:
        shut the process's context down once the figures are reported."""
        super().__init__('chain_source')
        self._exit_when_done = exit_when_done
        self._now_ns = now_ns_reader(self)
        self._report = report
        subscribed = sink and not tap_path
        self._expected = {topic: (pubs, subs - (0 if subscribed else 1))
                          for topic, (pubs, subs) in EXPECTED.items()}
        self._samples_due = round(duration_s * 1e9 / PERIOD_NS)
        tap = self._tap = node_tap(self, tap_path) if tap_path else None
        self._joint_out = _writer(self, 'joint_states', tap)
        self._truth_out = _writer(self, 'ground_truth', tap)
        joint_state_subscription(self, 'command', self._on_command, CONTROL_QOS)
        self.latency = Histogram()
        self.samples = self.misses = self.overruns = 0
        self._start_ns = self._sample_ns = 0
        self._answered = True
        self._matched_at: float | None = None
        self.state = 'waiting'
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(PERIOD_NS * 1e-9, self._on_tick, clock=steady)

    def _matched(self) -> bool:
        if self._tap is not None and not self._tap.connected:
            return False        # the sink listens (its process built before the source's)
        for topic, (pubs, subs) in self._expected.items():
            name = self.resolve_topic_name(topic)
            if self.count_publishers(name) < pubs or self.count_subscribers(name) < subs:
                return False
        return True

    def _on_tick(self) -> None:
        now_ns = self._now_ns()
        if self.state == 'waiting':
            if not self._matched():
                self._matched_at = None
            elif self._matched_at is None:
                self._matched_at = time.monotonic()
            elif time.monotonic() - self._matched_at > SETTLE_S:
                # t_0 is the timer's next due time, as the simulator takes it: a grid
                # started at this tick's wake-up would stamp every later tick that woke
                # sooner into the period before, answered a whole period late
                until_ns = (self._timer.time_until_next_call() or 0) % PERIOD_NS
                self._start_ns = self._sample_ns = now_ns + until_ns
                self.state = 'starting'
                self._report(STARTED)
            return
        if self.state == 'starting':
            if now_ns < self._start_ns - PERIOD_NS // 2:
                return                  # the overdue tick of the grid point before t_0
            self.state = 'running'
            self._publish(self._start_ns)
            return
        if self.state != 'running':
            return
        due = (now_ns - self._sample_ns) // PERIOD_NS
        if due <= 0:
            return
        if not self._answered:
            self.misses += 1
        index = (self._sample_ns - self._start_ns) // PERIOD_NS
        if index + due >= self._samples_due:     # the grid points left were slept through
            self.overruns += self._samples_due - 1 - index
            self._finish()
            return
        self.overruns += due - 1
        self._publish(self._sample_ns + due * PERIOD_NS)

    def _publish(self, stamp_ns: int) -> None:
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        self._joint_out.publish(sec, nanosec, '', ZEROS, ZEROS, ZEROS)
        self._truth_out.publish(sec, nanosec, '', ZEROS, ZEROS, ZEROS)
        self._sample_ns = stamp_ns
        self._answered = False
        self.samples += 1

    def _on_command(self, sample: JointSample) -> None:
        if self.state != 'running' or self._answered or sample.stamp_ns != self._sample_ns:
            return
        self._answered = True
        late_ns = self._now_ns() - sample.stamp_ns
        self.latency.add(late_ns * 1e-3)
        if late_ns > PERIOD_NS:
            self.misses += 1

    def _finish(self) -> None:
        self.state = 'finished'
        self._timer.cancel()
        ticks = self.samples + self.overruns
        self._report(json.dumps({
            'samples': ticks, 'published': self.samples, 'misses': self.misses,
            'overruns': self.overruns, 'miss_fraction': self.misses / max(1, ticks),
            **self.latency.summary('latency')}))
        if self._exit_when_done:
            self.context.try_shutdown()


#: part -> the graph node whose place it takes (for the realtime preset)
STANDS_FOR = {'source': 'simulator', 'filter': 'theta_filter', 'controller': 'controller',
              'compensator': 'friction_compensator', 'sink': 'recorder'}


def parse_parts(text: str) -> list[str]:
    """``--part``: ``all`` (source and relays, and the sink) or a comma-separated list of
    parts, in build order; ValueError naming what is allowed."""
    if text == 'all':
        return list(BUILD_ORDER)
    parts = [p.strip() for p in text.split(',')]
    unknown = [p for p in parts if p not in BUILD_ORDER]
    if unknown or not parts:
        raise ValueError(f'unknown chain part(s) {", ".join(unknown) or "(none)"}: '
                         f'all, or a comma-separated list of {", ".join(BUILD_ORDER)}')
    return [p for p in BUILD_ORDER if p in parts]


def make_nodes(options: argparse.Namespace) -> list[Node]:
    """The nodes of ``--part`` (built sink first, source last)."""
    def report(line: str) -> None:
        print(line, flush=True)

    parts: list[str] = options.part
    if options.realtime:
        # the settings of the graph node that leads the process, as GraphRun gives them
        # (composed: the simulator's, or theta_filter's in the loop process beside the
        # driver's)
        lead = min(parts, key=('source', *PARTS, 'sink').index)
        outcome = apply_realtime(preset(STANDS_FOR[lead], options.deploy))
        for warning in outcome.warnings:
            print(f'realtime: {warning}', file=sys.stderr, flush=True)
    nodes: list[Node] = []
    for part in parts:
        tap = options.tap or ''
        if part == 'source':
            nodes.append(SourceNode(options.duration, report, sink=not options.no_sink,
                                    tap_path=tap, exit_when_done=not options.linger))
        elif part == 'sink' and tap:
            nodes.append(TapSinkNode(tap))
        elif part == 'sink':
            # beside loop parts: on a thread of its own, as the recorder's reader_thread
            beside = len(parts) > 1
            nodes.append(SinkNode(own_thread=beside,
                                  realtime=preset('recorder', options.deploy)
                                  if beside and options.realtime else None))
        else:
            nodes.append(RelayNode(part, tap))
    return nodes


def _parts_argument(text: str) -> list[str]:
    try:
        return parse_parts(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--part', type=_parts_argument, default=list(BUILD_ORDER),
                        help='which parts of the chain this process runs: all, or a comma-'
                        f'separated list of {", ".join(BUILD_ORDER)} (default: all)')
    parser.add_argument('--duration', type=float, default=10.0, metavar='S',
                        help='s of 1 kHz sampling (default: %(default)s)')
    parser.add_argument('--realtime', action='store_true',
                        help="the graph's --realtime scheduling preset for this part")
    parser.add_argument('--deploy', choices=('composed', 'processes'), default='composed',
                        help='the deployment whose --realtime preset applies (default: '
                        '%(default)s)')
    parser.add_argument('--tap', metavar='SOCKET',
                        help="the sink reads the source's and relays' taps at this Unix "
                        "socket (furuta_ros.tap), as a recorder with tap_path, instead of "
                        'subscribing')
    parser.add_argument('--no-sink', action='store_true',
                        help='the source does not wait for a sink (the graph records nothing)')
    parser.add_argument('--linger', action='store_true',
                        help="the source's process stays up after its report until stopped "
                        "(furuta bench reads the processes' CPU after the report); without "
                        'it, that process exits')


def main(args: Sequence[str] | None = None) -> int:
    """Run one part of the bare relay chain (or all of it)."""
    return run_nodes(make_nodes, args, 'the bare relay chain (floor of furuta bench)',
                     _add_arguments)


# --- the runner (furuta bench) ------------------------------------------------------------

def chain_processes(deploy: str, record: bool = True, driver: str = 'sim',
                    tapped: bool = False) -> list[list[str]]:
    """The chain's parts grouped into processes as ``furuta run`` groups the graph's nodes
    in realtime: one process per part and the sink, standing for the recorder, in one of
    its own; or composed the loop in one (with ``driver='hw'`` the source in a second),
    the sink in it on a thread of its own, or (``tapped``) in one of its own. No sink
    without ``record``."""
    if deploy == 'processes':
        groups = [[part] for part in ('source', *PARTS)]
    elif driver == 'hw':
        groups = [['source'], list(PARTS)]
    else:
        groups = [['source', *PARTS]]
    if not record:
        return groups
    if deploy == 'processes' or tapped:
        return [['sink'], *groups]
    # composed, subscribing: on a thread of the relays' process (built first in it)
    return [*groups[:-1], ['sink', *groups[-1]]]


def run_chain(deploy: str, executor: str, duration: float, realtime: bool = False,
              timeout: float = 60.0, record: bool = True, driver: str = 'sim',
              tapped: bool = False) -> dict[str, Any]:
    """Run the chain grouped as the graph is (:func:`chain_processes`); its figures, CPU
    us per sample too.

    ``realtime``: each process with the preset of the graph node that leads it. CPU
    is every chain process's user + system time between the source's start and its report.
    """
    from furuta_bringup.graph import node_environment, process_cpu_seconds

    groups = chain_processes(deploy, record, driver, tapped)
    tap_dir = tempfile.TemporaryDirectory(prefix='furuta-chain-')
    tap = str(Path(tap_dir.name) / 'tap.sock') if tapped and record else ''
    procs: dict[str, subprocess.Popen[str]] = {}
    lines: list[str] = []
    started = threading.Event()
    done = threading.Event()

    def read(stream: Any) -> None:
        for line in stream:
            lines.append(line.strip())
            if line.startswith(STARTED):
                started.set()
            elif line.startswith('{'):
                done.set()

    # the transport the graph's node processes use (GraphRun), or the floor is another's
    env = node_environment(os.environ)
    try:
        for group in groups:
            part = ','.join(group)
            cmd = [sys.executable, '-m', 'furuta_bench.relay_chain', '--part', part,
                   '--duration', f'{duration:g}', '--executor', executor, '--deploy', deploy,
                   '--linger']
            if realtime:
                cmd.append('--realtime')
            if not record:
                cmd.append('--no-sink')
            if tap:
                cmd += ['--tap', tap]
            procs[part] = subprocess.Popen(cmd, stdout=subprocess.PIPE,
                                           stderr=subprocess.DEVNULL, text=True, env=env)
        source = next(p for part, p in procs.items() if 'source' in part.split(','))
        threading.Thread(target=read, args=(source.stdout,), daemon=True).start()
        if not started.wait(timeout):
            return {'problem': 'the chain did not start'}
        cpu0 = sum(process_cpu_seconds(p.pid) for p in procs.values())
        wall0 = time.monotonic()
        if not done.wait(duration + timeout):
            return {'problem': 'the chain did not finish'}
        cpu = sum(process_cpu_seconds(p.pid) for p in procs.values()) - cpu0
        wall = time.monotonic() - wall0
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.terminate()
        for p in procs.values():
            try:
                p.wait(10.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        tap_dir.cleanup()
    figures: dict[str, Any] = json.loads(next(x for x in lines if x.startswith('{')))
    figures['cpu_us_per_sample'] = cpu / max(1, figures['samples']) * 1e6
    figures['cpu_percent'] = 100.0 * cpu / max(wall, 1e-9)
    figures['processes'] = len(procs)
    return figures


if __name__ == '__main__':
    raise SystemExit(main())
