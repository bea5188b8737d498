"""Hostile input at each node: future stamps, implausible values, malformed disturbances,
and callbacks that raise. Refused and counted, never a dead node or a moving actuator."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from furuta_bringup.recorder_node import RecorderNode
from furuta_control.controller_node import ControllerNode
from furuta_control.theta_filter_node import ThetaFilterNode
from furuta_core.params import resolve
from furuta_core.rig import RigSimulation
from furuta_core.sensors import bounds_as_params, reading_bounds
from furuta_friction.compensator_node import FrictionCompensatorNode
from furuta_ros.qos import CONTROL_QOS
from furuta_sim.simulator_node import SimulatorNode

from .conftest import Harness
from .test_nodes import PERIOD_NS, Wire, balancing_controller, joint, now_ns

FUTURE_NS = 2_000_000_000 * 10**9          # the header.stamp.sec = 2000000000


def raising(*_args: Any, **_kwargs: Any) -> Any:
    raise RuntimeError('injected failure')


def call(h: Harness, service: str) -> Any:
    client = h.node.create_client(Trigger, service)
    assert h.spin_until(client.service_is_ready)
    future = client.call_async(Trigger.Request())
    assert h.spin_until(future.done)
    return future.result()


# --- theta filter -------------------------------------------------------------------------

def test_filter_refuses_out_of_range_and_future_samples(harness: Harness) -> None:
    node = harness.add(ThetaFilterNode)
    wire = Wire(harness, 'state', ('joint_states',))
    t0 = now_ns(harness) - 10 * PERIOD_NS
    out = wire.send('joint_states', joint(t0, [0.0, 0.01], [0.0, math.nan]), wait_for=t0)
    assert out is not None
    for k, (phi, phi_dot, theta) in enumerate([(0.0, 0.0, 1.7e308), (0.0, 1e6, 0.0),
                                               (1e9, 0.0, 0.0)], start=1):
        wire.send('joint_states', joint(t0 + k * PERIOD_NS, [phi, theta], [phi_dot, 0.0]))
    wire.send('joint_states', joint(FUTURE_NS, [0.0, 0.01], [0.0, math.nan]))
    assert harness.spin_until(lambda: node.rejected_range == 3 and node.rejected_future == 1)
    assert all(math.isfinite(v) for v in node.filter.state)
    assert node.counter.last_ns == t0          # the future stamp did not become the newest
    assert FUTURE_NS not in wire.received
    # the next legitimate sample goes through as if nothing had happened
    stamp = t0 + 4 * PERIOD_NS
    out = wire.send('joint_states', joint(stamp, [0.0, 0.01], [0.0, math.nan]), wait_for=stamp)
    assert out is not None and all(math.isfinite(v) for v in (*out.position, *out.velocity))
    assert node.counter.last_ns == stamp
    assert node.counter.out_of_order == 0


def test_filter_range_is_its_configured_sensor_range(harness: Harness) -> None:
    # a rig whose bounds furuta run derived from its calibration: readings at the edges pass,
    # readings a hair beyond are refused and counted, in either sign
    bounds = reading_bounds(pot_gain=2.0, pot_offset=0.05, tach_gain=0.5, phi_limit=3.0)
    node = harness.add(ThetaFilterNode, parameter_overrides=[
        Parameter(k, value=v) for k, v in bounds_as_params(bounds).items()])
    assert node.bounds == bounds
    wire = Wire(harness, 'state', ('joint_states',))
    t0 = now_ns(harness) - 20 * PERIOD_NS
    edges = [(bounds.phi_max, bounds.phi_dot_max, bounds.theta_max),
             (-bounds.phi_max, -bounds.phi_dot_max, -bounds.theta_max)]
    beyond = [(0.0, 0.0, bounds.theta_max + 1e-6), (0.0, 0.0, -bounds.theta_max - 1e-6),
              (0.0, bounds.phi_dot_max + 1e-6, 0.0), (0.0, -bounds.phi_dot_max - 1e-6, 0.0),
              (bounds.phi_max + 1e-6, 0.0, 0.0), (-bounds.phi_max - 1e-6, 0.0, 0.0)]
    shrink = 1 - 1e-12                          # inside by a rounding error
    for k, (phi, phi_dot, theta) in enumerate(edges):
        stamp = t0 + k * PERIOD_NS
        out = wire.send('joint_states', joint(stamp, [phi * shrink, theta * shrink],
                                              [phi_dot * shrink, math.nan]), wait_for=stamp)
        assert out is not None, (phi, phi_dot, theta)
    for k, (phi, phi_dot, theta) in enumerate(beyond, start=len(edges)):
        wire.send('joint_states', joint(t0 + k * PERIOD_NS, [phi, theta], [phi_dot, math.nan]))
        harness.spin_until(lambda k=k: node.rejected_range == k - len(edges) + 1, timeout=2.0)
    assert harness.spin_until(lambda: node.rejected_range == len(beyond))
    assert node.counter.received == len(edges)


def test_rearming_works_after_an_overflowing_theta(harness: Harness) -> None:
    """theta = 1.7e308 once: the issue's filter went NaN for good and ~/arm faulted at once."""
    filt = harness.add(ThetaFilterNode)
    ctrl = harness.add(ControllerNode, parameter_overrides=[Parameter('arm_hold', value=0.0),
                                                            Parameter('stale_after', value=1.0)])
    wire = Wire(harness, 'linear_control', ('joint_states',))

    def send(theta: float) -> JointState | None:
        stamp = now_ns(harness)
        return wire.send('joint_states', joint(stamp, [0.0, theta], [0.0, math.nan]),
                         wait_for=stamp)

    send(1.7e308)
    assert harness.spin_until(lambda: filt.rejected_range == 1)
    assert call(harness, 'controller/disarm').success
    assert call(harness, 'controller/arm').message == 'waiting'
    out = None
    for _ in range(20):
        out = send(0.001)
        if out is not None and out.header.frame_id == 'balancing':
            break
    assert out is not None and out.header.frame_id == 'balancing', ctrl.supervisor.fault_reason
    assert math.isfinite(out.effort[0])


