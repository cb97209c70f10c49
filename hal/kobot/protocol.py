"""Microcontroller protocol v1: messages, CRC-16, COBS framing and a streaming decoder.

Pure Python and free of I/O so that the host link, the emulator and the tests share one
codec.  The wire format is specified in ``docs/mcu-protocol.md``; in short, a frame is
``COBS(header | body | crc16) 0x00`` with a little-endian header ``version u8, type u8,
seq u16`` and CRC-16/CCITT-FALSE (check value 0x29B1) over header and body, sent
little-endian.  Every field is little-endian and packed.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

from hal.frames import Kind

PROTOCOL_VERSION = 1
#: Longest encoded frame including its 0x00 delimiter; the decoder drops anything longer.
MAX_FRAME = 64
#: Longest error text in bytes (UTF-8); longer texts are truncated by ``encode``.
MAX_ERROR_TEXT = 40
#: SENSOR flag bit: the motors are stopped because the 300 ms command watchdog tripped.
FLAG_WATCHDOG = 0x01
#: SENSOR flag bit: ``cmd_seq`` is the seq of a WHEELS applied since the last HELLO (else it is 0).
FLAG_CMD_VALID = 0x02

CRC_CHECK = 0x29B1  # CRC-16/CCITT-FALSE of b"123456789"

_HEADER = struct.Struct("<BBH")
_CRC = struct.Struct("<H")
_HELLO = struct.Struct("<BBBB")
_HELLO_REPLY = struct.Struct("<BBBBH")
_SENSOR = struct.Struct("<IHB4H2i" + "BH" * 8)
_WHEELS = struct.Struct("<hh")
_ERROR = struct.Struct("<B")

assert (Kind.NONE, Kind.OBSTACLE, Kind.ROBOT) == (0, 1, 2), "wire values of range-and-bearing kinds"


class MsgType(IntEnum):
    """The message type byte of the header."""

    HELLO = 0x01
    HELLO_REPLY = 0x02
    SENSOR = 0x10
    WHEELS = 0x20
    HEARTBEAT = 0x30
    ERROR = 0x7F


class ErrorCode(IntEnum):
    """Codes of ERROR messages (0x80..0xFF are free for firmware-specific codes)."""

    BAD_FRAME = 0x01
    UNKNOWN_TYPE = 0x02
    BAD_LENGTH = 0x03
    UNSUPPORTED_VERSION = 0x04
    WATCHDOG = 0x10
    MOTOR_FAULT = 0x11
    SENSOR_FAULT = 0x12
    LOW_BATTERY = 0x13
    INTERNAL = 0x7F


@dataclass(frozen=True, slots=True)
class Hello:
    """Host -> MCU: opens a session; the MCU answers with :class:`HelloReply`."""

    protocol_version: int = PROTOCOL_VERSION
    host_version: tuple[int, int, int] = (0, 1, 0)


@dataclass(frozen=True, slots=True)
class HelloReply:
    """MCU -> host: the protocol and firmware versions; ``echo_seq`` is the HELLO's seq."""

    protocol_version: int
    firmware_version: tuple[int, int, int]
    echo_seq: int


class RabReading(NamedTuple):
    """One range-and-bearing sensor: what it sees and the range in mm (0 when NONE)."""

    kind: Kind
    range_mm: int


NO_RAB = RabReading(Kind.NONE, 0)


@dataclass(frozen=True, slots=True)
class SensorReport:
    """MCU -> host, periodic: raw sensors as sampled at ``mcu_time_ms``.

    ``floor`` is front, back, left, right (raw ADC counts); encoder counts are
    cumulative and wrap at int32; ``rab`` holds the eight sensors at 0, 45, ..., 315 deg;
    ``cmd_seq`` is the seq of the last WHEELS command applied; ``flags`` see ``FLAG_*``.
    """

    mcu_time_ms: int
    floor: tuple[int, int, int, int]
    encoder_left: int
    encoder_right: int
    rab: tuple[RabReading, ...] = (NO_RAB,) * 8
    cmd_seq: int = 0
    flags: int = 0


@dataclass(frozen=True, slots=True)
class Wheels:
    """Host -> MCU: wheel surface speeds in mm/s (positive drives forward)."""

    left_mm_s: int
    right_mm_s: int


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """Either direction: liveness only; from the host it also feeds the motor watchdog."""


@dataclass(frozen=True, slots=True)
class Error:
    """Either direction: an :class:`ErrorCode` (or firmware code) and a short text."""

    code: int
    text: str = ""


Message = Hello | HelloReply | SensorReport | Wheels | Heartbeat | Error


