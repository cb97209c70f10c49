"""The live page fed by the world server (``kobot-sim serve --web``) and by a recorded run
(``kobot-arena replay DIR --web``), read as any viewer reads it: over the WebSocket on 127.0.0.1.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from helpers import wait_until

pytest.importorskip("aiohttp")

from web_rig import WsViewer, http
from world_rig import ServerThread, ThreadRobot, tool

from sim_hal.scenario import load_scenario
from tools.arena.web.server import WebView
from tools.arena.web.world import WorldFeed


def test_the_world_servers_page_shows_its_truth_tick_for_tick() -> None:
    sc = load_scenario("paper-static", [("robots", 3), ("controller.method", "rla"), ("duration", 400.0)])
    views: dict[float, Any] = {}
    with WebView() as web, ServerThread(sc, 4, duration=sc.duration, peers=True, agents=1) as st:
        st.server.observers.append(lambda v: views.setdefault(v.t, v))
        feed = WorldFeed(st.server, [web], rate_hz=20.0)
        st.server.observers.append(feed)
        st.server.events = feed.on_event
        ws = WsViewer(web.viewer_url)
        try:
            assert ws.wait_for(lambda m: m.get("type") == "scene", 5.0)
            start = time.monotonic()
            robot = ThreadRobot(st.url, "kobot-07", sc)
            st.join()
            wall = time.monotonic() - start
            robot.join()
            assert wait_until(lambda: ws.of("update") and ws.of("update")[-1]["t"] == max(views), 5.0)
        finally:
            ws.close()
    scene = ws.of("scene")[-1]
    assert scene["mode"] == "rehearsal" and scene["control"] is False and scene["nas_label"] == "ground truth"
    assert scene["robots"] == ["kobot-07", "peer-2", "peer-3"] and scene["duration"] == pytest.approx(
        400.0, abs=1
    )
    updates = ws.of("update")
    assert 2 <= feed.published <= 20 * wall + 2  # at most 20 a wall second, however fast the world ran
    for k, u in enumerate(updates):
        v = views[u["t"]]  # an update is the truth of one tick, exactly
        assert u["nas"] == v.nas and u["nas_truth"] is None
        assert [(p["x"], p["y"], p["theta"]) for p in u["poses"]] == [tuple(p) for p in v.poses]
        rows = {r["id"]: r for r in u["robots"]}
        # connected until the run's end (the last update: the final state, the robots let go)
        assert rows["kobot-07"]["link_ok"] is (k < len(updates) - 1) and rows["kobot-07"]["behaviour"] is None
        for k, name in ((1, "peer-2"), (2, "peer-3")):
            assert rows[name]["method"] == "rla" and rows[name]["state"] == "RUNNING"
            assert rows[name]["behaviour"] == v.states[k]
    joined = [e for e in ws.of("event") if e["kind"] == "joined"]
    assert joined and joined[0]["robot"] == "kobot-07" and "slot 1" in joined[0]["message"]
    assert any(e["kind"] == "ended" for e in ws.of("event"))


def test_kobot_sim_serve_web_keeps_stdout_json_and_refuses_to_steer(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [*tool("kobot-sim"), "serve", "--scenario", "real-4", "--robots", "2", "--peers", "--speed", "50",
         "--duration", "150", "--listen", "127.0.0.1:0", "--web", "127.0.0.1:0", "--json", "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True).start()
    try:
        web = wait_until(lambda: next((json.loads(x) for x in lines if '"web"' in x), None), 30.0)
        assert web is not None, proc.stderr
        ws = WsViewer(web["url"])
        try:
            assert ws.wait_for(lambda m: m.get("type") == "update" and len(m["poses"]) == 2, 20.0)
            origin = web["url"].rstrip("/")
            status, _ = http(
                "POST", web["url"] + "api/control", headers={"Origin": origin, "X-Kobot-Token": "z" * 43},
                body={"action": "stop-all", "robot": None},
            )  # fmt: skip
            assert status == 403
        finally:
            ws.close()
        proc.wait(60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0
    assert all(json.loads(line) is not None for line in lines)  # every line of stdout is JSON
    assert json.loads(lines[-1])["ended"] == "end of run"
    assert "live page (read-only): http://127.0.0.1:" in proc.stderr.read()


def recorded_run(folder: Path) -> None:
    """A run folder as kobot-arena run writes one: two robots for 100 s, a pose record every 0.2 s."""
    folder.mkdir()
    rows = ["t,robot,x,y,theta,tracked,body,seen_t"]
    for k in range(501):
        t = k * 0.2
        rows.append(f"{t:.3f},kobot-01,1.4000,0.7000,0.0,1,1,{t:.3f}")
        seen = min(t, 79.8)  # untracked from 80 s: the pose last tracked, held (as the station records it)
        rows.append(f"{t:.3f},kobot-02,{0.2 + seen / 100:.4f},0.2000,1.0,{int(k < 400)},2,{seen:.3f}")
    (folder / "poses.csv").write_text("\n".join(rows) + "\n")
    series = ["t,nas,nas_self,tracked,counted,robots,nas_window,source_t,nas_truth"]
    series += [f"{10.0 * k:.3f},0.5000,,2,2,2,,{10.0 * k:.3f},0.2500" for k in range(11)]
    (folder / "series.csv").write_text("\n".join(series) + "\n")
    events = [
        {"t": 0.0, "kind": "start", "robot": "kobot-01", "message": "START: RUNNING"},
        {"t": 0.0, "kind": "start", "robot": "kobot-02", "message": "START: RUNNING"},
        {"t": 50.0, "kind": "stop", "robot": "kobot-02", "message": "STOP from the live page: STOPPED"},
    ]
    (folder / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    summary = {
        "scenario": "real-4",
        "duration_s": 100.0,
        "inventory": [{"id": "kobot-01", "body": 1}, {"id": "kobot-02", "body": 2}],
        "robots_status": {"kobot-01": {"method": "rla"}, "kobot-02": {"method": "rla"}},
        "settings": {"hold_s": 1.0, "cue": {"x": 1.4, "y": 0.7, "radius": 0.3}},
    }
    (folder / "summary.json").write_text(json.dumps(summary))


def test_a_replay_page_scrubs_the_recorded_run_with_its_slider(tmp_path: Path) -> None:
    run = tmp_path / "run"
    recorded_run(run)
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.arena", "replay", str(run), "--web", "127.0.0.1:0", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        url = None
        for _ in range(40):
            line = proc.stdout.readline()
            if "live page (read-only)" in line:
                url = line.strip().rsplit(" ", 1)[-1]
                break
        assert url is not None, proc.stderr.read() if proc.poll() is not None else "no URL"
        summary = json.loads(proc.stdout.readline())  # --json: the summary, still the last line
        assert summary["ended"] == "replay" and summary["nas_samples"] == 11
        ws = WsViewer(url)
        try:
            scene = ws.wait_for(lambda m: m.get("type") == "scene", 10.0)
            assert scene is not None and scene["mode"] == "replay" and scene["control"] is False
            assert scene["duration"] == pytest.approx(100.0)
            series = scene["series"]
            # recomputed from the poses: kobot-02 untracked from 80 s, left out of NAS after hold_s
            assert series["t"] == [10.0 * k for k in range(11)] and series["nas"] == [0.5] * 9 + [1.0, 1.0]
            assert set(series["nas_truth"]) == {0.25}  # the rehearsal's recorded truth, as recorded
            assert wait_until(lambda: {e["kind"] for e in ws.of("event")} >= {"start", "stop"}, 5.0)
            ws.send({"type": "seek", "t": 37.3})
            at = ws.wait_for(lambda m: m.get("type") == "update" and m["t"] == pytest.approx(37.2), 10.0)
            assert at is not None
            poses = {p["id"]: p for p in at["poses"]}
            assert poses["kobot-02"]["x"] == pytest.approx(0.2 + 37.2 / 100, abs=1e-4)
            assert poses["kobot-02"]["tracked"] is True and at["nas"] == 0.5 and at["nas_truth"] == 0.25
            assert {r["id"]: r["state"] for r in at["robots"]} == {
                "kobot-01": "RUNNING",
                "kobot-02": "RUNNING",
            }
            ws.send({"type": "seek", "t": 90.0})
            late = ws.wait_for(lambda m: m.get("type") == "update" and m["t"] == pytest.approx(90.0), 10.0)
            assert late is not None
            rows = {r["id"]: r for r in late["robots"]}
            assert rows["kobot-02"]["state"] == "STOPPED" and rows["kobot-02"]["tracked"] is False
            assert late["nas"] == 1.0
            held = {p["id"]: p for p in late["poses"]}["kobot-02"]
            assert held["tracked"] is False and held["x"] == pytest.approx(0.2 + 79.8 / 100, abs=1e-4)
        finally:
            ws.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
