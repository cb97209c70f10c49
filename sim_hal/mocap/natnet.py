"""OptiTrack NatNet output: the simulator's robots as rigid bodies, streamed as Motive streams them.

A :class:`NatNetStreamer` sends one frame-of-data packet (NAT_FRAMEOFDATA, message id 7) per
:meth:`~NatNetStreamer.publish` to a unicast address or a multicast group, in the byte layout of
NatNet 3.1 (what Motive 2.x sends) or 4.1 (Motive 3.x), and answers NAT_CONNECT with
NAT_SERVERINFO and NAT_REQUEST_MODELDEF with NAT_MODELDEF on its command port, as Motive does
on 1510 beside its data port 1511. docs/natnet.md has every field with its size and offset, the
axes, the noise model, the size limits and the sources the layout was read from.

The caller paces (one frame per camera period of wall time) and calls :meth:`~NatNetStreamer.poll`
when :meth:`~NatNetStreamer.fileno` is readable. The streamer never sleeps and never blocks; it
is not thread-safe (publish and poll from one thread). Sending problems are counted in
:meth:`~NatNetStreamer.stats` and logged once per kind; bad arguments raise ValueError with one
line naming the argument.
"""

from __future__ import annotations

import ipaddress
import logging
import math
import socket
import struct
import time
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from kobot_agent import __version__

_log = logging.getLogger(__name__)

# Message ids (the SDK's NatNetTypes.h).
NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
#: Requests a client sends that the streamer reads and does not answer (counted as ignored).
IGNORED_REQUESTS = frozenset({NAT_REQUEST, NAT_REQUEST_FRAMEOFDATA, NAT_DISCONNECT, NAT_KEEPALIVE})

#: The NatNet versions streamed, as the four version bytes SERVERINFO carries.
VERSIONS: dict[str, tuple[int, int, int, int]] = {"3.1": (3, 1, 0, 0), "4.1": (4, 1, 0, 0)}
UP_AXES = ("y", "z")
APP_NAME = "kobot-sim"

#: The largest datagram: the SDK's MAX_PACKETSIZE payload (65503: IPv4's 65535 less the IP, UDP
#: and 4-byte NatNet headers) with its header.
MAX_DATAGRAM = 65507
#: Most rigid bodies a stream carries: NatNet 3's MAX_MODELS, the data descriptions a NatNetLib 3
#: client holds (4.2 raised it to 2000). With names of at most MAX_NAME_BYTES, every frame and
#: MODELDEF then fits one datagram (docs/natnet.md).
MAX_BODIES = 200
#: A name's longest UTF-8 encoding: the SDK's MAX_NAMELENGTH (256) with its terminating NUL.
MAX_NAME_BYTES = 255
#: Height of a robot's marker constellation above the floor (m), constant: the arena is flat.
MARKER_HEIGHT_M = 0.1
#: Heading jitter (rad) = noise_m / this: the spread of markers a Kobot's top would carry (m).
HEADING_BASELINE_M = 0.1
#: Largest |x| or |y| (m) a frame carries: float32 fields, and no arena is 100 km across.
MAX_COORD_M = 1e5
#: A jitter above this is a unit mistake (millimetres given as metres), not a tracker.
MAX_NOISE_M = 1.0
#: Ticks per second of the three high-resolution frame stamps (time.monotonic_ns).
CLOCK_HZ = 1_000_000_000

_INT32 = (-(2**31), 2**31 - 1)
_REALS = (int, float, np.integer, np.floating)
_POLL_BATCH = 64  # requests answered per poll() at most, so a flood never starves the caller
_NO_POSE = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)  # a body never tracked: origin, identity rotation
_TRACKING_VALID = 0x01  # rigid-body params bit
_MODELS_CHANGED = 0x02  # frame params bit: the set of bodies differs from the previous frame's

_HEADER = struct.Struct("<HH")  # message id, payload bytes
_INT = struct.Struct("<i")
_BODY = struct.Struct("<i3f4ffh")  # id, x y z, qx qy qz qw, mean marker error, params: 38 bytes
_RIGID_BODY_DESCRIPTION = struct.Struct("<ii3fi")  # id, parent id, offset x y z, marker count
_SERVERINFO = struct.Struct("<256s4s4sQH?4s")  # 279 bytes (sSender_Server)


