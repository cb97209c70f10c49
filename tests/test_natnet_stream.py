"""The simulator's NatNet stream, read by a decoder written from the SDK's documented layout.

The decoder below is this file's own: its struct formats and its field walk follow the NatNet
layout (docs/natnet.md, from the SDK's PacketClient.cpp and NatNetClient.py), not the encoder in
sim_hal/mocap, which is used only to drive the stream. It walks every section a NatNet 3.1 or
4.1 frame can hold (marker sets, skeletons, assets, labeled markers, force plates, devices),
checks 4.1's per-section byte counts against what it walked, and insists on reading the packet
to its last byte. Packets are real UDP datagrams on 127.0.0.1 (ephemeral ports), multicast on
the loopback interface.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import math
import random
import socket
import struct
import threading
import time
import unicodedata
from collections.abc import Iterator
from typing import Any, NamedTuple

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kobot_agent import __version__
from sim_hal.mocap import MocapBody, NatNetStreamer, parse_mocap_url

HEIGHT_M = 0.1  # the constant marker height docs/natnet.md gives
BASELINE_M = 0.1  # heading jitter = noise_m / 0.1 m (docs/natnet.md)
MAX_DATAGRAM = 65507  # IPv4 UDP's largest payload
IP_RECVTTL = 12  # Linux <netinet/in.h>; Python's socket module has no name for it
VERSIONS = {"3.1": (3, 1), "4.1": (4, 1)}
F32 = float(np.finfo(np.float32).eps)
APP_VERSION = tuple(int(p) for p in (__version__.split(".") + ["0"] * 4)[:4])  # "0.1.0" -> 0.1.0.0


# -- an independent NatNet decoder -------------------------------------------------------------


class Reader:
    """Little-endian fields from a packet, refusing to read past its end."""

    def __init__(self, data: bytes) -> None:
        self.data, self.at = data, 0

    def take(self, fmt: str) -> tuple[Any, ...]:
        fmt = "<" + fmt
        size = struct.calcsize(fmt)
        if self.at + size > len(self.data):
            raise ValueError(
                f"truncated at byte {self.at}: {size} more needed, {len(self.data) - self.at} left"
            )
        values = struct.unpack_from(fmt, self.data, self.at)
        self.at += size
        return values

    def one(self, fmt: str) -> Any:
        return self.take(fmt)[0]

    def cstring(self) -> str:
        end = self.data.index(b"\0", self.at)
        text = self.data[self.at : end].decode("utf-8")
        self.at = end + 1
        return text


class RigidBody(NamedTuple):
    id: int
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  # qx, qy, qz, qw
    mean_error: float
    params: int

    @property
    def tracking_valid(self) -> bool:
        return bool(self.params & 0x01)


class Frame(NamedTuple):
    number: int
    bodies: list[RigidBody]
    timecode: tuple[int, int]
    timestamp: float
    stamps: tuple[int, int, int]  # camera mid-exposure, data received, transmit
    precision: tuple[int, int] | None  # NatNet 4.1+: seconds, fractional seconds
    params: int


def _rigid_body(r: Reader) -> RigidBody:
    body_id = r.one("i")
    position = r.take("3f")
    orientation = r.take("4f")
    mean_error, params = r.take("fh")  # NatNet 3.0+: no per-body marker lists
    return RigidBody(body_id, position, orientation, mean_error, params)


def decode_frame(packet: bytes, major: int, minor: int) -> Frame:
    """A NAT_FRAMEOFDATA packet (NatNet 3.x or 4.x) -> Frame; ValueError/AssertionError if off."""
    assert major >= 3, "this decoder reads NatNet 3.0 and later"
    sized = (major, minor) >= (4, 1)  # 4.1+: an int32 byte count after each section's count
    r = Reader(packet)
    message, payload = r.take("HH")
    assert message == 7, f"message id {message}, not NAT_FRAMEOFDATA"
    assert payload == len(packet) - 4, f"header says {payload} payload bytes, datagram has {len(packet) - 4}"
    number = r.one("i")

    @contextlib.contextmanager
    def section() -> Iterator[int]:
        count = r.one("i")
        assert count >= 0
        declared = r.one("i") if sized else None
        start = r.at
        yield count
        if declared is not None:
            assert r.at - start == declared, (
                f"section at {start}: {declared} bytes declared, {r.at - start} read"
            )

    with section() as count:  # marker sets
        for _ in range(count):
            r.cstring()
            r.take(f"{3 * r.one('i')}f")
    with section() as count:  # legacy "other" (unlabeled) markers
        r.take(f"{3 * count}f")
    with section() as count:
        bodies = [_rigid_body(r) for _ in range(count)]
    with section() as count:  # skeletons: id, bones
        for _ in range(count):
            r.one("i")
            for _ in range(r.one("i")):
                _rigid_body(r)
    if sized:
        with section() as count:  # assets (NatNet 4.1+): id, rigid bodies, markers
            for _ in range(count):
                r.one("i")
                for _ in range(r.one("i")):
                    _rigid_body(r)
                for _ in range(r.one("i")):
                    r.take("i3ffhf")
    with section() as count:  # labeled markers: id, position, size, params, residual (3.0+)
        for _ in range(count):
            r.take("i3ffhf")
    for _ in range(2):  # force plates, then devices: id, channels of frames of floats
        with section() as count:
            for _ in range(count):
                r.one("i")
                for _ in range(r.one("i")):
                    r.take(f"{r.one('i')}f")
    timecode = r.take("II")
    timestamp = r.one("d")
    stamps = r.take("QQQ")
    precision = r.take("II") if sized else None
    params = r.one("h")
    assert r.one("i") == 0, "end-of-data tag"
    assert r.at == len(packet), f"{len(packet) - r.at} bytes after the end-of-data tag"
    return Frame(number, bodies, timecode, timestamp, stamps, precision, params)


class ServerInfo(NamedTuple):
    name: str
    version: tuple[int, ...]
    natnet: tuple[int, ...]
    clock_hz: int
    data_port: int
    multicast: bool
    group: str


def decode_serverinfo(packet: bytes) -> ServerInfo:
    """NAT_SERVERINFO: sSender (name[256], version[4], NatNet version[4]) + the 3.0+ connection info."""
    r = Reader(packet)
    message, payload = r.take("HH")
    assert message == 1 and payload == len(packet) - 4 == 279
    name = r.one("256s").split(b"\0", 1)[0].decode()
    version, natnet = r.take("4B"), r.take("4B")
    clock_hz, data_port, multicast = r.take("QHB")
    group = socket.inet_ntoa(r.one("4s"))
    assert r.at == len(packet)
    return ServerInfo(name, version, natnet, clock_hz, data_port, bool(multicast), group)


class Description(NamedTuple):
    name: str
    id: int
    parent: int
    offset: tuple[float, float, float]
    markers: int


def decode_modeldef(packet: bytes, major: int, minor: int) -> list[Description]:
    """NAT_MODELDEF holding rigid-body descriptions (type 1) only."""
    sized = (major, minor) >= (4, 1)  # 4.1+: an int32 byte count after each description's type
    r = Reader(packet)
    message, payload = r.take("HH")
    assert message == 5 and payload == len(packet) - 4
    out = []
    for _ in range(r.one("i")):
        kind = r.one("i")
        assert kind == 1, f"description type {kind}"
        declared = r.one("i") if sized else None
        start = r.at
        name = r.cstring()
        body_id, parent = r.take("ii")
        offset = r.take("3f")
        markers = r.one("i")
        r.take(f"{3 * markers}f{markers}i")
        for _ in range(markers if major >= 4 else 0):
            r.cstring()
        if declared is not None:
            assert r.at - start == declared
        out.append(Description(name, body_id, parent, offset, markers))
    assert r.at == len(packet)
    return out


# -- sockets and poses -------------------------------------------------------------------------


@contextlib.contextmanager
def receiver(group: str | None = None) -> Iterator[socket.socket]:
    """A UDP socket on an ephemeral port of 127.0.0.1 (or of ``group``, joined on loopback)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        if group is None:
            sock.bind(("127.0.0.1", 0))
        else:
            sock.bind((group, 0))
            membership = socket.inet_aton(group) + socket.inet_aton("127.0.0.1")
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
        sock.settimeout(2.0)
        yield sock
    finally:
        sock.close()