class Frame(NamedTuple):
    """A decoded frame: the header's protocol version and sequence number, and the message."""

    version: int
    seq: int
    msg: Message


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor.

    The standard library's ``binascii.crc_hqx`` is exactly this CRC (the one of BinHex 4),
    computed in C; the tests check it against the bitwise reference of docs/mcu-protocol.md §3.
    """
    return binascii.crc_hqx(data, crc)


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: ``data`` without any 0x00 (no delimiter added)."""
    out = bytearray()
    for block in data.split(b"\x00"):
        while len(block) >= 254:
            out += b"\xff" + block[:254]
            block = block[254:]
        out.append(len(block) + 1)
        out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes | None:
    """Inverse of :func:`cobs_encode`; ``None`` when ``data`` is not a valid encoding."""
    if 0 in data:
        return None
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        end = i + code
        if end > n:
            return None
        out += data[i + 1 : end]
        i = end
        if i < n and code != 0xFF:
            out.append(0)
    return bytes(out)


def encode(msg: Message, seq: int, *, version: int = PROTOCOL_VERSION) -> bytes:
    """One complete frame for ``msg`` (seq taken modulo 65536), delimiter included.

    Raises ``ValueError`` when a field does not fit its wire type.
    """
    mtype, body = _encode_body(msg)
    payload = _HEADER.pack(version, mtype, seq & 0xFFFF) + body
    return cobs_encode(payload + _CRC.pack(crc16(payload))) + b"\x00"


def _encode_body(msg: Message) -> tuple[MsgType, bytes]:
    try:
        if isinstance(msg, SensorReport):
            if len(msg.floor) != 4 or len(msg.rab) != 8:
                raise ValueError("a SENSOR report has 4 floor values and 8 range-and-bearing readings")
            rab = [v for r in msg.rab for v in (int(r.kind), r.range_mm)]
            fields = (
                msg.mcu_time_ms,
                msg.cmd_seq,
                msg.flags,
                *msg.floor,
                msg.encoder_left,
                msg.encoder_right,
            )
            return MsgType.SENSOR, _SENSOR.pack(*fields, *rab)
        if isinstance(msg, Wheels):
            return MsgType.WHEELS, _WHEELS.pack(msg.left_mm_s, msg.right_mm_s)
        if isinstance(msg, Heartbeat):
            return MsgType.HEARTBEAT, b""
        if isinstance(msg, Hello):
            return MsgType.HELLO, _HELLO.pack(msg.protocol_version, *msg.host_version)
        if isinstance(msg, HelloReply):
            v = msg.firmware_version
            return MsgType.HELLO_REPLY, _HELLO_REPLY.pack(msg.protocol_version, *v, msg.echo_seq)
        if isinstance(msg, Error):
            text = msg.text.encode("utf-8")[:MAX_ERROR_TEXT]
            return MsgType.ERROR, _ERROR.pack(msg.code) + text
    except struct.error as exc:
        raise ValueError(f"{msg!r} does not fit protocol v1: {exc}") from None
    raise TypeError(f"not a protocol message: {msg!r}")


#: RabReading by (kind, range): the common readings are shared, not built anew every report
_RAB_KINDS = (Kind.NONE, Kind.OBSTACLE, Kind.ROBOT)
_NO_RABS = (NO_RAB,) * 8


def _rab(kind: int, range_mm: int) -> RabReading:
    if kind == 0 and range_mm == 0:
        return NO_RAB
    if kind > 2:
        raise ValueError(f"range-and-bearing kind {kind}")
    return RabReading(_RAB_KINDS[kind], range_mm)


def _decode_body(mtype: int, body: bytes) -> Message:
    """The message of a CRC-checked frame of the right length; ValueError when a field is bad."""
    if mtype == MsgType.SENSOR:
        v = _SENSOR.unpack(body)
        rab = _NO_RABS if not any(v[9:]) else tuple(map(_rab, v[9::2], v[10::2]))
        return SensorReport(v[0], v[3:7], v[7], v[8], rab, cmd_seq=v[1], flags=v[2])
    if mtype == MsgType.WHEELS:
        return Wheels(*_WHEELS.unpack(body))
    if mtype == MsgType.HEARTBEAT:
        return Heartbeat()
    if mtype == MsgType.HELLO:
        p, *ver = _HELLO.unpack(body)
        return Hello(p, tuple(ver))
    if mtype == MsgType.HELLO_REPLY:
        p, a, b, c, echo = _HELLO_REPLY.unpack(body)
        return HelloReply(p, (a, b, c), echo)
    if mtype == MsgType.ERROR:
        return Error(body[0], body[1:].decode("utf-8", errors="replace"))
    raise LookupError(mtype)


