"""The station in its live views: the feed (tools/arena/live.py) and the operator's Start and Stop.

The feed is checked on a station fed by hand (its updates are what the station holds, at most 10
a wall second); the operator end to end: ``kobot-arena run --web 127.0.0.1:0`` over a recorded
stream, robots that record what the link brings them (LinkServers in this process, as in
tests/test_arena_run.py), and control requests sent as the page sends them (token and Origin).
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from helpers import one_line_exit_2, wait_until

pytest.importorskip("aiohttp")

from web_rig import WsViewer, http

from kobot_agent.link import LinkError, LinkServer
from sim_hal.scenario import load_scenario
from tools.arena.config import StationConfig
from tools.arena.live import LiveFeed, OperatorDesk, OperatorRefused
from tools.arena.sources import PoseFrame, TrackedPose
from tools.arena.station import ArenaRobot, Station
from tools.arena.web import messages

KEY = "0123456789abcdef0123456789abcdef"


# -- the feed -------------------------------------------------------------------------------------


class Shown:
    """A view that keeps what it is given (what WebView and TerminalView are given)."""

    def __init__(self) -> None:
        self.scenes: list[dict] = []
        self.updates: list[dict] = []
        self.events: list[dict] = []
        self.closed = False

    def publish_scene(self, scene: dict) -> None:
        self.scenes.append(scene)

    def publish(self, update: dict) -> None:
        self.updates.append(update)

    def event(self, event: dict) -> None:
        self.events.append(event)

    def close(self) -> None:
        self.closed = True


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def frame(t: float, *poses: tuple[int, float, float, bool]) -> PoseFrame:
    return PoseFrame(t, time.monotonic(), tuple(TrackedPose(b, x, y, 0.5, ok) for b, x, y, ok in poses))


def test_the_feed_publishes_the_stations_state_at_most_ten_times_a_second() -> None:
    sc = load_scenario("real-4")
    robots = [ArenaRobot("kobot-01", 1), ArenaRobot("kobot-02", 2)]
    station = Station.for_scenario(robots, sc, StationConfig())
    view, clock = Shown(), Clock()
    asked: list[float] = []

    def truth(t: float) -> float:
        asked.append(t)
        return 0.5

    scene = messages.scene_from_scenario(sc, [r.id for r in robots], "rehearsal")
    feed = LiveFeed([view], scene, truth=truth, clock=clock)
    station.observers.append(feed)
    assert view.scenes == [scene] and view.updates == []
    feed.poll(station)  # before the run: poses only, no time
    assert view.updates[-1]["t"] is None and view.updates[-1]["poses"] == []
    station.begin()
    for k in range(200):  # 120 frames a second of source time, the wall clock 1/100 s a frame
        station.on_frame(frame(50.0 + k / 120, (1, 1.4, 0.7, True), (2, 0.2 + k / 1000, 0.2, k < 150)))
        clock.now += 0.01
        feed.poll(station)
    ticks = [u for u in view.updates[1:] if u["type"] == "update"]
    assert len(ticks) == 20  # 2 wall seconds, 10 a second
    last = view.updates[-1]
    assert last["t"] == station.t and last["nas"] == station.nas_now() == 0.5
    assert asked[-1] == station.t_source == 50.0 + 199 / 120 and last["nas_truth"] == 0.5
    assert last["poses"] == [
        messages.pose("kobot-01", 1.4, 0.7, 0.5, True),
        messages.pose("kobot-02", round(0.2 + 149 / 1000, 4), 0.2, 0.5, False),  # held: its last tracked
    ]
    assert [r["tracked"] for r in last["robots"]] == [True, False]
    assert all(r["link_ok"] and r["state"] is None for r in last["robots"])  # not asked yet
    # a STATUS round: the rows change and the next turn publishes them, due or not
    reply = {"ok": True, "state": "RUNNING", "method": "rla", "behaviour": "WAIT", "epsilon": 0.25,
             "actions": 7, "last_reward": 1.0, "last_save_ok": False, "save_failures": 2,
             "hal": {"mcu_faults": 1}, "intensity": 200.0}  # fmt: skip
    station.on_statuses([("kobot-01", reply), ("kobot-02", LinkError("no reply within 0.5 s"))], time.time())
    feed.poll(station)
    rows = {r["id"]: r for r in view.updates[-1]["robots"]}
    assert rows["kobot-01"] == messages.robot_row(
        "kobot-01", method="rla", state="RUNNING", behaviour="WAIT", epsilon=0.25, actions=7,
        last_reward=1.0, last_save_ok=False, faults=3, last_seen_s=0.0, link_ok=True, tracked=True,
    )  # fmt: skip
    assert rows["kobot-02"]["link_ok"] is False and view.updates[-1]["nas_self"] == 1.0
    kinds = [(e["kind"], e["robot"]) for e in view.events]
    assert ("start", None) in kinds and ("link_lost", "kobot-02") in kinds
    assert ("robot_fault", "kobot-01") in kinds  # its failed save
    station.end("until")
    assert view.updates[-1]["t"] == station.t  # the last state, at the end
    feed.close()
    assert view.closed


def test_the_desk_waits_for_the_run_loop_and_refuses_when_it_cannot() -> None:
    desk = OperatorDesk(timeout_s=0.2)
    with pytest.raises(OperatorRefused, match=r"did not carry out stop within 0\.2 s"):
        desk("stop", "kobot-01")
    assert desk.take() is None  # the abandoned request is not carried out later
    answers: list[Any] = []
    caller = threading.Thread(target=lambda: answers.append(desk("start", None)))
    desk.timeout_s = 10.0
    caller.start()
    req = wait_until(desk.take, 5.0)
    assert req is not None and (req.action, req.robot) == ("start", None)
    req.finish({"message": "done"})
    caller.join(5)
    assert answers == [{"message": "done"}]
    desk.close("the run is over")
    with pytest.raises(OperatorRefused, match="the run is over"):
        desk("stop-all", None)


# -- the operator, end to end ----------------------------------------------------------------------


class Robot:
    """A robot's link handler that records (command, args) and plays IDLE -> RUNNING -> STOPPED."""

    def __init__(self, rid: str) -> None:
        self.id = rid
        self.state = "IDLE"
        self.seen: list[tuple[str, dict[str, Any]]] = []

    def __call__(self, command: str, args: dict[str, Any]) -> dict[str, Any]:
        self.seen.append((command, args))
        self.state = {"START": "RUNNING", "STOP": "STOPPED"}.get(command, self.state)
        return {"robot_id": self.id, "state": self.state, "method": "rla", "version": "test"}

    def commands(self, name: str) -> list[dict[str, Any]]:
        return [a for c, a in list(self.seen) if c == name]


