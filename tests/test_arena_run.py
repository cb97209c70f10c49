"""kobot-arena run / watch against real kobot-agent processes (--hal sim, the link on 127.0.0.1).

The station checks every robot's STATUS, refuses to start when one is missing or busy, starts them
under a run lease, polls them, and stops them at the end and when it is sent SIGTERM.  The pose
source is a recorded stream replayed at its own pace (``replay:FILE?speed=1``).  Robots that only
record what they are sent (LinkServers in this process) check what goes over the link.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path
from typing import Any

import pytest
import yaml
from helpers import Lateness, free_port, lease_expiry, wait_until

from kobot_agent.link import LinkClient, LinkServer, Target

KEY = "0123456789abcdef0123456789abcdef"


@pytest.fixture
def lab(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "xdg"))
    key = tmp_path / "fleet.key"
    key.write_text(KEY)
    key.chmod(0o600)
    poses = tmp_path / "poses.csv"
    rows = ["t,robot,x,y,theta,body"]
    for k in range(0, 12000):  # 600 s at 20 Hz, bodies 1..3: two on the cue
        t = f"{0.05 * k:.3f}"
        rows += [f"{t},a,1.4,0.7,0.0,1", f"{t},b,1.3,0.75,0.0,2", f"{t},c,0.3,0.3,0.0,3"]
    poses.write_text("\n".join(rows) + "\n")
    return {"tmp": tmp_path, "key": key, "source": f"replay:{poses}?speed=1"}


class Agent:
    """A real kobot-agent --hal sim with its link on 127.0.0.1."""

    def __init__(self, lab: dict[str, Any], rid: str) -> None:
        self.id = rid
        self.port = free_port()
        cfg = {
            "robot": {"id": rid},
            "agent": {"autostart": False, "status_every_s": 60},
            "controller": {"method": "beeclust"},
            "hal": {"backend": "sim", "sim": {"seed": 4}},
            "link": {"enabled": True, "bind": "127.0.0.1", "port": self.port, "key_file": str(lab["key"])},
            "state": {"dir": str(lab["tmp"] / f"state-{rid}")},
        }
        path = lab["tmp"] / f"{rid}.yaml"
        path.write_text(yaml.safe_dump(cfg))
        self.log = open(lab["tmp"] / f"{rid}.log", "w+")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "kobot_agent.cli", "--config", str(path), "--speed", "10"],
            stderr=self.log,
            text=True,
        )
        client = LinkClient(KEY.encode(), "test@probe")
        self._client = client
        assert wait_until(lambda: self.status() is not None, timeout=20), self.text()

    def status(self) -> dict[str, Any] | None:
        (reply,) = self._client.request_many([Target("127.0.0.1", self.port, self.id)], "STATUS", 0.3)
        return reply if isinstance(reply, dict) and reply.get("ok") else None

    def state(self) -> str | None:
        s = self.status()
        return s["state"] if s else None

    def start(self) -> None:
        self._client.request("127.0.0.1", self.port, "START", 2.0, to=self.id)

    def text(self) -> str:
        self.log.flush()
        self.log.seek(0)
        return self.log.read()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


@pytest.fixture
def agents(lab: dict[str, Any]) -> Iterator[list[Agent]]:
    started = []
    try:
        for rid in ("kobot-01", "kobot-02"):
            started.append(Agent(lab, rid))
        yield started
    finally:
        for a in started:
            a.stop()


def inventory(lab: dict[str, Any], robots: list[tuple[str, int]]) -> Path:
    path = lab["tmp"] / "FLEET.yaml"
    path.write_text(
        yaml.safe_dump({"robots": [{"id": r, "host": "127.0.0.1", "link_port": p} for r, p in robots]})
    )
    return path


def arena_cmd(lab: dict[str, Any], inv: Path, *args: str, command: str = "run") -> list[str]:
    return [
        sys.executable, "-m", "tools.arena", command, "--inventory", str(inv), "--key-file", str(lab["key"]),
        "--counter-file", str(lab["tmp"] / "ctr.json"), "--source", lab["source"], "--scenario", "real-4",
        "--quiet", *args,
    ]  # fmt: skip


def arena(
    lab: dict[str, Any], inv: Path, *args: str, command: str = "run"
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        arena_cmd(lab, inv, *args, command=command), capture_output=True, text=True, timeout=120
    )


def events(out: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]


# -- real agents ----------------------------------------------------------------------------------


def test_a_run_starts_every_robot_and_stops_them_at_the_end(lab, agents) -> None:
    inv = inventory(lab, [(a.id, a.port) for a in agents])
    out = lab["tmp"] / "run"
    p = arena(lab, inv, "--until", "3", "--out", str(out), "--json")
    assert p.returncode == 0, p.stderr
    assert [a.state() for a in agents] == ["STOPPED", "STOPPED"]
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    assert summary["ended"] == "until" and summary["robots"] == 2 and summary["nas_mean"] == 1.0
    assert {k: v["version"] for k, v in summary["robots_status"].items()} == {a.id: "0.1.0" for a in agents}
    kinds = [(e["kind"], e["robot"]) for e in events(out)]
    for a in agents:
        assert ("start", a.id) in kinds and ("stop", a.id) in kinds
    assert json.loads((out / "summary.json").read_text())["nas_samples"] == summary["nas_samples"]


def test_a_missing_robot_refuses_the_run_and_nothing_is_started(lab, agents) -> None:
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))
    try:
        robots = [(a.id, a.port) for a in agents] + [("kobot-03", silent.getsockname()[1])]
        inv = inventory(lab, robots)
        p = arena(lab, inv, "--until", "2")
        assert p.returncode == 1 and "Traceback" not in p.stderr
        error = [line for line in p.stderr.splitlines() if "error:" in line]
        assert len(error) == 1 and "kobot-03" in error[0] and "--allow-missing" in error[0], p.stderr
        assert [a.state() for a in agents] == ["IDLE", "IDLE"]
        p = arena(lab, inv, "--until", "2", "--allow-missing", "--json")
        assert p.returncode == 0, p.stderr
        summary = json.loads(p.stdout.strip().splitlines()[-1])
        assert summary["robots_status"]["kobot-03"] | {"error": None} == {
            "in_run": False, "ok": False, "error": None, "method": None, "version": None, "state": None
        }  # fmt: skip
        assert summary["robots"] == 2 and [r["id"] for r in summary["inventory"]] == ["kobot-01", "kobot-02"]
        assert [a.state() for a in agents] == ["STOPPED", "STOPPED"]
    finally:
        silent.close()


def test_a_running_robot_refuses_the_run(lab, agents) -> None:
    agents[1].start()
    assert agents[1].state() == "RUNNING"
    p = arena(lab, inventory(lab, [(a.id, a.port) for a in agents]), "--until", "2", "--allow-missing")
    assert p.returncode == 1, p.stderr
    assert "kobot-02 is RUNNING" in p.stderr and "stop it first" in p.stderr
    assert agents[0].state() == "IDLE"


def test_sigterm_to_the_station_stops_every_robot(lab, agents) -> None:
    inv = inventory(lab, [(a.id, a.port) for a in agents])
    out = lab["tmp"] / "run"
    station = subprocess.Popen(
        arena_cmd(lab, inv, "--until", "600", "--out", str(out)), stderr=subprocess.PIPE, text=True
    )
    try:
        assert wait_until(lambda: all(a.state() == "RUNNING" for a in agents), timeout=30)
        time.sleep(1.5)
        station.send_signal(signal.SIGTERM)
        code = station.wait(30)
    finally:
        if station.poll() is None:
            station.kill()
            station.wait()
    err = station.stderr.read()
    assert code == 128 + signal.SIGTERM, err
    assert [a.state() for a in agents] == ["STOPPED", "STOPPED"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ended"] == "signal SIGTERM" and summary["nas_samples"] >= 1


def test_sigkill_leaves_it_to_the_lease_to_stop_the_robots(lab, agents) -> None:
    """docs/arena.md "If the station dies": nothing is sent after SIGKILL; the robots' lease stops them."""
    lease_s, poll_s, tick_s = 3.0, 1.0, 0.512 / 10  # the agents run at --speed 10
    inv = inventory(lab, [(a.id, a.port) for a in agents])
    station = subprocess.Popen(arena_cmd(lab, inv, "--until", "600", "--set", f"station.lease_s={lease_s}"))
    try:
        assert wait_until(lambda: all(a.state() == "RUNNING" for a in agents), timeout=30)
        time.sleep(1.5)  # a renewal or two
        assert all(0 < (a.status() or {}).get("lease_remaining_s", 0) <= lease_s for a in agents)
        with Lateness() as late:
            station.kill()
            killed = datetime.now()
            station.wait(10)
            assert wait_until(lambda: all(a.state() == "STOPPED" for a in agents), timeout=lease_s + 10)
    finally:
        if station.poll() is None:
            station.kill()
            station.wait()
    # the last renewal came at most a poll before the kill; the agent stops at its next tick after
    for a in agents:
        when, past_end = lease_expiry(a.text())
        after_kill = (when - killed).total_seconds()
        assert past_end <= tick_s + late.worst + 0.01, (a.id, past_end, late.worst)
        bound = lease_s + tick_s + late.worst + 0.01
        assert lease_s - poll_s - 0.5 <= after_kill <= bound, (a.id, after_kill, late.worst)


