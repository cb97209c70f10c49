"""The station's NatNet decoder and source, on packets built here from the documented layout.

Every NatNet version Motive streams (3.0, 3.1 from Motive 2.x; 4.0, 4.1 from Motive 3.x), both up
axes, every block a frame can carry around the rigid bodies, and the bad input a lab network can
deliver (truncated, oversized and garbage packets, an unknown version, unknown bodies): counted,
never raised.  Real UDP on 127.0.0.1 (multicast on the loopback interface), ephemeral ports.
"""

from __future__ import annotations

import math
import socket
import struct
import subprocess
import sys
import threading
from collections.abc import Iterator

import pytest
from helpers import one_line_exit_2
from hypothesis import given, settings
from hypothesis import strategies as st
from natnet_build import Body, Extras, frame_packet, frame_payload, packet, server_info, yaw_body

from tools.arena.sources import SourceError, Transform2D, open_source
from tools.arena.sources.natnet import (
    SUPPORTED,
    NatNetSource,
    PacketError,
    RigidBody,
    decode_frame,
    floor_pose,
    parse_url,
    split_packet,
)

FLOAT32 = 1e-6  # poses travel as float32: |error| < 1e-6 for arena coordinates of a few metres
EXTRAS = Extras(
    marker_sets=[("kobot-01", 3), ("all", 7)],
    other_markers=2,
    skeletons=[[Body(77, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))]],
    assets=[(5, [Body(88, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))], 2)],
    labeled_markers=5,
    force_plates=[[3, 2]],
    devices=[[4]],
)


def robots(up: str) -> list[tuple[int, float, float, float]]:
    return [(k, 0.3 + 0.25 * k, 1.4 - 0.1 * k, -3.0 + 0.7 * k) for k in range(1, 9)]


@pytest.mark.parametrize("version", SUPPORTED)
@pytest.mark.parametrize("up", ["y", "z"])
@pytest.mark.parametrize("extras", [None, EXTRAS], ids=["bodies-only", "every-block"])
def test_each_version_and_up_axis_decodes_to_the_arena_pose(version, up, extras) -> None:
    truth = robots(up)
    data = frame_packet(version, [yaw_body(i, x, y, th, up) for i, x, y, th in truth], 4321.125, 17, extras)
    message, payload = split_packet(data)
    frame = decode_frame(payload, version)
    assert (message, frame.frame, frame.timestamp) == (7, 17, 4321.125)
    assert [b.id for b in frame.bodies] == [i for i, *_ in truth]
    for body, (_, x, y, th) in zip(frame.bodies, truth, strict=True):
        fx, fy, fh = floor_pose(body, up)
        assert abs(fx - x) < FLOAT32 and abs(fy - y) < FLOAT32
        assert abs(math.remainder(fh - th, math.tau)) < 1e-5
        assert body.valid


def test_without_the_end_of_data_tag_a_frame_still_decodes() -> None:
    data = frame_payload((3, 1), [yaw_body(1, 1.0, 1.0, 0.0)], 1.0, extras=Extras(eod=False))
    assert decode_frame(data, (3, 1)).bodies[0].id == 1


def test_the_tracking_valid_flag_is_read() -> None:
    data = frame_payload((4, 1), [yaw_body(1, 1.0, 1.0, 0.0, valid=False), yaw_body(2, 1.0, 1.0, 0.0)], 1.0)
    assert [b.valid for b in decode_frame(data, (4, 1)).bodies] == [False, True]


def test_the_transform_rotates_then_shifts_poses_and_headings() -> None:
    t = Transform2D(theta_deg=90.0, tx=1.0, ty=-2.0)
    x, y, h = t.apply(1.0, 0.5, 0.25)
    assert (round(x, 9), round(y, 9), round(h, 9)) == (0.5, -1.0, round(0.25 + math.pi / 2, 9))


# -- bad packets ---------------------------------------------------------------------------------


def good(version=(4, 1)) -> bytes:
    return frame_packet(version, [yaw_body(i, 0.5, 0.5, 0.1) for i in (1, 2, 3)], 10.0, 3, EXTRAS)


