"""OptiTrack Motive's NatNet data stream as a pose source: rigid bodies only, NatNet 3.x and 4.x.

The byte layout is read from the NatNet SDK's documentation and its public sample clients
(NatNetClient.py, PacketClient.cpp) and written down, field by field, in docs/arena.md
("NatNet as the station reads it"); this decoder is written from that page, independently of the
project's encoder (the world server's ``sim_hal/mocap``).

URL grammar (docs/arena.md)::

    natnet://HOST:PORT[?version=M.m][&command_port=N][&interface=ADDR]
    natnet://GROUP:PORT?server=HOST[&version=M.m][&command_port=N][&interface=ADDR]

- unicast (HOST is not a multicast address): HOST is the NatNet server (Motive, or the world
  server); the station listens for frames on ``interface``:PORT (``interface`` defaults to
  127.0.0.1 for a loopback HOST, else all interfaces) and on its command socket (Motive's unicast
  sends frames to the client that connected), and keeps the subscription alive every second;
- multicast (GROUP in 224.0.0.0/4): the station joins GROUP on ``interface`` (default: the
  kernel's choice) and reads PORT; ``server`` is where the command port is (optional when
  ``version`` is given);
- the command port (NAT_CONNECT -> NAT_SERVERINFO, which gives the NatNet version) is
  ``command_port``, by default PORT - 1 (Motive's 1510 beside its data port 1511); ``version``
  is used when the server does not answer (the server's own answer wins when it does).

Every packet that cannot be used is counted in :meth:`NatNetSource.stats`, never raised:
``truncated`` (shorter than its header says, or its content runs past its end), ``oversized``
(longer than its header says), ``garbage`` (an unknown message id, impossible counts, a
non-finite timestamp, bytes left over), ``unknown_version`` (a frame from a server that streams a
NatNet version this decoder does not know), ``unknown_bodies`` (rigid-body ids nobody asked for:
distinct ids; their poses in ``unknown_body_poses``), ``nonfinite`` (a tracked body with a NaN or
infinite position or orientation, taken as untracked).
"""

from __future__ import annotations

import contextlib
import ipaddress
import math
import select
import socket
import struct
import time
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any, NamedTuple
from urllib.parse import parse_qs, urlsplit

from tools.arena.sources import IDENTITY, PoseFrame, SourceError, TrackedPose, Transform2D

# message ids (NatNetClient.py)
NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100
KNOWN_MESSAGES = frozenset({0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 100})

#: the NatNet versions this decoder reads: Motive 2.x streams 3.0/3.1, Motive 3.x 4.0/4.1
SUPPORTED = ((3, 0), (3, 1), (4, 0), (4, 1))
#: the largest UDP datagram read; NatNet's header gives the payload size as 16 bits
MAX_DATAGRAM = 65535 + 4
#: counts above these are garbage, not a big frame
MAX_COUNT = 100_000
KEEPALIVE_S = 1.0

_I32 = struct.Struct("<i")
_RB = struct.Struct("<i3f4ffh")  # id, x y z, qx qy qz qw, mean marker error, params: 38 bytes
_HEADER = struct.Struct("<HH")
_DOUBLE = struct.Struct("<d")