def test_filter_survives_a_raising_step(harness: Harness, monkeypatch: Any) -> None:
    node = harness.add(ThetaFilterNode)
    wire = Wire(harness, 'state', ('joint_states',))
    monkeypatch.setattr(node.filter, 'step', raising)
    t0 = now_ns(harness) - 10 * PERIOD_NS
    wire.send('joint_states', joint(t0, [0.0, 0.01], [0.0, math.nan]))
    assert harness.spin_until(lambda: node._guard.errors == 1)
    assert t0 not in wire.received
    monkeypatch.undo()
    stamp = t0 + PERIOD_NS
    out = wire.send('joint_states', joint(stamp, [0.0, 0.01], [0.0, math.nan]), wait_for=stamp)
    assert out is not None and all(math.isfinite(v) for v in out.position)


# --- controller ---------------------------------------------------------------------------

def test_controller_refuses_a_future_state_and_still_goes_stale(harness: Harness) -> None:
    node, wire, clock, t0 = balancing_controller(harness)
    wire.send('state', joint(FUTURE_NS, [0.0, 0.0], [0.0, 0.0]))
    # six periods ahead of the controller's clock: refused too
    wire.send('state', joint(t0 + 8 * PERIOD_NS, [0.0, 0.0], [0.0, 0.0]))
    assert harness.spin_until(lambda: node.rejected_future == 2)
    assert FUTURE_NS not in wire.received and t0 + 8 * PERIOD_NS not in wire.received
    assert node.counter.last_ns == t0 + 2 * PERIOD_NS
    # a future state no longer hides staleness: time moves on, no state -> fault
    clock.set(t0 + 50 * PERIOD_NS)
    assert harness.spin_until(lambda: node.supervisor.state.value == 'fault')
    assert 'stale' in node.supervisor.fault_reason


def test_controller_survives_a_raising_supervisor(harness: Harness, monkeypatch: Any) -> None:
    node = harness.add(ControllerNode, parameter_overrides=[Parameter('stale_after', value=1.0)])
    wire = Wire(harness, 'linear_control', ('state',))
    monkeypatch.setattr(node.supervisor, 'update', raising)
    t0 = now_ns(harness)
    wire.send('state', joint(t0, [0.0, 0.0], [0.0, 0.0]))
    assert harness.spin_until(lambda: node._guard.errors == 1)
    assert t0 not in wire.received
    # a service that raises answers (success false) instead of killing the node
    monkeypatch.setattr(node.supervisor, 'arm', raising)
    response = call(harness, 'controller/arm')
    assert not response.success and 'injected failure' in response.message
    assert node._guard.errors == 2
    monkeypatch.undo()
    stamp = now_ns(harness)
    out = wire.send('state', joint(stamp, [0.0, 0.0], [0.0, 0.0]), wait_for=stamp)
    assert out is not None and out.effort[0] == 0.0      # waiting: 0 V, never NaN


# --- friction compensator -----------------------------------------------------------------

