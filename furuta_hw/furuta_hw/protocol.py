"""Board protocol codec: COBS-framed, CRC-checked binary frames between PC and board.

Pure Python (standard library only, no ROS import). The wire format is specified in
``furuta_hw/PROTOCOL.md``; this module is its reference implementation.

Every frame on the wire is ``COBS(type u8 | payload | CRC-16/CCITT-FALSE u16 LE) | 0x00``.
All multi-byte fields are little-endian. Frame types:

* ``HELLO`` (PC -> board): protocol version and requested settings, sent at connect.
* ``HELLO_ACK`` (board -> PC): protocol version, status and board info.
* ``SAMPLE`` (board -> PC, 1 kHz): sequence number, encoder count, tachometer and
  potentiometer ADC codes, status flags, the DAC code in force and the command in force.
* ``COMMAND`` (PC -> board): the sequence number of the sample it answers, the DAC code
  and the enable bit.

Encoding: build a frame dataclass (its constructor validates every field) and call
:func:`encode`, which returns the bytes to write, delimiter included. Decoding: feed
whatever the port returned to a :class:`StreamDecoder`; it returns the complete valid
frames, counts everything it rejects and never raises on any input. At connect check the
board's reply with :func:`check_hello_ack`, which raises :class:`ProtocolError` with a
clear message when the board does not match.
"""

from __future__ import annotations

import binascii
import operator
import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import ClassVar, TypeAlias

#: Version of the frame layouts in this module; HELLO/HELLO_ACK carry it.
PROTOCOL_VERSION = 1
#: First four payload bytes of HELLO and HELLO_ACK in every protocol version.
MAGIC = b'FURT'

#: Frame delimiter (COBS guarantees it never occurs inside a frame).
DELIMITER = b'\x00'
#: Longest accepted COBS-encoded frame (bytes, delimiter excluded); longer runs are garbage.
MAX_ENCODED_LEN = 254
#: Longest frame before COBS (type + payload + CRC, bytes); one COBS block.
MAX_RAW_LEN = MAX_ENCODED_LEN - 1

#: Default UART rate (bit/s, 8N1); see PROTOCOL.md for the budget.
DEFAULT_BAUD = 921_600
#: Bits on the wire per byte with 8N1 framing (start + 8 data + stop).
BITS_PER_BYTE = 10

#: Board sample period (us) this stack is designed for: 1 kHz.
SAMPLE_PERIOD_US = 1000
#: Board watchdog (ms) requested by default: no valid COMMAND for this long -> output 0.
DEFAULT_WATCHDOG_MS = 50
#: Encoder counts per arm revolution: 250 pulses/rev counted x4 (quadrature).
COUNTS_PER_REV = 1000
#: Resolution of the tachometer/potentiometer ADC and of the DAC (bits).
ADC_BITS = 12
DAC_BITS = 12

#: Potentiometer ADC codes (unipolar 12-bit).
POT_MIN, POT_MAX = 0, 4095
#: Tachometer ADC codes (bipolar 12-bit over +-10 V, two's complement, 0 V = code 0).
TACH_MIN, TACH_MAX = -2048, 2047
#: DAC codes (bipolar 12-bit, lsb DAC_LSB_V, 0 V = code 0).
DAC_MIN, DAC_MAX = -2048, 2047
#: DAC (and tachometer ADC) lsb (V).
DAC_LSB_V = 10.0 / 2048

#: Sequence numbers are u32 and wrap; see :func:`seq_delta`.
SEQ_MODULUS = 1 << 32
#: ``Sample.cmd_seq`` before the first valid COMMAND of a session.
NO_COMMAND = 0xFFFF_FFFF

_U8 = (0, 0xFF)
_U16 = (0, 0xFFFF)
_U32 = (0, 0xFFFF_FFFF)
_I32 = (-(1 << 31), (1 << 31) - 1)


class FrameType(IntEnum):
    """Type byte of a frame (ASCII mnemonics, handy in hex dumps)."""

    HELLO = 0x48  # 'H', PC -> board
    HELLO_ACK = 0x68  # 'h', board -> PC
    SAMPLE = 0x53  # 'S', board -> PC
    COMMAND = 0x43  # 'C', PC -> board


