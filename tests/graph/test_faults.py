"""Fault injection on the whole graph: dead nodes, a falling pendulum, a full disk.

Realtime runs use a lenient ``stale_after`` (0.5 s) except where staleness is the
subject, so that scheduling hiccups of this shared machine do not fault them early.
"""

from __future__ import annotations

import json
import math
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from furuta_bringup.bagio import load_run
from furuta_bringup.graph import GraphRun, RunOptions, RunResult
from furuta_bringup.recorder_node import SUMMARY_KEY as RECORDER_SUMMARY

pytestmark = pytest.mark.graph

LENIENT = {'controller': {'stale_after': 0.5}}
COMMAND_TIMEOUT_NS = 5_000_000      # simulator.command_timeout in paper.yaml
PERIOD_NS = 1_000_000


def read(bag: Path, topic: str) -> list[tuple[int, Any]]:
    """(header stamp ns, message) of a topic, in bag order."""
    out = []
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            out.append((msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, msg))
    return out


def run_and_kill(tmp_path: Path, victim: str | None, mode: str = 'realtime',
                 duration: float = 30.0, sets: dict | None = None,
                 after_bytes: int = 3 * 2**20 // 2, after_log: str | None = None,
                 **extra: Any) -> tuple[RunResult, Path]:
    """Run with a bag; SIGKILL ``victim`` once the bag holds ``after_bytes`` (mid-run) and,
    if given, a node log holds ``after_log``."""
    bag = tmp_path / 'bag'
    opts = RunOptions(compensator='coulomb', mode=mode, duration=duration, bag=str(bag),
                      sets={**LENIENT, **(sets or {})}, timeout=90.0, **extra)
    run = GraphRun(opts)
    if victim is not None:
        def killer() -> None:
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline:
                # (the bag's first MiB chunk reaches the file ~1.2 s into the run)
                size = sum(f.stat().st_size for f in bag.glob('*.mcap')) if bag.exists() else 0
                logged = after_log is None or any(
                    after_log in log.read_text(errors='replace')
                    for log in Path(run.log_dir).glob('*.log'))
                if size >= after_bytes and logged and victim in run.procs:
                    run.procs[victim].send_signal(signal.SIGKILL)
                    return
                time.sleep(0.02)
        threading.Thread(target=killer, daemon=True).start()
    with run:
        return run.run(), bag


def recorder_summary(bag: Path) -> dict[str, dict[str, int]]:
    """The recorder's own tally (messages, sample gaps per topic) from metadata.yaml."""
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())
    return json.loads(meta['rosbag2_bagfile_information']['custom_data'][RECORDER_SUMMARY])


def no_nan_reached_the_actuator(bag: Path) -> None:
    for topic in ('/command', '/linear_control', '/friction_estimate'):
        for _stamp, msg in read(bag, topic):
            assert all(math.isfinite(v) for v in msg.effort), f'NaN on {topic}'
    applied = [msg.effort[1] for _s, msg in read(bag, '/ground_truth')]
    assert all(math.isfinite(u) and abs(u) <= 10.0 for u in applied)


