"""The console scripts as a user runs them: real subprocesses."""

import json
import signal
import subprocess
import sys
import time

import pytest


def run(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=timeout)


def sim(*args):
    return run("sim_hal.cli", *args)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--scenario", "nowhere"], "unknown scenario 'nowhere'"),
        (["--method", "bogus"], "--method"),
        (["--set", "arena.widht=3"], "arena.widht: unknown key"),
        (["--set", "cue.radius=big"], "cue.radius: got 'big', expected a number"),
        (["--set", "cue.radius=-1"], "cue.radius: got -1"),
        (["--set", "controller.rla.schedule=warm"], "controller.rla.schedule"),
        (["--set", "novalue"], "expected KEY=VALUE"),
        (["--robots", "x"], "--robots"),
        (["--robots", "0"], "--robots: got '0', expected an integer in 1..1000"),
        (["--noise-deg", "200"], "--noise-deg: got '200', expected a number in 0..180 deg"),
        (["--duration", "1e308"], "--duration: got '1e308', expected a number in 0..1e7 s"),
        (["--set", "dt=1e-9"], "dt: got 1e-09, expected 0.001..10 s"),
        (["--set", "arena.width=1e4"], "arena.width: got 10000.0, expected 0.2..100 m"),
        (["--set", "landmarks.per_wall=1000000"], "landmarks.per_wall: got 1000000, expected 0..100"),
        (["--set", "cue.x=5"], "cue: got (5.0, 1.41), expected a centre inside the 2.82 x 5.65 m arena"),
        (["--set", "sensing.r_col=1e308"], "sensing.r_col: got 1e+308, expected (0, 2] m"),
        (["--set", "cue.radius=1e-300"], "cue.radius: got 1e-300, expected 0.001..100 m"),
        (["--fps", "1e-320", "--animate", "x.gif"], "--fps: got '1e-320', expected a number in 0.01..100"),
        (["--scenario", "/nonexistent/file.yaml"], "No such file"),
        (["--snapshot", "out.jpg", "--duration", "1"], "expected a .png"),
    ],
)
def test_bad_input_is_one_line_exit_2(args, needle):
    p = sim(*args, "--duration", "10")
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert needle in lines[0]


def test_exponent_numbers_are_numbers():
    p = sim("--duration", "10", "--set", "cue.radius=5e-1", "--set", "dt=512e-3", "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout.strip().splitlines()[-1])["sim_seconds"] == 10.24


def test_json_summary_on_the_last_line_and_outputs(tmp_path):
    snap = tmp_path / "end.png"
    p = sim(
        "--scenario",
        "paper-dynamic",
        "--method",
        "rla",
        "--duration",
        "400",
        "--seed",
        "3",
        "--out",
        str(tmp_path / "o"),
        "--snapshot",
        str(snap),
        "--json",
        "--set",
        "arena.width=3.0",
    )
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    for key in (
        "nas_steady",
        "nas_tail_mean",
        "nas_mean",
        "blocked_s",
        "stuck_s",
        "sim_seconds",
        "wall_seconds",
        "robot_ticks",
        "scenario",
        "method",
        "seed",
        "nas_steady_before_change",
        "nas_steady_after_change",
        "actions",
        "mean_reward",
    ):
        assert key in summary, key
    assert summary["scenario"] == "paper-dynamic" and summary["method"] == "rla" and summary["seed"] == 3
    assert summary["sim_seconds"] >= 400 and summary["robot_ticks"] == 10 * round(
        summary["sim_seconds"] / 0.512
    )
    assert 0.0 <= summary["nas_steady"] <= 1.0
    rows = (tmp_path / "o" / "nas.csv").read_text().splitlines()
    assert rows[0] == "t,nas" and len(rows) == 1 + 40
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["seed"] == 3
    world = json.loads((tmp_path / "o" / "world.json").read_text())
    robots = world["robots"]  # where the run left each robot, and in which state
    assert len(robots) == 10 and all(0 < r["x"] < 3.0 and 0 < r["y"] < 5.65 for r in robots)
    assert {r["state"] for r in robots} <= {"WALK", "TURN", "WAIT", "DRIVE"}
    assert snap.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "kobot-sim: t" in p.stderr  # the progress line


def test_agent_runs_a_simulated_robot_for_a_duration():
    # status lines are at most one per wall second (--speed max would give one): 3000 s at x1000
    p = run("kobot_agent.cli", "--hal", "sim", "--speed", "1000", "--duration", "3000", timeout=60)
    assert p.returncode == 0, p.stderr
    status = [line for line in p.stderr.splitlines() if " status " in line]
    assert len(status) >= 3 and "swarm_nas=" in status[-1] and "state=" in status[-1]


@pytest.mark.parametrize(
    "args",
    [
        ["--speed", "0"],
        ["--hal", "nowhere"],
        ["--set", "agent.tick_s=fast"],
        ["--set", "hal.sim.scenario=nope"],
        ["--set", "hal.sim.colour=red"],
    ],
)
def test_agent_bad_input_is_one_line_exit_2(args):
    p = run("kobot_agent.cli", *args, "--duration", "1", timeout=60)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_agent_stops_cleanly_on_ctrl_c():
    proc = subprocess.Popen(
        [sys.executable, "-m", "kobot_agent.cli", "--hal", "sim", "--speed", "50"],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 20
        line = ""
        while " status " not in line and time.monotonic() < deadline:
            line = proc.stderr.readline()
        assert " status " in line
        proc.send_signal(signal.SIGINT)
        start = time.monotonic()
        code = proc.wait(timeout=5)
        assert code == 0 and time.monotonic() - start < 1.0
        assert "stopped after" in proc.stderr.read()
    finally:
        proc.kill()
        proc.wait()
