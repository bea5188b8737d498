"""The recorder counts messages it cannot decode, per topic, and still records them."""

from __future__ import annotations

from pathlib import Path

from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from furuta_bringup.bagio import load_run
from furuta_bringup.recorder_node import RecorderNode
from furuta_ros.qos import CONTROL_QOS
from furuta_ros.stamps import ns_to_stamp

from .conftest import Harness


def test_recorder_counts_malformed_messages(harness: Harness, tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    recorder = harness.add(RecorderNode, parameter_overrides=[
        Parameter('bag_path', value=str(bag))])
    pubs = {t: harness.node.create_publisher(JointState, t, CONTROL_QOS)
            for t in ('state', 'linear_control')}
    assert harness.spin_until(lambda: all(p.get_subscription_count() for p in pubs.values()))
    good = []
    for k in range(20):
        msg = JointState(name=['arm', 'pendulum'], position=[0.0, 0.0], velocity=[0.0, 0.0])
        msg.header.stamp = ns_to_stamp(1_000_000_000 + k * 1_000_000)
        good.append(msg)
    raw = bytes(serialize_message(good[0]))
    bad = [raw[:len(raw) // 2], b'\x00\x01\x00\x00' + b'\xff' * 40, b'']
    state = recorder.tallies['/state']

    def send(topic: str, msg: JointState | bytes) -> None:
        """One message (rclpy publishes bytes as they are), then wait until it is in."""
        tally = recorder.tallies[f'/{topic}']
        before = tally.count + tally.undecodable
        pubs[topic].publish(msg)
        assert harness.spin_until(lambda: tally.count + tally.undecodable > before)

    for k, msg in enumerate(good):
        send('state', msg)
        if k < len(bad):
            send('state', bad[k])
    send('linear_control', bad[1])
    assert (state.undecodable, state.count, state.gaps) == (3, 20, 0)
    _level, _message, values = recorder._report()
    assert values['/state.undecodable'] == 3 and values['/linear_control.undecodable'] == 1
    assert values['undecodable'] == 4
    recorder.close()
    run = load_run(bag, require=('state',))
    assert run.recorder_summary is not None
    assert run.recorder_summary['/state']['undecodable'] == 3
    assert run.undecodable == {'/state': 3, '/linear_control': 1}   # recorded raw, skipped