# -- what goes over the link ------------------------------------------------------------------------


class Recorder:
    """A robot's link handler that records (command, args) and plays IDLE -> RUNNING -> STOPPED."""

    def __init__(self, rid: str) -> None:
        self.id = rid
        self.state = "IDLE"
        self.seen: list[tuple[str, dict[str, Any]]] = []

    def __call__(self, command: str, args: dict[str, Any]) -> dict[str, Any]:
        self.seen.append((command, args))
        self.state = {"START": "RUNNING", "STOP": "STOPPED"}.get(command, self.state)
        return {
            "robot_id": self.id,
            "state": self.state,
            "method": "rla",
            "version": "test",
            "intensity": 0.0,
        }


@pytest.fixture
def recorders(lab: dict[str, Any]) -> Iterator[list[tuple[Recorder, LinkServer]]]:
    robots = []
    for rid in ("kobot-01", "kobot-02"):
        rec = Recorder(rid)
        srv = LinkServer("127.0.0.1", 0, KEY.encode(), lab["tmp"] / rid / "link.json", rec, robot_id=rid)
        robots.append((rec, srv))
    stop = threading.Event()

    def poll() -> None:
        while not stop.is_set():
            for _, srv in robots:
                srv.poll()
            stop.wait(0.002)

    thread = threading.Thread(target=poll, daemon=True)
    thread.start()
    yield robots
    stop.set()
    thread.join(2)
    for _, srv in robots:
        srv.close()


