"""The recorder's bag says what rosbag2 on Jazzy says: its distro and, per topic, the QoS
the topic's publishers offer; rosbags and `furuta analyze` still read it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState

from furuta_bringup import analyze
from furuta_bringup.bagio import load_run
from furuta_bringup.bagwriter import ROS_DISTRO
from furuta_bringup.recorder_node import RecorderNode
from furuta_ros.qos import CONTROL_QOS, RELIABLE_CONTROL_QOS
from furuta_ros.stamps import ns_to_stamp

from .conftest import Harness


def as_yaml(profile: QoSProfile) -> dict[str, Any]:
    """A QoS profile rclpy reports, as rosbag2 (version 9) writes it in metadata.yaml."""
    def time(d: Duration) -> dict[str, int]:
        sec, nsec = divmod(d.nanoseconds, 10**9)
        return {'sec': sec, 'nsec': nsec}
    return {'history': profile.history.name.lower(), 'depth': profile.depth,
            'reliability': profile.reliability.name.lower(),
            'durability': profile.durability.name.lower(),
            'deadline': time(profile.deadline), 'lifespan': time(profile.lifespan),
            'liveliness': profile.liveliness.name.lower(),
            'liveliness_lease_duration': time(profile.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': profile.avoid_ros_namespace_conventions}


def key(d: dict[str, Any]) -> str:
    return json.dumps(d, sort_keys=True)


def test_metadata_holds_distro_and_the_publishers_qos(harness: Harness, tmp_path: Path
                                                      ) -> None:
    bag = tmp_path / 'bag'
    deadline = QoSProfile(depth=5, reliability=CONTROL_QOS.reliability,
                          deadline=Duration(seconds=0, nanoseconds=5_000_000),
                          lifespan=Duration(seconds=2))
    other = harness.add(Node, node_name='second_publisher')
    pubs = {'/state': [harness.node.create_publisher(JointState, 'state', CONTROL_QOS)],
            '/linear_control': [harness.node.create_publisher(JointState, 'linear_control',
                                                              deadline)],
            # two publishers of one topic, as on /diagnostics: both profiles are stored
            '/joint_states': [harness.node.create_publisher(JointState, 'joint_states',
                                                            CONTROL_QOS),
                              other.create_publisher(JointState, 'joint_states',
                                                     RELIABLE_CONTROL_QOS)]}
    # a publisher that never sends: its topic is in the bag with no messages, its QoS too
    silent = harness.node.create_publisher(JointState, 'friction_estimate', CONTROL_QOS)
    diag = harness.node.create_publisher(DiagnosticArray, '/diagnostics', 10)
    everyone = [*(p for ps in pubs.values() for p in ps), silent, diag]
    # after its publishers: a loop topic's connection (and the QoS it stores) is made as
    # soon as the recorder's reader has matched a publisher, here both of /joint_states
    recorder = harness.add(RecorderNode, parameter_overrides=[
        Parameter('bag_path', value=str(bag)), Parameter('run_info', value='{"a": 1}')])
    assert harness.spin_until(lambda: all(p.get_subscription_count() for p in everyone))
    expected: dict[str, list[dict[str, Any]]] = {}
    for k in range(5):
        for publishers in pubs.values():
            for pub in publishers:
                msg = JointState(name=['arm', 'pendulum'], position=[0.0, 0.1],
                                 velocity=[0.0, 0.0], effort=[0.0, 0.0])
                msg.header.stamp = ns_to_stamp(1_000_000_000 + k * 1_000_000)
                pub.publish(msg)
    assert harness.spin_until(lambda: all(recorder.tallies[t].count >= 5 * len(ps)
                                          for t, ps in pubs.items()))
    for topic in (*pubs, '/friction_estimate', '/diagnostics'):
        expected[topic] = [as_yaml(i.qos_profile)
                           for i in harness.node.get_publishers_info_by_topic(topic)]
    assert len(expected['/joint_states']) == 2 and len(expected['/diagnostics']) >= 2
    recorder.close()

    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['ros_distro'] == ROS_DISTRO == 'jazzy'
    stored = {t['topic_metadata']['name']: t for t in meta['topics_with_message_count']}
    for topic, profiles in expected.items():
        got = stored[topic]['topic_metadata']['offered_qos_profiles']
        assert sorted(map(key, got)) == sorted(map(key, profiles)), topic
    state = stored['/state']['topic_metadata']['offered_qos_profiles'][0]
    assert (state['reliability'], state['durability']) == ('best_effort', 'volatile')
    line = stored['/linear_control']['topic_metadata']['offered_qos_profiles'][0]
    assert line['deadline'] == {'sec': 0, 'nsec': 5_000_000}
    assert line['lifespan'] == {'sec': 2, 'nsec': 0}
    assert sorted(p['reliability'] for p in
                  stored['/joint_states']['topic_metadata']['offered_qos_profiles']
                  ) == ['best_effort', 'reliable']
    assert stored['/friction_estimate']['message_count'] == 0
    # nobody publishes these: in the bag (as before), no QoS offered
    for topic in ('/command', '/ground_truth', '/clock'):
        assert stored[topic]['message_count'] == 0
        assert stored[topic]['topic_metadata']['offered_qos_profiles'] == []
    run_info = stored['/furuta/run_info']['topic_metadata']['offered_qos_profiles']
    assert [(p['reliability'], p['durability'], p['depth']) for p in run_info] == [
        ('reliable', 'transient_local', 1)]

    with AnyReader([bag]) as reader:
        by_topic = {c.topic: c for c in reader.connections}
        assert len(by_topic['/joint_states'].ext.offered_qos_profiles) == 2
        assert sum(1 for _ in reader.messages()) == 5 * 4 + 1 + by_topic['/diagnostics'].msgcount
    assert recorder.recorded_qos('/state')[0].reliability.name == 'BEST_EFFORT'
    assert recorder._report()[2]['fast_writer'] is True     # the checked fast MCAP path
    run = load_run(bag, require=('state', 'linear_control'))
    assert run.topics['/state'] == ('sensor_msgs/msg/JointState', 5)
    assert run.run_info == {'a': 1}
    assert isinstance(analyze.analyze_run(run, None, 0.0, partial=True), dict)


def test_the_recorder_reports_the_publishers_each_loop_reader_has_matched(
        harness: Harness, tmp_path: Path) -> None:
    # furuta run starts the loop only once these equal the graph's publishers: a writer that
    # matched the recorder before the recorder matched it lost its first samples
    recorder = harness.add(RecorderNode, parameter_overrides=[
        Parameter('bag_path', value=str(tmp_path / 'bag'))])
    assert recorder._matched_publishers()['/state.matched_publishers'] == 0
    harness.node.create_publisher(JointState, 'state', CONTROL_QOS)
    assert harness.spin_until(
        lambda: recorder._matched_publishers()['/state.matched_publishers'] == 1, timeout=30.0)
    values = recorder._matched_publishers()
    assert values['/command.matched_publishers'] == 0
    assert '/clock.matched_publishers' not in values
    recorder.close()


def test_a_loop_topics_connection_is_made_when_its_publisher_matches_before_any_message(
        harness: Harness, tmp_path: Path) -> None:
    # made at the first message instead, the loop topics' connections (2-11 ms each) came
    # in the loop's first batches, and the loop waited for them
    recorder = harness.add(RecorderNode, parameter_overrides=[
        Parameter('bag_path', value=str(tmp_path / 'bag'))])
    pub = harness.node.create_publisher(JointState, 'state', CONTROL_QOS)
    assert harness.spin_until(lambda: bool(recorder.recorded_qos('/state')))
    assert recorder.tallies['/state'].count == 0 and pub.get_subscription_count() == 1
    assert [q.reliability.name for q in recorder.recorded_qos('/state')] == ['BEST_EFFORT']
    assert not recorder.recorded_qos('/command')     # no publisher: no connection yet