class PacketError(Exception):
    """A packet that cannot be used; ``reason`` is the stats key it is counted under."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


class RigidBody(NamedTuple):
    """A rigid body as NatNet sends it (the tracker's own axes, metres, quaternion x y z w)."""

    id: int
    x: float
    y: float
    z: float
    qx: float
    qy: float
    qz: float
    qw: float
    valid: bool  #: the tracking-valid flag (params bit 0)


class MocapFrame(NamedTuple):
    """A decoded frame of data: frame number, Motive's timestamp (s) and the rigid bodies."""

    frame: int
    timestamp: float
    bodies: list[RigidBody]


class ServerInfo(NamedTuple):
    """NAT_SERVERINFO: the server application's name and version and the NatNet version it streams."""

    app: str
    app_version: tuple[int, int, int, int]
    natnet_version: tuple[int, int, int, int]


# -- decoding -------------------------------------------------------------------------------------


def split_packet(data: bytes) -> tuple[int, memoryview]:
    """(message id, payload) of one datagram; PacketError when its length disagrees with its header."""
    if len(data) < 4:
        raise PacketError("truncated", f"{len(data)} bytes, no header")
    message, size = _HEADER.unpack_from(data, 0)
    if message not in KNOWN_MESSAGES:
        raise PacketError("garbage", f"unknown message id {message}")
    if len(data) < 4 + size:
        raise PacketError("truncated", f"{len(data)} bytes, the header says {4 + size}")
    if len(data) > 4 + size:
        raise PacketError("oversized", f"{len(data)} bytes, the header says {4 + size}")
    return message, memoryview(data)[4:]


def parse_version(text: str) -> tuple[int, int]:
    """``"4.1"`` -> (4, 1); ValueError otherwise."""
    major, dot, minor = text.strip().partition(".")
    if not (major.isdigit() and minor.isdigit()) or not dot:
        raise ValueError(f"version {text!r}: expected MAJOR.MINOR, like 4.1")
    return int(major), int(minor)


class _Reader:
    """Bounds-checked little-endian reads from a payload; running past the end is ``truncated``."""

    __slots__ = ("data", "end", "pos")

    def __init__(self, data: memoryview) -> None:
        self.data = data
        self.pos = 0
        self.end = len(data)

    def need(self, n: int) -> None:
        if self.pos + n > self.end:
            raise PacketError("truncated", f"needs {n} bytes at offset {self.pos} of {self.end}")

    def skip(self, n: int) -> None:
        self.need(n)
        self.pos += n

    def i32(self) -> int:
        self.need(4)
        (value,) = _I32.unpack_from(self.data, self.pos)
        self.pos += 4
        return value

    def count(self, what: str, item_bytes: int) -> int:
        """A count of items of at least ``item_bytes`` each: negative or absurd ones are garbage."""
        n = self.i32()
        if n < 0 or n > MAX_COUNT:
            raise PacketError("garbage", f"{what} count {n}")
        if n * item_bytes > self.end - self.pos:
            raise PacketError("truncated", f"{n} {what} do not fit in {self.end - self.pos} bytes")
        return n

    def cstring(self) -> None:
        """Skip a NUL-terminated string."""
        nul = bytes(self.data[self.pos : self.end]).find(b"\0")
        if nul < 0:
            raise PacketError("truncated", "a name without its NUL")
        self.pos += nul + 1


def decode_frame(payload: memoryview | bytes, version: tuple[int, int]) -> MocapFrame:
    """Decode a NAT_FRAMEOFDATA payload of NatNet ``version`` (3.x or 4.x); PacketError if it cannot be.

    Rigid bodies are read; everything else (marker sets, markers, skeletons, assets, labeled
    markers, force plates, devices) is walked over (4.1 and later: skipped by its byte count) only
    to reach the frame's timestamp.  The layout is docs/arena.md's table.
    """
    if version not in SUPPORTED:
        raise PacketError("unknown_version", f"NatNet {version[0]}.{version[1]}")
    sized = version >= (4, 1)
    r = _Reader(memoryview(payload))
    frame = r.i32()
    # marker sets: name, count, xyz each
    n = r.count("marker sets", 5)
    if sized:
        r.skip(_size(r))
    else:
        for _ in range(n):
            r.cstring()
            r.skip(12 * r.count("markers", 12))
    # legacy "other" markers: xyz each
    n = r.count("other markers", 12)
    r.skip(_size(r) if sized else 12 * n)
    # rigid bodies: 38 bytes each in 3.x and 4.x
    n = r.count("rigid bodies", _RB.size)
    size = _size(r) if sized else n * _RB.size
    if size != n * _RB.size:
        raise PacketError("garbage", f"{n} rigid bodies in {size} bytes")
    r.need(size)
    bodies = [
        RigidBody(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], bool(v[9] & 1))
        for v in _RB.iter_unpack(r.data[r.pos : r.pos + size])
    ]
    r.pos += size
    # skeletons: id, rigid-body count, rigid bodies
    n = r.count("skeletons", 8)
    if sized:
        r.skip(_size(r))
    else:
        for _ in range(n):
            r.skip(4)
            r.skip(_RB.size * r.count("skeleton bones", _RB.size))
    if sized:  # assets (NatNet 4.1 and later)
        r.count("assets", 12)
        r.skip(_size(r))
    # labeled markers: id, xyz, size, params, residual: 26 bytes each (3.0 and later)
    n = r.count("labeled markers", 26)
    r.skip(_size(r) if sized else 26 * n)
    # force plates and devices: id, channel count, per channel a frame count and floats
    for what in ("force plates", "devices"):
        n = r.count(what, 8)
        if sized:
            r.skip(_size(r))
        else:
            for _ in range(n):
                r.skip(4)
                for _ in range(r.count("channels", 4)):
                    r.skip(4 * r.count("channel frames", 4))
    # suffix: timecode, sub-frame, timestamp (double), 3 x u64 high-resolution stamps,
    # (4.x) precision timestamp seconds and fraction, params, (optional) end-of-data tag
    r.skip(8)
    r.need(8)
    (timestamp,) = _DOUBLE.unpack_from(r.data, r.pos)
    r.pos += 8
    r.skip(24 + (8 if version[0] >= 4 else 0) + 2)
    if r.end - r.pos not in (0, 4):
        raise PacketError("garbage", f"{r.end - r.pos} bytes after the frame's end")
    if not math.isfinite(timestamp):
        raise PacketError("garbage", f"timestamp {timestamp}")
    return MocapFrame(frame, timestamp, bodies)


