"""Batch-read subscriptions: the executor never serves them, a steady timer hands their
messages on in reception order across topics, and destroy() takes them off the graph."""

from __future__ import annotations

import threading
import time

from sensor_msgs.msg import JointState

from furuta_ros.batch_reader import THREAD_BATCH_MOST, BatchReader
from furuta_ros.cdr import decode_joint_state
from furuta_ros.qos import RECORDING_QOS

from .conftest import Harness

MESSAGES = 300


def test_messages_arrive_in_batches_in_reception_order_and_the_readers_leave(
        events_harness: Harness) -> None:
    h = events_harness
    node = h.node
    batch = BatchReader(node, 0.02)
    got: list[tuple[str, int, int]] = []
    subs = [batch.subscribe(JointState, topic, RECORDING_QOS,
                            lambda data, received, t=topic: got.append(
                                (t, decode_joint_state(data).nanosec, received)))
            for topic in ('first', 'second')]
    pubs = [node.create_publisher(JointState, topic, 10) for topic in ('first', 'second')]
    assert h.spin_until(lambda: all(sub.get_publisher_count() for sub in subs)), (
        'the publishers never matched')
    # alternating topics, one message per iteration, spun in between: the executor would
    # have served each at once (its callback raises), the timer takes them later
    for k in range(MESSAGES):
        msg = JointState()
        msg.header.stamp.nanosec = k
        pubs[k % 2].publish(msg)
        h.executor.spin_once(timeout_sec=0.0005)
    h.spin_until(lambda: len(got) >= MESSAGES)
    assert [k for _t, k, _r in got] == list(range(MESSAGES))
    assert [t for t, _k, _r in got] == ['first', 'second'] * (MESSAGES // 2)
    received = [r for _t, _k, r in got]
    assert received == sorted(received)
    assert abs(received[-1] - time.time_ns()) < 60e9     # the epoch's ns, not steady
    assert batch.largest_batch > 1 and batch.batches < MESSAGES / 2, (
        batch.batches, batch.largest_batch)
    batch.destroy()
    assert h.spin_until(lambda: not node.count_subscribers('first')
                        and not node.count_subscribers('second')), (
        'the readers are still on the graph')


def test_on_its_own_thread_the_batches_are_read_off_the_executors_thread(
        events_harness: Harness) -> None:
    h = events_harness
    node = h.node
    set_up: list[int] = []
    batch = BatchReader(node, 0.01, own_thread=True,
                        thread_setup=lambda: set_up.append(threading.get_native_id()))
    readers: list[int] = []
    sub = batch.subscribe(JointState, 'threaded', RECORDING_QOS,
                          lambda _data, _received: readers.append(threading.get_native_id()))
    pub = node.create_publisher(JointState, 'threaded', 10)
    assert h.spin_until(lambda: sub.get_publisher_count() > 0)
    for _ in range(20):
        pub.publish(JointState())
    # the timer's first tick starts the thread; the executor is then left alone
    h.spin_for(0.05)
    deadline = time.monotonic() + 10.0
    while len(readers) < 20 and time.monotonic() < deadline:
        time.sleep(0.01)
    me = threading.get_native_id()
    assert len(readers) == 20 and set(readers) == set(set_up) and me not in readers
    assert batch.thread_cpu_s > 0.0
    threads = {t.native_id: t for t in threading.enumerate()}
    assert batch.stop_thread()
    assert not threads[set_up[0]].is_alive()
    pub.publish(JointState())          # no thread reads it now: it waits for a drain
    time.sleep(0.05)
    assert len(readers) == 20
    assert batch.drain() == 1 and readers[-1] == me
    batch.destroy()


def test_a_reader_threads_batch_takes_a_backlog_a_few_dozen_messages_at_a_time(
        events_harness: Harness) -> None:
    # a burst (here 200 messages before the thread starts) must not be one long batch:
    # the batch holds the GIL from the loop's callbacks in the same process
    h = events_harness
    node = h.node
    sizes: list[int] = []
    batch = BatchReader(node, 0.01, own_thread=True)
    taken: list[int] = []
    sub = batch.subscribe(JointState, 'burst', RECORDING_QOS,
                          lambda data, _received: taken.append(decode_joint_state(data).nanosec))
    pub = node.create_publisher(JointState, 'burst', 1000)
    assert h.spin_until(lambda: sub.get_publisher_count() > 0)
    for k in range(200):
        msg = JointState()
        msg.header.stamp.nanosec = k
        pub.publish(msg)
    drain = batch.drain

    def counted(most: int = 0) -> int:
        n = drain(most)
        if n:
            sizes.append(n)
        return n
    batch.drain = counted   # type: ignore[method-assign]
    h.spin_for(0.05)        # the timer's first tick starts the thread
    deadline = time.monotonic() + 10.0
    while len(taken) < 200 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert taken == list(range(200))           # all of it, in order, over several batches
    assert max(sizes) <= THREAD_BATCH_MOST < 200 and len(sizes) >= 200 / THREAD_BATCH_MOST
    batch.destroy()