@pytest.mark.parametrize("version", SUPPORTED)
def test_every_truncation_of_a_frame_is_truncated_never_a_crash(version) -> None:
    data = good(version)
    for n in range(len(data)):
        with pytest.raises(PacketError) as caught:
            _, payload = split_packet(data[:n])
            decode_frame(payload, version)
        assert caught.value.reason == "truncated", n
    # a datagram that is whole but whose header claims less: its content runs past the payload
    short = struct.pack("<HH", 7, len(data) - 4 - 30) + data[4:-30]
    with pytest.raises(PacketError, match=r"truncated|garbage"):
        decode_frame(split_packet(short)[1], version)


def test_bytes_beyond_the_header_size_are_oversized() -> None:
    with pytest.raises(PacketError) as caught:
        split_packet(good() + b"\0" * 9)
    assert caught.value.reason == "oversized"


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (struct.pack("<HH", 4242, 0), "garbage"),  # unknown message id
        (packet(7, struct.pack("<ii", 0, -5) + b"\0" * 100), "garbage"),  # negative count
        (packet(7, struct.pack("<iii", 0, 0, 0) + struct.pack("<i", 10**7) + b"\0" * 100), "garbage"),  # huge
        (packet(7, frame_payload((3, 1), [], math.nan)), "garbage"),  # non-finite timestamp
        (packet(7, frame_payload((3, 1), [yaw_body(1, 1, 1, 0)], 1.0) + b"\0" * 7), "garbage"),  # left over
    ],
)
def test_garbage_is_garbage(data: bytes, reason: str) -> None:
    with pytest.raises(PacketError) as caught:
        _, payload = split_packet(data)
        decode_frame(payload, (3, 1))
    assert caught.value.reason == reason


def test_a_4_1_block_whose_byte_count_disagrees_is_garbage() -> None:
    payload = bytearray(frame_payload((4, 1), [yaw_body(1, 1, 1, 0)], 1.0))
    offset = 4 + 8 + 8  # frame number, marker sets (count, size 0), other markers (count, size 0)
    assert struct.unpack_from("<ii", payload, offset) == (1, 38)
    struct.pack_into("<i", payload, offset + 4, 40)
    with pytest.raises(PacketError, match="garbage"):
        decode_frame(bytes(payload), (4, 1))


def test_an_unknown_version_is_refused_as_such() -> None:
    with pytest.raises(PacketError) as caught:
        decode_frame(frame_payload((4, 1), [], 1.0), (5, 0))
    assert caught.value.reason == "unknown_version"


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600), st.sampled_from(SUPPORTED))
def test_random_bytes_only_ever_raise_packet_error(data: bytes, version) -> None:
    for candidate in (data, packet(7, data)):
        try:
            _, payload = split_packet(candidate)
            decode_frame(payload, version)
        except PacketError:
            pass


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 255), st.sampled_from(SUPPORTED))
def test_a_flipped_byte_only_ever_raises_packet_error(position: int, value: int, version) -> None:
    data = bytearray(good(version))
    data[position % len(data)] = value
    try:
        _, payload = split_packet(bytes(data))
        decode_frame(payload, version)
    except PacketError:
        pass


def test_non_finite_or_zero_orientations_are_not_poses() -> None:
    assert floor_pose(RigidBody(1, math.nan, 0.0, 0.0, 0, 0, 0, 1, True), "y") is None
    assert floor_pose(RigidBody(1, 0.0, 0.0, 0.0, 0, 0, 0, 0, True), "z") is None
    assert floor_pose(RigidBody(1, 0.0, 0.0, 0.0, 0, 0, 0, math.inf, True), "y") is None


# -- URLs ----------------------------------------------------------------------------------------


def test_url_grammar() -> None:
    a = parse_url("natnet://127.0.0.1:1511")
    assert (a.host, a.port, a.multicast, a.server, a.command_port, a.interface) == (
        "127.0.0.1", 1511, False, "127.0.0.1", 1510, "127.0.0.1"
    )  # fmt: skip
    b = parse_url("natnet://239.255.42.99:1511?server=10.0.0.5&interface=10.0.0.9&version=3.1")
    assert (b.multicast, b.server, b.interface, b.version, b.command_port) == (
        True,
        "10.0.0.5",
        "10.0.0.9",
        (3, 1),
        1510,
    )
    assert parse_url("natnet://10.0.0.5:9000?command_port=8000").command_port == 8000
    assert parse_url("natnet://10.0.0.5:1511").interface == "0.0.0.0"


