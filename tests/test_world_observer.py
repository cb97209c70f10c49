"""The world server's observers (docs/world-protocol.md#observers): a join of kind observer gets
the world's truth every tick, changes nothing, and is never waited for.

The WORLD messages are decoded here from the documented layout (the table in
docs/world-protocol.md), not with sim_hal/serve/wire.py's decoder; the station's side
(tools/arena/truth.py) is checked against the same worlds.
"""

from __future__ import annotations

import json
import socket
import struct
import threading
import time

import pytest
from helpers import wait_until
from world_rig import ServerThread, ThreadRobot

from sim_hal.scenario import load_scenario
from sim_hal.serve import connection, wire
from sim_hal.swarm import Swarm
from tools.arena.truth import TruthError, TruthStream


def scenario(robots: int = 3, duration: float = 40.0, method: str = "rla"):
    return load_scenario(
        "paper-static", [("robots", robots), ("controller.method", method), ("duration", duration)]
    )


def observe(url: str, name: str = "test-observer") -> socket.socket:
    """Join as an observer with bytes written by hand: header KW, version 1, type 1, length; JSON."""
    host, port = url.removeprefix("tcp://").rsplit(":", 1)
    s = socket.create_connection((host, int(port)), timeout=10)
    body = json.dumps({"kind": "observer", "id": name}).encode()
    s.sendall(b"KW" + bytes([1, 1]) + len(body).to_bytes(2, "little") + body)
    return s


def messages(s: socket.socket, until_type: int | None = 6, limit_s: float = 60.0) -> list[tuple[int, bytes]]:
    """Every (type, payload) until a message of ``until_type`` (BYE) or the connection's end."""
    out: list[tuple[int, bytes]] = []
    buf = b""
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        while len(buf) >= 6:
            assert buf[:3] == b"KW\x01", buf[:8]
            kind, n = buf[3], int.from_bytes(buf[4:6], "little")
            if len(buf) < 6 + n:
                break
            out.append((kind, buf[6 : 6 + n]))
            buf = buf[6 + n :]
            if kind == until_type:
                return out
        data = s.recv(65536)
        if not data:
            return out
        buf += data
    raise AssertionError("the server did not end the stream in time")


def decode_world(p: bytes) -> dict:
    """WORLD (type 8) from the table: tick u64 at 0, t f64 at 8, NAS f64 at 16, n u16 at 24, then
    per slot k at 26 + 25 k: flags u8 (1 in the world, 2 connected, 4 peer), x, y, theta f64."""
    n = int.from_bytes(p[24:26], "little")
    assert len(p) == 26 + 25 * n
    slots = []
    for k in range(n):
        o = 26 + 25 * k
        x, y, theta = (struct.unpack_from("<d", p, o + 1 + 8 * j)[0] for j in range(3))
        slots.append({"flags": p[o], "x": x, "y": y, "theta": theta})
    return {
        "tick": int.from_bytes(p[0:8], "little"),
        "t": struct.unpack_from("<d", p, 8)[0],
        "nas": struct.unpack_from("<d", p, 16)[0],
        "slots": slots,
    }


def test_an_observer_gets_every_ticks_truth_and_changes_nothing() -> None:
    sc = scenario(robots=3, duration=40.0)
    views = []
    with ServerThread(sc, 17, duration=sc.duration) as st:
        st.server.observers.append(views.append)
        obs = observe(st.url)
        robots = [ThreadRobot(st.url, f"r{k}", sc) for k in range(3)]
        summary = st.join()
        got = messages(obs)
        obs.close()
    for r in robots:
        r.join()
    kinds = [k for k, _ in got]
    assert kinds[0] == wire.WELCOME and kinds[-1] == wire.BYE
    welcome = json.loads(got[0][1])
    assert welcome["observer"] is True and "slot" not in welcome and "seed" not in welcome
    assert welcome["robots"] == 3 and welcome["dt"] == sc.dt and welcome["scenario"] == sc.name
    assert welcome["cue"] == {"x": sc.cue.x, "y": sc.cue.y, "radius": sc.cue.radius}
    worlds = [decode_world(p) for k, p in got if k == 8]
    assert len(worlds) == len(views) == summary["ticks"] + 1  # every tick and the final state
    for w, v in zip(worlds, views, strict=True):
        assert (w["tick"], w["t"], w["nas"]) == (v.tick, v.t, v.nas)
        for slot, pose in zip(w["slots"], v.poses, strict=True):
            assert slot["flags"] & 1 and (slot["x"], slot["y"], slot["theta"]) == tuple(pose)  # exactly
    assert all(s["flags"] == 1 | 2 for s in worlds[0]["slots"])  # in the world, connected, no peer
    ref = Swarm(sc, 17)
    ref.run(sc.duration)
    assert st.server.swarm.samples == ref.samples  # watched or not, the same run
    assert summary["observers"] == 1 and summary["late_commands"] == 0


