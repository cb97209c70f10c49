"""NatNet packets built for the tests from the documented layout (docs/arena.md, NatNet table).

Written from the table, not from the station's decoder: every block a Motive frame can carry
(marker sets, legacy markers, rigid bodies, skeletons, 4.1's assets, labeled markers, force
plates, devices), each with 4.1's byte counts, and the frame suffix of 3.x or 4.x.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field


@dataclass
class Body:
    """A rigid body as Motive sends it: id, position (tracker axes), quaternion (x, y, z, w), valid."""

    id: int
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    valid: bool = True
    error: float = 0.0005


def yaw_body(
    body_id: int, x: float, y: float, theta: float, up: str = "y", height: float = 0.1, valid: bool = True
) -> Body:
    """A robot at arena (x, y) heading theta, in Motive's axes (Y-up: Z = -y; Z-up: Z = height)."""
    s, c = math.sin(theta / 2), math.cos(theta / 2)
    if up == "y":
        return Body(body_id, (x, height, -y), (0.0, s, 0.0, c), valid)
    return Body(body_id, (x, y, height), (0.0, 0.0, s, c), valid)


@dataclass
class Extras:
    """The blocks around the rigid bodies, to check that the decoder walks over them."""

    marker_sets: Sequence[tuple[str, int]] = ()  # (name, marker count)
    other_markers: int = 0
    skeletons: Sequence[Sequence[Body]] = ()
    assets: Sequence[tuple[int, Sequence[Body], int]] = ()  # (id, rigid bodies, marker count)
    labeled_markers: int = 0
    force_plates: Sequence[Sequence[int]] = ()  # per plate: frames per channel
    devices: Sequence[Sequence[int]] = ()
    eod: bool = True
    timecode: tuple[int, int] = (0, 0)
    extra: dict = field(default_factory=dict)


def _rb(b: Body) -> bytes:
    return struct.pack("<i3f4ffh", b.id, *b.pos, *b.quat, b.error, 1 if b.valid else 0)


def _block(count: int, body: bytes, sized: bool) -> bytes:
    """A count, (4.1+) the block's byte count, then its items."""
    return struct.pack("<i", count) + (struct.pack("<i", len(body)) if sized else b"") + body


def frame_payload(
    version: tuple[int, int],
    bodies: Sequence[Body],
    timestamp: float,
    frame: int = 0,
    extras: Extras | None = None,
) -> bytes:
    """A NAT_FRAMEOFDATA payload of NatNet ``version`` (3.0, 3.1, 4.0, 4.1)."""
    e = extras or Extras()
    sized = version >= (4, 1)
    out = struct.pack("<i", frame)
    ms = b"".join(
        name.encode() + b"\0" + struct.pack("<i", n) + b"\x00" * 12 * n for name, n in e.marker_sets
    )
    out += _block(len(e.marker_sets), ms, sized)
    out += _block(e.other_markers, struct.pack("<3f", 0.1, 0.2, 0.3) * e.other_markers, sized)
    out += _block(len(bodies), b"".join(_rb(b) for b in bodies), sized)
    sk = b"".join(
        struct.pack("<ii", 900 + k, len(bones)) + b"".join(_rb(b) for b in bones)
        for k, bones in enumerate(e.skeletons)
    )
    out += _block(len(e.skeletons), sk, sized)
    if sized:
        assets = b""
        for asset_id, rbs, markers in e.assets:
            assets += struct.pack("<ii", asset_id, len(rbs)) + b"".join(_rb(b) for b in rbs)
            assets += (
                struct.pack("<i", markers) + struct.pack("<i3ffhf", 7, 0.0, 0.0, 0.0, 0.01, 0, 0.0) * markers
            )
        out += _block(len(e.assets), assets, sized)
    out += _block(
        e.labeled_markers,
        struct.pack("<i3ffhf", 65537, 1.0, 2.0, 3.0, 0.014, 0, 0.0001) * e.labeled_markers,
        sized,
    )
    for devs in (e.force_plates, e.devices):
        body = b""
        for k, channels in enumerate(devs):
            body += struct.pack("<ii", k + 1, len(channels))
            for frames in channels:
                body += struct.pack("<i", frames) + struct.pack("<f", 1.5) * frames
        out += _block(len(devs), body, sized)
    out += struct.pack("<II", *e.timecode) + struct.pack("<d", timestamp)
    out += struct.pack("<QQQ", 10, 20, 30)  # high-resolution stamps (3.0 and later)
    if version[0] >= 4:
        out += struct.pack("<II", 12, 34)  # precision timestamp (4.x)
    out += struct.pack("<h", 0)
    if e.eod:
        out += struct.pack("<i", 0)
    return out


def packet(message: int, payload: bytes) -> bytes:
    """A NatNet datagram: message id, payload size (uint16 each), payload."""
    return struct.pack("<HH", message, len(payload)) + payload


def frame_packet(
    version: tuple[int, int],
    bodies: Sequence[Body],
    timestamp: float,
    frame: int = 0,
    extras: Extras | None = None,
) -> bytes:
    return packet(7, frame_payload(version, bodies, timestamp, frame, extras))


def server_info(
    version: tuple[int, int], app: str = "Motive", app_version: tuple[int, ...] = (3, 1, 0, 0)
) -> bytes:
    """NAT_SERVERINFO: app name (256 bytes), app version, NatNet version, then the connection info."""
    payload = app.encode().ljust(256, b"\0") + bytes(app_version) + bytes((*version, 0, 0))
    payload += struct.pack("<QH?4s", 10_000_000, 1511, False, bytes((239, 255, 42, 99)))
    return packet(1, payload)