class AckStatus(IntEnum):
    """``HelloAck.status``: the board's verdict on the HELLO."""

    OK = 0  # session started, SAMPLE frames follow
    VERSION_UNSUPPORTED = 1  # the board does not speak the HELLO's protocol version
    SETTINGS_REJECTED = 2  # requested sample period or watchdog not supported
    BOARD_FAULT = 3  # board self-test failed; it will not stream


class SampleFlag(IntFlag):
    """Bits of ``Sample.flags``; bits 6-7 are reserved (sent 0, ignored on receipt)."""

    AMP_ENABLED = 0x01  # amplifier enabled at the sampling instant
    WATCHDOG_TRIPPED = 0x02  # latched: no valid COMMAND for watchdog_ms; output forced to 0
    ADC_SATURATED = 0x04  # tach or pot code at an end code in this sample
    BOARD_FAULT = 0x08  # latched: amplifier/board fault; output forced to 0
    RX_ERROR = 0x10  # the board rejected >= 1 received frame since the previous sample
    TX_OVERRUN = 0x20  # >= 1 SAMPLE was not sent since the previous one (seq gap follows)


#: Bit of the COMMAND flags byte; the other bits are reserved and must be 0.
COMMAND_ENABLE = 0x01

#: Latched sample flags (cleared by a COMMAND with the enable bit clear).
LATCHED_FLAGS = SampleFlag.WATCHDOG_TRIPPED | SampleFlag.BOARD_FAULT


class ProtocolError(Exception):
    """The peer does not speak this protocol (handshake) or a frame is invalid."""


class FrameError(ProtocolError, ValueError):
    """A delimited chunk of bytes is not a valid frame (see the subclasses)."""


class FramingError(FrameError):
    """Invalid COBS, too long, or too short to hold a type byte and a CRC."""


class CrcError(FrameError):
    """The CRC does not match the frame's contents."""


class MalformedFrameError(FrameError):
    """The CRC matches but the type is unknown, the length is wrong or a field is invalid."""


# ---------------------------------------------------------------------------------------
# field validation


def _check_int(name: str, value: object, bounds: tuple[int, int]) -> int:
    """``value`` as a plain int if it is an integer (not a bool) within ``bounds``."""
    if isinstance(value, bool) or not hasattr(value, '__index__'):
        raise TypeError(f'{name} must be an integer, got {value!r}')
    v = operator.index(value)
    low, high = bounds
    if not low <= v <= high:
        raise ValueError(f'{name}={v} is outside [{low}, {high}]')
    return v


def _int(obj: object, name: str, bounds: tuple[int, int]) -> None:
    """Validate integer field ``name`` of frozen dataclass ``obj``; store it as a plain int."""
    value = getattr(obj, name)
    if type(value) is int and bounds[0] <= value <= bounds[1]:
        return  # fast path (every decoded field)
    object.__setattr__(obj, name, _check_int(name, value, bounds))


# ---------------------------------------------------------------------------------------
# frames


@dataclass(frozen=True, slots=True)
class Hello:
    """PC -> board at connect: this protocol version and the requested settings.

    A value of 0 requests the board's default. Magic and version are implicit
    (:data:`MAGIC`, :data:`PROTOCOL_VERSION`).
    """

    frame_type: ClassVar[int] = FrameType.HELLO
    #: payload layout, little-endian (PROTOCOL.md has the table)
    LAYOUT: ClassVar[struct.Struct] = struct.Struct('<4sBHH')

    #: requested sample period (us), 0 = board default
    sample_period_us: int = SAMPLE_PERIOD_US
    #: requested board watchdog (ms), 0 = board default
    watchdog_ms: int = DEFAULT_WATCHDOG_MS

    def __post_init__(self) -> None:
        _int(self, 'sample_period_us', _U16)
        _int(self, 'watchdog_ms', _U16)

    def payload(self) -> bytes:
        """Payload bytes (after the type byte, before the CRC)."""
        return self.LAYOUT.pack(MAGIC, PROTOCOL_VERSION, self.sample_period_us,
                                 self.watchdog_ms)