def url_of(sock: socket.socket) -> str:
    host, port = sock.getsockname()
    return f"natnet://{host}:{port}"


def recv_all(sock: socket.socket, count: int) -> list[bytes]:
    return [sock.recv(1 << 16) for _ in range(count)]


def request(streamer: NatNetStreamer, client: socket.socket, packet: bytes) -> bytes:
    """Send one request to the command port, poll until the reply arrives (2 s at most)."""
    client.sendto(packet, ("127.0.0.1", streamer.command_port))
    deadline = time.monotonic() + 2.0
    client.settimeout(0.005)
    while time.monotonic() < deadline:
        streamer.poll()
        with contextlib.suppress(TimeoutError):
            return client.recv(1 << 16)
    raise AssertionError("no reply from the command port")


def expected(body: MocapBody, up: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Position and quaternion (qx, qy, qz, qw) as docs/natnet.md maps the arena pose."""
    s, c = math.sin(body.theta / 2), math.cos(body.theta / 2)
    if up == "y":
        return (body.x, HEIGHT_M, -body.y), (0.0, s, 0.0, c)
    return (body.x, body.y, HEIGHT_M), (0.0, 0.0, s, c)


def heading(q: tuple[float, ...], up: str) -> float:
    """The arena heading a decoded quaternion turns by (about the up axis)."""
    return 2.0 * math.atan2(q[1] if up == "y" else q[2], q[3])


def wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def arena_xy(position: tuple[float, ...], up: str) -> tuple[float, float]:
    return (position[0], -position[2]) if up == "y" else (position[0], position[1])


def swarm(rng: np.random.Generator, n: int = 20) -> list[MocapBody]:
    xs, ys = rng.uniform(0.0, 4.0, n), rng.uniform(0.0, 3.0, n)
    thetas = rng.uniform(-math.pi, math.pi, n)
    return [
        MocapBody(i + 1, float(x), float(y), float(t), True)
        for i, (x, y, t) in enumerate(zip(xs, ys, thetas, strict=True))
    ]


# -- the stream decodes to the true poses ------------------------------------------------------


@pytest.mark.parametrize("up", ["y", "z"])
@pytest.mark.parametrize("version", ["3.1", "4.1"])
def test_frames_at_120_hz_with_20_bodies_decode_to_the_true_poses(version: str, up: str) -> None:
    rng = np.random.default_rng(2207)
    rate, count = 120.0, 60
    truth: list[tuple[float, list[MocapBody]]] = []
    arrivals: list[tuple[float, bytes]] = []
    with receiver() as sock, NatNetStreamer(url_of(sock), version=version, up=up) as streamer:

        def listen() -> None:
            with contextlib.suppress(TimeoutError):
                while len(arrivals) < count:
                    arrivals.append((time.monotonic(), sock.recv(1 << 16)))

        thread = threading.Thread(target=listen, daemon=True)
        thread.start()
        bodies = swarm(rng)
        start = time.monotonic()
        for k in range(count):
            time.sleep(max(0.0, start + k / rate - time.monotonic()))
            bodies = [  # the robots move between frames, each a little
                MocapBody(
                    b.id, b.x + rng.normal(0, 0.01), b.y + rng.normal(0, 0.01), wrap(b.theta + 0.1), True
                )
                for b in bodies
            ]
            t = 1000.0 + k * 0.512
            streamer.publish(t, bodies)
            truth.append((t, bodies))
        thread.join(5.0)
        assert streamer.stats()["frames_sent"] == count

    assert len(arrivals) == count, f"{len(arrivals)} of {count} frames arrived"
    major, minor = VERSIONS[version]
    for k, ((t, bodies), (_, packet)) in enumerate(zip(truth, arrivals, strict=True)):
        frame = decode_frame(packet, major, minor)
        assert frame.number == k
        assert frame.timestamp == t  # the simulated time, as a double
        assert frame.params == (0x02 if k == 0 else 0)  # "tracked models changed" on the first frame
        assert len(packet) == (842 if version == "3.1" else 886)  # 20 bodies: one Ethernet frame
        assert [b.id for b in frame.bodies] == [b.id for b in bodies]
        for body, got in zip(bodies, frame.bodies, strict=True):
            position, quaternion = expected(body, up)
            assert got.tracking_valid and got.mean_error == 0.0
            np.testing.assert_allclose(got.position, position, rtol=2 * F32, atol=1e-9)
            np.testing.assert_allclose(got.orientation, quaternion, rtol=0, atol=2 * F32)
            assert abs(wrap(heading(got.orientation, up) - body.theta)) < 1e-6
    stamps = [decode_frame(p, major, minor).stamps for _, p in arrivals]
    assert all(a[2] <= b[2] for a, b in itertools.pairwise(stamps))  # transmit stamps never go back


@pytest.mark.parametrize("version", ["3.1", "4.1"])
def test_multicast_on_the_loopback_interface(version: str) -> None:
    group = "239.255.42.99"  # Motive's default group; the port is this test's own
    with contextlib.ExitStack() as stack:
        try:
            sock = stack.enter_context(receiver(group))
        except OSError as exc:
            pytest.skip(f"the kernel refuses multicast on the loopback interface: {exc}")
        sock.setsockopt(socket.IPPROTO_IP, IP_RECVTTL, 1)
        bodies = swarm(np.random.default_rng(7))
        with NatNetStreamer(url_of(sock), version=version) as streamer:
            for k in range(5):
                streamer.publish(float(k), bodies)
            for k in range(5):
                packet, ancillary, _, _ = sock.recvmsg(1 << 16, socket.CMSG_SPACE(4))
                frame = decode_frame(packet, *VERSIONS[version])
                assert frame.number == k and len(frame.bodies) == 20
                ttl = [struct.unpack("i", d)[0] for lvl, kind, d in ancillary if kind == socket.IP_TTL]
                assert ttl == [1]  # a lab network's multicast never leaves the subnet
                for body, got in zip(bodies, frame.bodies, strict=True):
                    np.testing.assert_allclose(got.position, expected(body, "y")[0], rtol=2 * F32)
            client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            with client:
                client.bind(("127.0.0.1", 0))
                info = decode_serverinfo(request(streamer, client, struct.pack("<HH", 0, 0)))
            assert info.multicast and info.group == group and info.data_port == sock.getsockname()[1]


# -- the command port ----------------------------------------------------------------------------


def _adjacent_ports() -> tuple[socket.socket, socket.socket]:
    """A receiver on port P whose neighbour P - 1 is held by a spare socket (for the test to free)."""
    for _ in range(50):
        spare = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        spare.bind(("127.0.0.1", 0))
        data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            data.bind(("127.0.0.1", spare.getsockname()[1] + 1))
            data.settimeout(2.0)
            return spare, data
        except OSError:
            spare.close()
            data.close()
    raise AssertionError("no two adjacent free UDP ports on 127.0.0.1")


@pytest.mark.parametrize("version", ["3.1", "4.1"])
def test_the_command_port_answers_connect_and_modeldef(version: str) -> None:
    major, minor = VERSIONS[version]
    spare, data = _adjacent_ports()
    names = {1: "robot-001", 2: "robot-002", 3: "kobot ü"}
    with data, contextlib.ExitStack() as stack:
        spare.close()  # P - 1 is free now: the command port takes it, as Motive's 1510 beside 1511
        streamer = stack.enter_context(NatNetStreamer(url_of(data), version=version, names=names))
        assert streamer.command_port == data.getsockname()[1] - 1
        client = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
        client.bind(("127.0.0.1", 0))

        # The SDK's packet client sends an empty NAT_CONNECT; its Python client 270 bytes (a
        # requested version) and a spare NUL. Both get the same SERVERINFO.
        python_connect = bytearray(270)
        python_connect[:4], python_connect[265:269] = b"Ping", bytes([4, 1, 0, 0])
        for connect in (struct.pack("<HH", 0, 0), struct.pack("<HH", 0, 271) + bytes(python_connect) + b"\0"):
            info = decode_serverinfo(request(streamer, client, connect))
            assert info.name == "kobot-sim"
            assert info.version == APP_VERSION
            assert info.natnet == (major, minor, 0, 0)
            assert info.clock_hz > 0 and info.data_port == data.getsockname()[1]
            assert not info.multicast and info.group == "0.0.0.0"

        descriptions = decode_modeldef(request(streamer, client, struct.pack("<HH", 4, 0)), major, minor)
        assert [(d.id, d.name) for d in descriptions] == sorted(names.items())
        assert all(d.parent == -1 and d.offset == (0, 0, 0) and d.markers == 0 for d in descriptions)

        # A body that has no name is described once it is streamed, and the frame says so.
        bodies = [MocapBody(i, 0.5 * i, 1.0, 0.0, True) for i in (1, 2, 3)]
        streamer.publish(0.0, bodies)
        streamer.publish(0.1, bodies)
        streamer.publish(0.2, [*bodies, MocapBody(7, 2.0, 2.0, 1.0, True)])
        frames = [decode_frame(data.recv(1 << 16), major, minor) for _ in range(3)]
        assert [f.params & 0x02 for f in frames] == [0x02, 0, 0x02]
        descriptions = decode_modeldef(request(streamer, client, struct.pack("<HH", 4, 0)), major, minor)
        assert [(d.id, d.name) for d in descriptions] == [*sorted(names.items()), (7, "Rigid Body 7")]
        assert streamer.stats()["commands_answered"] == 4


@pytest.mark.parametrize("version", ["3.1", "4.1"])
def test_set_name_renames_a_body_in_modeldef_and_the_next_frame_says_so(version: str) -> None:
    """The world server names a slot's body after the robot that joins it, after construction."""
    major, minor = VERSIONS[version]
    names = {1: "slot-1", 2: "slot-2"}
    with receiver() as data, contextlib.ExitStack() as stack:
        streamer = stack.enter_context(NatNetStreamer(url_of(data), version=version, names=names))
        client = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
        client.bind(("127.0.0.1", 0))
        modeldef = struct.pack("<HH", 4, 0)
        names[2] = "changed-by-the-caller"  # the streamer keeps its own copy
        described = decode_modeldef(request(streamer, client, modeldef), major, minor)
        assert [(d.id, d.name) for d in described] == [(1, "slot-1"), (2, "slot-2")]
        bodies = [MocapBody(i, 0.5 * i, 1.0, 0.0, True) for i in (1, 2)]
        streamer.publish(0.0, bodies)
        streamer.set_name(2, "kobot-07")
        streamer.set_name(5, "kobot-09")  # a body not streamed yet is described from now on
        streamer.publish(0.1, bodies)
        streamer.set_name(2, "kobot-07")  # no change: nothing to announce
        streamer.publish(0.2, bodies)
        frames = [decode_frame(data.recv(1 << 16), major, minor) for _ in range(3)]
        assert [f.params & 0x02 for f in frames] == [0x02, 0x02, 0]
        described = decode_modeldef(request(streamer, client, modeldef), major, minor)
        assert [(d.id, d.name) for d in described] == [(1, "slot-1"), (2, "kobot-07"), (5, "kobot-09")]
        for bad_id, bad_name, needle in ((True, "x", "body id"), (3, "", "name"), (3, "a\nb", "name")):
            with pytest.raises(ValueError, match=needle):
                streamer.set_name(bad_id, bad_name)


def test_the_command_port_moves_when_the_port_below_the_data_port_is_taken() -> None:
    spare, data = _adjacent_ports()
    with spare, data, NatNetStreamer(url_of(data)) as streamer:
        assert streamer.command_port not in (spare.getsockname()[1], data.getsockname()[1])
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client:
            client.bind(("127.0.0.1", 0))
            assert decode_serverinfo(request(streamer, client, struct.pack("<HH", 0, 0))).name == "kobot-sim"


GARBAGE = [  # (datagram, what the streamer makes of it)
    (b"", "malformed"),  # an empty datagram
    (b"\x00", "malformed"),
    (b"\x00\x00\x01", "malformed"),  # shorter than the 4-byte header
    (struct.pack("<HH", 0, 500) + b"Ping", "malformed"),  # says 500 bytes, carries 4
    (struct.pack("<HH", 77, 0), "unknown"),  # no such message
    (struct.pack("<HH", 7, 0), "unknown"),  # a frame of data is not a request
    (bytes(range(256)) * 4, "unknown"),
    (struct.pack("<HH", 10, 0), "ignored"),  # keep-alive
    (struct.pack("<HH", 9, 0), "ignored"),  # disconnect
    (struct.pack("<HH", 2, 10) + b"Bitstream\0", "ignored"),  # a Motive command
]


def test_bad_requests_are_counted_and_ignored() -> None:
    with (
        receiver() as sock,
        NatNetStreamer(url_of(sock)) as streamer,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client,
    ):
        client.bind(("127.0.0.1", 0))
        client.settimeout(0.05)
        for packet, _ in GARBAGE:
            client.sendto(packet, ("127.0.0.1", streamer.command_port))
        kinds = ("malformed", "unknown", "ignored")
        deadline = time.monotonic() + 2.0
        while sum(streamer.stats()[f"commands_{k}"] for k in kinds) < len(GARBAGE):
            assert time.monotonic() < deadline, streamer.stats()
            streamer.poll()
            time.sleep(0.001)
        with pytest.raises(TimeoutError):  # nothing was answered
            client.recv(1 << 16)
        stats = streamer.stats()
        assert {k: stats[f"commands_{k}"] for k in kinds} == {
            k: sum(kind == k for _, kind in GARBAGE) for k in kinds
        }
        assert stats["commands_answered"] == 0
        # ... and the port and the stream still work
        assert decode_serverinfo(request(streamer, client, struct.pack("<HH", 0, 0))).name == "kobot-sim"
        streamer.publish(1.0, swarm(np.random.default_rng(1)))
        assert len(decode_frame(sock.recv(1 << 16), 4, 1).bodies) == 20


# -- noise and dropout ---------------------------------------------------------------------------


def _run(
    streamer: NatNetStreamer, sock: socket.socket, bodies: list[MocapBody], frames: int, version: str
) -> list[Frame]:
    out = []
    for k in range(frames):
        streamer.publish(k / 120.0, bodies)
        out.append(decode_frame(sock.recv(1 << 16), *VERSIONS[version]))
    return out


@pytest.mark.parametrize(("version", "up"), [("4.1", "y"), ("3.1", "z")])
def test_jitter_has_the_documented_spread_from_the_streamers_own_generator(version: str, up: str) -> None:
    noise, frames = 0.004, 250  # 20 bodies x 250 frames = 5000 draws a coordinate
    bodies = swarm(np.random.default_rng(11))
    numpy_state, random_state = np.random.get_state()[1].copy(), random.getstate()
    with receiver() as sock, NatNetStreamer(url_of(sock), version=version, up=up, noise_m=noise, seed=3) as s:
        decoded = _run(s, sock, bodies, frames, version)
    assert (np.random.get_state()[1] == numpy_state).all() and random.getstate() == random_state
    errors = []
    for frame in decoded:
        for body, got in zip(bodies, frame.bodies, strict=True):
            x, y = arena_xy(got.position, up)
            height = got.position[1] if up == "y" else got.position[2]
            assert got.tracking_valid and height == np.float32(HEIGHT_M)
            assert got.mean_error == np.float32(noise)
            errors.append((x - body.x, y - body.y, wrap(heading(got.orientation, up) - body.theta)))
    errors_arr = np.array(errors)
    n = len(errors_arr)
    spreads = (noise, noise, noise / BASELINE_M)
    for axis, sigma in enumerate(spreads):
        column = errors_arr[:, axis]
        assert abs(column.mean()) < 5 * sigma / math.sqrt(n)
        # the sample standard deviation has a standard error of sigma / sqrt(2 n): 1 % here
        assert abs(column.std(ddof=1) / sigma - 1) < 6 / math.sqrt(2 * n)
    assert abs(np.corrcoef(errors_arr[:, 0], errors_arr[:, 1])[0, 1]) < 5 / math.sqrt(n)


def test_the_same_seed_gives_the_same_stream_and_another_seed_another() -> None:
    bodies = swarm(np.random.default_rng(5))
    streams = []
    for seed in (21, 21, 22):
        with receiver() as sock, NatNetStreamer(url_of(sock), noise_m=0.01, dropout=0.3, seed=seed) as s:
            streams.append([f.bodies for f in _run(s, sock, bodies, 20, "4.1")])
    assert streams[0] == streams[1] and streams[0] != streams[2]


def test_dropout_clears_the_flag_at_its_rate_and_holds_the_last_tracked_pose() -> None:
    p, frames = 0.25, 300  # 6000 draws
    bodies = swarm(np.random.default_rng(13))
    with receiver() as sock, NatNetStreamer(url_of(sock), noise_m=0.002, dropout=p, seed=8) as s:
        decoded = _run(s, sock, bodies, frames, "4.1")
        stats = s.stats()
    last: dict[int, RigidBody] = {}
    lost = 0
    for frame in decoded:
        for got in frame.bodies:
            if got.tracking_valid:
                assert got.mean_error == np.float32(0.002)
                last[got.id] = got
                continue
            lost += 1
            assert got.mean_error == 0.0
            if got.id in last:  # Motive streams a lost body at its last solved pose
                assert (got.position, got.orientation) == (last[got.id].position, last[got.id].orientation)
            else:  # never tracked yet: the origin, no rotation
                assert (got.position, got.orientation) == ((0, 0, 0), (0, 0, 0, 1))
    n = frames * len(bodies)
    assert abs(lost / n - p) < 4 * math.sqrt(p * (1 - p) / n)  # a 99.99 % binomial interval
    assert stats["bodies_dropped"] == lost and stats["bodies_untracked"] == 0
    assert stats["bodies_sent"] == n


def test_a_body_the_caller_marks_untracked_is_held_and_counted_apart_from_dropout() -> None:
    with receiver() as sock, NatNetStreamer(url_of(sock)) as s:
        first = [MocapBody(1, 1.0, 2.0, 0.5, True), MocapBody(2, 3.0, 1.0, -1.0, False)]
        moved = [MocapBody(1, 1.5, 2.5, 0.7, False), MocapBody(2, 3.0, 1.0, -1.0, True)]
        a, b = _run(s, sock, first, 1, "4.1")[0], _run(s, sock, moved, 1, "4.1")[0]
        assert s.stats()["bodies_untracked"] == 2 and s.stats()["bodies_dropped"] == 0
    assert a.bodies[0].tracking_valid and not a.bodies[1].tracking_valid
    assert a.bodies[1].position == (0, 0, 0)
    assert not b.bodies[0].tracking_valid and b.bodies[0].position == a.bodies[0].position
    np.testing.assert_allclose(b.bodies[1].position, (3.0, HEIGHT_M, -1.0), rtol=2 * F32)


# -- limits, bad input, closed sockets -----------------------------------------------------------


@pytest.mark.parametrize("version", ["3.1", "4.1"])
def test_two_hundred_bodies_with_the_longest_names_fit_one_datagram(version: str) -> None:
    major, minor = VERSIONS[version]
    names = {i: f"{i:03d}" + "n" * 252 for i in range(1, 201)}  # 255 bytes each
    bodies = [MocapBody(i, 0.01 * i, 0.02 * i, 0.03 * i, True) for i in range(1, 201)]
    with receiver() as sock, NatNetStreamer(url_of(sock), version=version, names=names) as s:
        s.publish(0.0, bodies)
        packet = sock.recv(1 << 16)
        assert len(packet) <= MAX_DATAGRAM and len(decode_frame(packet, major, minor).bodies) == 200
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client:
            client.bind(("127.0.0.1", 0))
            modeldef = request(s, client, struct.pack("<HH", 4, 0))
        assert len(modeldef) <= MAX_DATAGRAM
        assert [(d.id, d.name) for d in decode_modeldef(modeldef, major, minor)] == sorted(names.items())
        with pytest.raises(ValueError, match="201 rigid bodies"):
            s.publish(1.0, [*bodies, MocapBody(201, 0.0, 0.0, 0.0, True)])
        with pytest.raises(ValueError, match="more than 200 distinct"):
            s.publish(1.0, [MocapBody(999, 0.0, 0.0, 0.0, True)])
    with pytest.raises(ValueError, match="201 rigid bodies"):
        NatNetStreamer("natnet://127.0.0.1:9", names={i: "r" for i in range(201)})


def _one_line(exc: pytest.ExceptionInfo[ValueError], *needles: str) -> None:
    text = str(exc.value)
    assert "\n" not in text and len(text) < 200, text
    for needle in needles:
        assert needle in text, text


@pytest.mark.parametrize(
    "url",
    [
        "",
        "natnet://",
        "natnet://:1511",
        "natnet://host",
        "http://127.0.0.1:1511",
        "natnet://h:0",
        "natnet://h:65536",
        "natnet://h:15x1",
        "natnet://h:1511/path",
        "natnet://[::1]:1511",
        1511,
        None,
    ],
)
def test_a_bad_url_is_refused_in_one_line(url: Any) -> None:
    with pytest.raises(ValueError) as exc:
        parse_mocap_url(url)
    _one_line(exc, "mocap URL")
    with pytest.raises(ValueError) as exc:
        NatNetStreamer(url)
    _one_line(exc, "mocap URL")


def test_a_good_url_parses() -> None:
    assert parse_mocap_url("natnet://239.255.42.99:1511") == ("239.255.42.99", 1511)
    assert parse_mocap_url("NatNet://localhost:9") == ("localhost", 9)


@pytest.mark.parametrize(
    ("settings_", "needle"),
    [
        ({"version": "2.0"}, "version"),
        ({"version": 4.1}, "version"),
        ({"version": "4"}, "version"),
        ({"up": "x"}, "up axis"),
        ({"up": "Y"}, "up axis"),
        ({"noise_m": -0.001}, "noise_m"),
        ({"noise_m": float("nan")}, "noise_m"),
        ({"noise_m": float("inf")}, "noise_m"),
        ({"noise_m": 2.0}, "noise_m"),
        ({"noise_m": "0.1"}, "noise_m"),
        ({"noise_m": True}, "noise_m"),
        ({"dropout": -0.1}, "dropout"),
        ({"dropout": 1.5}, "dropout"),
        ({"dropout": float("nan")}, "dropout"),
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"interface": "lo"}, "interface"),
        ({"interface": "::1"}, "interface"),
        ({"interface": "192.0.2.250"}, "interface"),  # not an address of this machine
        ({"names": [1, 2]}, "names"),
        ({"names": {"1": "a"}}, "names key"),
        ({"names": {1: ""}}, "name of rigid body 1"),
        ({"names": {1: "a\0b"}}, "name of rigid body 1"),
        ({"names": {1: "x" * 256}}, "name of rigid body 1"),
        ({"names": {2**31: "a"}}, "names key"),
    ],
)
def test_bad_settings_are_refused_in_one_line(settings_: dict[str, Any], needle: str) -> None:
    with pytest.raises(ValueError) as exc:
        NatNetStreamer("natnet://127.0.0.1:9", **settings_)
    _one_line(exc, needle)


