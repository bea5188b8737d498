"""Raw subscriptions read in batches: a steady timer takes what arrived since its last tick.

A node served one executor callback per message pays a wake-up and a dispatch for each: at
1 kHz on seven topics, py-spy put 80 % of the recorder's main thread in the native
executor and 18 % in its own code. Read in batches, the messages wait in the reader's DDS
history (its QoS depth must hold ``period_s`` of them) and the process wakes once per
``period_s``. Each batch is handed on in the order DDS received the messages, across
topics, with their reception time.

The executor must not serve these subscriptions as well: each is created by the node (so
its graph presence, matched-publisher count and QoS event callbacks are the usual ones)
and then left out of the node's subscription list, the list the executor serves.

With ``own_thread`` the batches are read on a thread of the reader's own instead of the
executor's: the recorder in the loop's process (composed, realtime) takes the loop topics
through Fast DDS's intraprocess delivery, with no send to another process on the loop's
path, and its work never holds up the loop's callbacks but for the GIL.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.subscription import Subscription

#: the recorder's (and the bare chain's sink's) batch period, s: its readers (RECORDING_QOS,
#: depth 1000, or RELIABLE_DEPTH) hold 10 ms many times over, also in a fast lockstep run
RECORDING_BATCH_S = 0.01
#: what a batch of a reader thread takes at most of each subscription: 3x what a 1 kHz
#: topic brings in RECORDING_BATCH_S, so a backlog (a burst, a stall) is taken over a few
#: batches, each holding the GIL from the loop's callbacks for a few ms. Unbounded, the
#: batch after a 0.34 s burst of one topic held it for 27 ms, and the loop's state went
#: stale (over 20 ms).
THREAD_BATCH_MOST = 30
#: ``on_message(data, received_ns)``: CDR bytes and DDS reception time, ns since the epoch
OnMessage = Callable[[bytes, int], None]


class BatchReader:
    """The raw subscriptions of one node that a steady ``period_s`` timer drains.

    ``on_message`` callbacks should be guarded (furuta_ros.guard): one that raises ends its
    batch, and the messages after it wait for the next one.
    """

    def __init__(self, node: Node, period_s: float,
                 wrap: Callable[[Callable[[], None]], Callable[[], None]] = lambda f: f,
                 own_thread: bool = False, thread_setup: Callable[[], None] | None = None
                 ) -> None:
        """``own_thread``: drain on a thread of its own, started by the timer's first tick
        (so once the executor spins: after every node of the process is built and has set
        the process's scheduling), which first calls ``thread_setup`` (its own scheduling);
        each of its batches takes at most THREAD_BATCH_MOST messages per subscription.
        """
        self._node = node
        self._readers: list[tuple[Subscription, OnMessage, int]] = []
        self.batches = 0
        self.largest_batch = 0
        self._period = period_s
        self._tick = wrap(self._on_tick)
        self._thread_setup = wrap(thread_setup) if thread_setup is not None else None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._running = False
        #: CPU s the drain thread has used (time.thread_time), as of its last batch
        self.thread_cpu_s = 0.0
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = node.create_timer(
            period_s, wrap(self._start_thread) if own_thread else self._tick, clock=steady)

    def subscribe(self, msg_type: Any, topic: str, qos: QoSProfile, on_message: OnMessage,
                  **kwargs: Any) -> Subscription:
        """A raw subscription to ``topic`` whose messages go to ``on_message`` in batches;
        ``kwargs`` go to ``Node.create_subscription`` (event_callbacks...)."""
        node = self._node
        sub = node.create_subscription(msg_type, topic, _never_called, qos, raw=True, **kwargs)
        # out of the list the executor serves (and destroy_node destroys: destroy() does)
        node._subscriptions.remove(sub)  # noqa: SLF001 - rclpy has no public way
        # at most a history's worth per batch: a flood that arrives as fast as it is taken
        # must not keep one batch going (its surplus is lost, and counted by the stamps)
        self._readers.append((sub, on_message, max(1, int(qos.depth))))
        return sub

    def _on_tick(self) -> None:
        self.drain(THREAD_BATCH_MOST if self._thread is not None else 0)

    def _start_thread(self) -> None:
        self._timer.cancel()
        if self._thread is None and not self._stop.is_set():
            self._thread = threading.Thread(target=self._drain_loop, daemon=True,
                                            name=f'{self._node.get_name()}-batches')
            self._thread.start()

    @property
    def thread_running(self) -> bool:
        """Whether the drain thread has started and set itself up (False without one)."""
        return self._running

    def _drain_loop(self) -> None:
        if self._thread_setup is not None:
            self._thread_setup()
        self._running = True
        while not self._stop.wait(self._period):
            self._tick()
            self.thread_cpu_s = time.thread_time()

    def stop_thread(self, timeout: float = 2.0) -> bool:
        """Stop the drain thread after its batch under way (at most ``timeout`` s); whether
        it has stopped (True without one). Draining is then the caller's."""
        self._stop.set()
        thread = self._thread
        if thread is None or thread is threading.current_thread():
            return True
        thread.join(timeout)
        return not thread.is_alive()

    def drain(self, most: int = 0) -> int:
        """Take what waits on every subscription (at most its QoS depth each, and at most
        ``most`` if given), hand it on in reception order; the number of messages handed
        on."""
        batch: list[tuple[int, int, OnMessage, bytes]] = []
        append = batch.append
        for sub, on_message, limit in self._readers:
            handle = sub.handle
            take, msg_type = handle.take_message, sub.msg_type
            with handle:
                for _ in range(min(limit, most) if most > 0 else limit):
                    taken = take(msg_type, True)
                    if taken is None:
                        break
                    data, info = taken
                    received = int(info.get('received_timestamp') or 0) or time.time_ns()
                    # the index keeps one topic's order where two stamps are equal (and,
                    # unique, ends every comparison of the sort before the callbacks)
                    append((received, len(batch), on_message, data))
        batch.sort()
        for received, _index, on_message, data in batch:
            on_message(data, received)
        if batch:
            self.batches += 1
            self.largest_batch = max(self.largest_batch, len(batch))
        return len(batch)

    def destroy(self) -> None:
        """Stop the drain thread; destroy the subscriptions and the timer (the node does
        not know them)."""
        stopped = self.stop_thread()
        self._node.destroy_timer(self._timer)
        if not stopped:     # still in a batch: its subscriptions stay (the process is ending)
            return
        for sub, _on_message, _limit in self._readers:
            handlers: list[Any] = list(sub.event_handlers)  # type: ignore[call-overload]
            for handler in handlers:     # (rclpy annotates the list as one EventHandler)
                self._node.remove_waitable(handler)
            sub.destroy()
        self._readers.clear()


def _never_called(_data: bytes) -> None:
    raise AssertionError('a batch-read subscription was served by the executor')
