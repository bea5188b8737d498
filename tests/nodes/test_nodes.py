"""Node tests in a private rclpy Context: parameters, and each node against its core object."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from furuta_control.controller_node import ControllerNode
from furuta_control.theta_filter_node import ThetaFilterNode
from furuta_core.compensators import compensator_from_params
from furuta_core.design import gain_from_params
from furuta_core.filters import ThetaFilter
from furuta_core.loop import actuator_command, linear_control
from furuta_core.params import resolve
from furuta_friction.compensator_node import FrictionCompensatorNode
from furuta_ros.qos import CLOCK_QOS, CONTROL_QOS
from furuta_ros.stamps import ns_to_stamp, stamp_to_ns

from .conftest import Harness

PERIOD_NS = 1_000_000


class Wire:
    """A publisher into a node and a collector of one of its outputs, stamped by sample."""

    def __init__(self, h: Harness, out_topic: str, in_topics: tuple[str, ...]) -> None:
        self.h = h
        self.received: dict[int, JointState] = {}
        h.node.create_subscription(JointState, out_topic, self._on, CONTROL_QOS)
        self.pubs = {t: h.node.create_publisher(JointState, t, 10) for t in in_topics}
        assert h.spin_until(lambda: all(p.get_subscription_count() > 0
                                        for p in self.pubs.values()))
        assert h.spin_until(lambda: h.node.count_publishers(out_topic) > 0)

    def _on(self, msg: JointState) -> None:
        self.received[stamp_to_ns(msg.header.stamp)] = msg

    def send(self, topic: str, msg: JointState, wait_for: int | None = None) -> JointState | None:
        self.pubs[topic].publish(msg)
        if wait_for is None:
            return None
        self.h.spin_until(lambda: wait_for in self.received, timeout=2.0)
        return self.received.get(wait_for)


def joint(stamp_ns: int, position: list[float], velocity: list[float],
          effort: list[float] | None = None, frame: str = '') -> JointState:
    msg = JointState(name=['arm', 'pendulum'][:len(position) or 1])
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame
    msg.position = position
    msg.velocity = velocity
    msg.effort = effort or []
    return msg


def now_ns(h: Harness) -> int:
    return h.node.get_clock().now().nanoseconds


def past_grid(h: Harness, samples: int) -> int:
    """t_0 of a 1 ms grid of ``samples`` stamps that ends now: the test sends faster than
    real time, and a stamp ahead of the receiver's clock is refused (rejected_future_stamps)."""
    return now_ns(h) - samples * PERIOD_NS


class SimClock:
    """Drives a node on sim time, as the lockstep simulator does: /clock, then the sample."""

    def __init__(self, h: Harness, node: Node) -> None:
        self.h = h
        self.node = node
        node.set_parameters([Parameter('use_sim_time', value=True)])
        self.pub = h.node.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
        assert h.spin_until(lambda: self.pub.get_subscription_count() > 0)

    def set(self, stamp_ns: int) -> None:
        """Publish /clock = stamp_ns and wait until the node's clock reads it."""
        self.pub.publish(ClockMsg(clock=ns_to_stamp(stamp_ns)))
        assert self.h.spin_until(
            lambda: self.node.get_clock().now().nanoseconds >= stamp_ns, timeout=5.0)


# --- parameters -------------------------------------------------------------------------

def test_out_of_range_start_value_is_refused(harness: Harness) -> None:
    with pytest.raises(Exception, match='cutoff'):
        harness.add(ThetaFilterNode, parameter_overrides=[Parameter('cutoff', value=-5.0)])


def test_runtime_change_refused_with_reason_and_nothing_applied(harness: Harness) -> None:
    node = harness.add(ControllerNode)
    before = node.supervisor.config
    # theta_limit alone is fine, arm_theta above it is not: the pair must be refused whole
    results = node.set_parameters_atomically([Parameter('theta_limit', value=0.3),
                                              Parameter('arm_theta', value=0.4)])
    assert not results.successful
    assert 'arm_theta' in results.reason
    assert node.get_parameter('theta_limit').value == pytest.approx(0.7)
    assert node.supervisor.config == before
    ok = node.set_parameters([Parameter('arm_hold', value=0.2)])[0]
    assert ok.successful
    assert node.supervisor.config.arm_hold == pytest.approx(0.2)


