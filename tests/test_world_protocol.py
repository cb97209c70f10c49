"""The world protocol's wire format against docs/world-protocol.md, read by a decoder of its own.

The decoder below is written from the documented byte layout (offsets, sizes, little-endian
float64), not from sim_hal/serve/wire.py: it reads each field at its documented offset with
``int.from_bytes`` and single-value ``struct.unpack_from`` calls.  Commands and joins are
built the same way, by hand, and fed to the library's decoder.
"""

from __future__ import annotations

import json
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.commands import MotionCommand
from hal.frames import (
    CLEAR,
    DARK_FLOOR,
    NO_LANDMARKS,
    NOTHING,
    Kind,
    LandmarkSighting,
    Pose,
    ProximityReading,
    SensorFrame,
)
from sim_hal.scenario import load_scenario
from sim_hal.sensing import Senses
from sim_hal.serve import wire
from sim_hal.swarm import Swarm


def f64(data: bytes, offset: int) -> float:
    return struct.unpack_from("<d", data, offset)[0]


def documented_decode(message: bytes) -> dict:
    """One FRAME message, field by field at the offsets docs/world-protocol.md gives."""
    assert message[0:2] == b"KW"
    assert message[2] == 1 and message[3] == 4  # version 1, FRAME
    n = int.from_bytes(message[4:6], "little")
    p = message[6:]
    assert len(p) == n
    out = {
        "tick": int.from_bytes(p[0:8], "little"),
        "t": f64(p, 8),
        "floor": [f64(p, 16 + 8 * k) for k in range(4)],
        "intensity": f64(p, 48),
        "kinds": list(p[56:64]),
        "ranges": [f64(p, 64 + 8 * k) for k in range(8)],
        "odometry": [f64(p, 128 + 8 * k) for k in range(3)],
        "flags": p[152],
    }
    count = p[153]
    sightings = []
    for k in range(count):
        base = 154 + 28 * k
        mid = int.from_bytes(p[base : base + 4], "little", signed=True)
        sightings.append([mid, f64(p, base + 4), f64(p, base + 12), f64(p, base + 20)])
    out["sightings"] = sightings
    end = 154 + 28 * count
    if out["flags"] & 1:
        out["truth"] = [f64(p, end + 8 * k) for k in range(3)]
        end += 24
    assert end == n
    return out


def as_documented(frame: SensorFrame, tick: int, truth: Pose | None = None) -> dict:
    out = {
        "tick": tick,
        "t": frame.t,
        "floor": list(frame.floor_raw),
        "intensity": frame.intensity,
        "kinds": [int(r.kind) for r in frame.proximity],
        "ranges": [r.range_m for r in frame.proximity],
        "odometry": list(frame.odometry),
        "flags": 1 if truth is not None else 0,
        "sightings": [[s.marker_id, s.range_m, s.bearing_rad, s.yaw_rad] for s in frame.landmarks],
    }
    if truth is not None:
        out["truth"] = list(truth)
    return out


def busy_frames(n: int = 300) -> list[tuple[int, SensorFrame, Pose]]:
    """Real frames from a crowded run: robots, walls, landmarks and the cue all in view."""
    small = [("robots", 6), ("arena.width", 1.0), ("arena.height", 1.0)]
    sc = load_scenario("paper-static", [*small, ("cue.x", 0.5), ("cue.y", 0.5), ("cue.radius", 0.4)])
    swarm = Swarm(sc, 3)
    senses = Senses(swarm.world)
    out = []
    for _ in range(n):
        for i in range(sc.robots):
            out.append((swarm.ticks, senses.frame(i, swarm.t), swarm.world.pose(i)))
        swarm.step()
    return out


def test_frames_decode_field_by_field_as_documented() -> None:
    frames = busy_frames()
    seen = {"robot": 0, "obstacle": 0, "landmark": 0, "floor": 0}
    for tick, frame, pose in frames:
        for truth in (None, pose):
            data = wire.encode_frame(tick, frame, truth)
            assert documented_decode(data) == as_documented(frame, tick, truth)
        kinds = {r.kind for r in frame.proximity}
        seen["robot"] += Kind.ROBOT in kinds
        seen["obstacle"] += Kind.OBSTACLE in kinds
        seen["landmark"] += bool(frame.landmarks)
        seen["floor"] += frame.intensity > 0
    assert all(v > 10 for v in seen.values()), seen  # every field was exercised