def pair(wire: Wire, stamp: int, u_bar: float = 0.5) -> JointState | None:
    wire.send('state', joint(stamp, [0.0, 0.0], [0.1, 0.0]))
    return wire.send('linear_control', joint(stamp, [], [], [u_bar], 'balancing'),
                     wait_for=stamp)


def test_compensator_refuses_a_future_pair(harness: Harness) -> None:
    node = harness.add(FrictionCompensatorNode)
    wire = Wire(harness, 'command', ('state', 'linear_control'))
    pair(wire, FUTURE_NS)
    assert harness.spin_until(lambda: node.rejected_future == 2)
    assert FUTURE_NS not in wire.received
    assert not node._states and not node._controls     # nothing left pending
    stamp = now_ns(harness)
    out = pair(wire, stamp)
    assert out is not None and out.effort[0] == pytest.approx(0.5)


def test_compensator_survives_a_raising_step(harness: Harness, monkeypatch: Any) -> None:
    node = harness.add(FrictionCompensatorNode,
                       parameter_overrides=[Parameter('method', value='lugre')])
    wire = Wire(harness, 'command', ('state', 'linear_control'))
    monkeypatch.setattr(node.compensator, 'step', raising)
    t0 = now_ns(harness) - 10 * PERIOD_NS
    pair(wire, t0)
    assert harness.spin_until(lambda: node._guard.errors == 1)
    assert t0 not in wire.received                      # no command at all: the watchdog's 0 V
    monkeypatch.undo()
    out = pair(wire, t0 + PERIOD_NS)
    assert out is not None and math.isfinite(out.effort[0])


# --- simulator ------------------------------------------------------------------------------

def simulator(h: Harness, mode: str = 'lockstep') -> tuple[SimulatorNode, RigSimulation]:
    rig = RigSimulation(resolve('simulator', {'mode': mode}))
    node = h.add(SimulatorNode, make_rig=lambda _v: rig,
                 parameter_overrides=[Parameter('autostart', value=False),
                                      Parameter('mode', value=mode)])
    return node, rig


def command(stamp_ns: int, u: float, frame: str = 'balancing') -> JointState:
    return joint(stamp_ns, [], [], [u], frame)