def test_an_unresolvable_host_is_refused_in_one_line() -> None:
    with pytest.raises(ValueError) as exc:
        NatNetStreamer("natnet://999.1.1.1:1511")
    _one_line(exc, "mocap URL", "999.1.1.1")


@pytest.mark.parametrize(
    ("t", "bodies", "needle"),
    [
        (float("nan"), [], "frame time t"),
        (float("inf"), [], "frame time t"),
        (0.0, [MocapBody(1, float("nan"), 0.0, 0.0, True)], "rigid body 1 x"),
        (0.0, [MocapBody(1, 0.0, float("inf"), 0.0, True)], "rigid body 1 y"),
        (0.0, [MocapBody(1, 0.0, 0.0, float("nan"), True)], "rigid body 1 theta"),
        (0.0, [MocapBody(1, 1e6, 0.0, 0.0, True)], "rigid body 1 x"),
        (0.0, [MocapBody(2**31, 0.0, 0.0, 0.0, True)], "body id"),
        (0.0, [MocapBody(True, 0.0, 0.0, 0.0, True)], "body id"),
        (0.0, [MocapBody(1, 0.0, 0.0, 0.0, 1)], "tracked"),
        (0.0, [MocapBody(1, 0.0, 0.0, 0.0, True), MocapBody(1, 1.0, 0.0, 0.0, True)], "appears twice"),
        (0.0, [(1, 0.0, 0.0)], "expected (id, x, y, theta, tracked)"),
        (0.0, iter([]), "sequence"),
    ],
)
def test_bad_frames_are_refused_in_one_line_and_send_nothing(t: float, bodies: Any, needle: str) -> None:
    with receiver() as sock, NatNetStreamer(url_of(sock)) as s:
        with pytest.raises(ValueError) as exc:
            s.publish(t, bodies)
        _one_line(exc, needle)
        s.publish(0.0, [MocapBody(5, 1.0, 1.0, 0.0, True)])  # the stream goes on from frame 0
        assert decode_frame(sock.recv(1 << 16), 4, 1).number == 0
        assert s.stats()["frames_sent"] == 1