@pytest.mark.parametrize('victim', ['controller', 'theta_filter', 'friction_compensator'])
def test_a_dead_node_brings_the_command_to_zero(tmp_path: Path, victim: str) -> None:
    # reliable, subscribed: the bag holds the commands the simulator got, the last one above
    # all (by tap it lacks up to 10 ms of the victim's last messages, its unsent buffer)
    result, bag = run_and_kill(tmp_path, victim, reliable_recording=True, record_via='dds')
    assert victim in result.dead
    assert any(victim in p for p in result.problems), result.problems
    commands = read(bag, '/command')
    last_command = max(s for s, _ in commands)
    sim = result.reports['simulator'].values
    # a command the simulator got and the bag did not (the victim's writer died before
    # its repair reached the recorder) may be newer than the bag's last: each one moves
    # the bound by a period. The bag also holds the commands the simulator refused as
    # older than command_timeout (late on a loaded machine), which it never held: R4, at
    # load 4.5, held a command one period newer than the bag's last with the counts equal
    held = int(sim['commands']) + int(sim['stale_commands'])
    unrecorded = max(0, held - len({s for s, _ in commands}))
    print(f'{victim}: {unrecorded} commands the simulator got are not in the bag '
          f"({sim['stale_commands']} of its commands came too late to hold)")
    truth = read(bag, '/ground_truth')
    # the simulator went on sampling after the death (a writer blocked on the dead
    # reader's shared-memory port published 2 more: docs/safety.md)... How many it
    # publishes before the run stops (1.5 s after the death) is the machine's: 127 at
    # load 10, where its timer slept through most periods.
    after = [(s, m.effort[1]) for s, m in truth if s > last_command]
    print(f'{victim}: {len(after)} samples recorded after the last command')
    # ...and its watchdog zeroed the held command within command_timeout (+1 sample)
    bound = last_command + COMMAND_TIMEOUT_NS + (1 + unrecorded) * PERIOD_NS
    late = [(s, u) for s, u in after if s > bound]
    assert len(late) >= 20, 'the simulator did not run on after the death'
    assert all(u == 0.0 for _s, u in late), late[:5]
    assert int(sim['watchdog_zeroed']) > 0
    # the bag holds the run up to the death, and the recording lost nothing silently: every
    # sample missing from /state between its first and last is one of the recorder's
    # counted gaps (a sample the realtime timer skipped, the filter never got, or the
    # recorder never got); every sample the simulator published in that range and the bag
    # lacks on /state is among them. Exact no-loss recording is tested in lockstep
    # (test_recorder.py) and measured in realtime by furuta bench.
    states = {s for s, _ in read(bag, '/state')}
    ks = sorted((s - min(states)) // PERIOD_NS for s in states)
    gaps = ks[-1] + 1 - len(ks)
    counted = recorder_summary(bag)['/state']['sample_gaps']
    published = [s for s, _ in truth if min(states) <= s <= max(states)]
    missing = [s for s in published if s not in states]
    print(f'\n{victim} killed: /state lost {gaps} of {ks[-1] + 1} samples (the recorder '
          f'counted {counted}), {len(missing)} of them on /ground_truth')
    assert counted == gaps and len(missing) <= gaps
    assert max(states) >= last_command - 5 * PERIOD_NS
    no_nan_reached_the_actuator(bag)


def test_a_dead_simulator_faults_the_controller(tmp_path: Path) -> None:
    # killed as soon as it balances: waiting, a stale state only restarts the calm count (at
    # load 4 a 5 ms limit kept the controller waiting until the kill). Under load a stall
    # longer than the limit faults it before the death, rightly, and fails the test: at load
    # 3.9 one did 2.7 s before a kill that waited for 1.5 MB of bag. So no bag size to wait
    # for. The limit stays 50 ms: with 200 ms, 1 quiet run in 10 ended before the
    # controller's stale check had reported
    result, bag = run_and_kill(tmp_path, 'simulator', sets={'controller': {'stale_after': 0.05}},
                               after_bytes=0, after_log='supervisor: balancing')
    assert 'simulator' in result.dead
    controller = result.reports['controller']
    assert controller.message == 'fault'
    assert 'stale' in controller.values['fault_reason']
    # the fault came with the death: no state before the simulator's last sample faulted
    last_sample = max(stamp for stamp, _m in read(bag, '/ground_truth'))
    faulted = [stamp for stamp, m in read(bag, '/linear_control') if m.header.frame_id == 'fault']
    assert all(stamp >= last_sample - 5 * PERIOD_NS for stamp in faulted), (
        f'the controller faulted {(last_sample - min(faulted)) * 1e-6:.0f} ms before the death')
    diag_states = [st.message for _s, m in read(bag, '/diagnostics') for st in m.status
                   if st.name.endswith('/controller')]
    assert diag_states[-1] == 'fault'
    no_nan_reached_the_actuator(bag)


def test_pendulum_falls_fault_latches_and_rearm_works(tmp_path: Path) -> None:
    """A push far beyond the catch region: fault, output 0, latched; ~/arm re-arms.

    The operator acts on what the loop says (the supervisor state on linear_control), not
    on wall time: it pushes once the controller balances and re-arms once it has faulted.
    """
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    from furuta_ros.main import make_executor
    from furuta_ros.qos import CONTROL_QOS

    bag = tmp_path / 'bag'
    events: dict[str, Any] = {}
    armed_at: list[float] = []

    def end_after_the_rearm(sim_time: float) -> None:
        # the run lasts as long as the operator needs, plus 0.5 s of sample time after
        # the re-arm (then ended as Ctrl-C does), not a duration long enough for any load
        if thread.is_alive():
            return
        armed_at.append(armed_at[0] if armed_at else sim_time)
        if sim_time >= armed_at[0] + 0.5:
            raise KeyboardInterrupt
    # reliable: the bag must hold the latched stretch. Best effort, a recorder starved at
    # load 4.5 lost every 'fault' sample of it (R4), as best effort may
    opts = RunOptions(compensator='lugre', mode='lockstep', duration=120.0, bag=str(bag),
                      timeout=240.0, progress=end_after_the_rearm, reliable_recording=True)

    def operator() -> None:
        ctx = rclpy.Context()
        rclpy.init(context=ctx)
        node = Node('operator', context=ctx)
        executor = make_executor('events', ctx)
        executor.add_node(node)
        seen: set[str] = set()
        node.create_subscription(JointState, 'linear_control',
                                 lambda msg: seen.add(msg.header.frame_id), CONTROL_QOS)

        def spin_until(condition: Any, what: str) -> bool:
            deadline = time.monotonic() + 60.0
            while not condition():
                if time.monotonic() > deadline:
                    events['timeout'] = what
                    return False
                executor.spin_once(timeout_sec=0.01)
            return True
        try:
            push = node.create_publisher(JointState, 'disturbance', 10)
            arm = node.create_client(Trigger, 'controller/arm')
            if not spin_until(lambda: push.get_subscription_count() > 0
                              and 'balancing' in seen, 'the controller to balance'):
                return
            push.publish(JointState(name=['pendulum'], velocity=[6.0]))
            events['pushed'] = True
            if not spin_until(lambda: 'fault' in seen, 'the fault'):
                return
            if not spin_until(arm.service_is_ready, 'controller/arm'):
                return
            future = arm.call_async(Trigger.Request())
            if spin_until(future.done, 'the answer of controller/arm'):
                events['arm'] = future.result()
        finally:
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=ctx)

    thread = threading.Thread(target=operator, daemon=True)
    thread.start()
    with GraphRun(opts) as run:
        result = run.run()
    thread.join(timeout=30)
    assert events.get('pushed') and 'timeout' not in events, events
    assert not result.dead and 'interrupted (SIGINT)' in result.problems, result.problems
    controls = read(bag, '/linear_control')
    frames = [m.header.frame_id for _s, m in controls]
    assert 'fault' in frames
    first_fault = frames.index('fault')
    # latched: no balancing after the fault, and every command 0 from then on
    assert 'balancing' not in frames[first_fault:]
    commands = {s: m for s, m in read(bag, '/command')}
    fault_stamp = controls[first_fault][0]
    assert all(m.effort[0] == 0.0 for s, m in commands.items() if s >= fault_stamp)
    # re-armed: back to waiting (the fallen pendulum is not caught again by itself)
    response = events.get('arm')
    assert response is not None and response.success and response.message == 'waiting'
    assert frames[-1] == 'waiting'
    assert any('theta' in p for p in result.problems) or result.reports['controller'].message \
        == 'waiting'