@pytest.mark.parametrize(
    ("url", "needle"),
    [
        ("natnet://127.0.0.1", "HOST:PORT"),
        ("natnet://127.0.0.1:99999", "out of range"),
        ("natnet://127.0.0.1:1511?version=2.9", "not one this station reads"),
        ("natnet://127.0.0.1:1511?version=four", "MAJOR.MINOR"),
        ("natnet://127.0.0.1:1511?colour=red", "unknown parameter 'colour'"),
        ("natnet://239.255.42.99:1511", "needs server=HOST"),
        ("natnet://127.0.0.1:1511?server=10.0.0.1", "server= is for a multicast group"),
        ("natnet://127.0.0.1:1511?interface=eth0", "expected an IPv4 address"),
        ("natnet://127.0.0.1:1511?command_port=0", "command_port"),
    ],
)
def test_bad_urls_are_one_line_errors(url: str, needle: str) -> None:
    with pytest.raises(SourceError, match=needle):
        parse_url(url)


# -- the source over UDP -------------------------------------------------------------------------


class FakeServer:
    """A NatNet server's command port on 127.0.0.1: answers NAT_CONNECT with NAT_SERVERINFO."""

    def __init__(self, version: tuple[int, int] = (4, 1), answer: bool = True) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.version, self.answer = version, answer
        self.clients: list[tuple[str, int]] = []
        self.requests: list[int] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(4096)
            except OSError:
                continue
            message = struct.unpack_from("<H", data)[0]
            self.requests.append(message)
            if addr not in self.clients:
                self.clients.append(addr)
            if message == 0 and self.answer:
                self.sock.sendto(server_info(self.version), addr)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.sock.close()


@pytest.fixture
def server() -> Iterator[FakeServer]:
    s = FakeServer()
    yield s
    s.close()


def sender() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def test_unicast_learns_the_version_and_reads_frames(server: FakeServer) -> None:
    src = NatNetSource(f"natnet://127.0.0.1:0?command_port={server.port}", bodies=[1, 2, 3])
    try:
        assert src.version == (4, 1) and src.info["server"]["app"] == "Motive"
        out = sender()
        bodies = [yaw_body(i, 0.5 * i, 0.25, 0.5) for i in (1, 2, 3, 9)]  # 9: nobody's
        out.sendto(frame_packet((4, 1), bodies, 12.5, 1, EXTRAS), src.address)
        out.sendto(b"\x07\x00\xff", src.address)  # truncated
        out.sendto(good() + b"x", src.address)  # oversized
        out.sendto(b"hello world, not natnet", src.address)  # garbage
        # Motive's unicast sends frames to the client that connected: the command socket
        server.sock.sendto(frame_packet((4, 1), bodies[:1], 12.6, 2), server.clients[0])
        frames = [src.read(2.0), src.read(2.0)]
        assert [f.t for f in frames] == [12.5, 12.6]
        assert [(p.body, round(p.x, 6), round(p.y, 6)) for p in frames[0].bodies] == [
            (1, 0.5, 0.25), (2, 1.0, 0.25), (3, 1.5, 0.25)
        ]  # fmt: skip
        assert src.read(0.2) is None
        stats = src.stats()
        assert (stats["frames"], stats["truncated"], stats["oversized"], stats["garbage"]) == (2, 1, 1, 1)
        assert (stats["unknown_bodies"], stats["unknown_body_poses"]) == (1, 1) and src.unknown_ids == [9]
        out.close()
    finally:
        src.close()


def test_unicast_keeps_its_subscription_alive(server: FakeServer) -> None:
    src = NatNetSource(f"natnet://127.0.0.1:0?command_port={server.port}")
    try:
        src.read(2.3)
        assert src.stats()["keepalives"] >= 2 and 10 in server.requests
    finally:
        src.close()


def test_the_transform_and_up_axis_apply_to_the_stream(server: FakeServer) -> None:
    src = open_source(
        f"natnet://127.0.0.1:0?command_port={server.port}", up="z", transform=Transform2D(180.0, 2.0, 1.0)
    )
    try:
        out = sender()
        out.sendto(frame_packet((4, 1), [yaw_body(4, 0.5, 0.25, 0.1, up="z")], 1.0), src.address)
        (p,) = src.read(2.0).bodies
        assert (round(p.x, 6), round(p.y, 6), round(p.theta, 6)) == (1.5, 0.75, round(0.1 - math.pi, 6))
        out.close()
    finally:
        src.close()