def test_numpy_values_are_accepted() -> None:
    with receiver() as sock, NatNetStreamer(url_of(sock), noise_m=np.float32(0.0)) as s:
        s.publish(
            np.float64(2.5),
            [MocapBody(np.int64(3), np.float32(1.0), np.float64(2.0), np.float64(0.0), np.bool_(True))],
        )
        frame = decode_frame(sock.recv(1 << 16), 4, 1)
    assert frame.timestamp == 2.5 and frame.bodies[0].id == 3
    assert frame.bodies[0].position == (1.0, np.float32(HEIGHT_M), -2.0)


def test_nothing_crashes_on_closed_sockets(caplog: pytest.LogCaptureFixture) -> None:
    bodies = swarm(np.random.default_rng(2))
    with receiver() as sock:
        streamer = NatNetStreamer(url_of(sock))
    # the station went away: frames keep going out (UDP has no one to tell)
    for k in range(5):
        streamer.publish(float(k), bodies)
    assert streamer.stats()["frames_sent"] + streamer.stats()["send_errors"] == 5
    # a client that closed before its reply came
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gone:
        gone.sendto(struct.pack("<HH", 0, 0), ("127.0.0.1", streamer.command_port))
    time.sleep(0.05)
    streamer.poll()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client:
        client.bind(("127.0.0.1", 0))
        assert decode_serverinfo(request(streamer, client, struct.pack("<HH", 0, 0))).name == "kobot-sim"
    # sockets closed under the streamer: counted and logged once, never raised
    streamer._data.close()
    streamer._command.close()
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="sim_hal.mocap.natnet"):
        for k in range(20):
            streamer.publish(float(k), bodies)
            streamer.poll()
    stats = streamer.stats()
    assert stats["send_errors"] >= 20 and stats["receive_errors"] == 20
    assert len(caplog.records) == 2, [r.getMessage() for r in caplog.records]
    # and closed by its owner: everything is a no-op
    streamer.close()
    streamer.close()
    streamer.publish(0.0, bodies)
    streamer.poll()
    assert streamer.fileno() == -1 and streamer.stats() == stats


