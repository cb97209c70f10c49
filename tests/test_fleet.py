"""kobot-fleet's main() against real LinkServers on 127.0.0.1, and the inventory parser."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from kobot_agent.link import DEFAULT_PORT, LinkServer
from tools.fleet import main
from tools.inventory import InventoryError, Robot, load_inventory, parse_inventory, select

KEY = "fleet-key-for-tests-0123456789ab"


class Agent:
    """Stands in for the agent's link handler."""

    def __init__(self, robot_id: str) -> None:
        self.robot_id = robot_id
        self.state = "IDLE"
        self.commands: list[str] = []
        self.extra: dict[str, Any] = {}  # more status fields

    def __call__(self, command: str, args: dict[str, Any]) -> dict[str, Any]:
        self.commands.append(command)
        self.state = {"START": "RUNNING", "STOP": "STOPPED"}.get(command, self.state)
        return {
            "robot_id": self.robot_id,
            "state": self.state,
            "method": "beeclust",
            "epoch": 3,
            "uptime_s": 3723.9,
            "version": "0.1.0",
            **self.extra,
        }


@pytest.fixture(autouse=True)
def _no_home_writes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "xdg-state"))


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "fleet.key"
    path.write_text(KEY + "\n")
    os.chmod(path, 0o600)
    return path


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[list[tuple[Agent, LinkServer]]]:
    """Two robots, polled on a background thread as their tick loops would."""
    robots = []
    for rid in ("kobot-01", "kobot-02"):
        agent = Agent(rid)
        srv = LinkServer("127.0.0.1", 0, KEY.encode(), tmp_path / rid / "link.json", agent, robot_id=rid)
        robots.append((agent, srv))
    stop = threading.Event()

    def run() -> None:
        while not stop.is_set():
            for _, srv in robots:
                srv.poll()
            stop.wait(0.002)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    yield robots
    stop.set()
    thread.join(2.0)
    for _, srv in robots:
        srv.close()