@dataclass(frozen=True, slots=True)
class HelloAck:
    """Board -> PC, answer to HELLO: status and what the board actually does.

    Fields describe the board even when ``status`` is not OK. Magic and version are
    implicit (a reply with another magic or version decodes as :class:`ForeignHandshake`).
    """

    frame_type: ClassVar[int] = FrameType.HELLO_ACK
    #: payload layout, little-endian (PROTOCOL.md has the table)
    LAYOUT: ClassVar[struct.Struct] = struct.Struct('<4sBBHHHBB16s')
    FIRMWARE_LEN: ClassVar[int] = 16

    #: :class:`AckStatus` value (an unknown value is kept as is)
    status: int
    #: sample period the board runs (us)
    sample_period_us: int
    #: board watchdog in force (ms)
    watchdog_ms: int
    #: encoder counts per arm revolution
    counts_per_rev: int
    #: ADC resolution (bits)
    adc_bits: int
    #: DAC resolution (bits)
    dac_bits: int
    #: firmware identification, printable ASCII, at most 16 characters
    firmware: str

    def __post_init__(self) -> None:
        _int(self, 'status', _U8)
        _int(self, 'sample_period_us', _U16)
        _int(self, 'watchdog_ms', _U16)
        _int(self, 'counts_per_rev', _U16)
        _int(self, 'adc_bits', _U8)
        _int(self, 'dac_bits', _U8)
        fw = self.firmware
        if not isinstance(fw, str):
            raise TypeError(f'firmware must be a str, got {fw!r}')
        if len(fw) > self.FIRMWARE_LEN or not all(' ' <= ch <= '~' for ch in fw):
            raise ValueError(f'firmware={fw!r} must be at most {self.FIRMWARE_LEN} '
                             'printable ASCII characters')

    def payload(self) -> bytes:
        """Payload bytes (after the type byte, before the CRC)."""
        return self.LAYOUT.pack(MAGIC, PROTOCOL_VERSION, self.status,
                                 self.sample_period_us, self.watchdog_ms,
                                 self.counts_per_rev, self.adc_bits, self.dac_bits,
                                 self.firmware.encode('ascii'))

    @property
    def status_name(self) -> str:
        """Name of ``status`` (``'UNKNOWN(n)'`` for a value this version does not know)."""
        try:
            return AckStatus(self.status).name
        except ValueError:
            return f'UNKNOWN({self.status})'


@dataclass(frozen=True, slots=True)
class Sample:
    """Board -> PC, one per sample period, sent right after the sensors are latched."""

    frame_type: ClassVar[int] = FrameType.SAMPLE
    #: payload layout, little-endian (PROTOCOL.md has the table)
    LAYOUT: ClassVar[struct.Struct] = struct.Struct('<IihHBhI')

    #: sample number since HELLO_ACK (u32, +1 per period, wraps)
    seq: int
    #: arm encoder count (signed 32-bit, x4 quadrature, 1000 counts/rev, wraps)
    encoder: int
    #: tachometer ADC code (-2048..2047, two's complement, lsb 10/2048 V)
    tach: int
    #: potentiometer ADC code (0..4095)
    pot: int
    #: :class:`SampleFlag` bits
    flags: int
    #: DAC code being output at the sampling instant (0 when disabled or tripped)
    dac_out: int
    #: ``seq`` of the COMMAND in force at the sampling instant (NO_COMMAND if none yet)
    cmd_seq: int

    def __post_init__(self) -> None:
        _int(self, 'seq', _U32)
        _int(self, 'encoder', _I32)
        _int(self, 'tach', (TACH_MIN, TACH_MAX))
        _int(self, 'pot', (POT_MIN, POT_MAX))
        _int(self, 'flags', _U8)
        _int(self, 'dac_out', (DAC_MIN, DAC_MAX))
        _int(self, 'cmd_seq', _U32)

    def payload(self) -> bytes:
        """Payload bytes (after the type byte, before the CRC)."""
        return self.LAYOUT.pack(self.seq, self.encoder, self.tach, self.pot, self.flags,
                                 self.dac_out, self.cmd_seq)

    @property
    def amp_enabled(self) -> bool:
        """Amplifier enabled at the sampling instant."""
        return bool(self.flags & SampleFlag.AMP_ENABLED)

    @property
    def watchdog_tripped(self) -> bool:
        """Board watchdog tripped (latched); the output is 0."""
        return bool(self.flags & SampleFlag.WATCHDOG_TRIPPED)

    @property
    def adc_saturated(self) -> bool:
        """A tachometer or potentiometer code is at an end of its range."""
        return bool(self.flags & SampleFlag.ADC_SATURATED)

    @property
    def board_fault(self) -> bool:
        """Board/amplifier fault (latched); the output is 0."""
        return bool(self.flags & SampleFlag.BOARD_FAULT)

    @property
    def rx_error(self) -> bool:
        """The board rejected at least one received frame since the previous sample."""
        return bool(self.flags & SampleFlag.RX_ERROR)

    @property
    def tx_overrun(self) -> bool:
        """The board could not send at least one SAMPLE since the previous one."""
        return bool(self.flags & SampleFlag.TX_OVERRUN)