def test_read_only_parameter_cannot_change(harness: Harness) -> None:
    node = harness.add(ControllerNode)
    result = node.set_parameters([Parameter('design.omega1', value=9.0)])[0]
    assert not result.successful
    assert node.gain == tuple(gain_from_params(resolve('controller')))


def test_bad_choice_refused(harness: Harness) -> None:
    node = harness.add(FrictionCompensatorNode)
    result = node.set_parameters([Parameter('method', value='magic')])[0]
    assert not result.successful
    assert 'lugre_feedback' in result.reason
    assert node.compensator.name == 'none'


# --- theta filter ------------------------------------------------------------------------

def test_filter_node_equals_core_filter(harness: Harness) -> None:
    harness.add(ThetaFilterNode)
    wire = Wire(harness, 'state', ('joint_states',))
    reference = ThetaFilter.from_params(resolve('theta_filter'))
    t0 = past_grid(harness, 60)
    for k in range(60):
        theta = 0.02 * math.sin(0.3 * k)
        phi, phi_dot = 0.001 * k, 0.1
        stamp = t0 + k * PERIOD_NS
        out = wire.send('joint_states', joint(stamp, [phi, theta], [phi_dot, math.nan]),
                        wait_for=stamp)
        assert out is not None, f'no state for sample {k}'
        theta_f, theta_f_dot = reference.step(theta)
        assert list(out.position) == [phi, theta_f]
        assert list(out.velocity) == [phi_dot, theta_f_dot]


def test_filter_node_drops_non_finite(harness: Harness) -> None:
    node = harness.add(ThetaFilterNode)
    wire = Wire(harness, 'state', ('joint_states',))
    t0 = now_ns(harness)
    wire.send('joint_states', joint(t0, [0.0, math.nan], [0.0, 0.0]))
    harness.spin_for(0.2)
    assert not wire.received
    assert node.rejected == 1


# --- controller ---------------------------------------------------------------------------

def test_controller_outputs_minus_lx_and_follows_supervisor(harness: Harness) -> None:
    node = harness.add(ControllerNode)
    wire = Wire(harness, 'linear_control', ('state',))
    gain = [float(v) for v in gain_from_params(resolve('controller'))]
    hold_samples = round(node.supervisor.config.arm_hold / 1e-3)
    clock = SimClock(harness, node)    # sim time: never stale, however slow the machine
    t0 = 10**9
    states = []
    for k in range(hold_samples + 20):
        x = [0.001, -0.002, 0.003 * math.cos(0.1 * k), 0.01]
        stamp = t0 + k * PERIOD_NS
        clock.set(stamp)
        out = wire.send('state', joint(stamp, [x[0], x[2]], [x[1], x[3]]), wait_for=stamp)
        assert out is not None
        states.append(out.header.frame_id)
        if out.header.frame_id == 'balancing':
            assert out.effort[0] == linear_control(gain, x)
        else:
            assert out.effort[0] == 0.0
    assert states[0] == 'waiting'
    assert states[-1] == 'balancing'
    first = states.index('balancing')
    assert hold_samples - 1 <= first <= hold_samples + 1
    # theta beyond the limit: fault, latched, output 0 even when theta comes back
    stamp = t0 + len(states) * PERIOD_NS
    clock.set(stamp)
    out = wire.send('state', joint(stamp, [0.0, 0.75], [0.0, 0.0]), wait_for=stamp)
    assert out is not None and out.header.frame_id == 'fault' and out.effort[0] == 0.0
    clock.set(stamp + PERIOD_NS)
    out = wire.send('state', joint(stamp + PERIOD_NS, [0.0, 0.0], [0.0, 0.0]),
                    wait_for=stamp + PERIOD_NS)
    assert out is not None and out.header.frame_id == 'fault'
    # re-arm by service: back to waiting
    client = harness.node.create_client(Trigger, 'controller/arm')
    assert client.wait_for_service(timeout_sec=5.0) or harness.spin_until(client.service_is_ready)
    future = client.call_async(Trigger.Request())
    harness.spin_until(future.done)
    assert future.result().success and future.result().message == 'waiting'