def _size(r: _Reader) -> int:
    """A 4.1 block's byte count (after its item count): it must fit in what is left."""
    size = r.i32()
    if size < 0:
        raise PacketError("garbage", f"block size {size}")
    r.need(size)
    return size


def decode_server_info(payload: memoryview | bytes) -> ServerInfo:
    """A NAT_SERVERINFO payload: app name (256 bytes, NUL-padded), app version, NatNet version."""
    if len(payload) < 264:
        raise PacketError("truncated", f"server info of {len(payload)} bytes")
    raw = bytes(payload[:256]).split(b"\0", 1)[0]
    app = raw.decode("utf-8", "replace")
    app_version = tuple(payload[256:260])
    natnet = tuple(payload[260:264])
    return ServerInfo(app, app_version, natnet)  # type: ignore[arg-type]


def connect_request(version: tuple[int, int] = (4, 1)) -> bytes:
    """NAT_CONNECT as the SDK's Python client sends it: "Ping", padding, the version it asks for."""
    body = bytearray(270)
    body[0:4] = b"Ping"
    body[265:269] = bytes((version[0], version[1], 0, 0))
    body += b"\0"
    return _HEADER.pack(NAT_CONNECT, len(body)) + bytes(body)


def keepalive_request() -> bytes:
    """NAT_KEEPALIVE (keeps a unicast subscription alive)."""
    return _HEADER.pack(NAT_KEEPALIVE, 0)


# -- poses in the arena frame ---------------------------------------------------------------------


def floor_pose(body: RigidBody, up: str) -> tuple[float, float, float] | None:
    """(x, y, heading) of a rigid body on the floor plane, or None when its numbers are not usable.

    Y-up (Motive's default): the floor is (X, -Z); Z-up: (X, Y).  The heading is that of the body's
    +x axis rotated by its quaternion, projected on the floor, counter-clockwise from the floor's x.
    """
    qx, qy, qz, qw = body.qx, body.qy, body.qz, body.qw
    n2 = qx * qx + qy * qy + qz * qz + qw * qw
    if not (n2 > 1e-12 and math.isfinite(n2)):
        return None
    vx = 1.0 - 2.0 * (qy * qy + qz * qz) / n2
    if up == "y":
        x, y, z = body.x, -body.z, 2.0 * (qw * qy - qx * qz) / n2
        heading = math.atan2(z, vx)
    else:
        x, y = body.x, body.y
        heading = math.atan2(2.0 * (qx * qy + qw * qz) / n2, vx)
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(heading)):
        return None
    return x, y, heading


# -- the source -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class NatNetAddress:
    """A parsed ``natnet://`` URL."""

    host: str  #: the server (unicast) or the group (multicast)
    port: int  #: the data port
    multicast: bool
    server: str | None  #: where the command port is (None: nowhere, version given)
    command_port: int
    interface: str
    version: tuple[int, int] | None