def test_a_decoded_frame_is_the_sensed_frame_bit_for_bit_with_the_shared_constants() -> None:
    for tick, frame, _ in busy_frames(60):
        got = wire.decode_frame(wire.encode_frame(tick, frame)[6:])
        assert got.tick == tick and got.truth is None
        assert got.frame == frame
        assert struct.pack("<d", got.frame.t) == struct.pack("<d", frame.t)
        for mine, theirs in ((got.frame.proximity, CLEAR), (got.frame.floor_raw, DARK_FLOOR)):
            assert (mine is theirs) == (mine == theirs)
        assert (got.frame.landmarks is NO_LANDMARKS) == (not frame.landmarks)
        assert all((r is NOTHING) == (r == NOTHING) for r in got.frame.proximity)


def hand_header(kind: int, payload: bytes, version: int = 1, magic: bytes = b"KW") -> bytes:
    return magic + bytes([version, kind]) + len(payload).to_bytes(2, "little") + payload


def test_commands_and_joins_built_by_hand_from_the_doc_are_understood() -> None:
    payload = (41).to_bytes(8, "little") + struct.pack("<d", 0.07) + struct.pack("<d", -1.25)
    reader = wire.Reader()
    body = json.dumps({"kind": "agent", "id": "kobot-01", "tick_s": 0.512, "body": {}}).encode()
    reader.feed(hand_header(5, payload) + hand_header(1, body))
    (k1, p1), (k2, p2) = list(reader.messages())
    assert (k1, wire.decode_command(p1)) == (wire.COMMAND, (41, 0.07, -1.25))
    assert (k2, wire.decode_json(k2, p2)["id"]) == (wire.JOIN, "kobot-01")
    # and the library's COMMAND is those 30 bytes
    assert wire.encode_command(41, MotionCommand(0.07, -1.25, 99.0, 3)) == hand_header(5, payload)


@pytest.mark.parametrize(
    "data, code",
    [
        (b"GET / HTTP/1.1\r\n\r\n", "garbage"),
        (hand_header(4, b"", version=2), "version"),
        (hand_header(9, b""), "malformed"),
        (b"KW\x01\x05\xff\x00", "too_long"),  # a COMMAND announcing 255 bytes
        (b"KW\x01\x07\x01\x00", "too_long"),  # a HEARTBEAT is empty
    ],
)
def test_the_reader_names_what_is_wrong_with_a_header(data: bytes, code: str) -> None:
    reader = wire.Reader()
    reader.feed(data)
    with pytest.raises(wire.WireError) as caught:
        list(reader.messages())
    assert caught.value.code == code
    assert "\n" not in str(caught.value)


def test_an_error_of_another_version_is_still_read() -> None:
    reader = wire.Reader()
    reader.feed(hand_header(3, b'{"code":"x","message":"bye"}', version=9))
    assert [k for k, _ in reader.messages()] == [wire.ERROR]


def test_a_frame_of_the_wrong_length_or_kind_is_malformed() -> None:
    _, frame, _ = busy_frames(1)[0]
    good = wire.encode_frame(3, frame)[6:]
    for bad in (good[:-1], good + b"\0", good[:56] + b"\x07" + good[57:], good[:152] + b"\x02" + good[153:]):
        with pytest.raises(wire.WireError) as caught:
            wire.decode_frame(bad)
        assert caught.value.code == "malformed"


numbers = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=200, deadline=None)
@given(
    tick=st.integers(0, 2**64 - 1),
    values=st.lists(numbers, min_size=9, max_size=9),
    prox=st.lists(st.tuples(st.sampled_from(list(Kind)), numbers), min_size=8, max_size=8),
    seen=st.lists(st.tuples(st.integers(-(2**31), 2**31 - 1), numbers, numbers, numbers), max_size=255),
    truth=st.none() | st.tuples(numbers, numbers, numbers),
)
def test_every_frame_decodes_by_the_documented_layout(tick, values, prox, seen, truth) -> None:
    t, f0, f1, f2, f3, intensity, ox, oy, oth = values
    frame = SensorFrame(
        t,
        (f0, f1, f2, f3),
        intensity,
        tuple(ProximityReading(k, r) for k, r in prox),
        tuple(LandmarkSighting(*s) for s in seen),
        Pose(ox, oy, oth),
    )
    data = wire.encode_frame(tick, frame, Pose(*truth) if truth is not None else None)
    got = documented_decode(data)
    want = as_documented(frame, tick, Pose(*truth) if truth is not None else None)
    assert json.dumps(got) == json.dumps(want)  # NaN != NaN, but both are written NaN
    assert len(data) - 6 <= wire.MAX_PAYLOAD[wire.FRAME]