class _Layout(NamedTuple):
    """What one NatNet version's frame holds around the rigid bodies (docs/natnet.md)."""

    head: struct.Struct  # header, frame number, empty sections, rigid-body count (and byte count)
    tail: bytes  # the empty sections after the rigid bodies
    suffix: struct.Struct  # timecode .. end-of-data tag
    section_bytes: bool  # 4.1+: a byte count after each section's count


_LAYOUTS = {
    # marker sets, other markers, rigid bodies; skeletons, labeled markers, force plates, devices
    "3.1": _Layout(struct.Struct("<HHiiii"), bytes(4 * 4), struct.Struct("<IIdQQQhi"), False),
    # (count, bytes) each: marker sets, other markers, rigid bodies; then skeletons, assets,
    # labeled markers, force plates, devices; the suffix adds the precision timestamp
    "4.1": _Layout(struct.Struct("<HHiiiiiii"), bytes(5 * 8), struct.Struct("<IIdQQQIIhi"), True),
}


class MocapBody(NamedTuple):
    """One robot as the tracker sees it, in the arena frame."""

    id: int  # rigid-body id (the world server passes the robot's 1-based slot number)
    x: float  # metres (x along the arena's width, y along its height, z up)
    y: float
    theta: float  # heading, rad, counter-clockwise from the arena's +x axis
    tracked: bool  # False: sent with the tracking-valid flag cleared (Motive's behaviour)


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def parse_mocap_url(url: str) -> tuple[str, int]:
    """``natnet://HOST:PORT`` -> ``(host, port)``; ValueError, one line, on anything else."""
    scheme, sep, rest = url.partition("://") if isinstance(url, str) else ("", "", "")
    if scheme.lower() != "natnet" or not sep:
        raise ValueError(f"mocap URL {_short(url)}: expected natnet://HOST:PORT")
    host, sep, port = rest.rpartition(":")
    if not sep or not host or any(c in host for c in "/?#@[]: \t") or any(c in port for c in "/?#"):
        raise ValueError(f"mocap URL {_short(url)}: expected natnet://HOST:PORT")
    if not (port.isascii() and port.isdigit() and 1 <= int(port) <= 65535):
        raise ValueError(f"mocap URL {_short(url)}: the port must be a number from 1 to 65535")
    return host, int(port)


def _number(name: str, value: Any, low: float, high: float) -> float:
    if isinstance(value, bool | np.bool_) or not isinstance(value, _REALS):
        raise ValueError(f"NatNet {name} must be a number, not {_short(value)}")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"NatNet {name} {_short(value)} is not a finite number")
    if not low <= number <= high:
        raise ValueError(f"NatNet {name} {_short(value)} is outside {low:g} to {high:g}")
    return number


def _body_id(value: Any, what: str) -> int:
    if (
        isinstance(value, bool)
        or not isinstance(value, int | np.integer)
        or not (_INT32[0] <= value <= _INT32[1])
    ):
        raise ValueError(f"NatNet {what} {_short(value)} is not a 32-bit integer rigid-body id")
    return int(value)


def _body(body_id: Any, x: Any, y: Any, theta: Any, tracked: Any) -> tuple[int, float, float, float, bool]:
    """One body's fields as plain Python values, or ValueError naming the field."""
    body_id = _body_id(body_id, "body id")
    what = f"rigid body {body_id}"
    x = _number(f"{what} x", x, -MAX_COORD_M, MAX_COORD_M)
    y = _number(f"{what} y", y, -MAX_COORD_M, MAX_COORD_M)
    theta = _number(f"{what} theta", theta, -math.inf, math.inf)
    if not isinstance(tracked, bool | np.bool_):
        raise ValueError(f"NatNet {what} tracked {_short(tracked)}: expected True or False")
    return body_id, x, y, theta, bool(tracked)


