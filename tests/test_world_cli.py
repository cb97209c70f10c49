"""``kobot-sim serve``'s command line: bad flags, outputs, the agent config it prints, the mocap wiring.

The NatNet encoder (sim_hal/mocap/natnet.py) is tested on its own; here a stand-in with its
interface, registered in the subprocess's ``sys.modules``, records what the server publishes.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import one_line_exit_2
from world_rig import ServerProcess, agent, stop_all, tool

from kobot_agent.config import load_config

STAND_IN = """
import json, sys, types
from typing import NamedTuple

class MocapBody(NamedTuple):
    id: int
    x: float
    y: float
    theta: float
    tracked: bool

def parse_mocap_url(url):
    if not url.startswith("natnet://"):
        raise ValueError(f"{url!r}: expected natnet://HOST:PORT")
    host, _, port = url[9:].rpartition(":")
    return host, int(port)

class NatNetStreamer:
    def __init__(self, url, *, version="4.1", noise_m=0.0, dropout=0.0, seed=None, names=None,
                 interface="127.0.0.1", up="y"):
        self.log = open(RECORD, "w")
        self.names = dict(names or {})  # a copy, as the encoder keeps: set_name renames
        json.dump({"init": [url, noise_m, dropout, seed is not None]}, self.log)
        self.log.write("\\n")
        import socket
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.frames = 0
    def publish(self, t, bodies):
        import time
        self.frames += 1
        row = {"t": t, "wall": time.monotonic(), "bodies": [list(b) for b in bodies],
               "names": dict(self.names or {})}
        self.log.write(json.dumps(row) + "\\n")
    def set_name(self, body, name):
        self.names[body] = name
    def poll(self):
        self.sock.recvfrom(2048)
    def fileno(self):
        return self.sock.fileno()
    @property
    def command_port(self):
        return self.sock.getsockname()[1]
    def stats(self):
        return {"frames_sent": self.frames, "send_errors": 0}
    def close(self):
        self.log.close()
        self.sock.close()

mocap = types.ModuleType("sim_hal.mocap")
natnet = types.ModuleType("sim_hal.mocap.natnet")
for name in ("MocapBody", "parse_mocap_url", "NatNetStreamer"):
    setattr(natnet, name, globals()[name])
