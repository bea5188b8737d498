"""The loop tap: the loop's nodes hand the recorder the bytes they publish over a local socket.

A recorder that subscribes to the loop topics costs the loop wherever it runs: beside the
loop in one process its reader thread takes the GIL from the loop's callbacks (a bare
chain whose sink only counts, on such a thread, missed 2-4 % of its deadlines against
0.1-0.4 % without it); in a process of its own each loop publish also sends it a UDP
datagram, on the loop's path. With a tap, each loop publisher also appends its CDR bytes,
with the time of the publish, to a buffer that is written to a Unix stream socket the
recorder listens on, every ``flush_ns`` (10 ms: one ``send`` for ten samples of a node,
which drops the GIL while the kernel copies). The recorder reads that socket in a process
of its own (:class:`TapReceiver`).

Never blocking the loop comes first: the socket is non-blocking, what the kernel does not
take at once waits for the next flush, and a message that would make the unsent bytes
exceed ``MAX_UNSENT`` (a recorder that stopped reading), or that arrives while no recorder
listens, is dropped and counted (``dropped``); the recorder sees the loss as sample gaps.

The bag then holds what the loop's nodes published, stamped with the publish time: not
what other processes send on the loop topics (the loop's nodes count and refuse that
themselves). ``furuta run --record-via dds`` records the wire instead.

The stream: the sender's hello (``MAGIC``, version, its node name and the loop topics it
taps), then frames (topic index in LOOP_TOPICS, publish time in ns since the epoch, length,
CDR bytes). A peer that breaks this is disconnected and counted (``malformed``).
"""

from __future__ import annotations

import os
import selectors
import socket
import stat
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from rclpy.clock import Clock, ClockType

from furuta_core.contract import LOOP_TOPICS

MAGIC = b'FTAP'
VERSION = 1
#: hello: magic, version, node name length, topic count; then the name and the indices
_HELLO = struct.Struct('<4sHBB')
#: frame: topic index (LOOP_TOPICS), publish time (ns since the epoch), CDR length
_FRAME = struct.Struct('<BqI')
#: ns a tap collects messages before it hands them to the kernel in one send
TAP_FLUSH_NS = 10_000_000
#: bytes not yet taken by the kernel beyond which new messages are dropped (about 4 s of
#: one node's loop topics at 1 kHz): the recorder has stopped reading
MAX_UNSENT = 1 << 20
#: the largest CDR message a frame may carry (a loop JointState is ~150 bytes)
MAX_FRAME = 1 << 16
#: s between two attempts to reach a recorder that is not listening (yet)
RECONNECT_S = 0.1
#: connected peers the recorder serves at most; more are refused (counted)
MAX_PEERS = 32
#: s a peer has to send its hello before it is disconnected (counted as malformed)
HELLO_TIMEOUT_S = 1.0
#: s the recorder stops accepting when accept() fails (out of file descriptors)
ACCEPT_PAUSE_S = 0.1
#: reads of everything waiting at most, at close (a peer that keeps sending cannot hold
#: the close up)
DRAIN_ROUNDS = 100
#: what the sender asks the kernel to buffer for the socket (the kernel caps it at wmem_max)
SEND_BUFFER = 1 << 22


class TapError(ValueError):
    """A tap's topic or path is not one a tap can use."""