def test_start_and_every_poll_carry_the_lease_and_stop_ends_it(lab, recorders) -> None:
    inv = inventory(lab, [(rec.id, srv.address[1]) for rec, srv in recorders])
    p = arena(lab, inv, "--until", "3", "--lease-s", "7.5", "--set", "station.poll_s=0.5")
    assert p.returncode == 0, p.stderr
    for rec, _ in recorders:
        commands = [c for c, _ in rec.seen]
        assert commands[0] == "STATUS" and rec.seen[0][1] == {}  # the check: no lease yet
        start = commands.index("START")
        assert rec.seen[start][1] == {"lease_s": 7.5}
        stop = commands.index("STOP")
        polls = rec.seen[start + 1 : stop]
        assert len(polls) >= 4 and all(c == "STATUS" and a == {"lease_s": 7.5} for c, a in polls)
        assert rec.seen[stop][1] == {} and all(a == {} for c, a in rec.seen[stop + 1 :])


def test_watch_sends_nothing_but_status_without_a_lease(lab, recorders) -> None:
    inv = inventory(lab, [(rec.id, srv.address[1]) for rec, srv in recorders])
    p = arena(lab, inv, "--until", "2", command="watch")
    assert p.returncode == 0, p.stderr
    for rec, _ in recorders:
        assert rec.seen and all(c == "STATUS" and a == {} for c, a in rec.seen)