def parse_url(url: str) -> NatNetAddress:
    """Parse a ``natnet://`` URL (module docstring); SourceError naming the problem."""
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as exc:
        raise SourceError(f"--source {url!r}: {exc}") from None
    if parts.scheme != "natnet" or not parts.hostname or port is None:
        raise SourceError(f"--source {url!r}: expected natnet://HOST:PORT (the data port)")
    query = parse_qs(parts.query, keep_blank_values=True)
    known = {"version", "command_port", "interface", "server"}
    for key, values in query.items():
        if key not in known:
            raise SourceError(
                f"--source {url!r}: unknown parameter {key!r} (known: {', '.join(sorted(known))})"
            )
        if len(values) != 1:
            raise SourceError(f"--source {url!r}: {key} given {len(values)} times")
    q = {k: v[0] for k, v in query.items()}
    host = parts.hostname
    try:
        multicast = ipaddress.ip_address(host).is_multicast
    except ValueError:
        multicast = False
    version = None
    if "version" in q:
        try:
            version = parse_version(q["version"])
        except ValueError as exc:
            raise SourceError(f"--source {url!r}: {exc}") from None
        if version not in SUPPORTED:
            known_v = ", ".join(f"{a}.{b}" for a, b in SUPPORTED)
            raise SourceError(
                f"--source {url!r}: NatNet {q['version']} is not one this station reads ({known_v})"
            )
    command_port = port - 1
    if "command_port" in q:
        text = q["command_port"]
        if not text.isdigit() or not 1 <= int(text) <= 65535:
            raise SourceError(f"--source {url!r}: command_port {text!r}: expected a port 1..65535")
        command_port = int(text)
    server = q.get("server") or None
    if not multicast:
        if server is not None:
            raise SourceError(f"--source {url!r}: server= is for a multicast group; {host} is the server")
        server = host
    elif server is None and version is None:
        raise SourceError(
            f"--source {url!r}: a multicast group needs server=HOST (its command port gives the version) "
            "or version=M.m"
        )
    default_interface = ("127.0.0.1" if _is_loopback(host) else "0.0.0.0") if not multicast else "0.0.0.0"
    interface = q.get("interface") or default_interface
    try:
        ipaddress.IPv4Address(interface)
    except ValueError:
        raise SourceError(f"--source {url!r}: interface {interface!r}: expected an IPv4 address") from None
    if command_port < 1 and server is not None:
        raise SourceError(f"--source {url!r}: no command port below data port {port}: give command_port=N")
    return NatNetAddress(host, port, multicast, server, command_port, interface, version)


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