def balancing_controller(harness: Harness) -> tuple[ControllerNode, Wire, SimClock, int]:
    """A controller on sim time that has balanced on three upright states from t0 on."""
    node = harness.add(ControllerNode, parameter_overrides=[Parameter('arm_hold', value=0.0)])
    wire = Wire(harness, 'linear_control', ('state',))
    clock = SimClock(harness, node)
    t0 = 10**9
    for k in range(3):
        clock.set(t0 + k * PERIOD_NS)
        wire.send('state', joint(t0 + k * PERIOD_NS, [0.0, 0.0], [0.0, 0.0]),
                  wait_for=t0 + k * PERIOD_NS)
    assert node.supervisor.state.value == 'balancing'
    return node, wire, clock, t0


def test_controller_waits_through_a_late_first_state(harness: Harness) -> None:
    """A realtime source's first sample, 30 ms late: waiting, counted, then balancing."""
    node = harness.add(ControllerNode, parameter_overrides=[Parameter('arm_hold', value=0.0)])
    wire = Wire(harness, 'linear_control', ('state',))
    clock = SimClock(harness, node)
    t0 = 10**9
    clock.set(t0 + 30 * PERIOD_NS)
    out = wire.send('state', joint(t0, [0.0, 0.0], [0.0, 0.0]), wait_for=t0)
    assert out is not None and out.header.frame_id == 'waiting' and out.effort[0] == 0.0
    assert node.supervisor.stale_while_waiting == 1
    for k in range(31, 34):
        clock.set(t0 + k * PERIOD_NS)
        out = wire.send('state', joint(t0 + k * PERIOD_NS, [0.0, 0.0], [0.0, 0.0]),
                        wait_for=t0 + k * PERIOD_NS)
    assert out is not None and out.header.frame_id == 'balancing'


def test_controller_faults_on_stale_state(harness: Harness) -> None:
    node, wire, clock, t0 = balancing_controller(harness)
    clock.set(t0 + 60 * PERIOD_NS)
    old = t0 + 3 * PERIOD_NS
    out = wire.send('state', joint(old, [0.0, 0.0], [0.0, 0.0]), wait_for=old)
    assert out is not None and out.header.frame_id == 'fault'
    assert 'stale' in node.supervisor.fault_reason


def test_controller_faults_when_states_stop(harness: Harness) -> None:
    node = harness.add(ControllerNode, parameter_overrides=[Parameter('arm_hold', value=0.0)])
    wire = Wire(harness, 'linear_control', ('state',))
    t0 = now_ns(harness)
    wire.send('state', joint(t0, [0.0, 0.0], [0.0, 0.0]), wait_for=t0)
    assert harness.spin_until(lambda: node.supervisor.state.value == 'fault', timeout=2.0)


# --- friction compensator -------------------------------------------------------------------