@pytest.fixture
def lab(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[dict[str, Any]]:
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "xdg"))
    key = tmp_path / "fleet.key"
    key.write_text(KEY)
    key.chmod(0o600)
    poses = tmp_path / "poses.csv"
    rows = ["t,robot,x,y,theta,body"]
    for k in range(0, 12000):  # 600 s at 20 Hz: body 1 on the cue, body 2 off it
        rows += [f"{0.05 * k:.3f},a,1.4,0.7,0.0,1", f"{0.05 * k:.3f},b,0.3,0.3,0.0,2"]
    poses.write_text("\n".join(rows) + "\n")
    robots, servers = [], []
    for rid in ("kobot-01", "kobot-02"):
        robot = Robot(rid)
        robots.append(robot)
        servers.append(
            LinkServer("127.0.0.1", 0, KEY.encode(), tmp_path / rid / "link.json", robot, robot_id=rid)
        )
    inv = tmp_path / "FLEET.yaml"
    inv.write_text(
        yaml.safe_dump(
            {
                "robots": [
                    {"id": r.id, "host": "127.0.0.1", "link_port": s.address[1]}
                    for r, s in zip(robots, servers, strict=True)
                ]
            }
        )
    )
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            for srv in servers:
                srv.poll()
            stop.wait(0.002)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    yield {"tmp": tmp_path, "key": key, "source": f"replay:{poses}?speed=1", "inv": inv, "robots": robots}
    stop.set()
    thread.join(2)
    for srv in servers:
        srv.close()


def arena_cmd(lab: dict[str, Any], *args: str, command: str = "run") -> list[str]:
    return [
        sys.executable, "-m", "tools.arena", command, "--inventory", str(lab["inv"]),
        "--key-file", str(lab["key"]), "--counter-file", str(lab["tmp"] / "ctr.json"),
        "--source", lab["source"], "--scenario", "real-4", "--quiet", "--set", "station.poll_s=0.3", *args,
    ]  # fmt: skip