def test_a_robot_not_in_the_stream_refuses_the_run(lab, recorders) -> None:
    robots = [(rec.id, srv.address[1]) for rec, srv in recorders]
    path = lab["tmp"] / "FLEET.yaml"
    path.write_text(
        yaml.safe_dump(
            {
                "robots": [
                    {"id": r, "host": "127.0.0.1", "link_port": p, "mocap_id": m}
                    for (r, p), m in zip(robots, (1, 9), strict=True)
                ]
            }
        )
    )
    p = arena(lab, path, "--until", "2", "--set", "station.wait_s=1")
    assert p.returncode == 1 and "not tracked in the stream: kobot-02 (body 9)" in p.stderr, p.stderr
    assert all(c == "STATUS" for rec, _ in recorders for c, _ in rec.seen)
    p = arena(lab, path, "--until", "2", "--set", "station.wait_s=1", "--allow-missing", "--json")
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    assert summary["tracking"]["robots"]["kobot-02"]["never_tracked"] is True
    assert summary["nas_mean"] == 1.0  # over kobot-01, the robot counted
    assert any(c == "START" for c, _ in recorders[1][0].seen)


def test_the_self_reported_nas_comes_from_status(lab, recorders) -> None:
    for rec, _ in recorders:
        rec.state = "IDLE"
    inv = inventory(lab, [(rec.id, srv.address[1]) for rec, srv in recorders])
    out = lab["tmp"] / "run"
    p = arena(lab, inv, "--until", "3", "--set", "nas.interval_s=1", "--out", str(out), "--json")
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    assert summary["nas_self_mean"] == 0.0 and summary["nas_mean"] == 1.0
    assert summary["nas_self_mean_abs_diff"] == 1.0
    assert os.path.getsize(out / "poses.csv") > 0


def test_until_steady_ends_the_run_at_the_steady_state(lab, recorders) -> None:
    """Two windows of NAS that agree (0.1 s samples: a window is 10 s, from 20 s on) and 0.7 of the
    scenario's planned 30 s: steady at 21 s of run time."""
    inv = inventory(lab, [(rec.id, srv.address[1]) for rec, srv in recorders])
    lab["source"] = lab["source"].replace("speed=1", "speed=4")
    p = arena(lab, inv, "--until", "steady", "--set", "nas.interval_s=0.1", "--set", "duration=30", "--json")
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    assert summary["ended"] == "steady" and 20.8 <= summary["t_steady"] <= 21.2
    assert summary["duration_s"] == summary["t_steady"] and summary["nas_at_steady"] == 1.0
    assert all(rec.state == "STOPPED" for rec, _ in recorders)


def test_collect_runs_deploy_fleet_collect_for_the_runs_robots(lab, recorders, monkeypatch) -> None:
    from tools.arena import run as arena_run

    fake = lab["tmp"] / "fleet"
    fake.write_text("import json, sys\nopen(sys.argv[0] + '.args', 'w').write(json.dumps(sys.argv[1:]))\n")
    monkeypatch.setattr(arena_run, "fleet_tool", lambda: fake)
    exp = arena_run.Experiment(
        robots=[arena_run.ArenaRobot("kobot-01", 1), arena_run.ArenaRobot("kobot-02", 2)],
        station=None,  # type: ignore[arg-type]
        source=None,  # type: ignore[arg-type]
        link=None,
        until_steady=False,
        collect=lab["tmp"] / "collected",
        inventory=lab["tmp"] / "FLEET.yaml",
    )
    assert arena_run.collect(exp) == 0
    args = json.loads((lab["tmp"] / "fleet.args").read_text())
    assert args == [
        "--inventory", str(lab["tmp"] / "FLEET.yaml"), "--limit", "kobot-01,kobot-02",
        "collect", "--dest", str(lab["tmp"] / "collected"),
    ]  # fmt: skip
