"""The world server's wire format, version 1: one module for both ends (docs/world-protocol.md).

A TCP stream of messages.  Every message is a 6-byte header and a payload::

    offset  size  field
    0       2     magic b"KW"
    2       1     protocol version (VERSION)
    3       1     message type (JOIN ... HEARTBEAT below)
    4       2     payload length, uint16 little-endian (at most MAX_PAYLOAD[type])
    6       n     payload

JOIN, WELCOME, ERROR and BYE carry one UTF-8 JSON object; FRAME, COMMAND and WORLD are packed
little-endian binary (:data:`FRAME_HEAD`, :data:`SIGHTING`, :data:`TRUTH`, :data:`COMMAND_BODY`,
:data:`WORLD_HEAD`, :data:`WORLD_SLOT`); HEARTBEAT is empty.  WORLD goes only to an observer
(a join of kind ``observer``: a rehearsal's ground truth, never a robot's).  The header and
the ERROR message keep their layout in every version, so either end can always say in words
why it hangs up.  Numbers are carried as float64: a frame
decodes to exactly the :class:`~hal.frames.SensorFrame` the server sensed (non-finite numbers
included: they are the HAL's finite check's to drop, hal/finite.py).
"""

from __future__ import annotations

import json
import math
import re
import struct
from collections.abc import Iterator
from typing import Any, NamedTuple

from hal.commands import MotionCommand
from hal.frames import (
    CLEAR,
    DARK_FLOOR,
    NO_LANDMARKS,
    NOTHING,
    PROXIMITY_BEARINGS_DEG,
    Kind,
    LandmarkSighting,
    Pose,
    ProximityReading,
    SensorFrame,
)

#: the default port of ``kobot-sim serve`` (TCP)
DEFAULT_PORT = 47900
_URL = re.compile(r"tcp://(?:\[([0-9A-Fa-f:.]+)\]|([^\s:/\[\]]+)):(\d{1,5})")

MAGIC = b"KW"
VERSION = 1
HEADER = struct.Struct("<2sBBH")

JOIN, WELCOME, ERROR, FRAME, COMMAND, BYE, HEARTBEAT, WORLD = range(1, 9)
NAMES = {
    JOIN: "JOIN",
    WELCOME: "WELCOME",
    ERROR: "ERROR",
    FRAME: "FRAME",
    COMMAND: "COMMAND",
    BYE: "BYE",
    HEARTBEAT: "HEARTBEAT",
    WORLD: "WORLD",
}

#: tick (u64), t, floor x4, intensity, proximity kinds x8 (u8), ranges x8, odometry x, y, theta,
#: flags (bit 0: a TRUTH pose follows the sightings), number of sightings (u8)
FRAME_HEAD = struct.Struct("<Qd4dd8B8d3dBB")
#: one landmark sighting: marker id (i32), range, bearing, yaw
SIGHTING = struct.Struct("<iddd")
#: the robot's true pose x, y, theta (HIL joins only: docs/world-protocol.md#join-kinds)
TRUTH = struct.Struct("<3d")
#: tick (u64) of the frame this answers, v (m/s), omega (rad/s)
COMMAND_BODY = struct.Struct("<Qdd")
#: WORLD (to an observer): tick (u64), t, NAS, number of slots n (u16) ...
WORLD_HEAD = struct.Struct("<QddH")
#: ... then per slot: flags (u8, WORLD_* below), true x, y (m), theta (rad); zeros without a body
WORLD_SLOT = struct.Struct("<Bddd")
WORLD_IN_WORLD, WORLD_CONNECTED, WORLD_PEER = 1, 2, 4
#: the most slots a WORLD message can carry (its payload bound)
MAX_WORLD_SLOTS = (65535 - WORLD_HEAD.size) // WORLD_SLOT.size
MAX_SIGHTINGS = 255
FLAG_TRUTH = 1
_SENSORS = len(PROXIMITY_BEARINGS_DEG)
assert _SENSORS == 8, "the frame layout has eight proximity sensors"

MAX_JSON = 16384
MAX_PAYLOAD = {
    JOIN: 4096,
    WELCOME: 65535,
    ERROR: 4096,
    FRAME: FRAME_HEAD.size + MAX_SIGHTINGS * SIGHTING.size + TRUTH.size,
    COMMAND: COMMAND_BODY.size,
    BYE: 4096,
    HEARTBEAT: 0,
    WORLD: 65535,
}

#: ERROR codes: the join refusals (the client's configuration is at fault) ...
REFUSALS = ("version", "taken", "full", "not_listed", "tick", "body", "bad_join", "no_room")
#: ... and the others (a broken stream, a run that is over, too many connections)
OTHER_ERRORS = ("garbage", "too_long", "malformed", "unexpected", "ended", "busy", "timeout")