class LoopTap:
    """One node's tap: ``publisher(pub, topic)`` wraps a loop publisher; every publish
    through it is also queued here and sent to the recorder at ``path``.

    Its loop publishers publish on one thread (the executor's, or the driver's serial
    reader); connecting and sending hold a lock, since a connection timer and the
    shutdown's close come from other threads.
    """

    def __init__(self, path: str, node_name: str, flush_ns: int = TAP_FLUSH_NS,
                 clock_ns: Callable[[], int] = time.time_ns,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        if not path or len(os.fsencode(path)) >= 108:
            raise TapError(f'tap path {path!r}: needs a Unix socket path of 1-107 bytes')
        self.path = path
        self._name = node_name.encode()[:255]
        self._topics: list[int] = []
        self._flush_ns = flush_ns
        self._clock_ns = clock_ns
        self._monotonic = monotonic
        self._sock: socket.socket | None = None
        self._next_attempt = 0.0
        self._chunks: list[bytes] = []
        self._queued = 0            # messages in _chunks
        self._queued_bytes = 0
        self._first_ns = 0
        self._last_flush_ns = 0
        #: bytes the kernel has not taken yet (a frame may be cut): sent before anything new
        self._unsent = bytearray()
        self._closed = False
        self._lock = threading.Lock()
        #: messages handed on to be sent (the kernel, or the unsent bytes; those are lost if
        #: the recorder goes away before it takes them)
        self.taken = 0
        #: messages dropped: no recorder listening, or too much unsent
        self.dropped = 0
        #: why the last message was dropped ('' if none was)
        self.last_error = ''

    def publisher(self, pub: Any, topic: str) -> TappedPublisher:
        """``pub`` (a loop topic's publisher: ``topic`` one of LOOP_TOPICS, relative) with
        every publish also queued here."""
        if topic not in LOOP_TOPICS:
            raise TapError(f'{topic!r} is not a loop topic; tapped topics are '
                           + ', '.join(LOOP_TOPICS))
        index = LOOP_TOPICS.index(topic)
        if index not in self._topics:
            self._topics.append(index)
            with self._lock:        # the recorder learns the topics from the hello
                self._close()
        return TappedPublisher(pub, self, index)

    @property
    def connected(self) -> bool:
        """Whether the recorder's socket has accepted this tap."""
        return self._sock is not None

    def connect(self) -> bool:
        """Try to reach the recorder (at most every RECONNECT_S); whether connected."""
        with self._lock:
            return self._connect()

    def _connect(self) -> bool:
        if self._sock is not None:
            return True
        now = self._monotonic()
        if now < self._next_attempt:
            return False
        self._next_attempt = now + RECONNECT_S
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            sock.setblocking(False)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER)
            sock.connect(self.path)
        except OSError as exc:
            sock.close()
            self.last_error = f'no recorder at {self.path}: {exc.strerror or exc}'
            return False
        hello = (_HELLO.pack(MAGIC, VERSION, len(self._name), len(self._topics))
                 + self._name + bytes(self._topics))
        try:
            # at once: the recorder reports the topics tapped, and the loop starts on that
            sent = sock.send(hello)
        except BlockingIOError:
            sent = 0
        except OSError as exc:
            sock.close()
            self.last_error = f'the recorder at {self.path} is gone: {exc.strerror or exc}'
            return False
        self._sock = sock
        self._unsent = bytearray(hello[sent:])
        return True

    def add(self, index: int, data: bytes) -> None:
        """Queue one published message of topic ``LOOP_TOPICS[index]``; sends what is queued
        once the oldest is ``flush_ns`` old."""
        now = self._clock_ns()
        if self._closed:
            self.dropped += 1
            return
        if len(self._unsent) + self._queued_bytes + len(data) > MAX_UNSENT:
            self.dropped += 1
            self.last_error = 'the recorder does not read: messages dropped'
            # the kernel may take some again: keep trying, at the flush period
            if now - self._last_flush_ns >= self._flush_ns:
                self.flush()
            return
        if not self._queued:
            self._first_ns = now
        # one chunk per frame (header and bytes): a close from another thread between two
        # appends cannot leave a frame without its header
        self._chunks.append(_FRAME.pack(index, now, len(data)) + data)
        self._queued += 1
        self._queued_bytes += _FRAME.size + len(data)
        if now - self._first_ns >= self._flush_ns:
            self.flush()

    def flush(self) -> None:
        """Hand what is queued to the kernel, as much as it takes now (never waits)."""
        with self._lock:
            self._flush()

    def _flush(self) -> None:
        self._last_flush_ns = self._clock_ns()
        if self._closed or not self._connect():
            if self._queued:
                self.dropped += self._queued
                self._clear()
            return
        sock = self._sock
        assert sock is not None
        # appended and cut in place: no copy of a backlog per send
        unsent = self._unsent
        if self._chunks:
            unsent += b''.join(self._chunks)
        self.taken += self._queued
        self._clear()
        if not unsent:
            return
        try:
            sent = sock.send(unsent)
        except BlockingIOError:
            sent = 0
        except OSError as exc:      # the recorder went away: what it did not take is lost
            self.last_error = f'the recorder at {self.path} is gone: {exc.strerror or exc}'
            self._close()
            return
        del unsent[:sent]

    def close(self) -> None:
        """Send what is queued (as much as the kernel takes now) and disconnect."""
        with self._lock:
            self._flush()
            self._close()
            self._closed = True

    def _clear(self) -> None:
        self._chunks = []
        self._queued = 0
        self._queued_bytes = 0

    def _close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        self._unsent = bytearray()
        self._next_attempt = 0.0


