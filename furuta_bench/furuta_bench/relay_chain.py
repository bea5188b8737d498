"""The bare relay chain: the loop's topology with nodes that do no work (a floor for bench).

The same publishers, subscriptions, message type, QoS, executor and deployment as the
graph, and nothing else: a 1 kHz ``source`` (the simulator's place) publishes JointState
on ``joint_states`` and ``ground_truth``; ``filter`` relays joint_states to ``state``;
``controller`` relays state to ``linear_control``; ``compensator`` takes state and
linear_control and publishes ``command`` and ``friction_estimate``; the source takes
``command`` for sample k as its command; a ``sink`` subscribes to all six topics in the
recorder's place. Each relay decodes its input (raw CDR, as the loop nodes do) and
publishes one message filled in place, with the stamp of the sample it came from.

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
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState

from furuta_core.contract import JOINTS
from furuta_core.realtime import apply_realtime, preset
from furuta_core.timing import Histogram
from furuta_ros.cdr import JointSample
from furuta_ros.joint_state import joint_state_subscription
from furuta_ros.main import run_nodes
from furuta_ros.qos import CONTROL_QOS

PERIOD_NS = 1_000_000
#: part -> (inputs, outputs): the loop's topology
PARTS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    'filter': (('joint_states',), ('state',)),
    'controller': (('state',), ('linear_control',)),
    'compensator': (('state', 'linear_control'), ('command', 'friction_estimate')),
}
SINK_TOPICS = ('joint_states', 'ground_truth', 'state', 'linear_control', 'friction_estimate',
               'command')
#: what the source waits for before it samples: topic -> (publishers, subscribers)
EXPECTED = {'joint_states': (1, 2), 'ground_truth': (1, 1), 'state': (1, 3),
            'linear_control': (1, 2), 'command': (1, 2), 'friction_estimate': (1, 1)}
SETTLE_S = 1.0          # after the graph counts match: let every writer match its readers
STARTED = 'chain: sampling started'


def _message() -> JointState:
    return JointState(name=list(JOINTS), position=[0.0, 0.0], velocity=[0.0, 0.0],
                      effort=[0.0, 0.0])


class RelayNode(Node):
    """Copies the newest sample of its last input to each of its outputs (no other work)."""

    def __init__(self, part: str) -> None:
        super().__init__(f'chain_{part}')
        inputs, outputs = PARTS[part]
        self._pubs = [self.create_publisher(JointState, t, CONTROL_QOS) for t in outputs]
        self._msg = _message()
        for topic in inputs[:-1]:       # held inputs (the compensator's state)
            joint_state_subscription(self, topic, self._hold, CONTROL_QOS)
        joint_state_subscription(self, inputs[-1], self._relay, CONTROL_QOS)
        self.held: JointSample | None = None

    def _hold(self, sample: JointSample) -> None:
        self.held = sample

    def _relay(self, sample: JointSample) -> None:
        msg = self._msg
        msg.header.stamp.sec, msg.header.stamp.nanosec = sample.sec, sample.nanosec
        msg.header.frame_id = sample.frame_id
        for pub in self._pubs:
            pub.publish(msg)


class SinkNode(Node):
    """Subscribes to every chain topic raw, as the recorder does, and counts."""

    def __init__(self) -> None:
        super().__init__('chain_sink')
        self.received = 0
        for topic in SINK_TOPICS:
            self.create_subscription(JointState, topic, self._count, CONTROL_QOS, raw=True)

    def _count(self, _data: bytes) -> None:
        self.received += 1


class SourceNode(Node):
    """The 1 kHz source: publishes sample k stamped t_k, times the command for t_k."""

    def __init__(self, duration_s: float, report: Callable[[str], None] = print) -> None:
        super().__init__('chain_source')
        self._report = report
        self._samples_due = round(duration_s * 1e9 / PERIOD_NS)
        self._joint_pub = self.create_publisher(JointState, 'joint_states', CONTROL_QOS)
        self._truth_pub = self.create_publisher(JointState, 'ground_truth', CONTROL_QOS)
        joint_state_subscription(self, 'command', self._on_command, CONTROL_QOS)
        self._msg = _message()
        self.latency = Histogram()
        self.samples = self.misses = self.overruns = 0
        self._start_ns = self._sample_ns = 0
        self._answered = True
        self._matched_at: float | None = None
        self.state = 'waiting'
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(PERIOD_NS * 1e-9, self._on_tick, clock=steady)

    def _matched(self) -> bool:
        for topic, (pubs, subs) in EXPECTED.items():
            name = self.resolve_topic_name(topic)
            if self.count_publishers(name) < pubs or self.count_subscribers(name) < subs:
                return False
        return True

    def _on_tick(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        if self.state == 'waiting':
            if not self._matched():
                self._matched_at = None
            elif self._matched_at is None:
                self._matched_at = time.monotonic()
            elif time.monotonic() - self._matched_at > SETTLE_S:
                self.state = 'running'
                self._start_ns = self._sample_ns = now_ns
                self._report(STARTED)
                self._publish(now_ns)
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
        msg = self._msg
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        self._joint_pub.publish(msg)
        self._truth_pub.publish(msg)
        self._sample_ns = stamp_ns
        self._answered = False
        self.samples += 1

    def _on_command(self, sample: JointSample) -> None:
        if self.state != 'running' or self._answered or sample.stamp_ns != self._sample_ns:
            return
        self._answered = True
        late_ns = self.get_clock().now().nanoseconds - sample.stamp_ns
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


#: part -> the graph node whose place it takes (for the realtime preset)
STANDS_FOR = {'source': 'simulator', 'all': 'simulator', 'filter': 'theta_filter',
              'controller': 'controller', 'compensator': 'friction_compensator',
              'sink': 'recorder'}


def make_nodes(options: argparse.Namespace) -> list[Node]:
    """The nodes of ``--part`` (``all``: the whole chain in one process, sink first)."""
    def report(line: str) -> None:
        print(line, flush=True)

    if options.realtime:
        deploy = 'composed' if options.part == 'all' else 'processes'
        outcome = apply_realtime(preset(STANDS_FOR[options.part], deploy))
        for warning in outcome.warnings:
            print(f'realtime: {warning}', file=sys.stderr, flush=True)

    parts = ['sink', *PARTS, 'source'] if options.part == 'all' else [options.part]
    nodes: list[Node] = []
    for part in parts:
        if part == 'source':
            nodes.append(SourceNode(options.duration, report))
        elif part == 'sink':
            nodes.append(SinkNode())
        else:
            nodes.append(RelayNode(part))
    return nodes


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--part', choices=('all', 'source', 'sink', *PARTS), default='all',
                        help='which part of the chain this process runs (default: all)')
    parser.add_argument('--duration', type=float, default=10.0, metavar='S',
                        help='s of 1 kHz sampling (default: %(default)s)')
    parser.add_argument('--realtime', action='store_true',
                        help="the graph's --realtime scheduling preset for this part")


def main(args: Sequence[str] | None = None) -> int:
    """Run one part of the bare relay chain (or all of it)."""
    return run_nodes(make_nodes, args, 'the bare relay chain (floor of furuta bench)',
                     _add_arguments)


# --- the runner (furuta bench) ------------------------------------------------------------

def run_chain(deploy: str, executor: str, duration: float, realtime: bool = False,
              timeout: float = 60.0) -> dict[str, Any]:
    """Run the chain composed or one process per part; its figures, CPU us per sample too.

    ``realtime``: each part with the preset of the node it stands for. CPU is every chain
    process's user + system time between the source's start and its report.
    """
    from furuta_bringup.graph import DEFAULT_TRANSPORTS, TRANSPORTS_ENV, process_cpu_seconds

    parts = ['all'] if deploy == 'composed' else ['sink', *PARTS, 'source']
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
    env = {**os.environ}
    env.setdefault(TRANSPORTS_ENV, DEFAULT_TRANSPORTS)
    try:
        for part in parts:
            cmd = [sys.executable, '-m', 'furuta_bench.relay_chain', '--part', part,
                   '--duration', f'{duration:g}', '--executor', executor]
            if realtime:
                cmd.append('--realtime')
            procs[part] = subprocess.Popen(cmd, stdout=subprocess.PIPE,
                                           stderr=subprocess.DEVNULL, text=True, env=env)
        source = procs['all' if deploy == 'composed' else 'source']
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
    figures: dict[str, Any] = json.loads(next(x for x in lines if x.startswith('{')))
    figures['cpu_us_per_sample'] = cpu / max(1, figures['samples']) * 1e6
    figures['cpu_percent'] = 100.0 * cpu / max(wall, 1e-9)
    figures['processes'] = len(procs)
    return figures


if __name__ == '__main__':
    raise SystemExit(main())