class WireError(ValueError):
    """A message that breaks the format; ``code`` is one of the ERROR codes."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


class Frame(NamedTuple):
    """One decoded FRAME: the world tick, the robot's sensor frame and (HIL joins) its true pose."""

    tick: int
    frame: SensorFrame
    truth: Pose | None


def parse_world_url(url: str) -> tuple[str, int]:
    """``tcp://HOST:PORT`` (``tcp://[::1]:PORT`` for IPv6) -> (host, port); ValueError, one line."""
    m = _URL.fullmatch(url.strip()) if isinstance(url, str) else None
    port = int(m.group(3)) if m else 0
    if not m or not 1 <= port <= 65535:
        raise ValueError(f"{str(url)[:80]!r} is not a world server address (expected tcp://HOST:PORT)")
    return m.group(1) or m.group(2), port


# -- encoding -------------------------------------------------------------------------------------


def message(kind: int, payload: bytes = b"") -> bytes:
    """One message: header and payload."""
    if len(payload) > MAX_PAYLOAD[kind]:
        raise WireError("too_long", f"{NAMES[kind]} of {len(payload)} bytes (at most {MAX_PAYLOAD[kind]})")
    return HEADER.pack(MAGIC, VERSION, kind, len(payload)) + payload


def json_message(kind: int, body: dict[str, Any]) -> bytes:
    """A JSON message (JOIN, WELCOME, ERROR, BYE); non-finite numbers are refused."""
    return message(kind, json.dumps(body, separators=(",", ":"), allow_nan=False).encode())


def error_message(code: str, text: str) -> bytes:
    """An ERROR: a code and one line for a human (cut to 300 characters)."""
    return json_message(ERROR, {"code": code, "message": " ".join(text.split())[:300]})


def encode_frame(tick: int, frame: SensorFrame, truth: Pose | None = None) -> bytes:
    """A FRAME message for robot frame ``frame`` at world tick ``tick``."""
    prox = frame.proximity
    seen = frame.landmarks[:MAX_SIGHTINGS]
    o = frame.odometry
    f = frame.floor_raw
    parts = [
        FRAME_HEAD.pack(
            tick,
            frame.t,
            f[0],
            f[1],
            f[2],
            f[3],
            frame.intensity,
            *[int(r.kind) for r in prox],
            *[r.range_m for r in prox],
            o[0],
            o[1],
            o[2],
            FLAG_TRUTH if truth is not None else 0,
            len(seen),
        )
    ]
    parts += [SIGHTING.pack(s.marker_id, s.range_m, s.bearing_rad, s.yaw_rad) for s in seen]
    if truth is not None:
        parts.append(TRUTH.pack(*truth))
    return message(FRAME, b"".join(parts))


class WorldSlot(NamedTuple):
    """One slot in a WORLD message: its true pose (None without a body) and what holds it."""

    pose: Pose | None
    connected: bool
    peer: bool


class WorldState(NamedTuple):
    """One decoded WORLD message: the ground truth of world tick ``tick`` (an observer's)."""

    tick: int
    t: float
    nas: float
    slots: tuple[WorldSlot, ...]


def encode_world(tick: int, t: float, nas: float, slots: list[WorldSlot] | tuple[WorldSlot, ...]) -> bytes:
    """A WORLD message: the world's truth at tick ``tick`` (slot number k + 1 is ``slots[k]``)."""
    if len(slots) > MAX_WORLD_SLOTS:
        raise WireError("too_long", f"WORLD of {len(slots)} slots (at most {MAX_WORLD_SLOTS})")
    parts = [WORLD_HEAD.pack(tick, t, nas, len(slots))]
    for s in slots:
        flags = (WORLD_IN_WORLD if s.pose is not None else 0) | (WORLD_CONNECTED if s.connected else 0)
        flags |= WORLD_PEER if s.peer else 0
        x, y, theta = s.pose if s.pose is not None else (0.0, 0.0, 0.0)
        parts.append(WORLD_SLOT.pack(flags, x, y, theta))
    return message(WORLD, b"".join(parts))


def decode_world(payload: bytes) -> WorldState:
    """The WORLD ``payload``; WireError("malformed") when its layout is wrong."""
    if len(payload) < WORLD_HEAD.size:
        raise WireError("malformed", f"WORLD of {len(payload)} bytes (at least {WORLD_HEAD.size})")
    tick, t, nas, n = WORLD_HEAD.unpack_from(payload)
    if len(payload) != WORLD_HEAD.size + n * WORLD_SLOT.size:
        raise WireError("malformed", f"WORLD of {len(payload)} bytes for {n} slots")
    slots = []
    for k in range(n):
        flags, x, y, theta = WORLD_SLOT.unpack_from(payload, WORLD_HEAD.size + k * WORLD_SLOT.size)
        if flags & ~(WORLD_IN_WORLD | WORLD_CONNECTED | WORLD_PEER):
            raise WireError("malformed", f"WORLD slot {k + 1} with unknown flags {flags}")
        pose = Pose(x, y, theta) if flags & WORLD_IN_WORLD else None
        slots.append(WorldSlot(pose, bool(flags & WORLD_CONNECTED), bool(flags & WORLD_PEER)))
    return WorldState(tick, t, nas, tuple(slots))