@pytest.fixture
def silent() -> Iterator[str]:
    """A bound UDP port that never answers."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    yield f"127.0.0.1:{s.getsockname()[1]}"
    s.close()


def addr(srv: LinkServer) -> str:
    return f"127.0.0.1:{srv.address[1]}"


def run(key_file: Path, *args: str) -> int:
    return main(["--key-file", str(key_file), "--counter-file", str(key_file.parent / "ctr.json"), *args])


def last_json(out: str) -> list[dict[str, Any]]:
    return json.loads(out.strip().splitlines()[-1])


# -- kobot-fleet --------------------------------------------------------------------------


def test_status_table(key_file: Path, fleet: list, capsys: pytest.CaptureFixture[str]) -> None:
    (_, a), (_, b) = fleet
    assert run(key_file, "--robot", addr(a), "--robot", addr(b), "status") == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].split() == ["ROBOT", "ADDRESS", "STATE", "METHOD", "EPOCH", "REJECTED", "UPTIME", "ERROR"]
    assert lines[1].split() == ["kobot-01", addr(a), "IDLE", "beeclust", "3", "0", "1:02:03", "-"]
    assert lines[2].split()[:2] == ["kobot-02", addr(b)]


def test_json_output_parses_one_object_per_robot(
    key_file: Path, fleet: list, capsys: pytest.CaptureFixture[str]
) -> None:
    (_, a), (_, b) = fleet
    assert run(key_file, "--json", "--robot", addr(a), "--robot", addr(b), "status") == 0
    rows = last_json(capsys.readouterr().out)
    assert [r["robot"] for r in rows] == ["kobot-01", "kobot-02"]
    for row, srv in zip(rows, (a, b), strict=True):
        assert row["ok"] is True and row["error"] is None
        assert (row["host"], row["port"]) == ("127.0.0.1", srv.address[1])
        for field in ("robot_id", "state", "method", "epoch", "link_rejected", "uptime_s", "version"):
            assert field in row


def test_inventory_start_then_stop_reaches_every_robot(
    tmp_path: Path, key_file: Path, fleet: list, capsys: pytest.CaptureFixture[str]
) -> None:
    (agent_a, a), (agent_b, b) = fleet
    inv = tmp_path / "FLEET.yaml"
    inv.write_text(
        "defaults: {link_port: 1}\nrobots:\n"
        f"  - {{id: kobot-01, host: 127.0.0.1, link_port: {a.address[1]}}}\n"
        f"  - {{id: kobot-02, host: 127.0.0.1, link_port: {b.address[1]}}}\n"
    )
    assert run(key_file, "--json", "--inventory", str(inv), "start") == 0
    assert [r["state"] for r in last_json(capsys.readouterr().out)] == ["RUNNING", "RUNNING"]
    assert run(key_file, "--inventory", str(inv), "stop") == 0
    assert agent_a.commands == agent_b.commands == ["START", "STOP"]


def test_inventory_entry_addressed_to_the_wrong_robot_fails(
    tmp_path: Path, key_file: Path, fleet: list, capsys: pytest.CaptureFixture[str]
) -> None:
    (agent_a, a), _ = fleet
    inv = tmp_path / "FLEET.yaml"
    inv.write_text(f"robots:\n  - {{id: kobot-09, host: 127.0.0.1, link_port: {a.address[1]}}}\n")
    assert run(key_file, "--json", "--inventory", str(inv), "start") == 1
    (row,) = last_json(capsys.readouterr().out)
    assert row["ok"] is False and "kobot-09" in row["error"]
    assert agent_a.commands == [] and a.rejections["wrong_target"] == 1


def test_silent_robot_exits_1_within_the_timeout(
    key_file: Path, fleet: list, silent: str, capsys: pytest.CaptureFixture[str]
) -> None:
    (_, a), _ = fleet
    t0 = time.monotonic()
    assert run(key_file, "--json", "--timeout", "0.5", "--robot", addr(a), "--robot", silent, "status") == 1
    assert time.monotonic() - t0 < 1.5
    captured = capsys.readouterr()
    ok, dead = last_json(captured.out)
    assert ok["ok"] is True and ok["robot"] == "kobot-01"
    assert dead["ok"] is False and "no reply" in dead["error"] and dead["robot"] is None
    assert "1 of 2" in captured.err


def test_wrong_key_gets_no_answer(tmp_path: Path, fleet: list, capsys: pytest.CaptureFixture[str]) -> None:
    (_, a), _ = fleet
    wrong = tmp_path / "wrong.key"
    wrong.write_text("not-the-fleet-key-at-all-0123456")
    os.chmod(wrong, 0o600)
    assert run(wrong, "--timeout", "0.3", "--robot", addr(a), "status") == 1
    assert "no reply" in capsys.readouterr().out
    assert a.rejections["bad_mac"] == 1


def test_bad_usage_exits_2_with_one_line(
    tmp_path: Path, key_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    open_key = tmp_path / "open.key"
    open_key.write_text(KEY)
    os.chmod(open_key, 0o644)
    bad_inv = tmp_path / "bad.yaml"
    bad_inv.write_text("robots:\n  - {id: r1}\n")
    k = str(key_file)
    cases = {
        "required": ["status"],
        "not allowed with": ["--key-file", k, "--robot", "h:1", "--inventory", "x.yaml", "status"],
        "HOST:PORT": ["--key-file", k, "--robot", "host:99999", "status"],
        "invalid choice": ["--key-file", k, "--robot", "h:1", "dance"],
        "--timeout": ["--key-file", k, "--robot", "h:1", "--timeout", "-1", "status"],
        "0644": ["--key-file", str(open_key), "--robot", "h:1", "status"],
        "No such file": ["--key-file", str(tmp_path / "absent"), "--robot", "h:1", "status"],
        "robots[0] (r1): host": ["--key-file", k, "--inventory", str(bad_inv), "status"],
    }
    for expected, argv in cases.items():
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("kobot-fleet: error:"), err
        assert expected in err and "Traceback" not in err


def inventory_of(tmp_path: Path, fleet: list, extra: str = "") -> Path:
    """FLEET.yaml naming the fixture's two robots (and ``extra`` entries)."""
    (_, a), (_, b) = fleet
    inv = tmp_path / "FLEET.yaml"
    inv.write_text(
        "robots:\n"
        f"  - {{id: kobot-01, host: 127.0.0.1, link_port: {a.address[1]}}}\n"
        f"  - {{id: kobot-02, host: 127.0.0.1, link_port: {b.address[1]}}}\n" + extra
    )
    return inv