def station(lab: dict[str, Any], *args: str, command: str = "run") -> subprocess.Popen:
    return subprocess.Popen(
        arena_cmd(lab, *args, command=command), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def urls(proc: subprocess.Popen, operator: bool) -> tuple[str, str | None]:
    """The read-only URL (and the operator's) from the station's first stdout lines."""
    assert proc.stdout is not None
    viewer = proc.stdout.readline().strip()
    assert "live page (read-only): http://127.0.0.1:" in viewer, viewer + proc.stderr.read()
    if not operator:
        return viewer.rsplit(" ", 1)[-1], None
    line = proc.stdout.readline().strip()
    assert "operator page" in line and "#token=" in line, line
    return viewer.rsplit(" ", 1)[-1], line.rsplit(" ", 1)[-1]


def control(operator_url: str, action: str, robot: str | None, **headers: str) -> tuple[int, Any]:
    base, token = operator_url.split("#token=")
    origin = base.rstrip("/")
    sent = {"Content-Type": "application/json", "X-Kobot-Token": token, "Origin": origin, **headers}
    sent = {k: v for k, v in sent.items() if v}
    return http("POST", base + "api/control", headers=sent, body={"action": action, "robot": robot})


def test_the_operator_stops_one_robot_then_all_starts_them_and_stop_all_ends_the_run(lab) -> None:
    one, two = lab["robots"]
    out = lab["tmp"] / "run"
    proc = station(lab, "--until", "600", "--web", "127.0.0.1:0", "--out", str(out), "--json")
    try:
        _, op = urls(proc, operator=True)
        assert op is not None
        assert wait_until(lambda: one.state == two.state == "RUNNING", 30.0), proc.stderr
        # no token, a wrong one, another origin: refused, nothing sent to a robot
        stops = len(one.commands("STOP")) + len(two.commands("STOP"))
        assert control(op, "stop-all", None, **{"X-Kobot-Token": ""})[0] == 403
        assert control(op, "stop-all", None, **{"X-Kobot-Token": "x" * 43})[0] == 403
        assert control(op, "stop-all", None, Origin="http://evil.example:80")[0] == 403
        # a robot's Stop: that robot alone, and the run goes on
        status, body = control(op, "stop", "kobot-02")
        assert status == 200 and body["result"]["robots"] == {"kobot-02": "STOPPED"}, body
        assert two.state == "STOPPED" and one.state == "RUNNING"
        # a robot the operator stopped that runs again (its STOP lost, say) is stopped again
        two.state = "RUNNING"
        assert wait_until(lambda: two.state == "STOPPED", 10.0) and len(two.commands("STOP")) == 2
        # Stop: every robot; the run is paused, not over (no "no robot is RUNNING" end)
        status, body = control(op, "stop", None)
        assert status == 200 and body["result"]["robots"] == {"kobot-01": "STOPPED", "kobot-02": "STOPPED"}
        time.sleep(1.5)  # five polls
        assert proc.poll() is None and one.state == two.state == "STOPPED"
        # Start: the robots that are not running, under the run's lease
        status, body = control(op, "start", "kobot-01")
        assert status == 200 and body["result"]["robots"] == {"kobot-01": "RUNNING"}
        status, body = control(op, "start", None)
        assert status == 200 and body["result"]["robots"] == {"kobot-02": "RUNNING"}  # only the stopped one
        assert one.commands("START")[-1] == two.commands("START")[-1] == {"lease_s": 10.0}
        assert len(one.commands("START")) == 2 and len(two.commands("START")) == 2
        status, body = control(op, "start", None)
        assert status == 200 and "RUNNING already" in body["result"]["message"]
        assert len(one.commands("STOP")) + len(two.commands("STOP")) == stops + 4
        # Stop all: the run ends as --until would, answered once every robot confirmed
        status, body = control(op, "stop-all", None)
        assert status == 200 and "the run ends" in body["result"]["message"], body
        assert body["result"]["robots"] == {"kobot-01": "STOPPED", "kobot-02": "STOPPED"}
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert summary["ended"] == "operator"
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    kinds = [(e["kind"], e["robot"]) for e in events]
    assert not [k for k in kinds if k[0] == "robot_fault"], kinds  # stopping from the page is no fault
    assert [e.get("by") for e in events if e["kind"] == "stop" and e["robot"] == "kobot-02"][:2] == [
        "operator",
        "operator",
    ]
    assert ("warning", None) in kinds and ("operator", None) in kinds


def test_watch_serves_a_read_only_page_and_nobody_can_steer(lab) -> None:
    proc = station(lab, "--until", "4", "--web", "127.0.0.1:0", command="watch")
    try:
        viewer, _ = urls(proc, operator=False)
        ws = WsViewer(viewer)
        try:
            scene = ws.wait_for(lambda m: m.get("type") == "scene", 10.0)
            assert scene is not None and scene["mode"] == "watch" and scene["control"] is False
            update = ws.wait_for(lambda m: m.get("type") == "update" and m["poses"], 10.0)
            assert update is not None and {p["id"] for p in update["poses"]} == {"kobot-01", "kobot-02"}
            origin = viewer.rstrip("/")
            status, _ = http(
                "POST", viewer + "api/control", headers={"Origin": origin, "X-Kobot-Token": "y" * 43},
                body={"action": "stop-all", "robot": None},
            )  # fmt: skip
            assert status == 403
        finally:
            ws.close()
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr
    assert "operator page" not in stdout
    for robot in lab["robots"]:
        assert {c for c, _ in robot.seen} == {"STATUS"} and robot.state == "IDLE"


def test_the_terminal_view_replaces_the_console_lines(lab) -> None:
    proc = station(lab, "--until", "2", "--tui", "--json")
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    assert json.loads(stdout.strip().splitlines()[-1])["ended"] == "until"  # the summary stays last
    assert "kobot arena" in stdout and "kobot-01" in stdout  # the view, drawn once more at its end
    assert " start: kobot-01" not in stderr  # the events are in the view, not on stderr as well


def test_a_truth_that_cannot_be_had_is_one_line_and_exit_2(lab) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens there once closed
    p = subprocess.run(
        arena_cmd(lab, "--until", "2", "--truth", f"tcp://127.0.0.1:{port}"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    one_line_exit_2(p, "--truth", "no world server")
    assert {c for r in lab["robots"] for c, _ in r.seen} <= {"STATUS"}