natnet.RECORD = RECORD
mocap.natnet = natnet
sys.modules["sim_hal.mocap"] = mocap
sys.modules["sim_hal.mocap.natnet"] = natnet
"""


def serve_with(prelude: str, *args: str) -> list[str]:
    """``kobot-sim serve ARGS`` as ``python -c``, after ``prelude`` ran in that interpreter."""
    code = prelude + "\nimport sys\nfrom sim_hal.cli import main\nraise SystemExit(main(sys.argv[1:]))\n"
    return [sys.executable, "-c", code, "serve", *args]


def test_mocap_without_the_encoder_is_one_line_exit_2() -> None:
    hide = "import sys\nsys.modules['sim_hal.mocap.natnet'] = None\n"
    p = subprocess.run(
        serve_with(hide, "--mocap", "natnet://127.0.0.1:1511"), capture_output=True, text=True, timeout=60
    )
    one_line_exit_2(p, "--mocap: the NatNet encoder (sim_hal.mocap.natnet) cannot be loaded here")


def test_the_server_streams_every_slots_true_pose_at_the_mocap_rate(tmp_path: Path) -> None:
    record = tmp_path / "mocap.jsonl"
    prelude = f"RECORD = {str(record)!r}\n" + STAND_IN
    cmd = serve_with(
        prelude, "--listen", "127.0.0.1:0", "--json", "--quiet", "--robots", "3", "--agents", "1"
    )
    cmd += ["--method", "beeclust", "--speed", "20", "--duration", "40", "--mocap", "natnet://127.0.0.1:9"]
    cmd += [
        "--mocap-rate",
        "50",
        "--mocap-noise-m",
        "0.002",
        "--mocap-dropout",
        "0.1",
        "--out",
        str(tmp_path / "out"),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    url = json.loads(proc.stdout.readline())["url"]
    robot = agent(url, "kobot-07", tmp_path / "a")
    try:
        out, err = proc.communicate(timeout=60)
    finally:
        stop_all([robot])
    assert proc.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    rows = [json.loads(line) for line in record.read_text().splitlines()]
    assert rows[0]["init"] == ["natnet://127.0.0.1:9", 0.002, 0.1, True]
    frames = rows[1:]
    assert summary["mocap"]["frames_sent"] == len(frames)
    span = frames[-1]["wall"] - frames[0]["wall"]
    assert 0.7 * 50 * span <= len(frames) <= 50 * span + 2  # paced in wall time, not per tick
    assert all([b[0] for b in f["bodies"]] == [1, 2, 3] for f in frames)  # slot numbers
    started = [f for f in frames if f["t"] > 0]
    assert started and all(
        f["bodies"][0][4] and not f["bodies"][1][4] and not f["bodies"][2][4] for f in started
    )
    assert [f["t"] for f in frames] == sorted(f["t"] for f in frames)
    assert frames[-1]["names"]["1"] == "kobot-07"  # the rigid body's name: its robot's id
    world = json.loads((tmp_path / "out" / "world.json").read_text())
    last = frames[-1]["bodies"][0]
    assert abs(last[1] - world["robots"][0]["x"]) < 0.2 and abs(last[2] - world["robots"][0]["y"]) < 0.2


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--listen", "nowhere"], "--listen 'nowhere': expected HOST:PORT"),
        (["--listen", "0.0.0.0:0"], "--allow-remote"),
        (["--speed", "0"], "--speed '0'"),
        (["--stepping", "realtime"], "needs a finite --speed"),
        (["--agents", "11"], "agents 11: expected 0..10"),
        (["--ids", "a,a"], "distinct robot ids"),
        (["--set", "arena.width=-1"], "arena.width"),
    ],
)
def test_bad_serve_flags_are_one_line_exit_2(
    args: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from sim_hal.serve.cli import main

    with pytest.raises(SystemExit) as caught:
        main(["--listen", "127.0.0.1:0", *args])
    err = capsys.readouterr().err
    result = subprocess.CompletedProcess(args, caught.value.code, "", err)
    one_line_exit_2(result, needle)


def test_an_unwritable_out_is_refused_before_listening(tmp_path: Path) -> None:
    a_file = tmp_path / "file"
    a_file.write_text("x")
    p = subprocess.run([*tool("kobot-sim"), "serve", "--listen", "127.0.0.1:0", "--out", str(a_file / "out")],
                       capture_output=True, text=True, timeout=60)  # fmt: skip
    one_line_exit_2(p, "--out", "not writable")
    assert "listening" not in p.stdout


def test_the_printed_agent_config_matches_the_world(tmp_path: Path) -> None:
    args = ["--scenario", "real-4", "--method", "rla", "--set", "controller.rla.alpha=0.3"]
    args += ["--listen", "127.0.0.1:5555"]
    p = subprocess.run([*tool("kobot-sim"), "serve", *args, "--print-agent-config"],
                       capture_output=True, text=True, timeout=60)  # fmt: skip
    assert p.returncode == 0, p.stderr
    path = tmp_path / "agent.yaml"
    path.write_text(p.stdout)
    cfg = load_config(path)
    assert cfg.hal.sim.world == "tcp://127.0.0.1:5555" and cfg.agent.seed is None
    assert cfg.controller.rla.alpha == 0.3 and cfg.controller.method == "rla"
    from sim_hal.scenario import load_scenario

    sc = load_scenario("real-4", [("controller.method", "rla"), ("controller.rla.alpha", 0.3)])
    assert cfg.agent.tick_s == sc.dt and cfg.robot.body == sc.robot


def test_an_agent_with_other_controller_keys_is_warned_once(tmp_path: Path) -> None:
    server = ServerProcess("--robots", "1", "--method", "rla", "--duration", "5")
    proc = agent(server.url, "r1", tmp_path / "a", "controller.method=beeclust")
    try:
        server.finish(60)
        proc.wait(30)
    finally:
        stop_all([proc])
        server.stop()
    log = (tmp_path / "a" / "agent.log").read_text()
    warnings = [line for line in log.splitlines() if "differs from the world's scenario" in line]
    assert len(warnings) == 1 and "controller.method" in warnings[0], log