#: body length of each message type (ERROR: 1 to 1 + MAX_ERROR_TEXT)
_BODY_SIZE = {
    MsgType.SENSOR: _SENSOR.size,
    MsgType.WHEELS: _WHEELS.size,
    MsgType.HEARTBEAT: 0,
    MsgType.HELLO: _HELLO.size,
    MsgType.HELLO_REPLY: _HELLO_REPLY.size,
}


def _length_ok(mtype: int, n: int) -> bool:
    if mtype == MsgType.ERROR:
        return 1 <= n <= 1 + MAX_ERROR_TEXT
    size = _BODY_SIZE.get(mtype)
    return size is None or size == n  # an unknown type is not a length problem


#: Messages whose layout is frozen across protocol versions, so a handshake can tell versions apart.
_VERSION_INVARIANT = (MsgType.HELLO, MsgType.HELLO_REPLY)


class Decoder:
    """Turns a byte stream into frames; resynchronises at every 0x00 and never raises.

    Counters: ``frames`` (good), ``crc_errors``, ``malformed`` (bad COBS, oversize, a body of
    the wrong length (also in ``bad_length``) or a bad field value), ``unsupported`` (an
    unknown type (also in ``unknown_type``) or a protocol version other than ``version``
    (also in ``bad_version``)), ``frames_lost`` (gaps in the sender's sequence numbers).  Every CRC-valid
    frame in ``version`` advances the sequence baseline, whatever its type or length, so a
    message type added to v1 later never looks like loss; a frame in another version does not
    (its header may mean something else).  A frame of type ``session`` starts a new baseline
    (no gap counted to it: HELLO at the MCU, HELLO_REPLY at the host).  A gap of 32768 or more
    is a restarted sender, not loss.
    """

    def __init__(self, version: int = PROTOCOL_VERSION, session: int | None = None) -> None:
        self.version = version
        self.session = session
        self._buf = bytearray()
        self._skipping = False  # inside an oversize run: drop bytes up to the next delimiter
        self._last_seq: int | None = None
        self.frames = 0
        self.crc_errors = 0
        self.malformed = 0
        self.unsupported = 0
        self.bad_length = 0
        self.unknown_type = 0
        self.bad_version = 0
        self.frames_lost = 0

    def reset(self) -> None:
        """Forget any partial frame and the sequence baseline (after reopening the port)."""
        self._buf.clear()
        self._skipping = False
        self._last_seq = None

    def feed(self, data: bytes) -> list[Frame]:
        """Consume a chunk of any size and return the frames it completed, in order."""
        out: list[Frame] = []
        start = 0
        while True:
            end = data.find(0, start)
            chunk = data[start:] if end < 0 else data[start:end]
            if not self._skipping:
                self._buf += chunk
                if len(self._buf) >= MAX_FRAME:
                    self.malformed += 1
                    self._buf.clear()
                    self._skipping = True
            if end < 0:
                return out
            if self._skipping:
                self._skipping = False
            elif self._buf:
                frame = self._decode(bytes(self._buf))
                self._buf.clear()
                if frame is not None:
                    out.append(frame)
            start = end + 1

    def _decode(self, encoded: bytes) -> Frame | None:
        payload = cobs_decode(encoded)
        if payload is None or len(payload) < _HEADER.size + _CRC.size:
            self.malformed += 1
            return None
        body_end = len(payload) - _CRC.size
        if binascii.crc_hqx(payload[:body_end], 0xFFFF) != _CRC.unpack_from(payload, body_end)[0]:
            self.crc_errors += 1
            return None
        version, mtype, seq = _HEADER.unpack_from(payload)
        if version == self.version:
            last = self._last_seq
            if last is not None and mtype != self.session:
                gap = (seq - last - 1) & 0xFFFF
                if gap < 0x8000:
                    self.frames_lost += gap
            self._last_seq = seq
        elif mtype not in _VERSION_INVARIANT:
            self.unsupported += 1
            self.bad_version += 1
            return None
        body = payload[_HEADER.size : body_end]
        if not _length_ok(mtype, len(body)):
            self.malformed += 1
            self.bad_length += 1
            return None
        try:
            msg = _decode_body(mtype, body)
        except LookupError:
            self.unsupported += 1
            self.unknown_type += 1
            return None
        except (ValueError, struct.error):
            self.malformed += 1
            return None
        self.frames += 1
        return Frame(version, seq, msg)
