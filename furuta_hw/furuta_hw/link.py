"""The PC end of the serial link to the board: open, handshake, read frames, send (no ROS).

:class:`BoardLink` wraps a pyserial port. It opens the port exclusively (a second driver
on the same port is refused as busy), speaks the session start of ``PROTOCOL.md`` (``00``,
HELLO, wait 200 ms for HELLO_ACK, 5 tries, :func:`~furuta_hw.protocol.check_hello_ack`),
then reads with ``select`` + ``os.read`` (one call returns every frame that has arrived)
and writes without blocking: a frame that cannot be written at once is dropped and
counted, so a stalled board never blocks the caller. Every failure is one of the
:class:`DriverError` types below, with a message naming the port and what to do.

Threads: one thread reads (:meth:`BoardLink.read`, :meth:`BoardLink.handshake`), any
thread may send, close or ask for the counters. One lock guards the port, its file
descriptor, the decoder and the counters; the wait for data (``select``) runs outside it,
and a read finds out under it whether the port was closed (or closed and opened again:
the descriptor number may have been reused) while it waited: then LinkLost, never a read
of someone else's file.
"""

from __future__ import annotations

import array
import errno
import fcntl
import os
import select
import termios
import threading
import time
from collections.abc import Callable

import serial

from furuta_core.errors import FurutaError

from .protocol import (
    DecoderStats,
    Frame,
    Hello,
    HelloAck,
    ProtocolError,
    StreamDecoder,
    check_hello_ack,
    encode,
    is_hello_reply,
)

#: HELLO retries and the wait for each HELLO_ACK (PROTOCOL.md, "Session").
HELLO_TRIES = 5
HELLO_TIMEOUT = 0.2


class DriverError(FurutaError):
    """The driver cannot talk to the board; the message says why and what to do."""


class PortError(DriverError):
    """The serial port is missing, busy, not accessible or not a serial device."""


class HandshakeError(DriverError):
    """The board did not answer the HELLO (no reply within the retries)."""


class BoardRefused(DriverError):
    """The device answered but is not a matching board (version, settings, resolution)."""


class LinkLost(DriverError):
    """The port went away while in use (unplugged, device reset, emulator gone)."""


def _port_error(port: str, exc: BaseException) -> PortError:
    code = getattr(exc, 'errno', None)
    if code is None and exc.args and isinstance(exc.args[0], int):
        code = exc.args[0]
    if code == errno.ENOENT:
        why = ('does not exist: is the board plugged in and powered? Set the port '
               'parameter (-p port:=/dev/ttyUSB0) or start `furuta board-emulator`')
    elif code in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EBUSY):
        why = ('is busy: another process holds it (a second driver, a serial terminal, '
               'ModemManager); stop it (`fuser -v PORT` names it) and retry')
    elif code in (errno.EACCES, errno.EPERM):
        why = ('is not accessible (permission denied): add your user to the dialout group '
               'or fix the udev rule')
    elif code in (errno.ENOTTY, errno.EINVAL):
        why = 'is not a serial device'
    else:
        why = f'cannot be opened: {exc}'
    return PortError(f'serial port {port} {why}'.replace('PORT', port))


