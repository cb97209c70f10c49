"""The agent as it runs on a robot: a real subprocess on the sim HAL, driven over real UDP."""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from hal.commands import STOP
from hal.frames import CLEAR, DARK_FLOOR, Pose, SensorFrame
from kobot_agent.agent import Agent
from kobot_agent.config import AgentConfig, load_config
from kobot_agent.link import encode_frame
from kobot_agent.runtime import Runtime

KEY = b"0123456789abcdef0123456789abcdef"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def robot(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """A config for one simulated RLA robot with the link on 127.0.0.1."""
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "xdg"))
    key = tmp_path / "fleet.key"
    key.write_bytes(KEY)
    key.chmod(0o600)
    port = free_port()
    cfg = {
        "robot": {"id": "r1"},
        "agent": {"autostart": False, "status_every_s": 60},
        "controller": {"method": "rla"},
        "hal": {"backend": "sim", "sim": {"seed": 4}},
        "link": {"enabled": True, "bind": "127.0.0.1", "port": port, "key_file": str(key)},
        "state": {"dir": str(tmp_path / "state"), "save_every_s": 0.2},
    }
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return {"config": path, "port": port, "key": key, "state": tmp_path / "state", "tmp": tmp_path}


def start_agent(robot, *extra: str, speed: str = "40") -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-m",
        "kobot_agent.cli",
        "--config",
        str(robot["config"]),
        "--speed",
        speed,
        *extra,
    ]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    proc.head = ""  # what it logged up to its first status line
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        proc.head += line
        if " status " in line or not line:
            break
    return proc


def fleet(robot, command: str, *extra: str, key: Path | None = None) -> tuple[int, list[dict]]:
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "tools.fleet",
            "--key-file",
            str(key or robot["key"]),
            "--robot",
            f"127.0.0.1:{robot['port']}",
            "--timeout",
            "2",
            "--json",
            *extra,
            command,
        ],
        capture_output=True,
        text=True,
        timeout=30,
    )
    return p.returncode, json.loads(p.stdout.strip().splitlines()[-1])


def stop(proc: subprocess.Popen) -> tuple[int, float, str]:
    start = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    code = proc.wait(timeout=10)
    return code, time.monotonic() - start, proc.stderr.read()