@dataclass(frozen=True, slots=True)
class Command:
    """PC -> board: the DAC code to apply at once and hold, answering sample ``seq``."""

    frame_type: ClassVar[int] = FrameType.COMMAND
    #: payload layout, little-endian (PROTOCOL.md has the table)
    LAYOUT: ClassVar[struct.Struct] = struct.Struct('<IhB')

    #: ``Sample.seq`` of the sample this command was computed from (u32)
    seq: int
    #: DAC code (-2048..2047, lsb 10/2048 V); the board outputs 0 unless ``enable``
    dac: int
    #: amplifier enable; False disables it, outputs 0 and clears latched faults
    enable: bool

    def __post_init__(self) -> None:
        _int(self, 'seq', _U32)
        _int(self, 'dac', (DAC_MIN, DAC_MAX))
        if not isinstance(self.enable, bool):
            raise TypeError(f'enable must be a bool, got {self.enable!r}')

    def payload(self) -> bytes:
        """Payload bytes (after the type byte, before the CRC)."""
        return self.LAYOUT.pack(self.seq, self.dac, COMMAND_ENABLE if self.enable else 0)

    @classmethod
    def stop(cls, seq: int) -> Command:
        """Output 0 V with the amplifier disabled (also clears latched faults)."""
        return cls(seq, 0, False)


@dataclass(frozen=True, slots=True)
class ForeignHandshake:
    """A HELLO or HELLO_ACK with a valid CRC but another magic or protocol version.

    Only the frozen prefix (magic, version) of such a frame can be read; the rest is kept
    raw. Encoding one is for tests and emulators of mismatched peers.
    """

    #: the frozen prefix of HELLO/HELLO_ACK payloads in every version: magic, u8 version
    PREFIX: ClassVar[struct.Struct] = struct.Struct('<4sB')

    #: FrameType.HELLO or FrameType.HELLO_ACK
    frame_type: int
    #: the peer's 4 magic bytes
    magic: bytes
    #: the peer's protocol version
    protocol_version: int
    #: the payload after magic and version, undecoded
    rest: bytes = b''

    def __post_init__(self) -> None:
        if self.frame_type not in (FrameType.HELLO, FrameType.HELLO_ACK):
            raise ValueError(f'frame_type={self.frame_type!r} is not HELLO or HELLO_ACK')
        if not isinstance(self.magic, bytes) or len(self.magic) != 4:
            raise ValueError(f'magic={self.magic!r} must be 4 bytes')
        _int(self, 'protocol_version', _U8)
        if not isinstance(self.rest, bytes):
            raise TypeError(f'rest must be bytes, got {self.rest!r}')
        if self.magic == MAGIC and self.protocol_version == PROTOCOL_VERSION:
            raise ValueError("magic and version are this protocol's own: not foreign")
        if 5 + len(self.rest) + 3 > MAX_RAW_LEN:
            raise ValueError(f'rest is {len(self.rest)} bytes, too long for one frame')

    def payload(self) -> bytes:
        """Payload bytes (after the type byte, before the CRC)."""
        return self.PREFIX.pack(self.magic, self.protocol_version) + self.rest


