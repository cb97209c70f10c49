"""The agent as it runs on a robot: a real subprocess on the sim HAL, driven over real UDP."""

from __future__ import annotations

import contextlib
import errno
import json
import logging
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
from faultkit import LYING_AGENT, FullDisk
from helpers import free_port, wait_until
from linkkit import lock_out_attack, session_of
from linkkit import request as link_request

from hal.commands import STOP
from hal.frames import CLEAR, DARK_FLOOR, Pose, SensorFrame
from kobot_agent import store
from kobot_agent.agent import Agent
from kobot_agent.config import AgentConfig, load_config
from kobot_agent.link import decode_frame
from kobot_agent.runtime import Runtime
from kobot_agent.store import StateStore

KEY = b"0123456789abcdef0123456789abcdef"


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


def start_agent(robot, *extra: str, speed: str = "40", program: tuple[str, ...] = ()) -> subprocess.Popen:
    """The agent (or ``program``, a kobot-agent stand-in) running on the robot's config."""
    cmd = [
        *(program or (sys.executable, "-m", "kobot_agent.cli")),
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
    try:
        code = proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()  # never leave an agent behind
        proc.wait()
        raise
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
        address = ("127.0.0.1", robot["port"])
        datagram = link_request(KEY, session_of(KEY, address, sock), "tester", 5, "START", "r1")
        sock.sendto(datagram, address)
        assert decode_frame(KEY, sock.recvfrom(2048)[0]).body["ok"] is True  # a signed reply
        sock.sendto(datagram, address)  # replayed at once: no reply, nothing runs
        sock.sendto(datagram[:-1] + bytes([datagram[-1] ^ 1]), address)  # and forged
        code, (status,) = fleet(robot, "status")
        assert code == 0 and status["state"] == "RUNNING"
        assert status["link_rejected"] >= 201
    finally:
        assert stop(proc)[0] == 0
    proc = start_agent(robot)
    try:
        sock.sendto(datagram, ("127.0.0.1", robot["port"]))  # replayed after a restart: a dead session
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


# -- faults against the real process (rows of the fault matrix, tests/test_faults.py) ---------


def configure(robot, **sections: dict) -> None:
    """Merge ``sections`` into the robot's config file."""
    data = yaml.safe_load(robot["config"].read_text())
    for name, values in sections.items():
        data.setdefault(name, {}).update(values)
    robot["config"].write_text(yaml.safe_dump(data))


def status(robot) -> dict:
    code, (row,) = fleet(robot, "status")
    assert code == 0, row
    return row


def replies(sock: socket.socket, wait: float, want: int | None = None) -> list:
    """Every datagram that arrives within ``wait`` s (or the first ``want`` of them)."""
    got, deadline = [], time.monotonic() + wait
    while (left := deadline - time.monotonic()) > 0 and len(got) != want:
        sock.settimeout(left)
        try:
            got.append(decode_frame(KEY, sock.recv(2048)))
        except TimeoutError:
            break
    return got


def test_a_full_disk_fails_saves_quietly_shows_in_status_and_saves_once_it_clears(robot):
    configure(robot, agent={"autostart": True})
    with FullDisk(robot["state"]) as disk:
        proc = start_agent(robot)
        disk.watch(proc.pid)
        try:
            assert wait_until(lambda: (robot["state"] / "state.json").exists(), 10, every=0.2), proc.head
            healthy = status(robot)
            assert healthy["last_save_ok"] is True and healthy["hal"]["nonfinite_dropped"] == 0
            disk.fill()
            assert wait_until(lambda: status(robot)["last_save_ok"] is False, 20, every=0.2)
            # many ticks, several retries: saves keep failing and are never taken for done
            failing = wait_until(
                lambda: (s := status(robot))["save_failures"] >= 2 and s["unsaved_s"] >= 2.5 and s,
                20,
                every=0.2,
            )
            assert failing and failing["last_save_ok"] is False and failing["state"] == "RUNNING"
            disk.clear()
            healed = wait_until(lambda: (s := status(robot))["last_save_ok"] is True and s, 30, every=0.2)
            assert healed and healed["save_failures"] == 0 and healed["unsaved_s"] < 2.0
        finally:
            code, _, log = stop(proc)
        shown, state = show_state(robot)  # saved after the fault, with what was learned during it
    assert shown == 0 and state["epoch"] >= failing["epoch"] and state["hal"] is None
    log = proc.head + log
    assert code == 0 and "Traceback" not in log, log
    failed = [line for line in log.splitlines() if "saving the learning state" in line]
    assert len(failed) == 1 and "ERROR" in failed[0], failed  # one line for the whole episode
    assert sum(" again, after " in line for line in log.splitlines()) == 1


def test_a_stop_that_cannot_save_says_what_was_lost_and_exits_1(robot):
    """SIGTERM on a full disk: motors stopped, one error line, and no exit 0 that claims a clean stop."""
    configure(robot, agent={"autostart": True})
    with FullDisk(robot["state"]) as disk:
        proc = start_agent(robot)
        disk.watch(proc.pid)
        try:
            assert wait_until(lambda: (robot["state"] / "state.json").exists(), 10, every=0.2), proc.head
            disk.fill()
            assert wait_until(lambda: (s := status(robot))["last_save_ok"] is False and s["unsaved_s"], 20)
        finally:
            code, _, log = stop(proc)
    lost = [line for line in log.splitlines() if "shutdown: the learning state could not be saved" in line]
    assert code == 1 and len(lost) == 1 and "ERROR" in lost[0] and "of learning are lost" in lost[0], log
    assert "Traceback" not in log


def test_a_full_disk_does_not_stop_link_commands_and_their_replays_stay_dead(robot):
    """Protocol 1 refused state-changing requests while its counter file could not be written;
    protocol 2 keeps nothing on disk: a RESET-LEARNING runs on a full disk and its replays are dead,
    now, once the disk frees and after a restart."""
    configure(robot, agent={"autostart": True})
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    address = ("127.0.0.1", robot["port"])
    with FullDisk(robot["state"]) as disk:
        proc = start_agent(robot)
        disk.watch(proc.pid)
        try:
            assert wait_until(lambda: status(robot)["epoch"] > 0, 20, every=0.2)
            disk.fill()
            captured = link_request(
                KEY, session_of(KEY, address, sock), "op-laptop", time.time_ns(), "RESET-LEARNING", "r1"
            )
            sock.sendto(captured, address)
            (done,) = replies(sock, 2.0, want=1)
            assert done.body["ok"] is True and done.body["epoch"] == 0  # it ran, though saves fail
            assert wait_until(lambda: status(robot)["epoch"] > 0, 20, every=0.2)  # learning again
            for _ in range(200):  # the captured datagram, replayed
                sock.sendto(captured, address)
            assert replies(sock, 1.0) == []  # dead at once: no reply, nothing run
            during = status(robot)
            assert during["epoch"] > 0 and during["last_save_ok"] is False
            disk.clear()
            for _ in range(20):
                sock.sendto(captured, address)
            assert replies(sock, 1.0) == []
            assert status(robot)["epoch"] >= during["epoch"]  # never reset again
        finally:
            code, _, log = stop(proc)
        proc = start_agent(robot)  # and after a restart
        try:
            sock.sendto(captured, address)
            assert replies(sock, 1.0) == []
            assert status(robot)["epoch"] > 0
        finally:
            stop(proc)
            sock.close()
    log = proc.head + log
    assert code == 0 and "Traceback" not in log
    assert not (robot["state"] / "link-counters.json").exists()


def good_generations(robot) -> tuple[bytes, bytes]:
    """Two runs' worth of valid state files (current, previous)."""
    configure(robot, agent={"autostart": True}, link={"enabled": False})
    for _ in range(2):
        proc = start_agent(robot, "--duration", "300", speed="max")
        assert proc.wait(timeout=30) == 0
    return (robot["state"] / "state.json").read_bytes(), (robot["state"] / "state.prev.json").read_bytes()


BAD_VALUES = {
    "epoch-string": ("epoch", "12"),
    "epoch-float": ("epoch", 3.7),
    "epoch-negative": ("epoch", -5),
    "epoch-huge": ("epoch", 10**400),
    "epsilon-negative": ("epsilon", [-3.0] * 6),
    "epsilon-huge": ("epsilon", [1e308] * 6),
    "q-strings": ("q", [["0.5"] * 44] * 6),
    "q-booleans": ("q", [[True] * 44] * 6),
    "method-number": ("method", 123),
    "lba-errors-negative": ("lba_errors", {"0": -1}),
}


@pytest.mark.parametrize("case", list(BAD_VALUES), ids=list(BAD_VALUES))
def test_a_checksummed_state_with_bad_values_is_quarantined_and_the_previous_loaded(robot, case):
    current, previous = good_generations(robot)
    doc = json.loads(current)
    key, value = BAD_VALUES[case]
    payload = {**doc["payload"], key: value}
    bad = store.encode(payload, store.datetime.now(store.UTC))  # a valid checksum over bad values
    (robot["state"] / "state.json").write_bytes(bad)
    proc = start_agent(robot, "--duration", "50", speed="max")
    assert proc.wait(timeout=30) == 0
    log = proc.head + proc.stderr.read()
    assert "Traceback" not in log and "invalid content" in log and key in log, log
    assert "previous generation" in log
    (quarantined,) = robot["state"].glob("state.json.corrupt-*")
    assert quarantined.read_bytes() == bad
    code, state = show_state(robot)
    assert code == 0 and state["epoch"] >= json.loads(previous)["payload"]["epoch"]


def test_nan_and_infinity_from_the_backend_never_reach_the_controller_and_are_counted(robot):
    configure(robot, agent={"autostart": True})
    proc = start_agent(robot, program=(sys.executable, "-c", LYING_AGENT, str(Path(__file__).parent)))
    try:
        kinds = ("landmark", "proximity", "odometry")
        seen = wait_until(
            lambda: (
                (s := status(robot))["epoch"] > 0
                and all(s["hal"]["nonfinite_by_kind"].get(k) for k in kinds)
                and s
            ),
            30,
            every=0.2,
        )
        assert seen, proc.poll()
        by_kind = seen["hal"]["nonfinite_by_kind"]
        assert by_kind["landmark"] > 0 and by_kind["proximity"] > 0 and by_kind["odometry"] > 0
        assert seen["state"] == "RUNNING" and seen["last_save_ok"] is True
    finally:
        code, _, log = stop(proc)
    assert code == 0 and "reached the controller" not in log, log  # exit 1 if one had
    warned = [line for line in log.splitlines() if "dropped a non-finite" in line]
    assert {line.split("non-finite ")[1].split()[0] for line in warned} == {
        "landmark",
        "proximity",
        "odometry",
    }
    assert len(warned) == 3  # once per kind, then only counted
    code, state = show_state(robot)
    assert code == 0 and state["epoch"] > 0


def test_state_changing_requests_must_name_the_robot(robot):
    proc = start_agent(robot)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    address = ("127.0.0.1", robot["port"])
    try:
        session = session_of(KEY, address, sock)
        base = time.time_ns()
        for i, (cmd, to) in enumerate([("START", "*"), ("START", "r2"), ("RESET-LEARNING", "*")]):
            sock.sendto(link_request(KEY, session, "op", base + i, cmd, to), address)
            (reply,) = replies(sock, 2.0, want=1)
            assert reply.body["ok"] is False and "r1" in reply.body["error"], reply.body
        sock.sendto(link_request(KEY, session, "op", base + 9, "STATUS", "*"), address)
        (reply,) = replies(sock, 2.0, want=1)
        assert reply.body["ok"] is True and reply.body["state"] == "IDLE"  # nothing started
        # kobot-fleet --robot HOST:PORT asks the robot its id (its hello), then addresses START to it
        code, (row,) = fleet(robot, "start")
        assert code == 0 and row["state"] == "RUNNING" and row["robot"] == "r1"
    finally:
        stop(proc)
        sock.close()


def test_the_status_line_is_paced_in_wall_time_at_speed_max(robot):
    configure(robot, agent={"autostart": True, "status_every_s": 10}, link={"enabled": False})
    configure(robot, controller={"method": "beeclust"})
    proc = start_agent(robot, "--duration", "4000", speed="max")
    t0 = time.monotonic()
    assert proc.wait(timeout=60) == 0
    wall = time.monotonic() - t0
    log = proc.head + proc.stderr.read()
    lines = sum(" status " in line for line in log.splitlines())
    assert 1 <= lines <= wall + 2, (lines, wall)  # at most one a second; robot time alone: 400


def test_a_key_holder_at_the_top_counter_locks_no_operator_out(robot):
    """Issue 26 item 2 and its acceptance: 10^5 authentic STATUS requests from 10^4 sender ids at
    counter 2^64 - 1 (with protocol 1, 1025 of them evicted the operator and raised the floor to
    2^64 - 1: no sender got a reply again, across restarts).  Afterwards a new operator's STOP runs,
    and a request captured before the flood does not, also after a restart."""
    proc = start_agent(robot)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    address = ("127.0.0.1", robot["port"])
    try:
        assert fleet(robot, "start", "--sender", "alice@lab")[1][0]["state"] == "RUNNING"
        captured = link_request(
            KEY, session_of(KEY, address, sock), "alice@lab", time.time_ns(), "START", "r1"
        )
        sock.sendto(captured, address)
        assert replies(sock, 2.0, want=1)[0].body["state"] == "RUNNING"
        t0 = time.monotonic()
        sent, accepted = lock_out_attack(KEY, address, ids=10_000, per_id=10, counter=2**64 - 1)
        took = time.monotonic() - t0
        assert sent >= 10**5 and accepted >= 9_500, (sent, accepted, took)
        code, (stopped,) = fleet(robot, "stop", "--sender", "bob@lab")  # a new operator
        assert code == 0 and stopped["state"] == "STOPPED", (stopped, took)
        sock.sendto(captured, address)  # the captured START: dead
        assert replies(sock, 1.0) == []
        assert status(robot)["state"] == "STOPPED"
        code, (again,) = fleet(robot, "status", "--sender", "alice@lab")  # and alice herself gets in
        assert code == 0 and again["ok"] is True
    finally:
        stop(proc)
    proc = start_agent(robot)
    try:
        sock.sendto(captured, address)
        assert replies(sock, 1.0) == []
        assert status(robot)["state"] == "IDLE"  # nothing started it
        assert fleet(robot, "stop", "--sender", "mallory-00000")[0] == 0  # every id usable again
    finally:
        stop(proc)
        sock.close()


#: a junk flood at a fixed rate, in its own process: datagrams with the robot's header as an
#: eavesdropper copies it (magic, version, kind, a sender, the current session) and a random tag,
#: so each one costs the robot an HMAC; paced in 1 ms slices (benchmarks/bench_link_flood.py)
FLOOD = """
import os, socket, sys, time
port, rate, seconds, session = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
head = b"KL" + bytes((2, ord("Q"), 8)) + b"eavesdrp" + session.to_bytes(8, "big")
frames = [head + os.urandom(8) + b'{"cmd":"STOP","to":"r1"}' + os.urandom(32) for _ in range(256)]
sent, start = 0, time.monotonic()
while (now := time.monotonic()) < start + seconds:
    while sent < int((now - start) * rate):
        sock.sendto(frames[sent & 255], ("127.0.0.1", port))
        sent += 1
    time.sleep(0.001)
print(sent)
"""


def test_operator_requests_win_over_a_10000_per_second_junk_flood(robot):
    """Issue 26 item 9: at about 73 000 junk datagrams/s the agent drained ~32 000/s and 5 of 20
    operator requests went unanswered.  Junk is now refused by its header before any HMAC where it
    can be, an HMAC costs half what it did, and a client sends an unanswered datagram again every
    0.1 s, so a datagram lost to a full buffer costs a moment, not the request.  Here: 10 000/s of
    the costliest junk (a copied header in the current session) for 5 s; every STATUS is answered.
    Where the threshold lies is benchmarks/bench_link_flood.py's (docs/reliability.md)."""
    from kobot_agent.link import LinkClient, LinkError

    proc = start_agent(robot)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        session = session_of(KEY, ("127.0.0.1", robot["port"]), sock)
        rate, seconds = 10_000, 5.0
        flood = subprocess.Popen(
            [sys.executable, "-c", FLOOD, str(robot["port"]), str(rate), str(seconds), str(session)],
            stdout=subprocess.PIPE,
            text=True,
        )
        client = LinkClient(KEY, "operator@lab")
        answered, asked, t0 = 0, 0, time.monotonic()
        while time.monotonic() - t0 < seconds - 0.5:
            asked += 1
            with contextlib.suppress(LinkError):
                answered += client.request("127.0.0.1", robot["port"], "STATUS", timeout=2.0)["ok"] is True
            time.sleep(0.2)
        sent = int(flood.communicate(timeout=60)[0])
        drained = status(robot)["link_rejected"]
    finally:
        stop(proc)
        sock.close()
    assert sent >= 0.9 * rate * seconds, sent  # the flood really ran at its rate
    assert asked >= 15 and answered == asked, (answered, asked, sent, drained)


def test_a_key_path_that_is_a_directory_is_one_line_exit_2(robot):
    configure(robot, link={"key_file": str(robot["tmp"])})
    p = subprocess.run(
        [sys.executable, "-m", "kobot_agent.cli", "--config", str(robot["config"])],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert p.returncode == 2 and "Traceback" not in p.stderr and "Errno" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and "a directory" in p.stderr, p.stderr


@pytest.mark.skipif(os.geteuid() != 0, reason="chown to another user needs root")
def test_a_key_file_owned_by_another_user_is_refused(robot):
    os.chown(robot["key"], 4242, 4242)
    p = subprocess.run(
        [sys.executable, "-m", "kobot_agent.cli", "--config", str(robot["config"])],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert p.returncode == 2 and "Traceback" not in p.stderr and "owned by uid 4242" in p.stderr, p.stderr


class FlakyStore(StateStore):
    """A real store whose disk can be declared full."""

    full = False

    def save(self, payload: dict) -> None:
        if self.full:
            raise OSError(errno.ENOSPC, "No space left on device")
        super().save(payload)


def test_each_save_failure_episode_is_one_log_line_and_the_retries_back_off(tmp_path, caplog):
    now = [100.0]
    cfg = load_config(None, [("controller.method", "rla"), ("state.dir", str(tmp_path))])
    agent, store = Agent(cfg), FlakyStore(tmp_path)
    runtime = Runtime(
        FailingBackend(), agent, np.random.default_rng(0), 0.512, store=store, clock=lambda: now[0]
    )
    for episode in range(2):
        agent.learning.next_epoch()
        store.full = True
        delays = []
        for _ in range(8):
            assert runtime.save() is False and agent.unsaved and runtime.last_save_ok is False
            delays.append(runtime.next_save_retry - now[0])
            now[0] = runtime.next_save_retry
        assert delays == [1, 2, 4, 8, 16, 32, 60, 60]
        assert runtime.unsaved_s() > 100
        store.full = False
        assert runtime.save() is True and not agent.unsaved and runtime.unsaved_s() == 0.0
        assert runtime.last_save_ok is True and runtime.save_failures == 0
        errors = [r for r in caplog.records if r.levelno == logging.ERROR]
        assert len(errors) == episode + 1 and not any(r.exc_info for r in caplog.records)
        assert sum("again, after 8 failed attempts" in r.getMessage() for r in caplog.records) == episode + 1
    assert store.load().payload["epoch"] == 2