def _names(names: Mapping[int, str] | None) -> dict[int, bytes]:
    if names is None:
        return {}
    if not isinstance(names, Mapping):
        raise ValueError(f"NatNet names must map rigid-body ids to names, not {_short(names)}")
    if len(names) > MAX_BODIES:
        raise ValueError(f"NatNet names: {len(names)} rigid bodies, at most {MAX_BODIES} in one stream")
    out: dict[int, bytes] = {}
    for key, name in names.items():
        body = _body_id(key, "names key")
        if not isinstance(name, str) or not name or not name.isprintable():
            raise ValueError(f"NatNet name of rigid body {body}: {_short(name)} is not a printable name")
        if len(name.encode()) > MAX_NAME_BYTES:
            raise ValueError(f"NatNet name of rigid body {body}: longer than {MAX_NAME_BYTES} bytes")
        out[body] = name.encode()
    return out


def _version_bytes(text: str) -> bytes:
    parts = [int(p) if p.isdigit() else 0 for p in text.split(".")[:4]]
    return bytes(min(p, 255) for p in parts + [0] * (4 - len(parts)))


class NatNetStreamer:
    """Streams rigid bodies as NatNet frames to ``natnet://HOST:PORT`` and serves its command port.

    ``version``: "3.1" (Motive 2.x) or "4.1" (Motive 3.x). ``up``: "y" (Motive's default: mocap
    X = arena x, Y = height, Z = -arena y) or "z" (X = x, Y = y, Z = height). ``noise_m``: the
    standard deviation of a Gaussian jitter on x and y (m), with a heading jitter of
    ``noise_m / HEADING_BASELINE_M`` rad. ``dropout``: the probability that a body is sent
    untracked in a frame (flag cleared, the last tracked pose held). Both draw from the
    streamer's own ``numpy`` generator seeded with ``seed``. ``names``: rigid-body names for
    MODELDEF (others are named "Rigid Body ID"). ``interface``: the local IPv4 address the command
    port binds and multicast leaves from (loopback by default).
    """

    def __init__(
        self,
        url: str,
        *,
        version: str = "4.1",
        noise_m: float = 0.0,
        dropout: float = 0.0,
        seed: int | None = None,
        names: Mapping[int, str] | None = None,
        interface: str = "127.0.0.1",
        up: str = "y",
    ) -> None:
        host, port = parse_mocap_url(url)
        if not isinstance(version, str) or version not in VERSIONS:
            raise ValueError(f"NatNet version {_short(version)}: expected one of {', '.join(VERSIONS)}")
        if not isinstance(up, str) or up not in UP_AXES:
            raise ValueError(f"NatNet up axis {_short(up)}: expected 'y' (Motive's default) or 'z'")
        self._noise = _number("noise_m", noise_m, 0.0, MAX_NOISE_M)
        self._dropout = _number("dropout", dropout, 0.0, 1.0)
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
            raise ValueError(f"NatNet seed {_short(seed)}: expected a non-negative integer or None")
        self._names = _names(names)
        try:
            ipaddress.IPv4Address(interface)
        except (ValueError, TypeError):
            raise ValueError(f"NatNet interface {_short(interface)}: expected an IPv4 address") from None
        try:
            if set(host) <= set("0123456789."):  # an address, never a name to look up
                ipaddress.IPv4Address(host)
            address = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0]
        except (OSError, UnicodeError, ValueError):
            raise ValueError(f"mocap URL {_short(url)}: {host} is not a reachable IPv4 host") from None

        self._version, self._up, self._layout = version, up, _LAYOUTS[version]
        self._destination = (address, port)
        self._multicast = ipaddress.IPv4Address(address).is_multicast
        self._rng = np.random.default_rng(seed)
        self._frame = 0
        self._last_ids: frozenset[int] | None = None
        self._held: dict[int, tuple[float, ...]] = {}
        self._described: dict[int, bytes] = dict(self._names)
        self._modeldef: bytes | None = None
        self._warned: set[str] = set()
        self._closed = False
        self._count = dict.fromkeys(
            (
                "frames_sent",
                "send_errors",
                "bytes_sent",
                "bodies_sent",
                "bodies_dropped",
                "bodies_untracked",
                "commands_answered",
                "commands_ignored",
                "commands_unknown",
                "commands_malformed",
                "receive_errors",
            ),
            0,
        )
        self._data = self._data_socket(interface)
        try:
            self._command = self._command_socket(interface, port)
        except BaseException:
            self._data.close()
            raise
        self._command_port: int = self._command.getsockname()[1]
        self._serverinfo = self._serverinfo_packet()

    # -- sockets -------------------------------------------------------------------------------

    def _data_socket(self, interface: str) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if self._multicast:
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(interface))
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            else:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)  # a broadcast HOST works too
        except OSError as exc:
            sock.close()
            why = exc.strerror
            raise ValueError(f"NatNet interface {interface}: cannot send multicast ({why})") from None
        sock.setblocking(False)  # a full send buffer drops the frame (counted), never stalls the world
        return sock

    @staticmethod
    def _command_socket(interface: str, data_port: int) -> socket.socket:
        """A UDP socket on (interface, data port - 1) as Motive's 1510 beside 1511, else ephemeral."""
        error: OSError | None = None
        for port in ((data_port - 1,) if data_port > 1 else ()) + (0,):
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                sock.bind((interface, port))
            except OSError as exc:
                sock.close()
                error = exc
                continue
            sock.setblocking(False)
            return sock
        detail = error.strerror if error else "no port"
        raise ValueError(f"NatNet interface {interface}: cannot bind the command port ({detail})")

    # -- the public interface ------------------------------------------------------------------

    @property
    def command_port(self) -> int:
        """The UDP port NAT_CONNECT and NAT_REQUEST_MODELDEF are answered on."""
        return self._command_port

    @property
    def destination(self) -> tuple[str, int]:
        """Where frames go: the resolved IPv4 address and port."""
        return self._destination

    def fileno(self) -> int:
        """The command socket, for select(); -1 once closed."""
        return self._command.fileno()

    def stats(self) -> dict[str, int]:
        """Counters since construction (docs/natnet.md lists each)."""
        return dict(self._count)

    def set_name(self, body_id: int, name: str) -> None:
        """Name (or rename) rigid body ``body_id`` in MODELDEF from now on (a robot that joined).

        The next frame sets the models-changed bit (0x02), Motive's cue to a client to ask for
        the model definitions again. ValueError, one line, on a bad id or name.
        """
        body = _body_id(body_id, "body id")
        encoded = _names({body: name})[body]
        if self._described.get(body) == encoded:
            return
        if body not in self._described and len(self._described) >= MAX_BODIES:
            raise ValueError(f"NatNet stream: more than {MAX_BODIES} distinct rigid bodies")
        self._names[body] = encoded
        self._described[body] = encoded
        self._modeldef = None
        self._last_ids = None  # the next frame says the models changed

    def publish(self, t: float, bodies: Sequence[MocapBody]) -> None:
        """Send one frame of data now: simulated time ``t``, the bodies' true poses."""
        if self._closed:
            return
        t = _number("frame time t", t, -math.inf, math.inf)
        if not isinstance(bodies, Sequence):
            raise ValueError(f"NatNet bodies must be a sequence of MocapBody, not {_short(bodies)}")
        checked = self._check_bodies(bodies)
        self._send(self._frame_packet(t, checked), self._destination, self._data)

    def poll(self) -> None:
        """Answer pending command-port requests; returns at once when there are none."""
        for _ in range(0 if self._closed else _POLL_BATCH):
            try:
                data, sender = self._command.recvfrom(65536)
            except BlockingIOError:
                return
            except OSError as exc:
                self._count["receive_errors"] += 1
                self._warn_once(f"receive:{exc.errno}", f"NatNet command port {self._command_port}: {exc}")
                if isinstance(exc, ConnectionRefusedError | ConnectionResetError):
                    continue  # an ICMP error about an earlier reply: the next datagram is fine
                return  # the socket itself is broken: try again on the next poll, not 64 times now
            self._answer(data, sender)

    def close(self) -> None:
        """Close both sockets; later publish() and poll() calls do nothing."""
        if not self._closed:
            self._closed = True
            self._command.close()
            self._data.close()

    def __enter__(self) -> NatNetStreamer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- frames --------------------------------------------------------------------------------

    def _check_bodies(self, bodies: Sequence[MocapBody]) -> list[tuple[int, float, float, float, bool]]:
        if len(bodies) > MAX_BODIES:
            raise ValueError(f"NatNet frame: {len(bodies)} rigid bodies, at most {MAX_BODIES} in one stream")
        checked = []
        low, high, id_low, id_high, isfinite = -MAX_COORD_M, MAX_COORD_M, *_INT32, math.isfinite
        for body in bodies:
            try:
                body_id, x, y, theta, tracked = body
            except (TypeError, ValueError):
                raise ValueError(f"NatNet body {_short(body)}: expected (id, x, y, theta, tracked)") from None
            if (  # the world server's plain ints, floats and bools: checked without a call
                type(body_id) is int
                and type(x) is type(y) is type(theta) is float
                and type(tracked) is bool
                and id_low <= body_id <= id_high
                and low <= x <= high  # NaN fails these too
                and low <= y <= high
                and isfinite(theta)
            ):
                checked.append(body)
            else:
                checked.append(_body(body_id, x, y, theta, tracked))
        ids = [b[0] for b in checked]
        if len(set(ids)) != len(ids):
            twice = next(i for i in ids if ids.count(i) > 1)
            raise ValueError(f"NatNet frame: rigid body {twice} appears twice")
        new = [i for i in ids if i not in self._described]
        if len(self._described) + len(new) > MAX_BODIES:
            raise ValueError(f"NatNet stream: more than {MAX_BODIES} distinct rigid bodies")
        for body_id in new:
            self._described[body_id] = f"Rigid Body {body_id}".encode()
            self._modeldef = None
        return checked

    def _records(self, bodies: list[tuple[int, float, float, float, bool]]) -> list[bytes]:
        """The rigid-body records: jitter and dropout applied, arena -> mocap axes, packed."""
        n = len(bodies)
        # The streamer's own draws, the same count every frame whatever is tracked: a stream is
        # reproducible from its seed and the poses alone.
        draws = self._rng.random(n).tolist() if self._dropout > 0 else None
        if self._noise > 0:
            scale = (self._noise, self._noise, self._noise / HEADING_BASELINE_M)
            jitter = (self._rng.standard_normal((n, 3)) * scale).tolist()
        pack, sin, cos, held = _BODY.pack, math.sin, math.cos, self._held
        noise, height, y_up = self._noise, MARKER_HEIGHT_M, self._up == "y"
        records = []
        untracked = dropped = 0
        for i, (body_id, x, y, theta, tracked) in enumerate(bodies):
            if tracked and draws is not None and draws[i] < self._dropout:
                tracked, dropped = False, dropped + 1
            elif not tracked:
                untracked += 1
            if not tracked:  # Motive keeps streaming a lost body: its last solved pose, flag cleared
                records.append(pack(body_id, *held.get(body_id, _NO_POSE), 0.0, 0))
                continue
            if noise:
                dx, dy, dtheta = jitter[i]
                x, y, theta = x + dx, y + dy, theta + dtheta
            s, c = sin(0.5 * theta), cos(0.5 * theta)
            # Y up: a turn about +Y by theta takes +X to (cos, 0, -sin), so arena +y is mocap -Z.
            pose = (x, height, -y, 0.0, s, 0.0, c) if y_up else (x, y, height, 0.0, 0.0, s, c)
            held[body_id] = pose
            records.append(pack(body_id, *pose, noise, _TRACKING_VALID))
        self._count["bodies_untracked"] += untracked
        self._count["bodies_dropped"] += dropped
        self._count["bodies_sent"] += n
        return records

    def _frame_packet(self, t: float, bodies: list[tuple[int, float, float, float, bool]]) -> bytes:
        n = len(bodies)
        records = self._records(bodies)
        ids = frozenset(b[0] for b in bodies)
        params = _MODELS_CHANGED if ids != self._last_ids else 0
        self._last_ids = ids
        now = time.monotonic_ns()  # camera mid-exposure, data received, transmit: all "now"
        layout = self._layout
        if layout.section_bytes:
            suffix = layout.suffix.pack(0, 0, t, now, now, now, 0, 0, params, 0)
        else:
            suffix = layout.suffix.pack(0, 0, t, now, now, now, params, 0)
        body_bytes = _BODY.size * n
        size = layout.head.size - _HEADER.size + body_bytes + len(layout.tail) + len(suffix)
        frame = self._frame % 2**31
        self._frame += 1
        if layout.section_bytes:
            head = layout.head.pack(NAT_FRAMEOFDATA, size, frame, 0, 0, 0, 0, n, body_bytes)
        else:
            head = layout.head.pack(NAT_FRAMEOFDATA, size, frame, 0, 0, n)
        return b"".join((head, *records, layout.tail, suffix))

    # -- the command port ----------------------------------------------------------------------

    def _answer(self, data: bytes, sender: tuple[str, int]) -> None:
        if len(data) < _HEADER.size:
            self._count["commands_malformed"] += 1
            return
        message, size = _HEADER.unpack_from(data)
        if size > len(data) - _HEADER.size:  # shorter than it says (trailing bytes are tolerated:
            self._count["commands_malformed"] += 1  # the SDK's Python client sends a spare NUL)
        elif message == NAT_CONNECT:  # its payload (a requested version) is read and ignored
            self._reply(self._serverinfo, sender)
        elif message == NAT_REQUEST_MODELDEF:
            self._reply(self._modeldef_packet(), sender)
        elif message in IGNORED_REQUESTS:
            self._count["commands_ignored"] += 1
        else:
            self._count["commands_unknown"] += 1

    def _reply(self, packet: bytes, sender: tuple[str, int]) -> None:
        if self._send(packet, sender, self._command, frame=False):
            self._count["commands_answered"] += 1

    def _serverinfo_packet(self) -> bytes:
        group = socket.inet_aton(self._destination[0]) if self._multicast else bytes(4)
        payload = _SERVERINFO.pack(
            APP_NAME.encode(),
            _version_bytes(__version__),
            bytes(VERSIONS[self._version]),
            CLOCK_HZ,
            self._destination[1],
            self._multicast,
            group,
        )
        return _HEADER.pack(NAT_SERVERINFO, len(payload)) + payload

    def _modeldef_packet(self) -> bytes:
        if self._modeldef is None:
            descriptions = [_INT.pack(len(self._described))]
            for body_id in sorted(self._described):
                # name, id, parent (-1: none), offset from the parent, markers (none described)
                fields = _RIGID_BODY_DESCRIPTION.pack(body_id, -1, 0, 0, 0, 0)
                body = self._described[body_id] + b"\0" + fields
                sized = self._layout.section_bytes
                descriptions.append(struct.pack("<ii", 1, len(body)) if sized else _INT.pack(1))
                descriptions.append(body)
            payload = b"".join(descriptions)
            self._modeldef = _HEADER.pack(NAT_MODELDEF, len(payload)) + payload
        return self._modeldef

    # -- sending -------------------------------------------------------------------------------

    def _send(self, packet: bytes, address: tuple[str, int], sock: socket.socket, frame: bool = True) -> bool:
        try:
            sock.sendto(packet, address)
        except OSError as exc:  # a full buffer, no route, a closed socket: counted, never raised
            self._count["send_errors"] += 1
            kind = "frames" if frame else "replies"
            self._warn_once(f"{kind}:{exc.errno}", f"NatNet {kind} to {address[0]}:{address[1]}: {exc}")
            return False
        if frame:
            self._count["frames_sent"] += 1
        self._count["bytes_sent"] += len(packet)
        return True

    def _warn_once(self, key: str, message: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            _log.warning("%s (counted in stats from now on, not logged again)", message)