# -- whatever the settings accept, the stream honours ----------------------------------------------

_names = st.dictionaries(
    st.integers(-(2**31), 2**31 - 1),
    # letters, digits, punctuation and symbols (no controls, no surrogates), written so Debian 12's
    # hypothesis 6.67 (the robot leg's) builds it too: its characters() has neither codec nor categories
    st.text(
        st.characters(min_codepoint=0x21, max_codepoint=0x2FFFF).filter(
            lambda c: unicodedata.category(c)[0] in "LNPS"
        ),
        min_size=1,
        max_size=40,
    ),
    max_size=8,
)
_poses = st.lists(
    st.tuples(st.floats(-1e5, 1e5), st.floats(-1e5, 1e5), st.floats(-1e6, 1e6), st.booleans()), max_size=30
)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    version=st.sampled_from(["3.1", "4.1"]),
    up=st.sampled_from(["y", "z"]),
    noise=st.floats(0.0, 1.0),
    dropout=st.floats(0.0, 1.0),
    seed=st.none() | st.integers(0, 2**64),
    names=_names,
    poses=_poses,
    ids=st.lists(st.integers(-(2**31), 2**31 - 1), unique=True, min_size=30, max_size=30),
    t=st.floats(-1e12, 1e12),
)
def test_every_accepted_setting_streams_decodable_frames(
    version: str,
    up: str,
    noise: float,
    dropout: float,
    seed: int | None,
    names: dict[int, str],
    poses: list[tuple[float, float, float, bool]],
    ids: list[int],
    t: float,
) -> None:
    major, minor = VERSIONS[version]
    bodies = [MocapBody(i, x, y, th, tr) for i, (x, y, th, tr) in zip(ids[: len(poses)], poses, strict=True)]
    with (
        receiver() as sock,
        NatNetStreamer(
            url_of(sock), version=version, up=up, noise_m=noise, dropout=dropout, seed=seed, names=names
        ) as s,
    ):
        s.publish(t, bodies)
        frame = decode_frame(sock.recv(1 << 16), major, minor)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client:
            client.bind(("127.0.0.1", 0))
            described = decode_modeldef(request(s, client, struct.pack("<HH", 4, 0)), major, minor)
    assert frame.timestamp == t and [b.id for b in frame.bodies] == [b.id for b in bodies]
    assert all(np.isfinite(b.position).all() and np.isfinite(b.orientation).all() for b in frame.bodies)
    assert all(b.tracking_valid <= body.tracked for b, body in zip(frame.bodies, bodies, strict=True))
    assert {d.id: d.name for d in described} == {**{b.id: f"Rigid Body {b.id}" for b in bodies}, **names}