def test_lockstep_simulator_applies_only_commands_for_samples_it_issued(
        harness: Harness) -> None:
    node, rig = simulator(harness)
    node.start()
    node._on_command(command(FUTURE_NS, 10.0))          # the latching command
    assert node.rejected_stamps == 1 and rig.k == 0
    for k in range(10):
        node._on_command(command(node._sample_ns, 1.0))
        assert rig.k == k + 1
        assert rig.applied_u == pytest.approx(1.0, abs=0.005)
    node._on_command(command(node._sample_ns - PERIOD_NS // 2, 10.0))   # never issued
    node._on_command(command(node._sample_ns - 8 * PERIOD_NS, 10.0))    # issued, too old
    assert node.rejected_stamps == 2 and node.stale_commands == 1
    assert node.commands.last_ns == node._sample_ns - PERIOD_NS
    node._on_command(command(node._sample_ns, -2.0))
    assert rig.applied_u == pytest.approx(-2.0, abs=0.005)


def test_realtime_simulator_is_not_latched_by_a_future_command(harness: Harness) -> None:
    node, rig = simulator(harness, 'realtime')
    node.start()
    assert harness.spin_until(lambda: rig.k > 5)
    node._on_command(command(FUTURE_NS, 10.0))
    assert node.rejected_stamps == 1
    samples = rig.k
    assert harness.spin_until(lambda: rig.k > samples + 20)
    assert rig.applied_u == 0.0                           # no valid command: 0 V, not 10 V
    # and the next legitimate command is applied at once: nothing shadows it
    assert harness.spin_until(lambda: not node._answered)
    node._on_command(command(node._sample_ns, 1.5))
    assert node.rejected_stamps == 1
    assert rig.applied_u == pytest.approx(1.5, abs=0.005)


def test_simulator_refuses_huge_disturbances_and_survives_raising_callbacks(
        harness: Harness, monkeypatch: Any) -> None:
    node, rig = simulator(harness)
    push = harness.node.create_publisher(JointState, 'disturbance', 10)
    cmd = harness.node.create_publisher(JointState, 'command', 10)
    assert harness.spin_until(lambda: push.get_subscription_count() > 0
                              and cmd.get_subscription_count() > 0)
    node.start()
    push.publish(JointState(name=['pendulum'], velocity=[1e300]))   # the message
    push.publish(JointState(name=['arm'], effort=[1e300]))
    assert harness.spin_until(lambda: node.rejected_disturbances == 2)
    assert all(math.isfinite(v) for v in rig.truth.as_array())
    # the plant's step raises: counted, the held command drops to 0 V, and the sample is
    # answered again once the plant works (nothing wedged)
    node._on_command(command(node._sample_ns, 3.0))
    assert rig.applied_u == pytest.approx(3.0, abs=0.005)
    monkeypatch.setattr(rig, 'advance', raising)
    stamp = node._sample_ns
    cmd.publish(command(stamp, 3.0))
    assert harness.spin_until(lambda: node._guard.errors == 1)
    assert node._held_u == 0.0 and math.isfinite(rig.applied_u)
    monkeypatch.undo()
    assert harness.spin_until(lambda: node.retransmits >= 1)   # the sample went out again
    k = rig.k
    cmd.publish(command(stamp, 0.5))
    assert harness.spin_until(lambda: rig.k == k + 1)
    assert rig.applied_u == pytest.approx(0.5, abs=0.005)


# --- recorder -------------------------------------------------------------------------------

def test_recorder_survives_a_raising_write(harness: Harness, tmp_path: Path,
                                           monkeypatch: Any) -> None:
    node = harness.add(RecorderNode, parameter_overrides=[
        Parameter('bag_path', value=str(tmp_path / 'bag'))])
    pub = harness.node.create_publisher(JointState, 'state', 10)
    assert harness.spin_until(lambda: pub.get_subscription_count() > 0)
    assert node.writer is not None
    monkeypatch.setattr(node.writer, 'write', raising)
    pub.publish(joint(now_ns(harness), [0.0, 0.0], [0.0, 0.0]))
    assert harness.spin_until(lambda: node._guard.errors == 1)
    monkeypatch.undo()
    written = node.written
    pub.publish(joint(now_ns(harness), [0.0, 0.0], [0.0, 0.0]))
    assert harness.spin_until(lambda: node.written > written)


# --- driver -----------------------------------------------------------------------------------

def test_driver_survives_a_raising_command_callback_and_commands_0(
        harness: Harness, tmp_path: Path, monkeypatch: Any) -> None:
    from furuta_bench.measure import BoardEmulator
    from furuta_hw.driver_node import DriverNode

    emulator = BoardEmulator(tmp_path / 'board', ())
    try:
        # a PC watchdog far slower than this test: every stop frame below is the guard's
        node = harness.add(DriverNode, parameter_overrides=[
            Parameter('port', value=str(emulator.link)),
            Parameter('board_watchdog_ms', value=1000), Parameter('command_timeout', value=0.9)])
        stamps: list[int] = []
        harness.node.create_subscription(
            JointState, 'joint_states',
            lambda m: stamps.append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec),
            CONTROL_QOS)
        cmd = harness.node.create_publisher(JointState, 'command', 10)
        assert harness.spin_until(lambda: cmd.get_subscription_count() > 0 and len(stamps) > 5)
        sent: list[Any] = []
        real_send: Callable[[Any], None] = node.link.send
        monkeypatch.setattr(node.link, 'send', lambda frame: (sent.append(frame),
                                                              real_send(frame)))
        answered: list[int] = []

        def answer_the_newest_sample_until(done: Callable[[], bool]) -> bool:
            # each newer sample answered once: a command the driver refuses (its sample
            # seen late by this loaded test, so stale) is followed by another, as in a loop
            if not done() and stamps[-1] > (answered[-1] if answered else 0):
                answered.append(stamps[-1])
                cmd.publish(command(stamps[-1], 2.0))
            return done()
        assert harness.spin_until(lambda: answer_the_newest_sample_until(
            lambda: any(f.enable for f in sent)))   # driving the arm
        raised_at: list[int] = []

        def frame_raising(*_args: Any) -> Any:
            raised_at.append(len(sent))
            raise RuntimeError('injected failure')
        monkeypatch.setattr(node.session, '_command_frame', frame_raising)
        assert harness.spin_until(lambda: answer_the_newest_sample_until(
            lambda: node._guard.errors >= 1))
        # the safe reaction: the very next frame is a stop (0 V, amplifier disabled)
        assert len(sent) > raised_at[0] and not sent[raised_at[0]].enable
        assert sent[raised_at[0]].dac == 0
        samples = node.samples
        assert harness.spin_until(lambda: node.samples > samples + 20)   # still streaming
        assert harness.spin_until(lambda: node._latest_dac == 0)         # the board's output
    finally:
        harness.close()      # the driver node before its board emulator
        emulator.stop()
