"""The launcher's run loop spins in slices: each call returns while a stream of events never
runs out (a lockstep graph's loop topics), and runs the stream's callbacks meanwhile."""

from __future__ import annotations

import threading

import rclpy
from rclpy.node import Node
from std_msgs.msg import Empty

from furuta_bringup.graph import SpinSlices
from furuta_ros.main import make_executor

CALLS = 10


def test_each_slice_returns_under_an_endless_stream_and_runs_its_callbacks() -> None:
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = make_executor('events', context)
    node = Node('slices', context=context)
    try:
        executor.add_node(node)
        received = [0]
        pub = node.create_publisher(Empty, 'flood', 10)

        def echo(_msg: Empty) -> None:
            # each message sends the next: the executor never runs out of events, as it
            # never does beside a lockstep graph (its bounded call would not return)
            received[0] += 1
            pub.publish(Empty())

        node.create_subscription(Empty, 'flood', echo, 10)
        node.create_timer(0.01, lambda: pub.publish(Empty()) if not received[0] else None)
        slices = SpinSlices(node, executor, period=0.05)
        per_call: list[int] = []

        def spin() -> None:
            for _ in range(CALLS):
                before = received[0]
                slices.spin()
                per_call.append(received[0] - before)

        spinner = threading.Thread(target=spin, daemon=True)
        spinner.start()
        spinner.join(30.0)
        wedged = spinner.is_alive()
        if wedged:
            executor.shutdown(timeout_sec=1.0)     # lets the thread out before teardown
        assert not wedged, f'the slices stopped returning after {len(per_call)} calls'
        assert len(per_call) == CALLS
        # many callbacks per call, not one: the stream ran inside the slices
        assert sum(per_call) > CALLS, per_call
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