class BoardLink:
    """One serial port to one board: frames in, frames out, counters."""

    def __init__(self, port: str, baud: int,
                 clock_ns: Callable[[], int] = time.time_ns) -> None:
        self.port = port
        self.baud = baud
        self._clock_ns = clock_ns
        self._serial: serial.Serial | None = None
        self._fd = -1
        #: +1 at every open and close: a read that waited on a descriptor checks it
        self._generation = 0
        self._lock = threading.Lock()
        self.decoder = StreamDecoder()
        self._pending: list[Frame] = []
        self._past = [0, 0, 0, 0, 0]  # frames_ok, framing, crc, malformed, discarded (closed)
        #: frames that could not be written at once (dropped, the board's buffer was full)
        self.send_overruns = 0
        #: frames written
        self.frames_sent = 0

    # --- open / close ---------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        """True while the port is open."""
        return self._serial is not None

    def open(self) -> None:
        """Open the port exclusively (raises PortError with the reason)."""
        self.close()
        try:
            ser = serial.Serial(self.port, self.baud, timeout=0, write_timeout=0,
                                exclusive=True)
        except (serial.SerialException, OSError) as exc:
            raise _port_error(self.port, exc) from None
        except ValueError as exc:
            raise PortError(f'serial port {self.port}: {exc}') from None
        try:
            ser.set_low_latency_mode(True)   # FTDI/USB serial; ptys and CDC-ACM refuse it
        except (OSError, ValueError, AttributeError, NotImplementedError):
            pass
        with self._lock:
            self._serial = ser
            self._fd = ser.fileno()
            self._generation += 1
            self.decoder = StreamDecoder()
            self._pending = []

    def close(self) -> None:
        """Close the port (idempotent, any thread); the decoder's counts go to the totals.

        Under the lock: no write is half done on the descriptor when it closes, and a read
        waiting on it sees the change (LinkLost).
        """
        with self._lock:
            ser, self._serial = self._serial, None
            if ser is None:
                return
            self._bank()
            self.decoder = StreamDecoder()
            self._fd = -1
            self._generation += 1
            try:
                ser.close()
            except (serial.SerialException, OSError):
                pass

    # --- session --------------------------------------------------------------------

    def handshake(self, hello: Hello, *, counts_per_rev: int | None,
                  tries: int = HELLO_TRIES, reply_timeout: float = HELLO_TIMEOUT,
                  should_stop: Callable[[], bool] = lambda: False) -> HelloAck:
        """Send ``00`` + HELLO until a HELLO_ACK arrives; check it; return it.

        Raises HandshakeError (no answer), BoardRefused (mismatch) or LinkLost.
        SAMPLE frames of an earlier session are ignored; frames after the HELLO_ACK are
        kept for the next :meth:`read`.
        """
        with self._lock:
            ser = self._require()
            try:
                ser.reset_input_buffer()
            except (serial.SerialException, OSError) as exc:
                raise LinkLost(f'serial port {self.port} failed: {exc}') from None
            self.decoder.reset()
            self._bank()
            self._pending = []
        for _ in range(tries):
            self._write(b'\x00' + encode(hello))
            deadline = time.monotonic() + reply_timeout
            while time.monotonic() < deadline:
                if should_stop():
                    raise HandshakeError('interrupted')
                frames, _ = self._read_raw(max(0.0, deadline - time.monotonic()))
                for i, frame in enumerate(frames):
                    if not is_hello_reply(frame):
                        continue
                    try:
                        ack = check_hello_ack(frame, sample_period_us=hello.sample_period_us,
                                              watchdog_ms=hello.watchdog_ms,
                                              counts_per_rev=counts_per_rev)
                    except ProtocolError as exc:
                        raise BoardRefused(f'board on {self.port} refused: {exc}') from None
                    with self._lock:
                        self._pending = frames[i + 1:]
                        # garbage before the session is not an error
                        self.decoder.reset_stats()
                    return ack
        raise HandshakeError(
            f'no HELLO_ACK from {self.port} at {self.baud} bit/s after {tries} HELLOs '
            f'({tries * reply_timeout:g} s): check that the board is powered and runs Furuta '
            'protocol firmware, and the port and baud parameters')

    # --- I/O ------------------------------------------------------------------------

    def read(self, timeout: float) -> tuple[list[Frame], int]:
        """Frames that have arrived (waits up to ``timeout`` s) and their arrival time (ns).

        Raises LinkLost when the device has gone.
        """
        with self._lock:
            if self._pending:
                frames, self._pending = self._pending, []
                return frames, self._clock_ns()
        return self._read_raw(timeout)

    def _read_raw(self, timeout: float) -> tuple[list[Frame], int]:
        with self._lock:
            fd, generation = self._fd, self._generation
        if fd < 0:
            raise LinkLost(f'serial port {self.port} is closed')
        try:
            ready, _, _ = select.select([fd], [], [], timeout)
        except (OSError, ValueError) as exc:
            self._raise_if_closed(generation)
            raise LinkLost(f'serial port {self.port} failed: {exc}') from None
        with self._lock:
            if generation != self._generation:
                raise LinkLost(f'serial port {self.port} is closed')
            if not ready:
                return [], self._clock_ns()
            try:
                data = os.read(fd, 4096)
            except BlockingIOError:
                return [], self._clock_ns()
            except (OSError, ValueError) as exc:
                raise LinkLost(f'serial port {self.port} failed: {exc}') from None
            arrival = self._clock_ns()
            if not data:
                raise LinkLost(f'serial port {self.port} was disconnected (hang-up)')
            return self.decoder.feed(data), arrival

    def _raise_if_closed(self, generation: int) -> None:
        """LinkLost 'closed' if the port was closed while select waited (EBADF then)."""
        with self._lock:
            if generation != self._generation:
                raise LinkLost(f'serial port {self.port} is closed') from None

    def send(self, frame: Frame) -> bool:
        """Write one frame without blocking; False if it was dropped (buffer full).

        Raises LinkLost when the device has gone.
        """
        return self._write(encode(frame))

    def _write(self, data: bytes) -> bool:
        with self._lock:
            fd = self._fd
            if fd < 0:
                raise LinkLost(f'serial port {self.port} is closed')
            try:
                n = os.write(fd, data)
            except BlockingIOError:
                n = 0
            except OSError as exc:
                raise LinkLost(f'serial port {self.port} failed: {exc}') from None
            if n < len(data):
                self.send_overruns += 1
                return False
            self.frames_sent += 1
            return True

    def wait_sent(self, deadline: float) -> bool:
        """Wait until the kernel has sent every byte written (its output queue is empty),
        at most until ``deadline`` (time.monotonic()); True if it has.

        Polls TIOCOUTQ instead of tcdrain(), which has no timeout.
        """
        fd = self._fd
        queued = array.array('i', [0])
        while fd >= 0:
            try:
                fcntl.ioctl(fd, termios.TIOCOUTQ, queued, True)
            except OSError:
                return False
            if queued[0] == 0:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.0002)
        return False

    def _require(self) -> serial.Serial:
        if self._serial is None:
            raise LinkLost(f'serial port {self.port} is closed')
        return self._serial

    # --- counters -------------------------------------------------------------------

    def _bank(self) -> None:
        """Move the decoder's counts into the totals and zero them (lock held)."""
        s = self.decoder.stats()
        for i, v in enumerate((s.frames_ok, s.framing_errors, s.crc_errors, s.malformed,
                               s.bytes_discarded)):
            self._past[i] += v
        self.decoder.reset_stats()

    def stats(self) -> DecoderStats:
        """Decoder counters over every session of this link (bytes_received: this one)."""
        with self._lock:
            s = self.decoder.stats()
            p = list(self._past)
        return DecoderStats(frames_ok=p[0] + s.frames_ok, framing_errors=p[1] + s.framing_errors,
                            crc_errors=p[2] + s.crc_errors, malformed=p[3] + s.malformed,
                            bytes_received=s.bytes_received,
                            bytes_discarded=p[4] + s.bytes_discarded)
