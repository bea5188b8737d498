"""Hostile input on the whole lockstep graph: far-future stamps must not take the actuator.

An intruder on the same domain (a private rclpy context in this process) sends, once the
loop is balancing, a ``command`` stamped 2e9 s (frame ``balancing``, 10 V) and a
``joint_states`` stamped 2e9 s. Both must be refused and counted, and the run must go on
exactly as the ROS-free reference: nothing the intruder sent may reach the plant.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
import pytest

from furuta_bringup.graph import GraphRun, RunOptions
from furuta_core.closed_loop import ClosedLoop, resolve_all
from furuta_core.rig import EPOCH_NS
from furuta_ros.qos import RECORDING_QOS

pytestmark = pytest.mark.graph

START = {'simulator': {'initial_state': [0.0, 0.0, 0.02, 0.0], 'lockstep_timeout': 10.0}}
FUTURE_SEC = 2_000_000_000
INJECT_AT_NS = EPOCH_NS + 1_000_000_000      # sim time: well into balancing
SENDS = 3                                     # each hostile message, a few times
MATCH_HOLD_S = 1.0                            # s the intruder's writers have been matched


class Intruder:
    """Publishes the hostile messages once the run is balancing; records /ground_truth."""

    def __init__(self) -> None:
        self.applied: dict[int, float] = {}       # sample stamp -> applied u (V)
        self.injected_at_ns: int | None = None
        self.error = ''
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Intruder:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=30.0)

    def _run(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import JointState

        ctx = rclpy.Context()
        rclpy.init(context=ctx)
        node = Node('intruder', context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        try:
            command = node.create_publisher(JointState, 'command', 10)
            joints = node.create_publisher(JointState, 'joint_states', 10)

            def on_truth(msg: JointState) -> None:
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                self.applied[stamp] = msg.effort[1]
            node.create_subscription(JointState, 'ground_truth', on_truth, RECORDING_QOS)
            matched_since: float | None = None
            while not self._stop.is_set():
                executor.spin_once(timeout_sec=0.01)
                if command.get_subscription_count() > 0 and joints.get_subscription_count() > 0:
                    matched_since = matched_since or time.monotonic()
                else:
                    matched_since = None
                # this writer sees a reader before that reader has matched it, and a reader
                # drops what comes from a writer it does not know yet: under load all three
                # sends were lost at theta_filter. So the match must have held MATCH_HOLD_S.
                if (self.injected_at_ns is None and self.applied
                        and max(self.applied) >= INJECT_AT_NS and matched_since is not None
                        and time.monotonic() - matched_since >= MATCH_HOLD_S):
                    self.injected_at_ns = max(self.applied)
                    for _ in range(SENDS):
                        command.publish(hostile(effort=[10.0], frame='balancing'))
                        joints.publish(hostile(position=[0.0, 0.01], velocity=[0.0, math.nan]))
                        time.sleep(0.05)
        except Exception as exc:  # noqa: BLE001 - reported by the test
            self.error = repr(exc)
        finally:
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=ctx)


def hostile(**fields: Any) -> Any:
    from sensor_msgs.msg import JointState

    frame = fields.pop('frame', '')
    msg = JointState(name=['arm', 'pendulum'], **fields)
    msg.header.stamp.sec = FUTURE_SEC
    msg.header.frame_id = frame
    return msg


def test_future_stamps_are_refused_and_the_run_equals_the_reference() -> None:
    duration = 4.0
    opts = RunOptions(compensator='lugre', mode='lockstep', duration=duration,
                      sets=START, timeout=120.0)
    with Intruder() as intruder, GraphRun(opts) as run:
        result = run.run()
    assert not intruder.error, intruder.error
    assert result.ok, result.problems
    assert intruder.injected_at_ns is not None, 'the run ended before the injection'

    # the applied voltage after the injection is normal control, not pinned at +10 V
    after = [u for stamp, u in intruder.applied.items() if stamp > intruder.injected_at_ns]
    assert len(after) > 100
    assert max(abs(u) for u in after) < 5.0

    reports = {name: result.reports[name].values for name in
               ('simulator', 'theta_filter', 'controller', 'friction_compensator')}
    # refused and counted where they entered; legitimate samples never refused (the filter
    # counted at most what was sent, the nodes behind it nothing at all)
    assert 1 <= int(reports['simulator']['rejected_stamps']) <= SENDS
    assert 1 <= int(reports['theta_filter']['rejected_future_stamps']) <= SENDS
    assert int(reports['controller']['rejected_future_stamps']) == 0
    assert int(reports['friction_compensator']['rejected_future_stamps']) == 0
    assert int(reports['simulator']['misses']) == 0

    # nothing the intruder sent reached the plant: the run equals the ROS-free reference
    reference = ClosedLoop(resolve_all({**START, 'friction_compensator': {'method': 'lugre'}}))
    traj = reference.run(duration)
    graph_x = {(stamp - EPOCH_NS) // 1_000_000: v for stamp, v in result.samples['state']}
    assert not [k for k in graph_x if k >= len(traj.t)], 'a future-stamped state went out'
    ks = np.array(sorted(graph_x))
    assert len(ks) >= 0.1 * len(traj.t)
    got = np.array([[graph_x[k][0], graph_x[k][2], graph_x[k][1], graph_x[k][3]] for k in ks])
    np.testing.assert_allclose(got, traj.x[ks], rtol=0, atol=1e-12)
    truth = {(stamp - EPOCH_NS) // 1_000_000: u for stamp, u in intruder.applied.items()}
    kt = np.array(sorted(k for k in truth if 0 < k <= len(traj.t)))
    # /ground_truth of sample k carries the u applied over sample k - 1 (DAC-quantised)
    np.testing.assert_allclose([truth[k] for k in kt], traj.u[kt - 1], rtol=0, atol=10 / 2048)
