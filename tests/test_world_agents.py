"""Real ``kobot-agent --hal sim`` processes in a world server's arena, on 127.0.0.1.

Lock-step reproducibility and agreement with kobot-sim, a SIGKILLed agent rejoining its slot
with its saved learning, and the bad-input cases: a taken id, a tick that is not the world's,
another protocol version, garbage on the socket, a server that goes away.  Every run is short
(a few hundred simulated seconds) and bounded.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest
from helpers import Lateness, one_line_exit_2, wait_until
from world_rig import ServerProcess, ServerThread, agent, agent_log, stop_all, tool

from hal.config import to_dict
from kobot_agent.config import load_config
from sim_hal.scenario import load_scenario
from sim_hal.serve import wire
from sim_hal.swarm import Swarm


def agent_config(tmp: Path, *args: str) -> Path:
    """kobot-sim serve --print-agent-config for this world, as a file (the CLI, in this process)."""
    from sim_hal.serve.cli import main

    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        assert main([*args, "--print-agent-config"]) == 0
    path = tmp / "agent.yaml"
    path.write_text(text.getvalue())
    return path


def learning(state_dir: Path) -> dict:
    return json.loads((state_dir / "state.json").read_text())["payload"]


def lockstep_run(tmp: Path, config: Path, world: tuple[str, ...], n: int) -> tuple[dict, str, dict]:
    """One lock-step run with n agents: (summary, nas.csv, learning state by slot)."""
    server = ServerProcess(*world, "--out", str(tmp / "out"))
    procs = [agent(server.url, f"kobot-{k}", tmp / f"a{k}", config=config, args=("--log-level", "WARNING"))
             for k in range(1, n + 1)]  # fmt: skip
    try:
        summary = server.finish(120)
        for p in procs:
            p.wait(30)
    finally:
        stop_all(procs)
        server.stop()
    states = {summary["id_map"][f"kobot-{k}"]: learning(tmp / f"a{k}") for k in range(1, n + 1)}
    return summary, (tmp / "out" / "nas.csv").read_text(), states


def test_lockstep_runs_repeat_and_are_kobot_sims_run(tmp_path: Path) -> None:
    world = ("--robots", "2", "--method", "rla", "--duration", "200", "--seed", "9")
    config = agent_config(tmp_path, *world)
    cfg = load_config(config)  # what it prints is a config the agent loads
    assert cfg.agent.tick_s == 0.512 and cfg.controller.method == "rla" and cfg.hal.sim.world
    runs = [lockstep_run(tmp_path / f"run{k}", config, world, 2) for k in (1, 2)]
    from sim_hal.cli import main as kobot_sim

    with contextlib.redirect_stdout(io.StringIO()):  # kobot-sim itself, in this process
        assert kobot_sim([*world, "--out", str(tmp_path / "ref"), "--quiet"]) == 0
    ref_nas = (tmp_path / "ref" / "nas.csv").read_text()
    ref_states = {
        k + 1: json.loads((tmp_path / "ref" / "learning" / f"robot-{k:03d}.json").read_text())
        for k in range(2)
    }
    for summary, nas, states in runs:
        assert nas == ref_nas  # the same NAS series, byte for byte
        assert states == ref_states  # every slot's Q-table, epoch (its action count) and all
        assert summary["ended"] == "end of run" and summary["late_commands"] == 0
    epochs = [s["epoch"] for s in ref_states.values()]
    assert sum(epochs) >= 4, epochs  # the robots did learn something


def test_a_sigkilled_agent_rejoins_its_slot_with_its_learning_and_the_world_never_waits(
    tmp_path: Path,
) -> None:
    sc = load_scenario("paper-static", [("robots", 3), ("controller.method", "rla"), ("duration", 1e6)])
    speed = 20.0
    period = sc.dt / speed
    walls: list[float] = []
    config = agent_config(tmp_path, "--robots", "3", "--method", "rla")
    sets = ("state.save_every_s=0.2", "agent.status_every_s=1")
    with Lateness() as late, ServerThread(sc, 3, stepping="realtime", speed=speed) as st:
        st.server.observers.append(lambda v: walls.append(v.wall))
        procs = [agent(st.url, f"k{i}", tmp_path / f"k{i}", *sets, config=config) for i in range(3)]
        try:
            assert wait_until(lambda: st.server.started, timeout=30)
            victim = tmp_path / "k1"
            saved = wait_until(
                lambda: (victim / "state.json").exists() and learning(victim)["epoch"] >= 1, 60
            )
            assert saved, agent_log(victim)
            slot = st.server.id_map()["k1"]
            procs[1].send_signal(signal.SIGKILL)
            procs[1].wait(10)
            before = len(agent_log(victim))
            killed_at = len(walls)
            assert wait_until(lambda: st.server.leaves == 1, timeout=10)
            epoch = learning(victim)["epoch"]
            procs[1] = agent(st.url, "k1", victim, *sets, config=config)
            assert wait_until(lambda: st.server.joins == 4, timeout=30), agent_log(victim)
            rejoined_at = len(walls)
            wait_until(lambda: len(walls) > rejoined_at + 20, timeout=10)
            assert st.server.id_map()["k1"] == slot  # its slot back
            log = agent_log(victim)[before:]  # the second start's lines
            assert f"(epoch {epoch})" in log and "learning state loaded" in log
        finally:
            st.server.request_stop("test over")
            st.thread.join(20)  # the run is over before the agents go: their going is no leaving
            stop_all(procs)
        summary = st.join()
    # the world kept its clock through the kill and the rejoin: no gap of more than one tick
    around = walls[killed_at - 5 : rejoined_at + 21]
    gaps = [b - a for a, b in itertools.pairwise(around)]
    assert max(gaps) <= 2 * period + late.worst, (max(gaps), period, late.worst)
    assert summary["slots"][slot - 1]["joins"] == 2 and summary["slots"][slot - 1]["leaves"] == 1


def test_a_taken_id_and_a_tick_that_is_not_the_worlds_are_one_line_exit_2(tmp_path: Path) -> None:
    server = ServerProcess("--robots", "2", "--method", "beeclust", "--duration", "1000", "--speed", "5")
    first = agent(server.url, "kobot-1", tmp_path / "a1")
    try:
        server.wait_event("joined", id="kobot-1")
        cmd = [*tool("kobot-agent"), "--hal", "sim", "--speed", "max", "--set", f"hal.sim.world={server.url}"]
        taken = subprocess.run(
            [*cmd, "--set", "robot.id=kobot-1"], capture_output=True, text=True, timeout=60
        )
        one_line_exit_2(taken, "refused robot kobot-1", "has already joined", "(taken)")
        tick = subprocess.run(
            [*cmd, "--set", "robot.id=kobot-2", "--set", "agent.tick_s=0.256"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        one_line_exit_2(tick, "tick 0.256 s is not the world's dt 0.512 s")
        assert first.poll() is None  # the first robot runs on
    finally:
        stop_all([first])
        server.stop()


class FakeServer:
    """A world server that says what the test wants: a welcome, then ``after`` (garbage, a v2 frame)."""

    def __init__(self, after: bytes, welcome_version: int = 1) -> None:
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(1)
        self.url = f"tcp://127.0.0.1:{self.sock.getsockname()[1]}"
        self.after, self.version = after, welcome_version
        self.commands: list[tuple[int, float, float]] = []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        conn, _ = self.sock.accept()
        conn.settimeout(10)
        with contextlib.suppress(OSError), conn:
            reader = wire.Reader()
            reader.feed(conn.recv(4096))
            assert [k for k, _ in reader.messages()] == [wire.JOIN]
            seed = {"entropy": 1, "spawn_key": [1]}
            welcome = json.dumps({"slot": 1, "robots": 1, "t": 0.0, "seed": seed}).encode()
            head = b"KW" + bytes([self.version, wire.WELCOME]) + len(welcome).to_bytes(2, "little")
            conn.sendall(head + welcome)
            swarm = Swarm(load_scenario("paper-static"), 1)
            for tick in range(4):  # lock-step: a frame, its answer; then what the test asked for
                if tick == 3 and not self.after:
                    return  # the server goes away
                conn.sendall(
                    wire.encode_frame(tick, swarm.senses.frame(0, swarm.t)) if tick < 3 else self.after
                )
                while len(self.commands) <= tick:
                    data = conn.recv(4096)
                    if not data:
                        return
                    reader.feed(data)
                    self.commands += [
                        wire.decode_command(p) for k, p in reader.messages() if k == wire.COMMAND
                    ]
                swarm.step()

    def close(self) -> None:
        self.sock.close()


def run_agent_against(url: str, tmp: Path) -> subprocess.CompletedProcess[str]:
    cmd = [*tool("kobot-agent"), "--hal", "sim", "--speed", "max", "--set", f"hal.sim.world={url}"]
    return subprocess.run([*cmd, "--set", f"state.dir={tmp}"], capture_output=True, text=True, timeout=60)


def error_lines(p: subprocess.CompletedProcess[str]) -> list[str]:
    assert "Traceback" not in p.stderr, p.stderr
    return [line for line in p.stderr.splitlines() if " ERROR " in line or "error:" in line]


def test_a_welcome_of_another_protocol_version_is_one_line_exit_2(tmp_path: Path) -> None:
    fake = FakeServer(b"", welcome_version=2)
    try:
        p = run_agent_against(fake.url, tmp_path)
    finally:
        fake.close()
    one_line_exit_2(p, "speaks protocol version 2; this end speaks 1")


@pytest.mark.parametrize(
    "after, needle",
    [
        (b"KW\x02\x04\x00\x00", "speaks protocol version 2"),  # a frame from an unknown version
        (b"\x00\x01 this is not the world protocol \xff" * 4, "sent garbage"),
        (b"", "closed the connection"),  # the server goes away
    ],
)
def test_a_world_that_breaks_mid_run_stops_the_motors_in_one_line_exit_1(
    tmp_path: Path, after: bytes, needle: str
) -> None:
    fake = FakeServer(after)
    try:
        p = run_agent_against(fake.url, tmp_path)
        fake.thread.join(10)
    finally:
        fake.close()
    assert p.returncode == 1, p.stderr
    lines = error_lines(p)
    assert len(lines) == 1 and needle in lines[0] and "motors stopped" in lines[0], p.stderr
    if after:  # the agent's last word to a world still listening: a stop
        assert len(fake.commands) >= 4 and set(fake.commands[3:]) == {(2, 0.0, 0.0)}, fake.commands


def test_a_killed_server_and_a_sigtermed_one_end_every_agent_in_one_line(tmp_path: Path) -> None:
    for how, needle in ((signal.SIGKILL, "closed the connection"), (signal.SIGTERM, "stopped by SIGTERM")):
        out = tmp_path / how.name / "out"
        server = ServerProcess("--robots", "1", "--method", "beeclust", "--speed", "20", "--out", str(out))
        procs = [agent(server.url, "r1", tmp_path / how.name / "r1")]
        try:
            server.wait_event("started", timeout=30)
            time.sleep(0.5)
            server.proc.send_signal(how)
            server.proc.wait(20)
            codes = [p.wait(20) for p in procs]
        finally:
            stop_all(procs)
            server.stop()
        assert codes == [1]
        for k in (1,):
            log = agent_log(tmp_path / how.name / f"r{k}")
            errors = [line for line in log.splitlines() if " ERROR " in line]
            assert "Traceback" not in log and len(errors) == 1, log
            assert needle in errors[0] and "motors stopped" in errors[0], errors
        if how == signal.SIGTERM:
            assert server.proc.returncode == 0
            err = server.stderr().strip().splitlines()
            assert len(err) == 1 and "stopped by SIGTERM at t = " in err[0] and str(out) in err[0], err
            summary = json.loads((out / "summary.json").read_text())
            assert summary["ended"] == "stopped by SIGTERM" and (out / "series.csv").exists()


def test_an_agent_waiting_for_the_world_answers_status_and_sigterm(tmp_path: Path) -> None:
    from kobot_agent.link import LinkClient

    key = tmp_path / "fleet.key"
    key.write_text("k" * 40)
    key.chmod(0o600)
    server = ServerProcess("--robots", "2", "--method", "beeclust")  # waits for a second robot
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    link = ("link.enabled=true", "link.bind=127.0.0.1", f"link.port={port}", f"link.key_file={key}")
    proc = agent(server.url, "early", tmp_path / "early", *link)
    try:
        server.wait_event("joined", id="early")
        assert wait_until(lambda: "link=127.0.0.1" in agent_log(tmp_path / "early"), 20)  # the link is open
        client = LinkClient(key.read_bytes().strip(), "pytest", tmp_path / "c.json")
        reply = client.request("127.0.0.1", port, "STATUS", 5.0, to="early")
        assert reply["ok"] and reply["state"] == "RUNNING", reply
        assert reply["hal"]["world"] == server.url and reply["hal"]["world_tick"] == -1
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(5) == 0
    finally:
        stop_all([proc])
        server.stop()


def test_the_world_refuses_a_robot_body_that_is_not_its_own(tmp_path: Path) -> None:
    server = ServerProcess("--robots", "1", "--method", "beeclust", "--duration", "5")
    try:
        cmd = [*tool("kobot-agent"), "--hal", "sim", "--speed", "max", "--set", f"hal.sim.world={server.url}"]
        p = subprocess.run(
            [*cmd, "--set", "robot.body.radius=0.08"], capture_output=True, text=True, timeout=60
        )
        one_line_exit_2(p, "robot.body", "is not the world's")
    finally:
        server.stop()
    assert to_dict(load_scenario("paper-static").robot)["radius"] == 0.06
