"""Protocol v1 codec: CRC, COBS, round trips, and a decoder that survives any input."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.frames import Kind
from hal.kobot.protocol import (
    CRC_CHECK,
    FLAG_CMD_VALID,
    MAX_ERROR_TEXT,
    MAX_FRAME,
    Decoder,
    Error,
    ErrorCode,
    Frame,
    Heartbeat,
    Hello,
    HelloReply,
    RabReading,
    SensorReport,
    Wheels,
    cobs_decode,
    cobs_encode,
    crc16,
    encode,
)

pytestmark = pytest.mark.robot

u8, u16 = st.integers(0, 0xFF), st.integers(0, 0xFFFF)
i16, i32 = st.integers(-(2**15), 2**15 - 1), st.integers(-(2**31), 2**31 - 1)
rab = st.builds(RabReading, st.sampled_from(list(Kind)), u16)
sensor = st.builds(
    SensorReport,
    mcu_time_ms=st.integers(0, 2**32 - 1),
    floor=st.tuples(u16, u16, u16, u16),
    encoder_left=i32,
    encoder_right=i32,
    rab=st.tuples(*[rab] * 8),
    cmd_seq=u16,
    flags=u8,
)
messages = st.one_of(
    sensor,
    st.builds(Wheels, i16, i16),
    st.just(Heartbeat()),
    st.builds(Hello, st.just(1), st.tuples(u8, u8, u8)),
    st.builds(HelloReply, u8, st.tuples(u8, u8, u8), u16),
    st.builds(Error, u8, st.text(alphabet="abcxyz 0123-:", max_size=MAX_ERROR_TEXT)),
)

BUSY = SensorReport(
    mcu_time_ms=2**32 - 1,
    floor=(0, 1023, 0xFFFF, 512),
    encoder_left=-(2**31),
    encoder_right=2**31 - 1,
    rab=(RabReading(Kind.ROBOT, 120), RabReading(Kind.OBSTACLE, 0xFFFF), *[RabReading(Kind.NONE, 0)] * 6),
    cmd_seq=0xFFFF,
    flags=1,
)
EXAMPLES = [
    BUSY,
    Wheels(140, -140),
    Heartbeat(),
    Hello(1, (0, 1, 0)),
    HelloReply(1, (1, 2, 3), 7),
    Error(ErrorCode.WATCHDOG, "x" * MAX_ERROR_TEXT),
]


def decode_all(data: bytes) -> list[Frame]:
    return Decoder().feed(data)


def test_crc_is_ccitt_false_with_its_check_value() -> None:
    assert crc16(b"123456789") == CRC_CHECK == 0x29B1
    assert crc16(b"") == 0xFFFF
    assert crc16(b"6789", crc16(b"12345")) == CRC_CHECK  # incremental use as firmware does it


@pytest.mark.parametrize(
    ("raw", "encoded"),
    [
        (b"\x00", b"\x01\x01"),
        (b"\x00\x00", b"\x01\x01\x01"),
        (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
        (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
        (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
    ],
)
def test_cobs_reference_vectors(raw: bytes, encoded: bytes) -> None:
    assert cobs_encode(raw) == encoded
    assert cobs_decode(encoded) == raw


@given(st.binary(max_size=600))
def test_cobs_round_trip_without_zeros(raw: bytes) -> None:
    encoded = cobs_encode(raw)
    assert 0 not in encoded
    assert cobs_decode(encoded) == raw


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_every_message_type_round_trips_in_a_small_frame(msg: object) -> None:
    frame = encode(msg, 0xBEEF)
    assert frame.endswith(b"\x00") and 0 not in frame[:-1]
    assert len(frame) <= MAX_FRAME
    assert decode_all(frame) == [Frame(1, 0xBEEF, msg)]


@given(messages, st.integers(0, 10**6))
def test_round_trip_any_message(msg: object, seq: int) -> None:
    assert decode_all(encode(msg, seq)) == [Frame(1, seq & 0xFFFF, msg)]


DOC = Path(__file__).resolve().parents[1] / "docs" / "mcu-protocol.md"
DOC_EXAMPLES = [
    (Hello(1, (0, 1, 0)), 0),
    (HelloReply(1, (1, 0, 0), 0), 0),
    (
        SensorReport(
            123456,
            (512, 498, 20, 1023),
            1000,
            -1000,
            (RabReading(Kind.ROBOT, 85), RabReading(Kind.OBSTACLE, 150), *[RabReading(Kind.NONE, 0)] * 6),
            cmd_seq=42,
            flags=FLAG_CMD_VALID,
        ),
        301,
    ),
    (Wheels(100, -100), 42),
    (Heartbeat(), 43),
    (Error(ErrorCode.WATCHDOG, "watchdog"), 302),
]


def test_the_example_frames_of_the_wire_spec_are_exact() -> None:
    text = DOC.read_text(encoding="utf-8")
    documented = [bytes.fromhex(h) for h in re.findall(r"^frame: ([0-9a-f ]+)$", text, re.MULTILINE)]
    assert documented == [encode(msg, seq) for msg, seq in DOC_EXAMPLES]
    assert decode_all(b"".join(documented)) == [Frame(1, seq, msg) for msg, seq in DOC_EXAMPLES]
    assert "**0x29B1**" in text
    # The WHEELS example spelled out: header 01 20 2a00, body 6400 9cff, CRC 0x7B44 sent as 44 7b.
    payload = bytes.fromhex("01202a0064009cff447b")
    assert cobs_decode(documented[3][:-1]) == payload and crc16(payload[:-2]) == 0x7B44


def test_values_that_do_not_fit_are_refused() -> None:
    with pytest.raises(ValueError):
        encode(Wheels(40000, 0), 1)
    with pytest.raises(ValueError):
        encode(SensorReport(0, (1, 2, 3), 0, 0), 1)  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        encode("hello", 1)  # type: ignore[arg-type]


def test_long_error_text_is_truncated_to_fit() -> None:
    (frame,) = decode_all(encode(Error(ErrorCode.INTERNAL, "y" * 200), 3))
    assert frame.msg == Error(ErrorCode.INTERNAL, "y" * MAX_ERROR_TEXT)


@settings(max_examples=300)
@given(st.binary(max_size=400))
def test_random_bytes_never_crash_and_never_yield_a_frame_failing_its_crc(data: bytes) -> None:
    decoder = Decoder()
    frames = decoder.feed(data) + decoder.feed(data[::-1])
    for f in frames:
        # Strict COBS is one-to-one: a yielded frame is byte for byte a well-formed frame of the input.
        assert encode(f.msg, f.seq, version=f.version) in b"\x00" + data + b"\x00" + data[::-1]


@given(st.lists(messages, min_size=1, max_size=6), st.data())
def test_chunking_does_not_matter(msgs: list[object], data: st.DataObject) -> None:
    stream = b"".join(encode(m, i) for i, m in enumerate(msgs))
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=8)))
    decoder = Decoder()
    out = []
    for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True):
        out += decoder.feed(stream[a:b])
    assert [f.msg for f in out] == msgs
    assert decoder.crc_errors == decoder.malformed == 0


@given(st.binary(max_size=200), messages, messages, st.binary(max_size=200))
def test_a_valid_frame_in_garbage_is_recovered(
    pre: bytes, first: object, second: object, post: bytes
) -> None:
    decoder = Decoder()
    out = [f.msg for f in decoder.feed(pre + encode(first, 1) + encode(second, 2) + post)]
    # The first frame merges with garbage that does not end in a delimiter; the second never does.
    assert second in out
    if pre == b"" or pre.endswith(b"\x00"):
        assert out[:2] == [first, second]


@pytest.mark.parametrize("msg", [BUSY, Wheels(100, -100)], ids=["sensor", "wheels"])
def test_every_single_byte_corruption_is_rejected_and_counted(msg: object) -> None:
    good = encode(msg, 0x1234)
    for i in range(len(good) - 1):
        for value in range(256):
            if value == good[i]:
                continue
            bad = good[:i] + bytes([value]) + good[i + 1 :]
            decoder = Decoder()
            assert decoder.feed(bad) == [], (i, value)
            assert decoder.crc_errors + decoder.malformed >= 1


def test_oversize_runs_are_dropped_and_the_stream_resyncs() -> None:
    decoder = Decoder()
    assert decoder.feed(b"\x07" * 40) == [] and decoder.malformed == 0
    assert decoder.feed(b"\x07" * 5000) == []
    assert decoder.malformed == 1  # counted as soon as the run outgrows a frame; nothing is buffered
    out = decoder.feed(b"\x07\x00" + encode(Heartbeat(), 9))
    assert out == [Frame(1, 9, Heartbeat())]
    assert decoder.malformed == 1


def test_unknown_types_versions_and_lengths_are_counted_not_raised() -> None:
    decoder = Decoder()
    wrong_version = encode(Wheels(1, 1), 1, version=2)
    hello_v2 = encode(HelloReply(2, (9, 9, 9), 1), 2, version=2)
    payload = bytes([1, 0x55, 3, 0])  # unknown type 0x55
    unknown = cobs_encode(payload + crc16(payload).to_bytes(2, "little")) + b"\x00"
    payload = bytes([1, 0x20, 4, 0, 1, 2, 3])  # WHEELS with a 3-byte body
    short = cobs_encode(payload + crc16(payload).to_bytes(2, "little")) + b"\x00"
    payload = bytes([1, 0x10, 5, 0]) + bytes(_sensor_body_with_kind(7))
    bad_kind = cobs_encode(payload + crc16(payload).to_bytes(2, "little")) + b"\x00"
    out = decoder.feed(b"\x00\x00" + wrong_version + hello_v2 + unknown + short + bad_kind)
    # HELLO/HELLO_REPLY keep their layout in every version, so the handshake can report a mismatch.
    assert out == [Frame(2, 2, HelloReply(2, (9, 9, 9), 1))]
    assert (decoder.unsupported, decoder.malformed, decoder.crc_errors) == (2, 2, 0)


def _sensor_body_with_kind(kind: int) -> bytes:
    payload = cobs_decode(encode(BUSY, 0)[:-1])
    assert payload is not None
    body = bytearray(payload[4:-2])
    body[23] = kind  # the first range-and-bearing kind byte
    return bytes(body)


def crc16_bitwise(data: bytes, crc: int = 0xFFFF) -> int:
    """The reference loop of docs/mcu-protocol.md §3, transcribed."""
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def crc16_table(data: bytes, crc: int = 0xFFFF) -> int:
    """The 256-entry table implementation the codec used before binascii.crc_hqx."""
    table = []
    for n in range(256):
        c = n << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) if c & 0x8000 else (c << 1)
        table.append(c & 0xFFFF)
    for byte in data:
        crc = ((crc << 8) & 0xFF00) ^ table[(crc >> 8) ^ byte]
    return crc


@settings(max_examples=300)
@given(st.binary(max_size=300), st.integers(0, 0xFFFF))
def test_crc_hqx_is_the_same_crc_as_the_loop_and_the_table(data: bytes, start: int) -> None:
    assert crc16(data, start) == crc16_bitwise(data, start) == crc16_table(data, start)


def test_crc_of_every_documented_payload_matches_its_crc_bytes() -> None:
    text = DOC.read_text(encoding="utf-8")
    for line in re.findall(r"^frame: ([0-9a-f ]+)$", text, re.MULTILINE):
        payload = cobs_decode(bytes.fromhex(line)[:-1])
        assert payload is not None
        want = int.from_bytes(payload[-2:], "little")
        assert crc16(payload[:-2]) == crc16_bitwise(payload[:-2]) == want


def _raw_frame(version: int, mtype: int, seq: int, body: bytes = b"") -> bytes:
    payload = bytes([version, mtype]) + seq.to_bytes(2, "little") + body
    return cobs_encode(payload + crc16(payload).to_bytes(2, "little")) + b"\x00"


def test_ignored_frames_move_the_sequence_baseline_so_they_never_look_like_loss() -> None:
    decoder = Decoder()
    stream = [
        encode(Heartbeat(), 10),
        _raw_frame(1, 0x55, 11, b"\x01"),  # a message type from a later v1: ignored, not lost
        _raw_frame(1, 0x20, 12, b"\x01\x02\x03"),  # WHEELS with a bad length: dropped, not lost
        encode(Heartbeat(), 13),
        encode(Wheels(1, 1), 14, version=2),  # another version: its seq means nothing here
        encode(Heartbeat(), 16),  # ... so 14 and 15 are lost
    ]
    out = decoder.feed(b"".join(stream))
    assert [f.seq for f in out] == [10, 13, 16]
    assert (decoder.unknown_type, decoder.bad_length, decoder.bad_version) == (1, 1, 1)
    assert decoder.frames_lost == 2


def test_a_session_frame_and_a_large_gap_start_a_new_baseline() -> None:
    host = Decoder(session=0x02)  # the host: its handshake's HELLO_REPLY starts the count
    frames = [encode(Heartbeat(), 500), encode(HelloReply(1, (1, 0, 0), 0), 3), encode(Heartbeat(), 4)]
    host.feed(b"".join(frames))
    assert host.frames_lost == 0
    host.feed(encode(Heartbeat(), 2))  # backwards: a restarted sender, not 65533 lost frames
    assert host.frames_lost == 0
    host.feed(encode(Heartbeat(), 65535) + encode(Heartbeat(), 1))  # across the wrap: seq 0 was lost
    assert host.frames_lost == 1