def test_an_observer_that_does_not_read_is_dropped_and_the_world_goes_on(monkeypatch) -> None:
    monkeypatch.setattr(connection, "MAX_OUTBOX", 4096)
    sc = scenario(robots=10, duration=1e6, method="beeclust")  # 276-byte WORLD messages
    events = []
    with ServerThread(sc, 3, duration=sc.duration, events=events.append, peers=True, agents=1) as st:
        lazy = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        lazy.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        host, port = wire.parse_world_url(st.url)
        lazy.connect((host, port))
        body = json.dumps({"kind": "observer", "id": "lazy"}).encode()
        lazy.sendall(wire.HEADER.pack(b"KW", 1, wire.JOIN, len(body)) + body)
        robot = ThreadRobot(st.url, "r", sc)
        left = wait_until(lambda: [e for e in events if e["event"] == "observer_left"], 60.0, 0.05)
        ticks = st.server.swarm.ticks
        assert wait_until(lambda: st.server.swarm.ticks > ticks + 100, 30.0)  # the world went on
        st.server.request_stop("test over")
        summary = st.join()
        lazy.close()
    robot.join()
    assert left and len(left) == 1 and "does not read" in left[0]["reason"], events[-3:]
    assert summary["observers"] == 1 and summary["late_commands"] == 0


def test_an_observer_may_only_listen_and_eight_at_most_watch() -> None:
    sc = scenario(robots=1, duration=1e6, method="beeclust")
    with ServerThread(sc, 1, duration=sc.duration) as st:
        talker = observe(st.url, "talker")
        assert messages(talker, until_type=wire.WELCOME)[-1][0] == wire.WELCOME
        talker.sendall(wire.encode_command(0, wire.MotionCommand(0.0, 0.0)))
        error = messages(talker, until_type=wire.ERROR)[-1]
        assert error[0] == wire.ERROR and json.loads(error[1])["code"] == "unexpected"
        talker.close()
        watching = [observe(st.url, f"o{k}") for k in range(8)]
        for s in watching:
            assert messages(s, until_type=wire.WELCOME)[-1][0] == wire.WELCOME
        ninth = observe(st.url, "ninth")
        error = messages(ninth, until_type=wire.ERROR)[-1]
        assert json.loads(error[1])["code"] == "busy"
        for s in [*watching, ninth]:
            s.close()
        bad = observe(st.url, "not an id!")
        assert json.loads(messages(bad, until_type=wire.ERROR)[-1][1])["code"] == "bad_join"
        bad.close()


def test_the_stations_truth_stream_looks_the_truth_up_by_the_worlds_time() -> None:
    sc = scenario(robots=2, duration=30.0)
    views = []
    with ServerThread(sc, 8, duration=sc.duration) as st:
        st.server.observers.append(views.append)
        truth = TruthStream(st.url)
        assert truth.welcome["robots"] == 2 and truth.dt == sc.dt
        robots = [ThreadRobot(st.url, f"r{k}", sc) for k in range(2)]
        st.join()
        deadline = time.monotonic() + 10
        while truth.ended is None and time.monotonic() < deadline:
            truth.poll()
            time.sleep(0.01)
    for r in robots:
        r.join()
    assert truth.ended is not None and "end of run" in truth.ended
    assert truth.stats()["world"] == len(views)
    for v in views:
        assert truth.at(v.t) == v.nas  # the tick at that time exactly
        assert truth.at(v.t + sc.dt / 2) == v.nas  # between ticks: the one before
    assert truth.at(views[0].t - 1.0) is None  # before the stream began
    assert truth.at(views[-1].t + 5 * sc.dt) is None  # past its end: no truth, not a stale one
    truth.close()


def test_a_truth_stream_that_cannot_be_had_is_one_line() -> None:
    for url, needle in (
        ("http://x:1", "not a world server address"),
        ("tcp://127.0.0.1:1", "no world server"),
    ):
        with pytest.raises(TruthError, match=needle) as info:
            TruthStream(url)
        assert "\n" not in str(info.value)
    srv = socket.create_server(("127.0.0.1", 0))  # a server that is not a world server: silent ...
    try:
        url = f"tcp://127.0.0.1:{srv.getsockname()[1]}"
        with pytest.raises(TruthError, match=r"no WELCOME within 0\.5 s"):
            TruthStream(url, timeout=0.5)
        conn, _ = srv.accept()
        conn.close()
        srv.settimeout(5)
        threading.Thread(
            target=lambda: srv.accept()[0].sendall(b"HTTP/1.1 400 Bad\r\n\r\n"), daemon=True
        ).start()
        with pytest.raises(TruthError, match="not a kobot world message"):  # ... or speaking HTTP
            TruthStream(url, timeout=5)
    finally:
        srv.close()