def node_tap(node: Any, path: str) -> LoopTap:
    """A LoopTap for ``node`` (an rclpy Node) that connects on a steady timer until the
    recorder accepts it (before the loop's first publish: furuta run starts the loop once
    the recorder reports every loop topic tapped), and sends what it still holds when the
    node's context shuts down (run_nodes destroys the nodes, then shuts it down)."""
    tap = LoopTap(path, node.get_fully_qualified_name())

    def connect() -> None:
        if tap.connect():
            timer.cancel()
    timer = node.create_timer(RECONNECT_S, connect,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
    node.context.on_shutdown(tap.close)
    return tap


class TappedPublisher:
    """A loop publisher whose every publish (CDR bytes) is also queued on a LoopTap."""

    __slots__ = ('_add', '_index', '_publish')

    def __init__(self, pub: Any, tap: LoopTap, index: int) -> None:
        self._publish = pub.publish
        self._add = tap.add
        self._index = index

    def publish(self, data: bytes) -> None:
        """Publish ``data`` (serialized) and queue it for the recorder."""
        self._publish(data)
        self._add(self._index, data)


@dataclass
class _Peer:
    since: float
    buffer: bytearray = field(default_factory=bytearray)
    name: str = ''
    topics: tuple[int, ...] = ()
    greeted: bool = False


#: ``on_frame(topic_index, publish_ns, data)``
OnFrame = Callable[[int, int, bytes], None]


class TapReceiver:
    """The recorder's end: listens at ``path`` (a stale socket file there is replaced) and
    hands every frame of every connected tap to ``on_frame``, per tap in its order.

    The socket's directory should be private to the run (furuta run's temporary one):
    anything that can connect can hand the recorder frames.
    """

    def __init__(self, path: str, on_frame: OnFrame) -> None:
        self.path = path
        self._on_frame = on_frame
        try:
            if stat.S_ISSOCK(os.lstat(path).st_mode):     # a stale socket of a run before
                os.unlink(path)
        except FileNotFoundError:
            pass
        self._server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._server.bind(path)
        self._server.listen(64)
        self._server.setblocking(False)
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._server, selectors.EVENT_READ, None)
        self._peers: dict[socket.socket, _Peer] = {}
        self._listen_again_at: float | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        #: taps disconnected for breaking the stream's format (or no hello in time)
        self.malformed = 0
        #: connections refused: MAX_PEERS were connected
        self.refused = 0
        #: frames handed on
        self.frames = 0

    def peers(self) -> list[str]:
        """The node names of the connected taps (those that sent their hello)."""
        # list(): one C call, so the reading thread cannot change the dict under it
        return [peer.name for peer in list(self._peers.values()) if peer.greeted]

    def tapped(self) -> dict[int, int]:
        """Per topic index, how many connected taps announced it."""
        counts: dict[int, int] = {}
        for peer in list(self._peers.values()):
            for index in peer.topics:
                counts[index] = counts.get(index, 0) + 1
        return counts

    def poll(self, timeout: float | None) -> int:
        """Wait at most ``timeout`` s for data, then read what is there; frames handed on."""
        handed = 0
        now = time.monotonic()
        if self._listen_again_at is not None and now >= self._listen_again_at:
            self._listen_again_at = None
            self._selector.register(self._server, selectors.EVENT_READ, None)
        for key, _events in self._selector.select(timeout):
            if key.fileobj is self._server:
                self._accept()
            else:
                handed += self._read(key.fileobj)  # type: ignore[arg-type]
        silent = [conn for conn, peer in self._peers.items()
                  if not peer.greeted and now - peer.since > HELLO_TIMEOUT_S]
        for conn in silent:
            self.malformed += 1
            self._drop(conn)
        return handed

    @property
    def reading(self) -> bool:
        """Whether :meth:`start_thread` started the reading thread."""
        return self._thread is not None

    def start_thread(self, name: str, poll_s: float = 0.1,
                     on_error: Callable[[Exception], None] | None = None) -> None:
        """Read on a thread of its own (``name``), ``poll`` every ``poll_s`` at most, until
        :meth:`stop_thread`. An exception of ``on_frame`` goes to ``on_error`` (the thread
        reads on after ``poll_s``); without one it ends the thread."""
        if self._thread is not None or self._stop.is_set():
            return

        def read() -> None:
            while not self._stop.is_set():
                try:
                    self.poll(poll_s)
                except Exception as exc:
                    if on_error is None:
                        raise
                    on_error(exc)
                    self._stop.wait(poll_s)
        self._thread = threading.Thread(target=read, daemon=True, name=name)
        self._thread.start()

    def stop_thread(self, timeout: float) -> bool:
        """Stop the reading thread after its read under way (at most ``timeout`` s);
        whether it has stopped (True without one). Reading is then the caller's."""
        self._stop.set()
        thread = self._thread
        if thread is None or thread is threading.current_thread():
            return True
        thread.join(timeout)
        return not thread.is_alive()

    def drain(self) -> int:
        """Read what waits until nothing more does, at most DRAIN_ROUNDS times (at
        close); frames handed on."""
        total = 0
        for _ in range(DRAIN_ROUNDS):
            handed = self.poll(0)
            total += handed
            if not handed:
                break
        return total

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self._server.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:     # out of file descriptors: the listener would stay readable
                self._selector.unregister(self._server)
                self._listen_again_at = time.monotonic() + ACCEPT_PAUSE_S
                return
            if len(self._peers) >= MAX_PEERS:
                conn.close()
                self.refused += 1
                continue
            conn.setblocking(False)
            self._peers[conn] = _Peer(time.monotonic())
            self._selector.register(conn, selectors.EVENT_READ, None)

    def _read(self, conn: socket.socket) -> int:
        peer = self._peers[conn]
        try:
            data = conn.recv(1 << 18)
        except (BlockingIOError, InterruptedError):
            return 0
        except OSError:
            data = b''
        if not data:
            self._drop(conn)
            return 0
        peer.buffer += data
        try:
            return self._frames(peer)
        except TapError:
            self.malformed += 1
            self._drop(conn)
            return 0

    def _frames(self, peer: _Peer) -> int:
        buf = peer.buffer
        at = 0
        if not peer.greeted:
            if len(buf) < _HELLO.size:
                return 0
            magic, version, name_len, n_topics = _HELLO.unpack_from(buf, 0)
            if magic != MAGIC or version != VERSION:
                raise TapError('not a loop tap')
            end = _HELLO.size + name_len + n_topics
            if len(buf) < end:
                return 0
            topics = tuple(buf[_HELLO.size + name_len:end])
            if any(i >= len(LOOP_TOPICS) for i in topics):
                raise TapError('a topic index out of range')
            peer.name = bytes(buf[_HELLO.size:_HELLO.size + name_len]).decode(errors='replace')
            peer.topics = tuple(dict.fromkeys(topics))
            peer.greeted = True
            at = end
        handed = 0
        size = _FRAME.size
        on_frame = self._on_frame
        while len(buf) - at >= size:
            index, stamp, length = _FRAME.unpack_from(buf, at)
            if index not in peer.topics or length > MAX_FRAME:
                raise TapError('a frame of a topic not announced, or too long')
            end = at + size + length
            if end > len(buf):
                break
            on_frame(index, stamp, bytes(buf[at + size:end]))
            handed += 1
            at = end
        del buf[:at]
        self.frames += handed
        return handed

    def _drop(self, conn: socket.socket) -> None:
        self._selector.unregister(conn)
        self._peers.pop(conn, None)
        conn.close()

    def close(self) -> None:
        """Close every connection and the socket, and remove its file."""
        for conn in list(self._peers):
            self._drop(conn)
        if self._listen_again_at is None:
            self._selector.unregister(self._server)
        self._server.close()
        self._selector.close()
        try:
            os.unlink(self.path)
        except OSError:
            pass
