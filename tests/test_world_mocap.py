"""The world server's NatNet output with the real encoder, read by the station's decoder.

Issue 22's acceptance: ``kobot-sim serve --mocap natnet://127.0.0.1:PORT`` streams every robot's
true pose; a decoder written independently of the encoder (the station's,
tools/arena/sources/natnet.py, written from the SDK's documented layout by another engineer than
sim_hal/mocap's) decodes it, at 120 Hz with 20 bodies, to the server's true poses within float32
precision, compared at matching timestamps with what the server's observer hook saw.  And the
model definitions (NAT_MODELDEF) name each rigid body after the robot that joined its slot, from
the moment it joins, with the frame's models-changed bit set to say so.
"""

from __future__ import annotations

import json
import socket
import struct
import subprocess
import time
from pathlib import Path

import numpy as np
from rehearsal_rig import free_data_port
from world_rig import ServerThread, ThreadRobot, tool

from sim_hal.scenario import load_scenario
from sim_hal.serve.mocap import MocapOutput
from sim_hal.serve.slots import TickView
from tools.arena.sources.natnet import NatNetSource, split_packet

F32 = float(np.finfo(np.float32).eps)
RATE_HZ = 120.0


def _f32_close(got: float, true: float, ulps: float = 2.0) -> bool:
    """``got`` is ``true`` sent as a float32: within a couple of its ulps."""
    return abs(got - true) <= ulps * F32 * max(abs(true), 1e-3)


def test_twenty_bodies_at_120_hz_decode_to_the_servers_true_poses_within_float32() -> None:
    scenario = load_scenario("paper-static", [("robots", 20), ("controller.method", "beeclust")])
    port = free_data_port()
    mocap = MocapOutput(f"natnet://127.0.0.1:{port}", RATE_HZ, seed=5)
    truth: dict[float, tuple] = {}

    def record(view: TickView) -> None:
        truth[view.t] = view.poses

    world = ServerThread(scenario, 31, stepping="realtime", speed=4.0, peers=True, mocap=mocap)
    world.server.observers.append(record)
    frames = []
    with world:
        source = NatNetSource(f"natnet://127.0.0.1:{port}", bodies=range(1, 21), connect_timeout=5.0)
        try:
            assert source.info["server"]["app"] == "kobot-sim" and source.version == (4, 1)
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline:
                frame = source.read(1.0)
                assert frame is not None, source.stats()
                frames.append(frame)
            stats = source.stats()
        finally:
            source.close()
    assert stats["frames"] == len(frames) and not any(
        stats[k] for k in ("truncated", "oversized", "garbage", "unknown_version", "unknown_bodies")
    ), stats
    # paced at the camera's rate in wall time: never faster, and on time (the median gap)
    received = [f.received for f in frames]
    gaps = np.diff(received)
    # frames that queued in the socket before the first read arrive together: counted from 0.5 s on
    later = [r for r in received if r >= received[0] + 0.5]
    assert len(later) <= RATE_HZ * (received[-1] - later[0]) + 2
    assert abs(float(np.median(gaps)) - 1 / RATE_HZ) < 0.25 / RATE_HZ, np.median(gaps)
    compared, worst = 0, [0.0, 0.0]
    for frame in frames:
        poses = truth.get(frame.t)
        assert poses is not None, f"a frame at t = {frame.t}, which is no tick's time"
        assert [b.body for b in frame.bodies] == list(range(1, 21)) and all(b.tracked for b in frame.bodies)
        for body, pose in zip(frame.bodies, poses, strict=True):
            assert _f32_close(body.x, pose.x) and _f32_close(body.y, pose.y), (body, pose)
            error = (body.theta - pose.theta + np.pi) % (2 * np.pi) - np.pi
            assert abs(error) <= 8 * F32, (body, pose)
            worst = [max(worst[0], abs(body.x - pose.x), abs(body.y - pose.y)), max(worst[1], abs(error))]
            compared += 1
    print(f"{len(frames)} frames, {compared} poses, median gap {np.median(gaps) * 1000:.2f} ms, worst error "
          f"{worst[0]:.2e} m, {worst[1]:.2e} rad")  # fmt: skip
    assert compared >= 20 * 0.9 * RATE_HZ * 3.0
    # more frames than ticks: a tick's poses go out in every frame until the next step
    assert len({f.t for f in frames}) < len(frames)


# -- the model definitions as robots join -----------------------------------------------------------


def modeldef_names(packet: bytes) -> dict[int, str]:
    """Rigid-body id -> name of a NatNet 4.1 NAT_MODELDEF (docs/natnet.md's table, rigid bodies only)."""
    message, size = struct.unpack_from("<HH", packet)
    assert message == 5 and size == len(packet) - 4
    (count,) = struct.unpack_from("<i", packet, 4)
    at, out = 8, {}
    for _ in range(count):
        kind, length = struct.unpack_from("<ii", packet, at)
        assert kind == 1
        body = packet[at + 8 : at + 8 + length]
        name, _, rest = body.partition(b"\0")
        (body_id,) = struct.unpack_from("<i", rest)
        out[body_id] = name.decode()
        at += 8 + length
    assert at == len(packet)
    return out


def frame_params(packet: bytes) -> int:
    """A frame's params (i16 before the final i32 end-of-data tag)."""
    return struct.unpack_from("<hi", packet, len(packet) - 6)[0]


def test_the_model_names_each_rigid_body_after_the_robot_that_joins_its_slot(tmp_path: Path) -> None:
    """``kobot-sim serve --mocap`` itself: 20 peers, two robots join and take slots 1 and 2."""
    scenario = load_scenario("paper-static", [("robots", 20)])
    port = free_data_port()
    data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    data.bind(("127.0.0.1", port))
    data.settimeout(5.0)
    command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    command.bind(("127.0.0.1", 0))
    command.settimeout(5.0)
    cmd = [*tool("kobot-sim"), "serve", "--listen", "127.0.0.1:0", "--json", "--quiet", "--robots", "20",
           "--peers", "--speed", "5", "--duration", "600",
           "--mocap", f"natnet://127.0.0.1:{port}"]  # fmt: skip
    server = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    robots: list[ThreadRobot] = []

    def names() -> dict[int, str]:
        command.sendto(struct.pack("<HH", 4, 0), ("127.0.0.1", port - 1))  # NAT_REQUEST_MODELDEF
        return modeldef_names(command.recv(1 << 16))

    def models_changed_after(when: float) -> bool:
        """A frame sent after ``when`` sets the models-changed bit (within 2 s)."""
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            packet = data.recv(1 << 16)
            message, _ = split_packet(packet)
            if message == 7 and time.monotonic() > when and frame_params(packet) & 0x02:
                return True
        return False

    try:
        assert server.stdout is not None
        url = json.loads(server.stdout.readline())["url"]
        data.recv(1 << 16)  # streaming
        assert names() == {k: f"slot-{k}" for k in range(1, 21)}
        for rid, slot in (("kobot-07", 1), ("kobot-11", 2)):
            joined = time.monotonic()
            robots.append(ThreadRobot(url, rid, scenario))
            assert robots[-1].slot == slot
            assert models_changed_after(joined)
            assert names()[slot] == rid
        assert names() == {1: "kobot-07", 2: "kobot-11", **{k: f"slot-{k}" for k in range(3, 21)}}
    finally:
        for robot in robots:
            robot.leave()
        server.kill()
        server.wait(10)
        data.close()
        command.close()