class NatNetSource:
    """Rigid-body poses from a NatNet stream (module docstring); implements ``PoseSource``.

    ``info`` describes the connection (server, versions, addresses); ``address`` is the bound data
    socket (the real port when PORT was 0).
    """

    def __init__(
        self,
        url: str,
        *,
        up: str = "y",
        transform: Transform2D = IDENTITY,
        bodies: Collection[int] | None = None,
        connect_timeout: float = 1.0,
    ) -> None:
        if up not in ("y", "z"):
            raise SourceError(f"--up {up!r}: expected y or z")
        self.url = url
        self.addr = parse_url(url)
        self.up = up
        self._c, self._s, self._tx, self._ty, self._a = transform.parts
        self._known = frozenset(bodies) if bodies is not None else None
        self._counts: dict[str, int] = dict.fromkeys(
            (
                "packets",
                "frames",
                "truncated",
                "oversized",
                "garbage",
                "unknown_version",
                "unknown_bodies",
                "unknown_body_poses",
                "nonfinite",
                "other_messages",
                "socket_errors",
                "keepalives",
            ),
            0,
        )
        self._unknown_ids: set[int] = set()
        self.info: dict[str, Any] = {"url": url, "mode": "multicast" if self.addr.multicast else "unicast"}
        self._data = self._open_data()
        self._cmd: socket.socket | None = None
        self._cmd_addr: tuple[str, int] | None = None
        self._next_keepalive = math.inf
        try:
            self.version = self._connect(connect_timeout)
        except BaseException:
            self.close()
            raise
        self.info["natnet_version"] = f"{self.version[0]}.{self.version[1]}"
        self.info["supported"] = self.version in SUPPORTED

    # -- opening --------------------------------------------------------------------------------

    def _open_data(self) -> socket.socket:
        a = self.addr
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if a.multicast:  # several clients may listen to a group on one machine
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            bind = (a.host if a.multicast else a.interface, a.port)
            try:
                sock.bind(bind)
            except OSError as exc:
                raise SourceError(
                    f"natnet: cannot listen on {bind[0]}:{bind[1]} ({exc.strerror or exc})"
                ) from None
            if a.multicast:
                mreq = socket.inet_aton(a.host) + socket.inet_aton(a.interface)
                try:
                    sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
                except OSError as exc:
                    raise SourceError(
                        f"natnet: cannot join multicast group {a.host} on interface {a.interface} "
                        f"({exc.strerror or exc}); set interface= to this machine's address on "
                        "Motive's network"
                    ) from None
            sock.setblocking(False)
        except BaseException:
            sock.close()
            raise
        host, port = sock.getsockname()[:2]
        self.info["listen"] = f"{host}:{port}"
        if a.multicast:
            self.info["group"] = f"{a.host}:{port} on {a.interface}"
        return sock

    @property
    def address(self) -> tuple[str, int]:
        """The data socket's (host, port)."""
        host, port = self._data.getsockname()[:2]
        return host, port

    def _connect(self, timeout: float) -> tuple[int, int]:
        """Ask the server's command port for its NatNet version (NAT_CONNECT -> NAT_SERVERINFO)."""
        a = self.addr
        if a.server is None:
            assert a.version is not None  # parse_url's rule
            return a.version
        cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        cmd.setblocking(False)
        with contextlib.suppress(OSError):
            cmd.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            cmd.bind((a.interface if not a.multicast else "0.0.0.0", 0))
        except OSError:
            cmd.bind(("0.0.0.0", 0))
        self._cmd = cmd
        try:
            _, _, _, _, sockaddr = socket.getaddrinfo(
                a.server, a.command_port, socket.AF_INET, socket.SOCK_DGRAM
            )[0]
        except OSError as exc:
            raise SourceError(f"natnet: server {a.server!r}: {exc.strerror or exc}") from None
        self._cmd_addr = sockaddr[:2]
        self.info["command"] = f"{sockaddr[0]}:{sockaddr[1]}"
        request = connect_request(a.version or SUPPORTED[-1])
        deadline = time.monotonic() + timeout
        next_send = 0.0
        server: ServerInfo | None = None
        while server is None and (now := time.monotonic()) < deadline:
            if now >= next_send:
                with contextlib.suppress(OSError):
                    cmd.sendto(request, self._cmd_addr)
                next_send = now + max(timeout / 4, 0.05)
            readable, _, _ = select.select([cmd], [], [], min(deadline, next_send) - now)
            if readable:
                server = self._drain_command_for_info()
        if not a.multicast:
            self._next_keepalive = time.monotonic() + KEEPALIVE_S
        if server is None:
            if a.version is None:
                raise SourceError(
                    f"natnet: no answer from the server's command port {self.info['command']} within "
                    f"{timeout:g} s (NAT_CONNECT): is it streaming, is command_port= right? "
                    "Or give the NatNet version in the URL (?version=4.1)"
                )
            self.info["server"] = None
            return a.version
        version = server.natnet_version[:2]
        self.info["server"] = {
            "app": server.app,
            "app_version": ".".join(map(str, server.app_version)),
            "natnet_version": ".".join(map(str, server.natnet_version)),
        }
        if a.version is not None and a.version != version:
            self.info["warning"] = (
                f"the URL says NatNet {a.version[0]}.{a.version[1]}, the server streams "
                f"{version[0]}.{version[1]}: decoding {version[0]}.{version[1]}"
            )
        return version

    def _drain_command_for_info(self) -> ServerInfo | None:
        """Read the command socket; the server info if one came (frames there are kept for read())."""
        assert self._cmd is not None
        info = None
        for _ in range(64):
            try:
                data = self._cmd.recv(MAX_DATAGRAM + 1)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._counts["socket_errors"] += 1
                break
            try:
                message, payload = split_packet(data)
                if message == NAT_SERVERINFO:
                    info = decode_server_info(payload)
            except PacketError as exc:
                self._counts[exc.reason] += 1
        return info

    # -- reading --------------------------------------------------------------------------------

    def read(self, timeout: float) -> PoseFrame | None:
        """The next frame with rigid bodies decoded, or None when none comes within ``timeout``."""
        socks = [self._data] if self._cmd is None else [self._data, self._cmd]
        deadline = time.monotonic() + max(0.0, timeout)
        while True:
            now = time.monotonic()
            if now >= self._next_keepalive:
                self._keepalive(now)
            for sock in socks:
                frame = self._read_one(sock)
                if frame is not None:
                    return frame
            remaining = min(deadline, self._next_keepalive) - now
            if now >= deadline:
                return None
            try:
                select.select(socks, [], [], max(0.0, remaining))
            except (OSError, ValueError):  # closed under us
                return None

    def _keepalive(self, now: float) -> None:
        self._next_keepalive = now + KEEPALIVE_S
        if self._cmd is not None and self._cmd_addr is not None:
            try:
                self._cmd.sendto(keepalive_request(), self._cmd_addr)
                self._counts["keepalives"] += 1
            except OSError:
                self._counts["socket_errors"] += 1

    def _read_one(self, sock: socket.socket) -> PoseFrame | None:
        """Decode queued datagrams from ``sock`` until one is a usable frame (bounded per call)."""
        counts = self._counts
        for _ in range(256):
            try:
                data = sock.recv(MAX_DATAGRAM + 1)
            except (BlockingIOError, InterruptedError):
                return None
            except OSError:
                counts["socket_errors"] += 1
                return None
            received = time.monotonic()
            counts["packets"] += 1
            try:
                message, payload = split_packet(data)
                if message != NAT_FRAMEOFDATA:
                    counts["other_messages"] += 1
                    continue
                frame = decode_frame(payload, self.version)
            except PacketError as exc:
                counts[exc.reason] += 1
                continue
            counts["frames"] += 1
            return PoseFrame(frame.timestamp, received, self._poses(frame.bodies))
        return None

    def _poses(self, bodies: list[RigidBody]) -> tuple[TrackedPose, ...]:
        """Rigid bodies -> arena poses: floor_pose and the transform, inlined (the hot loop)."""
        c, s, tx, ty, a = self._c, self._s, self._tx, self._ty, self._a
        known, yup, counts = self._known, self.up == "y", self._counts
        atan2, isfinite, tau, pi = math.atan2, math.isfinite, 2.0 * math.pi, math.pi
        out = []
        for b in bodies:
            if known is not None and b.id not in known:
                counts["unknown_body_poses"] += 1
                if b.id not in self._unknown_ids:
                    self._unknown_ids.add(b.id)
                    counts["unknown_bodies"] = len(self._unknown_ids)
                continue
            qx, qy, qz, qw = b.qx, b.qy, b.qz, b.qw
            n2 = qx * qx + qy * qy + qz * qz + qw * qw
            x, y = (b.x, -b.z) if yup else (b.x, b.y)
            if not (n2 > 1e-12 and isfinite(n2) and isfinite(x) and isfinite(y)):
                if b.valid:
                    counts["nonfinite"] += 1
                out.append(TrackedPose(b.id, 0.0, 0.0, 0.0, False))
                continue
            vx = 1.0 - 2.0 * (qy * qy + qz * qz) / n2
            vy = 2.0 * ((qw * qy - qx * qz) if yup else (qx * qy + qw * qz)) / n2
            h = (atan2(vy, vx) + a + pi) % tau - pi
            out.append(TrackedPose(b.id, c * x - s * y + tx, s * x + c * y + ty, h, b.valid))
        return tuple(out)

    def stats(self) -> dict[str, int]:
        """Packets read and every problem counted (module docstring)."""
        return dict(self._counts)

    @property
    def unknown_ids(self) -> list[int]:
        """The rigid-body ids seen that nobody asked for (sorted)."""
        return sorted(self._unknown_ids)

    def close(self) -> None:
        """Close both sockets (idempotent)."""
        for sock in (self._data, self._cmd):
            if sock is not None:
                sock.close()