#: Any decoded frame.
Frame: TypeAlias = Hello | HelloAck | Sample | Command | ForeignHandshake

_PAYLOAD_LEN: dict[int, int] = {
    FrameType.HELLO: Hello.LAYOUT.size,
    FrameType.HELLO_ACK: HelloAck.LAYOUT.size,
    FrameType.SAMPLE: Sample.LAYOUT.size,
    FrameType.COMMAND: Command.LAYOUT.size,
}


def wire_size(frame_type: FrameType) -> int:
    """Bytes on the wire for one frame of ``frame_type``: type, payload, CRC, COBS, 0x00."""
    raw = 1 + _PAYLOAD_LEN[frame_type] + 2
    return raw + 1 + 1  # COBS adds exactly one byte below 254 bytes; then the delimiter


#: Wire bytes per SAMPLE (24) and per COMMAND (12) frame.
SAMPLE_WIRE_BYTES = wire_size(FrameType.SAMPLE)
COMMAND_WIRE_BYTES = wire_size(FrameType.COMMAND)


def link_load(baud: int = DEFAULT_BAUD, rate_hz: float = 1e6 / SAMPLE_PERIOD_US
              ) -> tuple[float, float]:
    """Fraction of the UART's capacity used (board -> PC, PC -> board) at ``rate_hz``.

    One SAMPLE and one COMMAND per period, 10 bits per byte (8N1).
    """
    if baud <= 0 or rate_hz <= 0:
        raise ValueError(f'baud={baud} and rate_hz={rate_hz} must be > 0')
    return (SAMPLE_WIRE_BYTES * BITS_PER_BYTE * rate_hz / baud,
            COMMAND_WIRE_BYTES * BITS_PER_BYTE * rate_hz / baud)


# ---------------------------------------------------------------------------------------
# CRC and COBS