def test_full_disk_stops_recording_and_the_loop_runs_on(tmp_path: Path) -> None:
    # room for one 1 MiB chunk (~1.2 s of the loop): the second one does not fit
    limit = 3 * 2**20 // 2
    result, bag = run_and_kill(tmp_path, None, mode='lockstep', duration=3.0,
                               file_size_limits={'recorder': limit})
    recorder = result.reports['recorder']
    assert recorder.message == 'failed'
    assert 'recording stopped' in recorder.values['failure']
    assert any('recorder' in p for p in result.problems)
    sim = result.reports['simulator'].values
    assert sim['state'] == 'finished' and int(sim['samples']) == 3000
    assert result.reports['controller'].message == 'balancing'
    assert 'recorder' not in result.dead
    # the recorder could not close it (no room for the summary): the run repaired it
    assert result.bag_repaired is not None and result.bag_repaired > 0
    assert (bag / 'metadata.yaml').exists()
    states = len(read(bag, '/state'))
    print(f'\nthe repaired bag holds {states} /state samples of 3000')
    assert 500 < states < 3000
    assert load_run(bag).samples > 500        # furuta analyze reads it


@pytest.fixture
def lone_simulator() -> Any:
    """A started lockstep simulator node in a private context, and its rig."""
    import rclpy
    from rclpy.parameter import Parameter

    from furuta_core.params import resolve
    from furuta_core.rig import RigSimulation
    from furuta_sim.simulator_node import SimulatorNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    rig = RigSimulation(resolve('simulator'))
    node = SimulatorNode(context=ctx, make_rig=lambda _v: rig,
                         parameter_overrides=[Parameter('autostart', value=False)])
    try:
        node.start()
        yield node, rig
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def command_for_current_sample(node: Any, u: float, frame: str) -> Any:
    """A command answering the sample the simulator published last."""
    from sensor_msgs.msg import JointState

    msg = JointState(name=['arm'], effort=[u])
    msg.header.stamp.sec, msg.header.stamp.nanosec = node.sample_stamp
    msg.header.frame_id = frame
    return msg


def test_commands_without_supervisor_authority_are_ignored(lone_simulator: Any) -> None:
    """A command that does not say 'balancing' never drives the arm."""
    node, rig = lone_simulator
    for frame in ('waiting', 'fault', '', 'BALANCING', 'balancing '):
        node._on_command(command_for_current_sample(node, 5.0, frame))
        assert rig.applied_u == 0.0, frame
    assert node.disabled_commands == 5
    node._on_command(command_for_current_sample(node, 5.0, 'balancing'))
    assert rig.applied_u == pytest.approx(5.0, abs=0.005)


def test_nan_and_out_of_range_commands_never_reach_the_plant(lone_simulator: Any) -> None:
    node, rig = lone_simulator
    for u in (math.nan, math.inf, -math.inf):
        node._on_command(command_for_current_sample(node, u, 'balancing'))
        assert math.isfinite(rig.applied_u) and rig.applied_u == 0.0
    assert node.rejected == 3
    node._on_command(command_for_current_sample(node, 250.0, 'balancing'))
    assert 9.99 <= rig.applied_u <= 10.0
    assert np.isfinite(rig.truth.as_array()).all()