def encode_command(tick: int, command: MotionCommand) -> bytes:
    """A COMMAND message answering the frame of world tick ``tick`` (only v and omega travel)."""
    return message(COMMAND, COMMAND_BODY.pack(tick, command.v, command.omega))


# -- decoding -------------------------------------------------------------------------------------

_KINDS = {int(k): k for k in Kind}


def decode_frame(payload: bytes) -> Frame:
    """The FRAME ``payload``; WireError("malformed") when its layout is wrong."""
    if len(payload) < FRAME_HEAD.size:
        raise WireError("malformed", f"FRAME of {len(payload)} bytes (at least {FRAME_HEAD.size})")
    v = FRAME_HEAD.unpack_from(payload)
    flags, count = v[26], v[27]
    size = FRAME_HEAD.size + count * SIGHTING.size + (TRUTH.size if flags & FLAG_TRUTH else 0)
    if len(payload) != size or flags & ~FLAG_TRUTH:
        raise WireError("malformed", f"FRAME of {len(payload)} bytes, flags {flags}: its layout needs {size}")
    kinds = v[7:15]
    if any(k not in _KINDS for k in kinds):
        raise WireError("malformed", f"FRAME with an unknown proximity kind in {list(kinds)}")
    floor = v[2:6]
    if floor == DARK_FLOOR and not any(math.copysign(1.0, x) < 0 for x in floor):
        floor = DARK_FLOOR  # the shared constant, as the simulator's own frames use it
    readings = [
        NOTHING if k == 0 and r == math.inf else ProximityReading(_KINDS[k], r)
        for k, r in zip(kinds, v[15:23], strict=True)
    ]
    prox = CLEAR if all(r is NOTHING for r in readings) else tuple(readings)
    offset = FRAME_HEAD.size
    seen = []
    for _ in range(count):
        seen.append(LandmarkSighting(*SIGHTING.unpack_from(payload, offset)))
        offset += SIGHTING.size
    truth = Pose(*TRUTH.unpack_from(payload, offset)) if flags & FLAG_TRUTH else None
    landmarks = tuple(seen) if seen else NO_LANDMARKS
    frame = SensorFrame(v[1], floor, v[6], prox, landmarks, Pose(v[23], v[24], v[25]))
    return Frame(v[0], frame, truth)


def decode_command(payload: bytes) -> tuple[int, float, float]:
    """(tick, v, omega) of a COMMAND ``payload``."""
    if len(payload) != COMMAND_BODY.size:
        raise WireError("malformed", f"COMMAND of {len(payload)} bytes (expected {COMMAND_BODY.size})")
    return COMMAND_BODY.unpack(payload)


def decode_json(kind: int, payload: bytes) -> dict[str, Any]:
    """The JSON object of a JOIN, WELCOME, ERROR or BYE; WireError("malformed") otherwise."""
    try:
        body = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise WireError("malformed", f"{NAMES[kind]} is not UTF-8 JSON") from None
    if not isinstance(body, dict):
        raise WireError("malformed", f"{NAMES[kind]} is not a JSON object")
    return body


class Reader:
    """Splits a byte stream into (type, payload) messages, checking every header.

    Raises WireError: ``garbage`` (no magic: not this protocol), ``version`` (another protocol
    version; an ERROR of any version is still read, so its words reach the user), ``too_long``
    (a length beyond the type's bound) or ``malformed`` (an unknown type).  Holds at most one
    message's bytes plus what one ``feed`` brought.
    """

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> None:
        self._buf += data

    def messages(self) -> Iterator[tuple[int, bytes]]:
        buf = self._buf
        while len(buf) >= HEADER.size:
            magic, version, kind, length = HEADER.unpack_from(buf)
            if magic != MAGIC:
                head = bytes(buf[:8])
                raise WireError("garbage", f"not a kobot world message (it starts {head!r})")
            if version != VERSION and kind != ERROR:
                raise WireError("version", f"protocol version {version}; this end speaks {VERSION}")
            if kind not in MAX_PAYLOAD:
                raise WireError("malformed", f"unknown message type {kind}")
            if length > MAX_PAYLOAD[kind]:
                bound = MAX_PAYLOAD[kind]
                raise WireError("too_long", f"{NAMES[kind]} of {length} bytes (at most {bound})")
            end = HEADER.size + length
            if len(buf) < end:
                return
            payload = bytes(buf[HEADER.size : end])
            del buf[:end]
            yield kind, payload