@pytest.mark.parametrize('method', ['none', 'coulomb', 'stiction', 'lugre', 'lugre_feedback'])
def test_friction_node_equals_core_compensator(harness: Harness, method: str) -> None:
    harness.add(FrictionCompensatorNode, parameter_overrides=[Parameter('method', value=method)])
    wire = Wire(harness, 'command', ('state', 'linear_control'))
    values = resolve('friction_compensator', {'method': method})
    reference = compensator_from_params(values, np.asarray(gain_from_params(values)))
    t0 = past_grid(harness, 40)
    rng = np.random.default_rng(1)
    for k in range(40):
        x = [float(v) for v in rng.normal(0.0, [0.1, 0.3, 0.02, 0.1])]
        u_bar = float(rng.normal(0.0, 0.5)) if k != 20 else 25.0   # one sample to clamp
        stamp = t0 + k * PERIOD_NS
        frame = 'balancing' if k % 10 else 'waiting'
        # alternate the arrival order of the pair
        first, second = ('state', 'linear_control') if k % 2 else ('linear_control', 'state')
        msgs = {'state': joint(stamp, [x[0], x[2]], [x[1], x[3]]),
                'linear_control': joint(stamp, [], [], [u_bar], frame)}
        wire.send(first, msgs[first])
        out = wire.send(second, msgs[second], wait_for=stamp)
        assert out is not None, f'no command for sample {k}'
        f_hat = reference.step(x, u_bar)
        expected = actuator_command(u_bar, f_hat, frame == 'balancing')
        assert out.effort[0] == expected
        assert abs(out.effort[0]) <= 10.0
        assert out.header.frame_id == frame


def test_friction_node_never_emits_nan(harness: Harness) -> None:
    node = harness.add(FrictionCompensatorNode,
                       parameter_overrides=[Parameter('method', value='lugre')])
    wire = Wire(harness, 'command', ('state', 'linear_control'))
    t0 = now_ns(harness)
    for k, (x, u_bar) in enumerate([([math.nan, 0.0, 0.0, 0.0], 0.1),
                                    ([0.0, math.inf, 0.0, 0.0], 0.1),
                                    ([0.0, 0.0, 0.0, 0.0], math.nan)]):
        stamp = t0 + k * PERIOD_NS
        wire.send('state', joint(stamp, [x[0], x[2]], [x[1], x[3]]))
        out = wire.send('linear_control', joint(stamp, [], [], [u_bar], 'balancing'),
                        wait_for=stamp)
        assert out is not None
        assert out.effort[0] == 0.0
    assert node.rejected >= 2


def test_every_loop_node_applies_and_reports_its_realtime_settings(harness: Harness) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.parameter import Parameter

    from furuta_control.controller_node import ControllerNode
    from furuta_control.theta_filter_node import ThetaFilterNode
    from furuta_friction.compensator_node import FrictionCompensatorNode

    statuses: dict[str, dict[str, str]] = {}
    harness.node.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: statuses.update({s.name: {kv.key: kv.value for kv in s.values}
                                   for s in m.status}), 50)
    # 50 us is the kernel's default slack: applied for real, and nothing changes for the
    # rest of the test process
    slack = [Parameter('realtime.timer_slack_ns', value=50_000)]
    nodes = [harness.add(cls, parameter_overrides=slack)
             for cls in (ThetaFilterNode, ControllerNode, FrictionCompensatorNode)]
    for node in nodes:
        node._diag.publish()
    assert harness.spin_until(lambda: len(statuses) >= 3)
    for node in nodes:
        assert statuses[node.get_fully_qualified_name()]['realtime_timer_slack_ns'] == '50000'


def test_controller_reports_a_supervisor_transition_at_once(harness: Harness) -> None:
    """No waiting for the next 1 Hz status: with the periodic timer off, a transition
    still reaches /diagnostics (furuta run's last report after a death relies on it)."""
    from diagnostic_msgs.msg import DiagnosticArray

    node = harness.add(ControllerNode, parameter_overrides=[Parameter('arm_hold', value=0.0)])
    wire = Wire(harness, 'linear_control', ('state',))
    clock = SimClock(harness, node)
    seen: list[str] = []
    harness.node.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: seen.extend(s.message for s in m.status if s.name.endswith('controller')), 10)
    assert harness.spin_until(lambda: bool(seen))       # matched: a status came through
    node._diag._timer.cancel()
    harness.spin_for(0.3)                               # match-change statuses settle
    seen.clear()
    t0 = 10**9
    clock.set(t0)
    out = wire.send('state', joint(t0, [0.0, 0.0], [0.0, 0.0]), wait_for=t0)
    assert out is not None and out.header.frame_id == 'balancing'
    assert harness.spin_until(lambda: 'balancing' in seen)