def crc16(data: bytes | bytearray) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0."""
    return binascii.crc_hqx(data, 0xFFFF)


def cobs_encode(data: bytes | bytearray) -> bytes:
    """COBS-encode ``data`` (the result contains no 0x00; no delimiter appended)."""
    out = bytearray()
    segments = bytes(data).split(b'\x00')
    last = len(segments) - 1
    for i, seg in enumerate(segments):
        while len(seg) >= 254:
            out.append(0xFF)
            out += seg[:254]
            seg = seg[254:]
            if not seg and i == last:
                return bytes(out)
        out.append(len(seg) + 1)
        out += seg
    return bytes(out)


def cobs_decode(data: bytes | bytearray) -> bytes:
    """Decode one COBS block sequence (no delimiter); raise FramingError if invalid."""
    if 0 in data:
        raise FramingError('0x00 inside a COBS frame')
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        end = i + code
        if end > n:
            raise FramingError(f'COBS code {code} at offset {i} runs past the end ({n} bytes)')
        out += data[i + 1:end]
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def frame_bytes(frame_type: int, payload: bytes | bytearray) -> bytes:
    """Frame any type byte and payload with a valid CRC: the bytes to write, 0x00 included.

    Low level; :func:`encode` is the normal entry point. Also for fault injection.
    """
    _check_int('frame_type', frame_type, (1, 0xFF))
    body = bytes((frame_type,)) + bytes(payload)
    if len(body) + 2 > MAX_RAW_LEN:
        raise ValueError(f'frame of {len(body) + 2} bytes exceeds {MAX_RAW_LEN}')
    return cobs_encode(body + crc16(body).to_bytes(2, 'little')) + DELIMITER


def encode(frame: Frame) -> bytes:
    """The bytes to write for ``frame`` (COBS-encoded, CRC appended, delimiter included)."""
    return frame_bytes(frame.frame_type, frame.payload())


def _decode_body(frame_type: int, payload: bytes) -> Frame:
    """Frame from its type byte and payload (CRC already checked)."""
    try:
        if frame_type == FrameType.SAMPLE:
            if len(payload) == Sample.LAYOUT.size:
                return Sample(*Sample.LAYOUT.unpack(payload))
        elif frame_type == FrameType.COMMAND:
            if len(payload) == Command.LAYOUT.size:
                seq, dac, flags = Command.LAYOUT.unpack(payload)
                if flags & ~COMMAND_ENABLE:
                    raise MalformedFrameError(f'COMMAND reserved flag bits set: 0x{flags:02x}')
                return Command(seq, dac, bool(flags))
        elif frame_type in (FrameType.HELLO, FrameType.HELLO_ACK):
            if len(payload) >= 5:
                magic, version = ForeignHandshake.PREFIX.unpack_from(payload)
                if magic != MAGIC or version != PROTOCOL_VERSION:
                    return ForeignHandshake(frame_type, magic, version, payload[5:])
            if frame_type == FrameType.HELLO and len(payload) == Hello.LAYOUT.size:
                _, _, period, watchdog = Hello.LAYOUT.unpack(payload)
                return Hello(period, watchdog)
            if frame_type == FrameType.HELLO_ACK and len(payload) == HelloAck.LAYOUT.size:
                _, _, status, period, watchdog, cpr, adc, dac, raw_fw = \
                    HelloAck.LAYOUT.unpack(payload)
                fw = raw_fw.rstrip(b'\x00')
                if 0 in fw:
                    raise MalformedFrameError('HELLO_ACK firmware has a 0x00 before its end')
                return HelloAck(status, period, watchdog, cpr, adc, dac, fw.decode('ascii'))
        else:
            raise MalformedFrameError(f'unknown frame type 0x{frame_type:02x}')
    except (ValueError, TypeError, struct.error) as exc:
        if isinstance(exc, MalformedFrameError):
            raise
        raise MalformedFrameError(f'{_type_name(frame_type)}: {exc}') from None
    raise MalformedFrameError(f'{_type_name(frame_type)} payload of {len(payload)} bytes')


def _type_name(frame_type: int) -> str:
    try:
        return FrameType(frame_type).name
    except ValueError:
        return f'type 0x{frame_type:02x}'


def decode_frame(chunk: bytes | bytearray) -> Frame:
    """Decode one COBS-encoded frame without its delimiter; raise a FrameError if invalid."""
    if not chunk:
        raise FramingError('empty frame')
    if len(chunk) > MAX_ENCODED_LEN:
        raise FramingError(f'frame of {len(chunk)} bytes exceeds {MAX_ENCODED_LEN}')
    raw = cobs_decode(chunk)
    if len(raw) < 3:
        raise FramingError(f'frame of {len(raw)} bytes is shorter than type + CRC')
    body = raw[:-2]
    if crc16(body) != raw[-2] | raw[-1] << 8:
        raise CrcError(f'CRC mismatch in a {len(raw)}-byte frame')
    return _decode_body(body[0], body[1:])


# ---------------------------------------------------------------------------------------
# stream decoder


@dataclass(frozen=True, slots=True)
class DecoderStats:
    """Snapshot of a :class:`StreamDecoder`'s counters (counts and bytes)."""

    frames_ok: int
    framing_errors: int
    crc_errors: int
    malformed: int
    bytes_received: int
    bytes_discarded: int

    @property
    def errors(self) -> int:
        """All rejected frames: framing + CRC + malformed."""
        return self.framing_errors + self.crc_errors + self.malformed