def test_an_unknown_server_version_is_counted_not_decoded() -> None:
    s = FakeServer(version=(5, 0))
    try:
        src = NatNetSource(f"natnet://127.0.0.1:0?command_port={s.port}")
        assert src.info["supported"] is False and src.info["natnet_version"] == "5.0"
        out = sender()
        out.sendto(good(), src.address)
        assert src.read(0.5) is None and src.stats()["unknown_version"] == 1
        out.close()
        src.close()
    finally:
        s.close()


def test_a_silent_server_needs_the_version_in_the_url() -> None:
    s = FakeServer(answer=False)
    try:
        with pytest.raises(SourceError, match=r"no answer from .*\?version=4\.1"):
            NatNetSource(f"natnet://127.0.0.1:0?command_port={s.port}", connect_timeout=0.3)
        src = NatNetSource(f"natnet://127.0.0.1:0?command_port={s.port}&version=3.1", connect_timeout=0.3)
        out = sender()
        out.sendto(frame_packet((3, 1), [yaw_body(1, 1.0, 2.0, 0.0)], 5.0), src.address)
        assert src.version == (3, 1) and src.read(2.0).bodies[0].y == pytest.approx(2.0)
        out.close()
        src.close()
    finally:
        s.close()


def test_the_servers_version_wins_over_the_urls(server: FakeServer) -> None:
    src = NatNetSource(f"natnet://127.0.0.1:0?command_port={server.port}&version=3.1")
    try:
        assert src.version == (4, 1) and "decoding 4.1" in src.info["warning"]
    finally:
        src.close()


GROUP = "239.255.42.99"


def test_multicast_on_the_loopback_interface(server: FakeServer) -> None:
    url = f"natnet://{GROUP}:0?server=127.0.0.1&command_port={server.port}&interface=127.0.0.1"
    src = NatNetSource(url, up="y")
    try:
        out = sender()
        out.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        out.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        out.sendto(frame_packet((4, 1), [yaw_body(2, 2.0, 1.0, -1.0)], 7.0), (GROUP, src.address[1]))
        (p,) = src.read(2.0).bodies
        assert (p.body, round(p.x, 6), round(p.y, 6), round(p.theta, 6)) == (2, 2.0, 1.0, -1.0)
        out.close()
    finally:
        src.close()


def test_a_multicast_group_that_cannot_be_joined_is_one_line_exit_2(tmp_path) -> None:
    with pytest.raises(SourceError, match="cannot join multicast group"):
        NatNetSource(f"natnet://{GROUP}:0?version=4.1&interface=192.0.2.123")
    p = subprocess.run(
        [sys.executable, "-m", "tools.arena", "calibrate", "--source", f"natnet://{GROUP}:0?version=4.1&interface=192.0.2.123",
         "--point", "1=0,0", "--point", "2=1,0"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    one_line_exit_2(p, "cannot join multicast group 239.255.42.99 on interface 192.0.2.123")


def test_a_taken_port_is_one_line(server: FakeServer) -> None:
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    try:
        with pytest.raises(SourceError, match=r"cannot listen on 127\.0\.0\.1"):
            NatNetSource(
                f"natnet://127.0.0.1:{taken.getsockname()[1]}?version=4.1&command_port={server.port}"
            )
    finally:
        taken.close()


finite = st.floats(-10, 10, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(finite, finite, finite, finite, finite, finite, finite, st.booleans()), max_size=8),
    st.sampled_from(["y", "z"]),
    st.floats(-180, 180),
)
def test_the_sources_hot_loop_is_floor_pose_then_the_transform(bodies, up, theta) -> None:
    """NatNetSource inlines floor_pose and Transform2D.apply for speed: it must equal them."""
    src = NatNetSource.__new__(NatNetSource)  # the pose conversion only, no sockets
    t = Transform2D(theta, 0.3, -0.2)
    src._c, src._s, src._tx, src._ty, src._a = t.parts
    src._known, src.up, src._counts, src._unknown_ids = None, up, {"nonfinite": 0}, set()
    rigid = [RigidBody(k, *b) for k, b in enumerate(bodies)]
    for body, pose in zip(rigid, src._poses(rigid), strict=True):
        ref = floor_pose(body, up)
        if ref is None:
            assert not pose.tracked
            continue
        x, y, h = t.apply(*ref)
        assert (pose.x, pose.y) == pytest.approx((x, y), abs=1e-12)
        assert abs(math.remainder(pose.theta - h, math.tau)) < 1e-9 and pose.tracked == body.valid
