"""A robot on the kobot path (``kobot-hil --world``) in a world server's arena, next to real agents.

The HIL robot's range-and-bearing ring is the real kobot backend reading an emulated
microcontroller; what it reports must put the agents where the world's true poses have them.
"""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import pytest

pytest.importorskip("cv2")
pytest.importorskip("serial")

from world_rig import ServerProcess, ServerThread, agent, stop_all, tool

from hal.frames import PROXIMITY_BEARINGS_DEG, Kind
from sim_hal.hil import HilRun
from sim_hal.hil.world import RemoteWorld
from sim_hal.scenario import load_scenario

pytestmark = pytest.mark.robot

#: a small crowded arena: robots meet within seconds
CROWDED = [("robots", 4), ("arena.width", 0.7), ("arena.height", 0.7), ("cue.x", 0.35), ("cue.y", 0.35)]
CROWDED += [("cue.radius", 0.3), ("controller.method", "beeclust"), ("duration", 1e6)]


def test_the_hil_robots_range_and_bearing_sees_the_agents_where_they_are(tmp_path: Path) -> None:
    sc = load_scenario("paper-static", CROWDED)
    r, reach = sc.robot.radius, sc.sensing.r_col
    views: dict[int, object] = {}
    with ServerThread(sc, 4) as st:
        st.server.observers.append(lambda v: views.__setitem__(v.tick, v))
        procs = [agent(st.url, f"agent-{k}", tmp_path / f"a{k}") for k in (1, 2, 3)]
        try:
            run = HilRun(None, None, world=RemoteWorld(st.url, "hil-1"))
            checked = seen = 0
            with run:
                hil = run.world.slot - 1
                for _ in range(150):
                    tick = run.world.tick
                    frame = run.tick()
                    assert frame is not None
                    view = views[tick]
                    me = view.poses[hil]
                    near = []  # (sector, gap) of every agent within the ring's reach, from the truth
                    for j, p in enumerate(view.poses):
                        if j == hil:
                            continue
                        dx, dy = p.x - me.x, p.y - me.y
                        gap = math.hypot(dx, dy) - 2 * r
                        if gap <= reach:
                            rel = (math.degrees(math.atan2(dy, dx) - me.theta) + 22.5) % 360
                            near.append((int(rel // 45), max(gap, 0.0)))
                    robots = {k: p.range_m for k, p in enumerate(frame.proximity) if p.kind is Kind.ROBOT}
                    for sector, gap in near:  # each agent in reach is seen in its sector (or a wall nearer)
                        reading = frame.proximity[sector]
                        if gap < reach - 0.001:
                            assert reading.kind is not Kind.NONE, (tick, near, frame.proximity)
                            assert reading.range_m <= gap + 0.0006, (tick, near, frame.proximity)
                    for sector, rng in robots.items():  # and every robot seen is an agent there
                        assert any(s == sector and abs(g - rng) <= 0.0006 for s, g in near), (
                            tick,
                            near,
                            robots,
                        )
                    checked += 1
                    seen += len(robots)
            summary = run.summary()
        finally:
            st.server.request_stop("test over")
            stop_all(procs)
        st.join()
    assert checked == 150 and seen >= 20, seen  # encounters did happen
    assert summary["sync_timeouts"] == 0 and summary["serial_crc_errors"] == 0
    assert summary["slot"] == run.world.slot and len(PROXIMITY_BEARINGS_DEG) == 8


def test_kobot_hil_world_joins_runs_to_the_end_and_refuses_flags_the_server_owns(tmp_path: Path) -> None:
    server = ServerProcess("--robots", "2", "--method", "beeclust", "--duration", "20")
    procs = [agent(server.url, "agent-1", tmp_path / "a1")]
    try:
        p = subprocess.run([*tool("kobot-hil"), "--world", server.url, "--id", "hil-1", "--json", "--quiet"],
                           capture_output=True, text=True, timeout=120)  # fmt: skip
        summary = server.finish(60)
    finally:
        stop_all(procs)
        server.stop()
    assert p.returncode == 0, p.stderr
    hil = json.loads(p.stdout.strip().splitlines()[-1])
    assert (
        hil["robot_id"] == "hil-1" and "end of run" in hil["ended"] and hil["hil_ticks"] == summary["ticks"]
    )
    assert summary["id_map"]["hil-1"] == hil["slot"] and summary["slots"][hil["slot"] - 1]["kind"] == "hil"
    bad = subprocess.run([*tool("kobot-hil"), "--world", server.url, "--id", "x", "--robots", "3"],
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert bad.returncode == 2 and "the world server owns the scenario" in bad.stderr