class StreamDecoder:
    """Incremental decoder of a byte stream: ``feed(bytes) -> list of frames``.

    Never raises on any input. A rejected frame costs the bytes up to and including the
    next delimiter; decoding resumes right after it. Counters:

    * ``frames_ok`` - frames returned
    * ``framing_errors`` - bad COBS, shorter than type + CRC, or longer than
      MAX_ENCODED_LEN (a delimiter-less run is counted once and dropped up to the next
      delimiter, so the buffer stays bounded)
    * ``crc_errors`` - CRC mismatch
    * ``malformed`` - valid CRC but unknown type, wrong length or invalid field
    * ``bytes_received``, ``bytes_discarded`` - bytes fed, bytes not part of a returned
      frame (including idle delimiters); ``bytes_received == bytes_discarded +
      bytes of returned frames + pending``.

    The first chunk after opening a port is usually the tail of a frame and counts as
    one error; call :meth:`reset_stats` after the handshake if that matters.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._discarding = False
        self.frames_ok = 0
        self.framing_errors = 0
        self.crc_errors = 0
        self.malformed = 0
        self.bytes_received = 0
        self.bytes_discarded = 0

    @property
    def pending(self) -> int:
        """Bytes buffered after the last delimiter (an incomplete frame)."""
        return len(self._buf)

    def reset(self) -> None:
        """Drop the incomplete frame buffered so far (e.g. after reopening the port)."""
        self.bytes_discarded += len(self._buf)
        self._buf = bytearray()
        self._discarding = False

    def reset_stats(self) -> None:
        """Zero every counter (the buffered bytes are kept and not counted as received)."""
        self.frames_ok = self.framing_errors = self.crc_errors = self.malformed = 0
        self.bytes_received = len(self._buf)
        self.bytes_discarded = 0

    def stats(self) -> DecoderStats:
        """Snapshot of the counters."""
        return DecoderStats(self.frames_ok, self.framing_errors, self.crc_errors,
                            self.malformed, self.bytes_received, self.bytes_discarded)

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        """Consume ``data``; return the frames it completed, oldest first."""
        if isinstance(data, memoryview):
            data = data.tobytes()
        n = len(data)
        if n == 0:
            return []
        self.bytes_received += n
        if 0 not in data:
            if self._discarding:
                self.bytes_discarded += n
            else:
                self._buf += data
                if len(self._buf) > MAX_ENCODED_LEN:
                    self._overflow()
            return []
        buf = self._buf
        buf += data
        chunks = buf.split(b'\x00')
        self._buf = chunks.pop()
        frames: list[Frame] = []
        start = 0
        if self._discarding:
            self.bytes_discarded += len(chunks[0]) + 1
            self._discarding = False
            start = 1
        for i in range(start, len(chunks)):
            chunk = chunks[i]
            if not chunk:
                self.bytes_discarded += 1
                continue
            try:
                frame = decode_frame(chunk)
            except FramingError:
                self.framing_errors += 1
            except CrcError:
                self.crc_errors += 1
            except MalformedFrameError:
                self.malformed += 1
            else:
                self.frames_ok += 1
                frames.append(frame)
                continue
            self.bytes_discarded += len(chunk) + 1
        if len(self._buf) > MAX_ENCODED_LEN:
            self._overflow()
        return frames

    def _overflow(self) -> None:
        self.framing_errors += 1
        self.bytes_discarded += len(self._buf)
        self._buf = bytearray()
        self._discarding = True


# ---------------------------------------------------------------------------------------
# handshake and sequence numbers


def is_hello_reply(frame: Frame) -> bool:
    """True for a frame that answers a HELLO (a HelloAck, ours or a foreign one)."""
    return isinstance(frame, HelloAck) or (
        isinstance(frame, ForeignHandshake) and frame.frame_type == FrameType.HELLO_ACK)


def check_hello_ack(frame: Frame, *, sample_period_us: int | None = SAMPLE_PERIOD_US,
                    watchdog_ms: int | None = None,
                    counts_per_rev: int | None = COUNTS_PER_REV,
                    adc_bits: int | None = ADC_BITS,
                    dac_bits: int | None = DAC_BITS) -> HelloAck:
    """Return ``frame`` if it is a HELLO_ACK of a matching board, else raise ProtocolError.

    Checks magic, protocol version, status and (unless None) sample period (us), watchdog
    (ms), encoder counts/rev and ADC/DAC bits. The message says what differs and what to do.
    """
    doc = 'see furuta_hw/PROTOCOL.md'
    if isinstance(frame, ForeignHandshake):
        if frame.frame_type == FrameType.HELLO:
            raise ProtocolError(
                f"expected the board's HELLO_ACK but received a HELLO (magic {frame.magic!r},"
                f' version {frame.protocol_version}): is the serial port looped back?')
        if frame.magic != MAGIC:
            raise ProtocolError(
                f'the device answered HELLO with magic {frame.magic!r}, expected {MAGIC!r}: '
                f'it is not a Furuta board (wrong port?); {doc}')
        raise ProtocolError(
            f'board protocol version mismatch: the board speaks Furuta board protocol '
            f'v{frame.protocol_version}, this driver speaks v{PROTOCOL_VERSION}; flash '
            f'firmware for protocol v{PROTOCOL_VERSION} or use a driver for '
            f'v{frame.protocol_version} ({doc})')
    if isinstance(frame, Hello):
        raise ProtocolError("expected the board's HELLO_ACK but received a HELLO: "
                            'is the serial port looped back?')
    if not isinstance(frame, HelloAck):
        raise ProtocolError(f'expected HELLO_ACK, got {_type_name(frame.frame_type)}')
    who = f'board firmware {frame.firmware!r}'
    if frame.status != AckStatus.OK:
        hints: dict[int, str] = {
            AckStatus.VERSION_UNSUPPORTED: 'it does not support this protocol version',
            AckStatus.SETTINGS_REJECTED: (
                f'it cannot run the requested settings (board: sample period '
                f'{frame.sample_period_us} us, watchdog {frame.watchdog_ms} ms)'),
            AckStatus.BOARD_FAULT: 'its self-test failed; check the amplifier and supply',
        }
        hint = hints.get(frame.status, 'status unknown to this driver')
        raise ProtocolError(f'{who} refused the HELLO with status {frame.status_name}: {hint}')
    wanted: list[tuple[str, int | None, int, str]] = [
        ('sample period', sample_period_us, frame.sample_period_us, 'us'),
        ('watchdog', watchdog_ms, frame.watchdog_ms, 'ms'),
        ('encoder resolution', counts_per_rev, frame.counts_per_rev, 'counts/rev'),
        ('ADC resolution', adc_bits, frame.adc_bits, 'bits'),
        ('DAC resolution', dac_bits, frame.dac_bits, 'bits'),
    ]
    for name, want, got, unit in wanted:
        if want is not None and got != want:
            raise ProtocolError(f'{who} reports {name} {got} {unit}, this driver needs '
                                f'{want} {unit}; fix the board configuration or the driver '
                                f'parameters')
    return frame


def seq_delta(newer: int, older: int) -> int:
    """Signed difference ``newer - older`` of two u32 sequence numbers, in [-2^31, 2^31)."""
    return (newer - older + (1 << 31)) % SEQ_MODULUS - (1 << 31)


__all__ = [
    'ADC_BITS', 'COMMAND_ENABLE', 'COMMAND_WIRE_BYTES', 'COUNTS_PER_REV', 'DAC_BITS',
    'DAC_LSB_V', 'DAC_MAX', 'DAC_MIN', 'DEFAULT_BAUD', 'DEFAULT_WATCHDOG_MS', 'DELIMITER',
    'LATCHED_FLAGS', 'MAGIC', 'MAX_ENCODED_LEN', 'MAX_RAW_LEN', 'NO_COMMAND', 'POT_MAX',
    'POT_MIN', 'PROTOCOL_VERSION', 'SAMPLE_PERIOD_US', 'SAMPLE_WIRE_BYTES', 'SEQ_MODULUS',
    'TACH_MAX', 'TACH_MIN', 'BITS_PER_BYTE',
    'AckStatus', 'Command', 'CrcError', 'DecoderStats', 'ForeignHandshake', 'Frame',
    'FrameError', 'FrameType', 'FramingError', 'Hello', 'HelloAck', 'MalformedFrameError',
    'ProtocolError', 'Sample', 'SampleFlag', 'StreamDecoder',
    'check_hello_ack', 'cobs_decode', 'cobs_encode', 'crc16', 'decode_frame', 'encode',
    'frame_bytes', 'is_hello_reply', 'link_load', 'seq_delta', 'wire_size',
]