def show_state(robot) -> tuple[int, dict]:
    p = subprocess.run(
        [sys.executable, "-m", "kobot_agent.cli", "--config", str(robot["config"]), "--show-state"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    return p.returncode, json.loads(p.stdout.strip().splitlines()[-1])


def test_fleet_drives_the_agent_over_udp_and_sigterm_saves_and_exits_fast(robot):
    assert show_state(robot)[0] == 3  # nothing stored yet
    proc = start_agent(robot)
    try:
        code, (status,) = fleet(robot, "status")
        assert (
            code == 0
            and status["state"] == "IDLE"
            and status["robot_id"] == "r1"
            and status["method"] == "rla"
        )
        for key in ("epoch", "link_rejected", "uptime_s", "version"):
            assert key in status
        code, (started,) = fleet(robot, "start")
        assert code == 0 and started["state"] == "RUNNING"
        deadline = time.monotonic() + 30
        while fleet(robot, "status")[1][0]["epoch"] == 0 and time.monotonic() < deadline:
            time.sleep(0.2)
        code, (stopped,) = fleet(robot, "stop")
        assert stopped["state"] == "STOPPED" and stopped["epoch"] > 0
        code, (reset,) = fleet(robot, "reset-learning")
        assert code == 0 and reset["epoch"] == 0
        fleet(robot, "start")
        time.sleep(1.0)
    finally:
        code, took, log = stop(proc)
    assert code == 0 and took < 1.0, log
    assert "stopped after" in log
    code, state = show_state(robot)
    assert code == 0 and state["method"] == "rla" and state["shape"] == [6, 44] and state["saved_at"]


def test_wrong_key_junk_and_replays_are_dropped_and_counted_even_across_restarts(robot):
    proc = start_agent(robot)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(2.0)
    try:
        other = robot["tmp"] / "other.key"
        other.write_bytes(b"x" * 32)
        other.chmod(0o600)
        assert fleet(robot, "status", key=other)[0] == 1  # no answer to the wrong key
        rng = random.Random(1)
        for _ in range(200):
            sock.sendto(
                bytes(rng.randrange(256) for _ in range(rng.randrange(0, 1500))), ("127.0.0.1", robot["port"])
            )
        datagram = encode_frame(KEY, ord("Q"), "tester", 5, {"cmd": "START", "to": "r1"})
        sock.sendto(datagram, ("127.0.0.1", robot["port"]))
        assert sock.recvfrom(2048)[0]  # a signed reply
        sock.sendto(datagram, ("127.0.0.1", robot["port"]))  # replayed at once
        code, (status,) = fleet(robot, "status")
        assert code == 0 and status["state"] == "RUNNING"
        assert status["link_rejected"] >= 202
    finally:
        assert stop(proc)[0] == 0
    proc = start_agent(robot)
    try:
        sock.sendto(datagram, ("127.0.0.1", robot["port"]))  # replayed after a restart
        with pytest.raises(TimeoutError):
            sock.recvfrom(2048)
        code, (status,) = fleet(robot, "status")
        assert status["state"] == "IDLE" and status["link_rejected"] == 1
    finally:
        stop(proc)
        sock.close()


def test_kill_9_at_random_instants_always_leaves_a_loadable_state(robot):
    data = yaml.safe_load(robot["config"].read_text())
    data["agent"]["autostart"] = True
    data["link"]["enabled"] = False
    robot["config"].write_text(yaml.safe_dump(data))
    rng = random.Random(7)
    epochs = []
    for _ in range(6):
        proc = start_agent(robot, speed="max")
        assert proc.poll() is None, proc.head
        time.sleep(rng.uniform(0.0, 0.6))
        proc.kill()
        proc.wait()
        code, state = show_state(robot)
        assert code == 0, state
        epochs.append(state["epoch"])
    assert epochs[-1] > 0


def test_a_corrupt_state_file_is_moved_aside_and_the_previous_generation_loaded(robot):
    data = yaml.safe_load(robot["config"].read_text())
    data["link"]["enabled"] = False
    data["agent"]["autostart"] = True
    robot["config"].write_text(yaml.safe_dump(data))
    for _ in range(2):  # two runs: two generations
        proc = start_agent(robot, "--duration", "300", speed="max")
        assert proc.wait(timeout=30) == 0
    current = robot["state"] / "state.json"
    current.write_bytes(current.read_bytes()[:100])  # truncated, as by a power cut mid-write
    proc = start_agent(robot, "--duration", "100", speed="max")
    assert proc.wait(timeout=30) == 0
    log = proc.head + proc.stderr.read()
    assert "corrupt" in log and "previous generation" in log
    assert list(robot["state"].glob("state.json.corrupt-*"))
    assert show_state(robot)[0] == 0


def test_a_state_for_another_action_set_is_refused(robot):
    data = yaml.safe_load(robot["config"].read_text())
    data["link"]["enabled"] = False
    robot["config"].write_text(yaml.safe_dump(data))
    proc = start_agent(robot, "--duration", "50", speed="max")
    assert proc.wait(timeout=30) == 0
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "kobot_agent.cli",
            "--config",
            str(robot["config"]),
            "--duration",
            "5",
            "--set",
            "controller.rla.actions.lengths=[1.0]",
        ],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert p.returncode == 1 and "another action space" in p.stderr and "Traceback" not in p.stderr
    assert show_state(robot)[0] == 0  # untouched


@pytest.mark.parametrize(
    ("override", "needle"),
    [
        ("agent.tick_s=0", "agent.tick_s: got 0"),
        ("link.port=70000", "link.port: got 70000"),
        ("robot.idd=x", "robot.idd: unknown key"),
        ("controller.method=annealing", "controller.method"),
        ("agent.autostart=maybe", "agent.autostart: got 'maybe', expected true or false"),
    ],
)
def test_bad_config_is_one_line_naming_the_key_exit_2(robot, override, needle):
    p = subprocess.run(
        [sys.executable, "-m", "kobot_agent.cli", "--config", str(robot["config"]), "--set", override],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and needle in p.stderr, p.stderr


def test_a_key_file_readable_by_others_is_refused(robot):
    robot["key"].chmod(0o644)
    p = subprocess.run(
        [sys.executable, "-m", "kobot_agent.cli", "--config", str(robot["config"])],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert p.returncode == 2 and "Traceback" not in p.stderr and "fleet.key" in p.stderr


def test_print_default_config_is_the_defaults_as_commented_yaml(tmp_path):
    text = subprocess.run(
        [sys.executable, "-m", "kobot_agent.cli", "--print-default-config"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert text.count("#") > 20
    path = tmp_path / "c.yaml"
    path.write_text(text)
    assert load_config(path) == AgentConfig()


class FailingBackend:
    """A HAL whose sensors fail on the fifth read; records motor stops."""

    def __init__(self) -> None:
        self.reads = 0
        self.events: list[str] = []

    def read(self) -> SensorFrame:
        self.reads += 1
        if self.reads == 5:
            raise OSError("sensor bus gone")
        return SensorFrame(float(self.reads), DARK_FLOOR, 0.0, CLEAR, (), Pose(0.0, 0.0, 0.0))

    def drive(self, command) -> None:
        self.events.append("drive")

    def stop(self) -> None:
        self.events.append("stop")

    def close(self) -> None:
        self.events.append("close")


def test_a_hal_exception_stops_the_motors_first_and_fails(caplog):
    backend = FailingBackend()
    runtime = Runtime(backend, Agent(AgentConfig()), np.random.default_rng(0), 0.512, speed=None)
    assert runtime.run() == 1
    assert backend.events[:5] == ["drive"] * 4 + ["stop"]
    assert "tick failed" in caplog.text and "sensor bus gone" in caplog.text


def test_idle_agent_keeps_the_motors_off():
    agent = Agent(load_config(None, [("agent.autostart", False)]))
    frame = SensorFrame(0.0, DARK_FLOOR, 0.0, CLEAR, (), Pose(0.0, 0.0, 0.0))
    assert agent.tick(frame, np.random.default_rng(0)) == STOP
    agent.command("START")
    assert agent.tick(frame, np.random.default_rng(0)).v > 0


def test_agent_tells_systemd_ready_and_feeds_the_watchdog(tmp_path):
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(5.0)
    env = dict(os.environ, NOTIFY_SOCKET=str(path), WATCHDOG_USEC="600000")
    env.pop("WATCHDOG_PID", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "kobot_agent.cli", "--hal", "sim", "--speed", "5", "--duration", "20"],
        env=env,
        stderr=subprocess.DEVNULL,
    )
    try:
        messages = []
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and "STOPPING=1" not in messages:
            try:
                messages.append(sock.recv(4096).decode())
            except TimeoutError:
                break
        assert proc.wait(timeout=20) == 0
    finally:
        proc.kill()
        sock.close()
    assert messages[0] == "READY=1"
    assert messages.count("WATCHDOG=1") >= 5  # every 0.2 s over about 4 s
    assert messages[-1] == "STOPPING=1"
