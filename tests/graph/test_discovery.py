"""The bringup's discovery check (furuta_bringup.graph.Monitor) in one process, no launch."""

from __future__ import annotations

import time

import pytest

pytestmark = pytest.mark.graph


def test_a_writer_need_not_match_the_monitors_own_subscription() -> None:
    """The driver graph has one reader of command (the driver); the monitor's own
    subscription on it is not a reader the compensator must have matched before the run
    starts (it was: 'friction_compensator has matched 1/2 subscriptions')."""
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from furuta_bringup.graph import Monitor, NodeReport
    from furuta_ros.qos import CONTROL_QOS

    context = rclpy.Context()
    rclpy.init(context=context, args=['test_discovery'])
    monitor = Monitor('', context, watch_loop=True)
    driver = Node('driver_stand_in', context=context)
    try:
        driver.create_subscription(JointState, 'command', lambda _m: None, CONTROL_QOS)
        deadline = time.monotonic() + 30.0
        while monitor.count_subscribers('/command') < 2:
            assert time.monotonic() < deadline, 'the graph never showed both subscriptions'
            time.sleep(0.05)
        for name in ('driver', 'theta_filter', 'controller', 'friction_compensator'):
            monitor.reports[name] = NodeReport(name, 0, 'ok', {})
        monitor.reports['friction_compensator'].values['/command.matched'] = '1'
        assert monitor._unmatched_writers(hardware=True) == []
        # a writer that has not matched the graph's reader is still waited for
        monitor.reports['friction_compensator'].values['/command.matched'] = '0'
        assert monitor._unmatched_writers(hardware=True) == [
            '/command (friction_compensator has matched 0/1 subscriptions)']
    finally:
        driver.destroy_node()
        monitor.destroy_node()
        rclpy.try_shutdown(context=context)


def test_the_discovery_check_covers_every_loop_topic_of_the_contract() -> None:
    from furuta_bringup.graph import LOOP_ENDPOINTS
    from furuta_core.contract import LOOP_TOPICS

    assert tuple(LOOP_ENDPOINTS) == LOOP_TOPICS
    assert all(pubs == 1 for pubs, _subs in LOOP_ENDPOINTS.values())


def test_the_run_waits_until_the_recorder_has_matched_every_loop_publisher() -> None:
    """Matching is one-sided: a writer that has matched the recorder's reader says nothing
    of the reader, which drops what it gets before it matches the writer (a reliable bag
    lacked sample 0 of /linear_control)."""
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from furuta_bringup.graph import Monitor, NodeReport
    from furuta_core.contract import LOOP_TOPICS
    from furuta_ros.qos import CONTROL_QOS

    context = rclpy.Context()
    rclpy.init(context=context, args=['test_discovery'])
    monitor = Monitor('', context, watch_loop=False)
    controller = Node('controller_stand_in', context=context)
    try:
        controller.create_publisher(JointState, 'linear_control', CONTROL_QOS)
        deadline = time.monotonic() + 30.0
        while monitor.count_publishers('/linear_control') < 1:
            assert time.monotonic() < deadline, 'the graph never showed the publisher'
            time.sleep(0.05)
        assert monitor._unmatched_recorder() == ['recorder (no diagnostics yet)']
        matched = {f'/{t}.matched_publishers': '0' for t in LOOP_TOPICS}
        monitor.reports['recorder'] = NodeReport('recorder', 0, 'recording', matched)
        assert monitor._unmatched_recorder() == [
            '/linear_control (recorder has matched 0/1 publishers)']
        monitor.reports['recorder'].values['/linear_control.matched_publishers'] = '1'
        assert monitor._unmatched_recorder() == []
    finally:
        controller.destroy_node()
        monitor.destroy_node()
        rclpy.try_shutdown(context=context)


def test_the_monitor_watches_only_the_topics_it_is_given() -> None:
    """furuta run watches what its summary reads: no reader of /command, the last hop."""
    import rclpy

    from furuta_bringup.cli import SUMMARY_TOPICS, loop_arrays
    from furuta_bringup.graph import BringupError, Monitor

    context = rclpy.Context()
    rclpy.init(context=context, args=['test_discovery'])
    monitor = Monitor('', context, watch_loop=True, watched_topics=SUMMARY_TOPICS)
    try:
        deadline = time.monotonic() + 30.0
        while monitor.count_subscribers('/state') < 1:
            assert time.monotonic() < deadline, 'the graph never showed the subscription'
            time.sleep(0.05)
        assert monitor.count_subscribers('/command') == 0
        assert set(monitor.samples) == set(SUMMARY_TOPICS)
        # what the summary reads is there (and the arrays are empty before any sample)
        assert loop_arrays(monitor) == {}
        with pytest.raises(BringupError, match='cannot watch ground_truth'):
            Monitor('', context, watch_loop=False, watched_topics=('ground_truth',))
    finally:
        monitor.destroy_node()
        rclpy.try_shutdown(context=context)