def test_limit_picks_robots_of_the_inventory_by_id(
    tmp_path: Path, key_file: Path, fleet: list, silent: str, capsys: pytest.CaptureFixture[str]
) -> None:
    (agent_a, _), (agent_b, _) = fleet
    port = silent.rsplit(":", 1)[1]  # kobot-03 never answers: were it asked, the run would fail
    inv = inventory_of(tmp_path, fleet, f"  - {{id: kobot-03, host: 127.0.0.1, link_port: {port}}}\n")
    assert run(key_file, "--json", "--inventory", str(inv), "--limit", "kobot-02", "start") == 0
    assert [r["robot"] for r in last_json(capsys.readouterr().out)] == ["kobot-02"]
    assert agent_a.commands == [] and agent_b.commands == ["START"]
    # comma-separated and repeatable, in inventory order, as deploy/fleet's --limit
    argv = [
        "--json",
        "--inventory",
        str(inv),
        "--limit",
        "kobot-02, kobot-01",
        "--limit",
        "kobot-01",
        "status",
    ]
    assert run(key_file, *argv) == 0
    assert [r["robot"] for r in last_json(capsys.readouterr().out)] == ["kobot-01", "kobot-02"]


def test_limit_refuses_an_unknown_id_and_a_robot_address(
    tmp_path: Path, key_file: Path, fleet: list, capsys: pytest.CaptureFixture[str]
) -> None:
    (agent_a, a), (agent_b, _) = fleet
    inv = inventory_of(tmp_path, fleet)
    for argv, needle in (
        (["--inventory", str(inv), "--limit", "kobot-01,kobot-09", "start"], "no robot 'kobot-09'"),
        (["--robot", addr(a), "--limit", "kobot-01", "start"], "--limit picks robots of an --inventory"),
    ):
        assert run(key_file, *argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needle in err, err
    assert agent_a.commands == agent_b.commands == []


def test_status_numbers_are_printed_rounded(
    tmp_path: Path, key_file: Path, fleet: list, capsys: pytest.CaptureFixture[str]
) -> None:
    (agent_a, a), _ = fleet
    noisy = {"uptime_s": 73.20000000000001, "hal": {"swarm_nas": 0.4440000000000001, "nonfinite_dropped": 0}}
    agent_a.extra = noisy
    assert run(key_file, "--json", "--robot", addr(a), "status") == 0
    out = capsys.readouterr().out
    (row,) = last_json(out)
    assert row["uptime_s"] == 73.2 and row["hal"] == {"swarm_nas": 0.444, "nonfinite_dropped": 0}
    assert "0.4440000000000001" not in out and "73.20000000000001" not in out


# -- inventory ----------------------------------------------------------------------------


def test_inventory_defaults_and_overrides(tmp_path: Path) -> None:
    path = tmp_path / "FLEET.yaml"
    path.write_text(
        """
defaults:
  ssh_user: kobot
  config: {agent.tick_s: 0.1, controller.method: rla}
robots:
  - id: kobot-01
    host: 192.168.1.21
  - id: kobot-02
    host: "[fe80::2]"
    ssh_port: 2222
    link_port: 47900
    config: {controller.method: beeclust}
    service_manager: {restart: "pkill -f x; start-agent", is-active: "pgrep x"}
"""
    )
    one, two = load_inventory(path)
    assert one == Robot(
        id="kobot-01",
        host="192.168.1.21",
        ssh_port=22,
        ssh_user="kobot",
        link_port=DEFAULT_PORT,
        config={"agent.tick_s": 0.1, "controller.method": "rla", "robot.id": "kobot-01"},
        service_manager="systemd",
        mocap_id=1,
    )
    assert (two.host, two.ssh_port, two.link_port, two.ssh_user) == ("fe80::2", 2222, 47900, "kobot")
    assert two.config == {"agent.tick_s": 0.1, "controller.method": "beeclust", "robot.id": "kobot-02"}
    assert two.service_manager["is-active"] == "pgrep x"
    assert select([one, two], ["kobot-02"]) == [two]
    with pytest.raises(InventoryError, match="kobot-07"):
        select([one, two], ["kobot-07"])


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ([], "expected a mapping"),
        ({"robots": []}, "non-empty list"),
        ({"robot": [{"id": "a", "host": "h"}]}, "unknown top-level key 'robot'"),
        ({"robots": [{"id": "a", "host": "h"}, {"id": "b"}]}, r"robots\[1\] \(b\): host"),
        ({"robots": [{"host": "h"}]}, r"robots\[0\]: id"),
        ({"robots": [{"id": "bad id", "host": "h"}]}, r"robots\[0\]: id"),
        ({"robots": [{"id": "a", "host": "h", "linkport": 1}]}, r"\(a\): linkport: unknown key"),
        ({"robots": [{"id": "a", "host": "h", "link_port": 70000}]}, r"\(a\): link_port: got 70000"),
        ({"robots": [{"id": "a", "host": "h", "ssh_port": "22"}]}, r"\(a\): ssh_port"),
        (
            {"robots": [{"id": "a", "host": "h"}, {"id": "a", "host": "g"}]},
            r"robots\[1\] \(a\): id: duplicate",
        ),
        ({"robots": [{"id": "a", "host": "h", "config": {"bad key": 1}}]}, r"\(a\): config: key 'bad key'"),
        ({"robots": [{"id": "a", "host": "h", "config": {"robot.id": "b"}}]}, r"\(a\): config.robot.id"),
        ({"robots": [{"id": "a", "host": "h", "service_manager": "runit"}]}, r"\(a\): service_manager"),
        ({"defaults": {"host": "h"}, "robots": [{"id": "a", "host": "h"}]}, r"defaults.host: unknown key"),
        ({"defaults": {"ssh_port": 0}, "robots": [{"id": "a", "host": "h"}]}, r"defaults: ssh_port"),
    ],
)
def test_inventory_errors_name_the_entry_and_key(data: Any, match: str) -> None:
    with pytest.raises(InventoryError, match=match):
        parse_inventory(data, "FLEET.yaml")


