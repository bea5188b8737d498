"""Board protocol codec (furuta_hw.protocol): round trips, golden bytes, fuzzing, handshake."""

from __future__ import annotations

import ast
import itertools
import re
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from furuta_hw import protocol as p
from furuta_hw.protocol import (
    MAGIC,
    PROTOCOL_VERSION,
    AckStatus,
    Command,
    ForeignHandshake,
    Frame,
    FrameType,
    Hello,
    HelloAck,
    ProtocolError,
    Sample,
    SampleFlag,
    StreamDecoder,
    encode,
)

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL_MD = ROOT / 'furuta_hw' / 'PROTOCOL.md'
PROTOCOL_PY = ROOT / 'furuta_hw' / 'furuta_hw' / 'protocol.py'

FUZZ = settings(max_examples=300, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


# ---------------------------------------------------------------------------------------
# references and strategies


def ref_crc16(data: bytes) -> int:
    """Bitwise CRC-16/CCITT-FALSE, independent of binascii."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFF_FFFF)
i32 = st.integers(-(1 << 31), (1 << 31) - 1)
code12 = st.integers(-2048, 2047)
small = st.integers(-3, 3)  # small values: many zero bytes, so many COBS code bytes

samples = st.builds(Sample, seq=u32, encoder=st.one_of(i32, small), tach=code12,
                    pot=st.integers(0, 4095), flags=u8, dac_out=code12,
                    cmd_seq=st.one_of(u32, st.just(p.NO_COMMAND)))
commands = st.builds(Command, seq=u32, dac=code12, enable=st.booleans())
hellos = st.builds(Hello, sample_period_us=u16, watchdog_ms=u16)
firmware = st.text(alphabet=st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=16)
acks = st.builds(HelloAck, status=u8, sample_period_us=u16, watchdog_ms=u16,
                 counts_per_rev=u16, adc_bits=u8, dac_bits=u8, firmware=firmware)
foreigns = st.tuples(st.sampled_from([FrameType.HELLO, FrameType.HELLO_ACK]),
                     st.binary(min_size=4, max_size=4) | st.just(MAGIC), u8,
                     st.binary(max_size=60)).filter(
    lambda t: (t[1], t[2]) != (MAGIC, PROTOCOL_VERSION)).map(lambda t: ForeignHandshake(*t))
FRAME_STRATEGIES = {'hello': hellos, 'hello_ack': acks, 'sample': samples,
                    'command': commands, 'foreign': foreigns}
frames = st.one_of(*FRAME_STRATEGIES.values())
#: delimiter-free runs of bytes, some longer than any frame
runs = st.one_of(st.binary(max_size=30), st.binary(min_size=260, max_size=600)).map(
    lambda b: b.replace(b'\x00', b''))
garbage = st.one_of(st.binary(max_size=300), runs, st.tuples(runs, st.binary(max_size=40)).map(
    lambda t: t[0] + b'\x00' + t[1]))


def split_at(data: bytes, cuts: list[int]) -> list[bytes]:
    """``data`` cut at the given positions (taken modulo its length), in order."""
    points = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    return [data[a:b] for a, b in itertools.pairwise(points)]


def feed_all(dec: StreamDecoder, pieces: list[bytes]) -> list[Frame]:
    out: list[Frame] = []
    for piece in pieces:
        out += dec.feed(piece)
        assert dec.pending <= p.MAX_ENCODED_LEN
    return out


def check_yielded(stream: bytes, out: list[Frame], dec: StreamDecoder) -> None:
    """Every yielded frame is in the stream, as a whole delimited piece, and passes the CRC
    (checked with the bitwise reference); the byte accounting adds up."""
    pieces = stream.split(b'\x00')[:-1]
    for frame in out:
        wire = encode(frame)
        assert wire[:-1] in pieces
        raw = p.cobs_decode(wire[:-1])
        assert ref_crc16(raw[:-2]) == int.from_bytes(raw[-2:], 'little')
    assert dec.frames_ok == len(out)
    assert dec.bytes_received == len(stream)
    assert dec.bytes_received == (dec.bytes_discarded + sum(len(encode(f)) for f in out)
                                  + dec.pending)
    assert dec.pending <= p.MAX_ENCODED_LEN


# ---------------------------------------------------------------------------------------
# CRC and COBS


def test_crc16_is_ccitt_false() -> None:
    assert p.crc16(b'123456789') == 0x29B1
    assert ref_crc16(b'123456789') == 0x29B1


@given(st.binary(max_size=300))
def test_crc16_matches_bitwise_reference(data: bytes) -> None:
    assert p.crc16(data) == ref_crc16(data)


# The examples of the COBS article (Cheshire & Baker; Wikipedia's table).
_SEQ = bytes(range(1, 256))
COBS_VECTORS = [
    (b'\x00', b'\x01\x01'),
    (b'\x00\x00', b'\x01\x01\x01'),
    (b'\x00\x11\x00', b'\x01\x02\x11\x01'),
    (b'\x11\x22\x00\x33', b'\x03\x11\x22\x02\x33'),
    (b'\x11\x22\x33\x44', b'\x05\x11\x22\x33\x44'),
    (b'\x11\x00\x00\x00', b'\x02\x11\x01\x01\x01'),
    (_SEQ[:254], b'\xff' + _SEQ[:254]),
    (b'\x00' + _SEQ[:254], b'\x01\xff' + _SEQ[:254]),
    (_SEQ, b'\xff' + _SEQ[:254] + b'\x02\xff'),
    (_SEQ[1:] + b'\x00', b'\xff' + _SEQ[1:] + b'\x01\x01'),
    (_SEQ[2:] + b'\x00\x01', b'\xfe' + _SEQ[2:] + b'\x02\x01'),
]


@pytest.mark.parametrize(('plain', 'coded'), COBS_VECTORS)
def test_cobs_reference_vectors(plain: bytes, coded: bytes) -> None:
    assert p.cobs_encode(plain) == coded
    assert p.cobs_decode(coded) == plain


@given(st.binary(max_size=700))
def test_cobs_round_trip(data: bytes) -> None:
    coded = p.cobs_encode(data)
    assert 0 not in coded
    assert p.cobs_decode(coded) == data
    if len(data) < 254:
        assert len(coded) == len(data) + 1


@pytest.mark.parametrize('bad', [b'\x00', b'\x05\x01', b'\x02\x00', b'\x03\x11'])
def test_cobs_decode_rejects_invalid(bad: bytes) -> None:
    with pytest.raises(p.FramingError):
        p.cobs_decode(bad)


# ---------------------------------------------------------------------------------------
# frames: round trip, golden bytes, sizes, validation


@pytest.mark.parametrize('name', sorted(FRAME_STRATEGIES))
@given(data=st.data())
def test_round_trip_every_frame_type(name: str, data: st.DataObject) -> None:
    frame = data.draw(FRAME_STRATEGIES[name])
    wire = encode(frame)
    assert wire.endswith(b'\x00') and 0 not in wire[:-1]
    assert p.decode_frame(wire[:-1]) == frame
    dec = StreamDecoder()
    assert dec.feed(wire) == [frame]
    assert (dec.frames_ok, dec.stats().errors, dec.bytes_discarded) == (1, 0, 0)
    if not isinstance(frame, ForeignHandshake):
        assert len(wire) == p.wire_size(FrameType(frame.frame_type))


GOLDEN: list[tuple[Frame, str, str]] = [
    (Hello(sample_period_us=1000, watchdog_ms=50),
     '48 46 55 52 54 01 e8 03 32 00 7d 32',
     '0a 48 46 55 52 54 01 e8 03 32 03 7d 32 00'),
    (HelloAck(status=0, sample_period_us=1000, watchdog_ms=50, counts_per_rev=1000,
              adc_bits=12, dac_bits=12, firmware='furuta-fw 1.0.0'),
     '68 46 55 52 54 01 00 e8 03 32 00 e8 03 0c 0c 66 75 72 75 74 61 2d 66 77 20 31 2e 30 '
     '2e 30 00 18 97',
     '07 68 46 55 52 54 01 04 e8 03 32 14 e8 03 0c 0c 66 75 72 75 74 61 2d 66 77 20 31 2e '
     '30 2e 30 03 18 97 00'),
    (Sample(seq=1, encoder=-5, tach=100, pot=2048, flags=0x01, dac_out=12, cmd_seq=0),
     '53 01 00 00 00 fb ff ff ff 64 00 00 08 01 0c 00 00 00 00 00 81 4f',
     '03 53 01 01 01 06 fb ff ff ff 64 01 04 08 01 0c 01 01 01 01 03 81 4f 00'),
    (Command(seq=1, dac=-100, enable=True),
     '43 01 00 00 00 9c ff 01 7c a9',
     '03 43 01 01 01 06 9c ff 01 7c a9 00'),
]


@pytest.mark.parametrize(('frame', 'raw_hex', 'wire_hex'), GOLDEN)
def test_golden_bytes_match_protocol_md(frame: Frame, raw_hex: str, wire_hex: str) -> None:
    raw = bytes.fromhex(raw_hex)
    assert bytes((frame.frame_type,)) + frame.payload() == raw[:-2]
    assert int.from_bytes(raw[-2:], 'little') == ref_crc16(raw[:-2])
    assert encode(frame) == bytes.fromhex(wire_hex)
    assert p.decode_frame(bytes.fromhex(wire_hex)[:-1]) == frame
    doc = PROTOCOL_MD.read_text()
    assert f'raw:  {raw_hex}' in doc
    assert f'wire: {wire_hex}' in doc


def test_payload_layouts_and_sizes() -> None:
    sizes = {t: p.wire_size(t) for t in FrameType}
    assert sizes == {FrameType.HELLO: 14, FrameType.HELLO_ACK: 35, FrameType.SAMPLE: 24,
                     FrameType.COMMAND: 12}
    assert (p.SAMPLE_WIRE_BYTES, p.COMMAND_WIRE_BYTES) == (24, 12)
    # field offsets of PROTOCOL.md's SAMPLE table
    s = Sample(seq=0x04030201, encoder=-2, tach=-1, pot=0x0A0B, flags=0x3C, dac_out=-3,
               cmd_seq=0x14131211)
    assert s.payload() == bytes.fromhex('01020304 feffffff ffff 0b0a 3c fdff 11121314')
    c = Command(seq=0x04030201, dac=2047, enable=True)
    assert c.payload() == bytes.fromhex('01020304 ff07 01')


def test_link_budget_of_protocol_md() -> None:
    up, down = p.link_load(p.DEFAULT_BAUD)
    assert p.DEFAULT_BAUD == 921_600
    assert up == pytest.approx(240_000 / 921_600) and up == pytest.approx(0.2604, abs=1e-4)
    assert down == pytest.approx(120_000 / 921_600)
    assert 1 / up == pytest.approx(3.84)
    # wire time of one SAMPLE + one COMMAND per period leaves > half the period
    assert (up + down) * 1000 == pytest.approx(390.6, abs=0.1)
    assert p.link_load(230_400)[0] > 1 > p.link_load(460_800)[0]
    with pytest.raises(ValueError):
        p.link_load(0)


@pytest.mark.parametrize('make', [
    lambda: Sample(-1, 0, 0, 0, 0, 0, 0),
    lambda: Sample(1 << 32, 0, 0, 0, 0, 0, 0),
    lambda: Sample(0, 1 << 31, 0, 0, 0, 0, 0),
    lambda: Sample(0, 0, 2048, 0, 0, 0, 0),
    lambda: Sample(0, 0, -2049, 0, 0, 0, 0),
    lambda: Sample(0, 0, 0, 4096, 0, 0, 0),
    lambda: Sample(0, 0, 0, -1, 0, 0, 0),
    lambda: Sample(0, 0, 0, 0, 256, 0, 0),
    lambda: Sample(0, 0, 0, 0, 0, 2048, 0),
    lambda: Command(0, 2048, True),
    lambda: Command(0, -2049, False),
    lambda: Command(-1, 0, False),
    lambda: Hello(65536, 0),
    lambda: HelloAck(256, 1000, 50, 1000, 12, 12, ''),
    lambda: HelloAck(0, 1000, 50, 1000, 12, 12, 'x' * 17),
    lambda: HelloAck(0, 1000, 50, 1000, 12, 12, 'caf\u00e9'),
    lambda: HelloAck(0, 1000, 50, 1000, 12, 12, 'a\nb'),
    lambda: ForeignHandshake(FrameType.SAMPLE, b'FURT', 2),
    lambda: ForeignHandshake(FrameType.HELLO, b'FUR', 2),
    lambda: ForeignHandshake(FrameType.HELLO, MAGIC, PROTOCOL_VERSION),
    lambda: ForeignHandshake(FrameType.HELLO, MAGIC, 2, b'x' * 300),
    lambda: p.frame_bytes(0, b''),
    lambda: p.frame_bytes(0x53, b'x' * 300),
])
def test_constructors_reject_out_of_range(make: object) -> None:
    with pytest.raises(ValueError):
        make()  # type: ignore[operator]


@pytest.mark.parametrize('make', [
    lambda: Command(0, 0, 1),
    lambda: Command(True, 0, False),
    lambda: Sample(0, 0.0, 0, 0, 0, 0, 0),
    lambda: Hello('1000', 50),
    lambda: HelloAck(0, 1000, 50, 1000, 12, 12, b'fw'),
])
def test_constructors_reject_wrong_types(make: object) -> None:
    with pytest.raises(TypeError):
        make()  # type: ignore[operator]


def test_numpy_integers_are_accepted_and_stored_as_int() -> None:
    np = pytest.importorskip('numpy')
    c = Command(np.uint32(7), np.int64(-5), True)
    assert type(c.seq) is int and type(c.dac) is int
    assert c == Command(7, -5, True)
    assert encode(c) == encode(Command(7, -5, True))
    s = Sample(1, 2, 3, 4, SampleFlag.AMP_ENABLED | SampleFlag.BOARD_FAULT, 0, 0)
    assert type(s.flags) is int and s.flags == 0x09


def test_sample_flag_properties() -> None:
    for flag, prop in [(SampleFlag.AMP_ENABLED, 'amp_enabled'),
                       (SampleFlag.WATCHDOG_TRIPPED, 'watchdog_tripped'),
                       (SampleFlag.ADC_SATURATED, 'adc_saturated'),
                       (SampleFlag.BOARD_FAULT, 'board_fault'),
                       (SampleFlag.RX_ERROR, 'rx_error'),
                       (SampleFlag.TX_OVERRUN, 'tx_overrun')]:
        on = Sample(0, 0, 0, 0, int(flag), 0, 0)
        off = Sample(0, 0, 0, 0, 0xFF & ~int(flag), 0, 0)
        assert getattr(on, prop) is True and getattr(off, prop) is False
    assert Command.stop(9) == Command(9, 0, False)


# ---------------------------------------------------------------------------------------
# the decoder: malformed input is counted, never raised


def test_malformed_frames_are_counted_and_skipped() -> None:
    good = Sample(5, 6, 7, 8, 0, 0, 0)
    bad_pot = Sample.LAYOUT.pack(1, 0, 0, 4096, 0, 0, 0)
    bad_tach = Sample.LAYOUT.pack(1, 0, 2047 + 1, 0, 0, 0, 0)
    bad_dac = Command.LAYOUT.pack(1, -2049, 1)
    bad_bits = Command.LAYOUT.pack(1, 0, 0x03)
    ack = HelloAck(0, 1000, 50, 1000, 12, 12, 'fw').payload()
    cases = [
        p.frame_bytes(0x7A, b'\x01\x02'),  # unknown type
        p.frame_bytes(FrameType.SAMPLE, good.payload()[:-1]),  # short
        p.frame_bytes(FrameType.SAMPLE, good.payload() + b'\x00'),  # long
        p.frame_bytes(FrameType.SAMPLE, bad_pot),
        p.frame_bytes(FrameType.SAMPLE, bad_tach),
        p.frame_bytes(FrameType.COMMAND, bad_dac),
        p.frame_bytes(FrameType.COMMAND, bad_bits),
        p.frame_bytes(FrameType.HELLO, MAGIC),  # shorter than the frozen prefix
        p.frame_bytes(FrameType.HELLO, Hello().payload() + b'\x00'),
        p.frame_bytes(FrameType.HELLO_ACK, ack[:-16] + b'fw\x00x' + b'\x00' * 12),
        p.frame_bytes(FrameType.HELLO_ACK, ack[:-16] + b'\xe9' + b'\x00' * 15),
    ]
    for case in cases:
        with pytest.raises(p.MalformedFrameError):
            p.decode_frame(case[:-1])
    dec = StreamDecoder()
    stream = b''.join(c + encode(good) for c in cases)
    assert dec.feed(stream) == [good] * len(cases)
    assert (dec.malformed, dec.crc_errors, dec.framing_errors) == (len(cases), 0, 0)
    check_yielded(stream, [good] * len(cases), dec)


def test_crc_and_framing_errors_are_counted() -> None:
    wire = bytearray(encode(Command(3, 4, True)))
    wire[-2] ^= 0x40  # a CRC byte
    dec = StreamDecoder()
    assert dec.feed(bytes(wire)) == []
    assert dec.crc_errors == 1
    assert dec.feed(b'\x05\x01\x00' + b'\x01\x01\x00') == []  # bad COBS; runt
    assert dec.framing_errors == 2
    assert dec.feed(b'\x00\x00') == []  # idle delimiters are not errors
    assert dec.stats().errors == 3 and dec.bytes_discarded == len(wire) + 8
    with pytest.raises(p.CrcError):
        p.decode_frame(bytes(wire[:-1]))
    with pytest.raises(p.FramingError):
        p.decode_frame(b'')


def test_overlong_run_is_dropped_and_buffer_stays_bounded() -> None:
    dec = StreamDecoder()
    frame = Sample(1, 2, 3, 4, 5, 6, 7)
    noise = bytes((i % 255) + 1 for i in range(10_000))  # no delimiter
    for k in range(0, len(noise), 97):
        assert dec.feed(noise[k:k + 97]) == []
        assert dec.pending <= p.MAX_ENCODED_LEN
    assert dec.framing_errors == 1
    # the frame glued to the run is lost with it; the one after the delimiter is not
    assert dec.feed(encode(frame) + encode(frame)) == [frame]
    assert dec.framing_errors == 1 and dec.frames_ok == 1
    # an overlong run that arrives in one piece together with its delimiter
    assert dec.feed(noise[:300] + b'\x00' + encode(frame)) == [frame]
    assert dec.framing_errors == 2
    check_yielded(noise + encode(frame) * 2 + noise[:300] + b'\x00' + encode(frame),
                  [frame, frame], dec)


def test_feed_accepts_bytearray_and_memoryview_and_reset() -> None:
    f = Command(1, 2, True)
    dec = StreamDecoder()
    assert dec.feed(bytearray(encode(f))) == [f]
    assert dec.feed(memoryview(encode(f))) == [f]
    assert dec.feed(b'') == []
    dec.feed(encode(f)[:5])
    assert dec.pending == 5
    dec.reset()
    assert dec.pending == 0 and dec.bytes_discarded == 5
    assert dec.feed(encode(f)) == [f]
    dec.feed(encode(f)[:3])
    dec.reset_stats()
    assert dec.stats() == p.DecoderStats(0, 0, 0, 0, 3, 0)


@FUZZ
@given(stream=st.binary(max_size=3000), cuts=st.lists(st.integers(0, 4000), max_size=30))
def test_decoder_never_raises_on_random_bytes(stream: bytes, cuts: list[int]) -> None:
    dec = StreamDecoder()
    out = feed_all(dec, split_at(stream, cuts))
    check_yielded(stream, out, dec)
    whole = StreamDecoder()
    assert whole.feed(stream) == out
    assert whole.stats() == dec.stats()


@FUZZ
@given(parts=st.lists(st.one_of(garbage, frames.map(encode)), max_size=30),
       cuts=st.lists(st.integers(0, 5000), max_size=30))
def test_decoder_never_raises_on_frames_mixed_with_bytes(parts: list[bytes],
                                                         cuts: list[int]) -> None:
    stream = b''.join(parts)
    dec = StreamDecoder()
    out = feed_all(dec, split_at(stream, cuts))
    check_yielded(stream, out, dec)


@FUZZ
@given(items=st.lists(st.tuples(garbage, frames), min_size=1, max_size=12),
       cuts=st.lists(st.integers(0, 6000), max_size=30))
def test_resynchronises_after_garbage(items: list[tuple[bytes, Frame]],
                                      cuts: list[int]) -> None:
    """garbage_0 frame_0 garbage_1 frame_1 ...: a frame is decoded whenever the garbage
    before it is empty or ends in a delimiter (otherwise the two are one piece)."""
    stream = b''.join(g + encode(f) for g, f in items)
    expected = [f for g, f in items if not g or g.endswith(b'\x00')]
    dec = StreamDecoder()
    out = feed_all(dec, split_at(stream, cuts))
    assert out == expected
    check_yielded(stream, out, dec)
    # and the frame after a damaged one is always decoded
    g, f = items[-1]
    assert feed_all(StreamDecoder(), [g, encode(f), encode(f)])[-1:] == [f]


@FUZZ
@given(sent=st.lists(frames, min_size=1, max_size=8), where=st.integers(0, 10_000),
       bit=st.integers(0, 7), kind=st.sampled_from(['flip', 'drop', 'insert']),
       byte=u8, cuts=st.lists(st.integers(0, 1000), max_size=10))
def test_corrupted_streams_never_yield_a_wrong_frame(sent: list[Frame], where: int, bit: int,
                                                     kind: str, byte: int,
                                                     cuts: list[int]) -> None:
    """One flipped bit, dropped byte or inserted byte: the decoder returns exactly the
    sent frames whose bytes survived intact as a whole piece, in order."""
    clean = b''.join(encode(f) for f in sent)
    i = where % len(clean)
    if kind == 'flip':
        bad = clean[:i] + bytes((clean[i] ^ (1 << bit),)) + clean[i + 1:]
    elif kind == 'drop':
        bad = clean[:i] + clean[i + 1:]
    else:
        bad = clean[:i] + bytes((byte,)) + clean[i:]
    by_piece = {encode(f)[:-1]: f for f in sent}
    expected = [by_piece[c] for c in bad.split(b'\x00')[:-1] if c in by_piece]
    dec = StreamDecoder()
    out = feed_all(dec, split_at(bad, cuts))
    assert out == expected
    assert len(out) >= len(sent) - 2  # one corruption costs at most two frames
    check_yielded(bad, out, dec)


EXHAUSTIVE_FRAMES = [g[0] for g in GOLDEN] + [
    Sample(0, 0, 0, 0, 0, 0, 0), Command(0, 0, False),
    Sample(0xFFFF_FFFF, -1, -1, 4095, 0xFF, -1, 0xFFFF_FFFF),
]


@pytest.mark.parametrize('frame', EXHAUSTIVE_FRAMES, ids=lambda f: type(f).__name__)
def test_every_single_and_double_bit_flip_is_rejected(frame: Frame) -> None:
    wire = encode(frame)
    nbits = 8 * len(wire)
    dec = StreamDecoder()
    for a in range(nbits):
        for b in range(a, nbits):
            bad = bytearray(wire)
            bad[a // 8] ^= 1 << (a % 8)
            if b != a:
                bad[b // 8] ^= 1 << (b % 8)
            dec.reset()
            assert dec.feed(bytes(bad) + b'\x00') == [], (a, b)
    assert dec.frames_ok == 0


# ---------------------------------------------------------------------------------------
# handshake


ACK_OK = HelloAck(AckStatus.OK, 1000, 50, 1000, 12, 12, 'furuta-fw 1.0.0')


def _received(wire: bytes) -> Frame:
    out = StreamDecoder().feed(wire)
    assert len(out) == 1
    return out[0]


def test_hello_ack_of_a_matching_board_is_accepted() -> None:
    frame = _received(b'\x00' + encode(ACK_OK))
    assert p.is_hello_reply(frame)
    assert p.check_hello_ack(frame) is frame
    assert p.check_hello_ack(frame, watchdog_ms=50) is frame
    assert ACK_OK.status_name == 'OK'


def test_board_speaking_another_version_is_refused_clearly() -> None:
    # a v2 board's HELLO_ACK: the frozen prefix, then a layout this driver cannot know
    wire = p.frame_bytes(FrameType.HELLO_ACK, MAGIC + bytes((2,)) + bytes(range(1, 41)))
    frame = _received(wire)
    assert isinstance(frame, ForeignHandshake)
    assert (frame.protocol_version, frame.magic) == (2, MAGIC) and p.is_hello_reply(frame)
    with pytest.raises(ProtocolError, match=r'version mismatch.*v2.*v1'):
        p.check_hello_ack(frame)
    # a board older than this protocol, with the shorter ack of a v0 layout
    old = _received(p.frame_bytes(FrameType.HELLO_ACK, MAGIC + b'\x00' + b'\x01\x02'))
    with pytest.raises(ProtocolError, match=r'speaks Furuta board protocol v0'):
        p.check_hello_ack(old)


def test_device_with_another_magic_is_refused() -> None:
    frame = _received(encode(ForeignHandshake(FrameType.HELLO_ACK, b'ABCD', 1, b'xyz')))
    with pytest.raises(ProtocolError, match=r"magic b'ABCD'.*not a Furuta board"):
        p.check_hello_ack(frame)


@pytest.mark.parametrize(('status', 'match'), [
    (AckStatus.VERSION_UNSUPPORTED, 'VERSION_UNSUPPORTED'),
    (AckStatus.SETTINGS_REJECTED, 'SETTINGS_REJECTED.*1000 us'),
    (AckStatus.BOARD_FAULT, 'BOARD_FAULT.*self-test'),
    (77, r'UNKNOWN\(77\)'),
])
def test_board_refusing_the_hello_is_reported(status: int, match: str) -> None:
    ack = HelloAck(status, 1000, 50, 1000, 12, 12, 'fw-x')
    with pytest.raises(ProtocolError, match=f"board firmware 'fw-x' refused.*{match}"):
        p.check_hello_ack(_received(encode(ack)))


@pytest.mark.parametrize(('field', 'value', 'match'), [
    ('sample_period_us', 500, 'sample period 500 us.*needs 1000 us'),
    ('counts_per_rev', 2000, 'encoder resolution 2000 counts/rev.*needs 1000'),
    ('adc_bits', 16, 'ADC resolution 16 bits'),
    ('dac_bits', 10, 'DAC resolution 10 bits'),
])
def test_board_with_other_settings_is_refused(field: str, value: int, match: str) -> None:
    fields = {'status': 0, 'sample_period_us': 1000, 'watchdog_ms': 50,
              'counts_per_rev': 1000, 'adc_bits': 12, 'dac_bits': 12, 'firmware': 'fw'}
    fields[field] = value
    ack = HelloAck(**fields)  # type: ignore[arg-type]
    with pytest.raises(ProtocolError, match=match):
        p.check_hello_ack(ack)
    # a None expectation skips that check
    p.check_hello_ack(ack, **{field: None})  # type: ignore[arg-type]


def test_watchdog_is_checked_when_asked() -> None:
    with pytest.raises(ProtocolError, match='watchdog 50 ms.*needs 20 ms'):
        p.check_hello_ack(ACK_OK, watchdog_ms=20)


def test_wrong_frame_in_place_of_hello_ack() -> None:
    with pytest.raises(ProtocolError, match='looped back'):
        p.check_hello_ack(_received(encode(Hello())))
    with pytest.raises(ProtocolError, match='looped back'):
        p.check_hello_ack(ForeignHandshake(FrameType.HELLO, MAGIC, 3))
    with pytest.raises(ProtocolError, match='expected HELLO_ACK, got SAMPLE'):
        p.check_hello_ack(Sample(0, 0, 0, 0, 0, 0, 0))
    assert not p.is_hello_reply(Hello())
    assert not p.is_hello_reply(ForeignHandshake(FrameType.HELLO, MAGIC, 3))


def test_foreign_hello_reaches_a_board() -> None:
    """A board (or its emulator) can read which version a mismatched PC speaks."""
    frame = _received(p.frame_bytes(FrameType.HELLO, MAGIC + b'\x07' + b'\x01\x02\x03'))
    assert frame == ForeignHandshake(FrameType.HELLO, MAGIC, 7, b'\x01\x02\x03')


# ---------------------------------------------------------------------------------------
# sequence numbers, speed, purity


@pytest.mark.parametrize(('newer', 'older', 'delta'), [
    (5, 3, 2), (3, 5, -2), (0, 0xFFFF_FFFF, 1), (0xFFFF_FFFF, 0, -1),
    (1 << 31, 0, -(1 << 31)), ((1 << 31) - 1, 0, (1 << 31) - 1),
])
def test_seq_delta_wraps(newer: int, older: int, delta: int) -> None:
    assert p.seq_delta(newer, older) == delta


def test_decoder_is_fast_enough_for_1khz() -> None:
    n = 5000
    stream = b''.join(encode(Sample(i, 7 * i - 9000, i % 4096 - 2048, i % 4096, i & 0x3F,
                                    0, i - 1)) for i in range(1, n + 1))
    dec = StreamDecoder()
    t0 = time.process_time()     # CPU time: another job on the machine does not count
    for k in range(0, len(stream), p.SAMPLE_WIRE_BYTES):  # one read per sample
        dec.feed(stream[k:k + p.SAMPLE_WIRE_BYTES])
    per_frame = (time.process_time() - t0) / n
    assert dec.frames_ok == n
    print(f'\ndecoder: {per_frame * 1e6:.1f} us of CPU per frame')
    # typically ~5 us; 100 us is a tenth of the period
    assert per_frame < 100e-6, f'{per_frame * 1e6:.1f} us per frame'


def test_codec_is_pure_python_without_ros() -> None:
    tree = ast.parse(PROTOCOL_PY.read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name.split('.')[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, 'protocol.py must not import from its package'
            imported.add((node.module or '').split('.')[0])
    assert imported <= {'__future__', 'binascii', 'dataclasses', 'enum', 'operator',
                        'struct', 'typing'}, imported


def test_protocol_md_states_the_version_and_baud() -> None:
    doc = PROTOCOL_MD.read_text()
    assert re.search(rf'^# .*version {PROTOCOL_VERSION}$', doc, re.M)
    assert f'`PROTOCOL_VERSION = {PROTOCOL_VERSION}`' in doc
    assert '921 600 bit/s' in doc and '240 000 bit/s' in doc and '3.84x' in doc
    assert set(p.__all__) <= set(dir(p))