def test_inventory_file_errors(tmp_path: Path) -> None:
    bad = tmp_path / "FLEET.yaml"
    bad.write_text("robots:\n  - {id: a, host: h\n")
    with pytest.raises(InventoryError, match="not valid YAML"):
        load_inventory(bad)
    with pytest.raises(InventoryError, match="No such file"):
        load_inventory(tmp_path / "missing.yaml")


# -- the counter and key limits, as an operator meets them ---------------------------------------


def fleet_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "tools.fleet", *args], capture_output=True, text=True, timeout=30
    )


@pytest.mark.parametrize("counter", [2**64 - 1, 2**64, 10**30])
def test_a_counter_at_or_past_the_wire_limit_is_one_line_exit_2(
    tmp_path: Path, key_file: Path, fleet: list, counter: int
) -> None:
    (agent, a), _ = fleet
    ctr = tmp_path / "ctr.json"
    ctr.write_text(json.dumps({"sender": "op", "counter": counter}))
    p = fleet_cli("--key-file", str(key_file), "--counter-file", str(ctr), "--robot", addr(a), "status")
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("kobot-fleet: error:")
    assert ("--sender" if counter == 2**64 - 1 else "beyond 2**64 - 1") in p.stderr
    assert agent.commands == []


def test_a_key_path_that_is_a_directory_is_one_line_exit_2(tmp_path: Path) -> None:
    p = fleet_cli("--key-file", str(tmp_path), "--robot", "127.0.0.1:1", "status")
    assert p.returncode == 2 and "Traceback" not in p.stderr and "Errno" not in p.stderr
    assert p.stderr.count("\n") == 1 and "a directory" in p.stderr, p.stderr


@pytest.mark.skipif(os.geteuid() != 0, reason="chown to another user needs root")
def test_a_key_file_owned_by_another_user_is_one_line_exit_2(key_file: Path) -> None:
    os.chown(key_file, 4242, 4242)
    p = fleet_cli("--key-file", str(key_file), "--robot", "127.0.0.1:1", "status")
    assert p.returncode == 2 and "owned by uid 4242" in p.stderr and p.stderr.count("\n") == 1


def test_start_to_a_robot_given_by_address_is_addressed_to_the_id_it_names(
    key_file: Path, fleet: list, capsys: pytest.CaptureFixture[str]
) -> None:
    (agent_a, a), (_, b) = fleet
    assert run(key_file, "--json", "--robot", addr(a), "--robot", addr(b), "start") == 0
    assert [r["robot"] for r in last_json(capsys.readouterr().out)] == ["kobot-01", "kobot-02"]
    assert agent_a.commands == ["STATUS", "START"] and a.rejections["wrong_target"] == 0
