"""The run lease (START {"lease_s": L}) and the STATUS fields the station's plots need.

A station that dies must never leave the robots running: the robots enforce the lease.  The
subprocess tests run a real ``kobot-agent`` with the link on 127.0.0.1 and a real client process
that renews the lease and is then killed with SIGKILL; the property test drives the runtime on a
fake clock over every lease the validator accepts.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from helpers import STALL_S, Lateness, free_port, wait_until
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.commands import STOP, MotionCommand
from hal.frames import CLEAR, Pose, SensorFrame
from kobot_agent.agent import Agent, RunState
from kobot_agent.config import load_config
from kobot_agent.link import LinkClient, Target, load_key
from kobot_agent.runtime import MAX_LEASE_S, Runtime, lease_from

pytestmark = pytest.mark.robot

KEY = b"lease-test-key-0123456789abcdef!"
ROBOT = "r1"
SPEED = 40.0  # robot time runs 40 times faster than the wall clock; the lease must not
TICK_S = 0.512

#: renews the lease like the station does (STATUS with lease_s), printing each reply's time
CLIENT = """
import json, sys, time
from kobot_agent.link import LinkClient, Target, load_key
key, port, lease, every, counter = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]), \
    sys.argv[5]
client = LinkClient(load_key(key), "station@test", counter)
target = [Target("127.0.0.1", port, "r1")]
command = "START"
while True:
    sent = time.monotonic()
    (reply,) = client.request_many(target, command, 2.0, args={"lease_s": lease})
    ok = isinstance(reply, dict)
    print(json.dumps({"sent": sent, "state": reply.get("state") if ok else str(reply),
                      "lease_remaining_s": reply.get("lease_remaining_s") if ok else None}), flush=True)
    command = "STATUS"
    time.sleep(every)
"""


# -- the validator and the runtime on a fake clock ---------------------------------------------


@given(
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(),
        st.integers(min_value=2**64),
        st.floats(allow_nan=True, allow_infinity=True),
        st.text(max_size=5),
        st.lists(st.integers(), max_size=2),
    )
)
def test_lease_s_is_a_positive_finite_number_of_seconds_up_to_an_hour(value: Any) -> None:
    try:
        lease = lease_from({"lease_s": value})
    except ValueError as exc:
        assert str(exc).startswith("lease_s: got ") and len(str(exc)) < 200
        assert not (
            isinstance(value, int | float) and not isinstance(value, bool) and 0 < value <= MAX_LEASE_S
        )
        return
    assert isinstance(value, int | float) and not isinstance(value, bool)
    assert lease == float(value) and 0 < lease <= MAX_LEASE_S and math.isfinite(lease)
    assert lease_from({}) is None


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


class SteppingBackend:
    """One frame per read, each ``dt`` s of the fake clock later; records what was driven."""

    def __init__(self, clock: Clock, dt: float) -> None:
        self.clock, self.dt = clock, dt
        self.driven: list[tuple[float, MotionCommand]] = []
        self.stops: list[float] = []

    def read(self) -> SensorFrame:
        self.clock.now += self.dt
        return SensorFrame(self.clock.now, (0.0,) * 4, 0.0, CLEAR, (), Pose(0.0, 0.0, 0.0))

    def drive(self, command: MotionCommand) -> None:
        self.driven.append((self.clock.now, command))

    def stop(self) -> None:
        self.stops.append(self.clock.now)

    def close(self) -> None:
        pass


def runtime_on(clock: Clock, dt: float) -> tuple[Runtime, SteppingBackend]:
    backend = SteppingBackend(clock, dt)
    agent = Agent(load_config(None, [("agent.autostart", False)]))
    return Runtime(backend, agent, np.random.default_rng(0), TICK_S, speed=None, clock=clock), backend


@settings(max_examples=60, deadline=None)
@given(
    lease=st.floats(min_value=1e-6, max_value=MAX_LEASE_S, exclude_min=False),
    ticks_per_lease=st.integers(min_value=1, max_value=200),
    jitter=st.floats(min_value=0.5, max_value=1.5),
)
def test_an_accepted_lease_runs_until_it_ends_and_stops_at_the_next_tick(
    lease: float, ticks_per_lease: int, jitter: float
) -> None:
    dt = lease / ticks_per_lease * jitter  # ticks of any length against the lease: at most ~300
    clock = Clock()
    runtime, backend = runtime_on(clock, dt)
    started = clock.now
    reply = runtime.handle("START", {"lease_s": lease})
    assert reply["state"] == "RUNNING" and reply["lease_remaining_s"] == pytest.approx(lease, abs=1e-3)
    ticks = math.ceil(lease / dt) + 3
    assert runtime.run(duration=ticks * dt) == 0
    stops = [t for t, command in backend.driven if command == STOP]
    moving = [t for t, command in backend.driven if command != STOP]
    end = started + lease
    # the controller drove every tick before the lease ran out, the first tick after it stopped
    assert all(t < end for t in moving) and len(moving) == sum(t < end for t, _ in backend.driven)
    assert stops and min(stops) >= end and min(stops) - end <= dt * (1 + 1e-9)
    assert backend.stops[0] == min(stops)  # motors off at once, not only by the zero command
    assert runtime.agent.state is RunState.STOPPED and runtime.lease_until is None
    assert runtime.lease_expiries == 1


def test_renewals_stop_and_bad_values() -> None:
    clock = Clock()
    runtime, _ = runtime_on(clock, 0.1)
    assert runtime.handle("STATUS", {"lease_s": 5})["lease_remaining_s"] is None  # no lease: none begun
    runtime.handle("START", {"lease_s": 5})
    clock.now += 4.0
    assert (
        runtime.handle("STATUS", {})["lease_remaining_s"] == 1.0
    )  # a request without lease_s renews nothing
    assert runtime.handle("STATUS", {"lease_s": 5})["lease_remaining_s"] == 5.0
    assert runtime.handle("START", {})["lease_remaining_s"] == 5.0  # START while running changes nothing
    bad = runtime.handle("STATUS", {"lease_s": -1})
    assert bad["ok"] is False and "lease_s" in bad["error"] and bad["state"] == "RUNNING"
    assert runtime.handle("START", {"lease_s": float("inf")})["ok"] is False
    clock.now += 6.0  # past the end: a renewal that comes too late renews nothing
    late = runtime.handle("STATUS", {"lease_s": 5})
    assert late["state"] == "STOPPED" and late["lease_remaining_s"] is None
    runtime.handle("START", {"lease_s": 5})
    stopped = runtime.handle("STOP", {"lease_s": "junk"})  # a STOP always stops, whatever it carries
    assert stopped["state"] == "STOPPED" and stopped["lease_remaining_s"] is None
    assert runtime.lease_expiries == 1


def test_status_carries_the_run_fields_from_the_start() -> None:
    clock = Clock()
    runtime, _ = runtime_on(clock, 0.1)
    body = runtime.handle("STATUS", {})
    for key in ("actions", "rewards", "trace_rows"):
        assert body[key] == 0
    for key in ("intensity", "last_reward", "epsilon", "lease_remaining_s"):
        assert body[key] is None
    assert body["waiting"] is False and "trace_error" not in body


# -- a real agent and a real station process ---------------------------------------------------


@pytest.fixture
def link(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "xdg"))
    key = tmp_path / "fleet.key"
    key.write_bytes(KEY)
    key.chmod(0o600)
    return {"key": key, "port": free_port(), "tmp": tmp_path}


def agent_config(link: dict[str, Any], **sections: dict) -> Path:
    cfg = {
        "robot": {"id": ROBOT},
        "agent": {"autostart": False, "status_every_s": 600},
        "controller": {"method": "rla"},
        "hal": {"backend": "sim", "sim": {"seed": 3}},
        "link": {"enabled": True, "bind": "127.0.0.1", "port": link["port"], "key_file": str(link["key"])},
        "state": {"dir": str(link["tmp"] / "state"), "save_every_s": 0.5},
    }
    for name, values in sections.items():
        cfg.setdefault(name, {}).update(values)
    path = link["tmp"] / "config.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.fixture
def station(link: dict[str, Any]) -> Iterator[Any]:
    """Starts the renewing client; every one it started is SIGKILLed at the end."""
    procs: list[subprocess.Popen] = []

    def start(lease: float, every: float) -> subprocess.Popen:
        argv = [sys.executable, "-c", CLIENT, str(link["key"]), str(link["port"]), str(lease), str(every)]
        proc = subprocess.Popen(
            [*argv, str(link["tmp"] / "station.counter.json")], stdout=subprocess.PIPE, text=True
        )
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.wait()


class Operator:
    """STATUS without a lease (renews nothing), from the test itself."""

    def __init__(self, link: dict[str, Any]) -> None:
        self.client = LinkClient(load_key(link["key"]), "operator@test", link["tmp"] / "op.counter.json")
        self.target = [Target("127.0.0.1", link["port"], ROBOT)]

    def status(self) -> dict[str, Any]:
        (reply,) = self.client.request_many(self.target, "STATUS", 2.0)
        assert isinstance(reply, dict), reply
        return reply


def start_agent(config: Path, *extra: str, log: Path) -> subprocess.Popen:
    argv = [sys.executable, "-m", "kobot_agent.cli", "--config", str(config), *extra]
    return subprocess.Popen(argv, stderr=log.open("w"), text=True)


def stop_agent(proc: subprocess.Popen) -> int:
    proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise


def renewals_then_kill(
    station: Any, operator: Operator, lease: float, every: float, hold_s: float
) -> tuple[float, list[dict]]:
    """Renew for ``hold_s`` (more than the lease), check the robot runs, SIGKILL the station.

    Returns the time the last renewal was sent and every reply the station printed.
    """
    proc = station(lease, every)
    replies: list[dict] = []
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        replies.append(json.loads(proc.stdout.readline()))
        if replies[-1]["sent"] - replies[0]["sent"] >= hold_s:
            break
    assert replies[0]["state"] == "RUNNING", replies[0]
    assert all(r["state"] == "RUNNING" and abs(r["lease_remaining_s"] - lease) < 0.1 for r in replies), (
        replies
    )
    assert operator.status()["state"] == "RUNNING"  # alive past the first lease, thanks to renewals
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return replies[-1]["sent"], replies


def expired_lines(log: Path) -> list[str]:
    return [line for line in log.read_text().splitlines() if "lease expired" in line]


def test_a_killed_station_leaves_the_robot_stopped_within_the_lease_and_one_tick(
    link: dict[str, Any], station: Any
) -> None:
    lease, every = 1.5, 0.25
    log = link["tmp"] / "agent.log"
    agent = start_agent(agent_config(link), "--speed", f"{SPEED:g}", log=log)
    try:
        operator = Operator(link)
        assert wait_until(lambda: _answers(operator), 20, every=0.1), log.read_text()
        with Lateness() as late:
            last_sent, _ = renewals_then_kill(station, operator, lease, every, hold_s=2.5 * lease)
            seen: list[tuple[float, dict]] = []

            def poll() -> bool:
                status = operator.status()
                seen.append((time.monotonic(), status))
                return status["state"] == "STOPPED"

            stopped = wait_until(poll, lease + 10, every=0.02)
        assert stopped, log.read_text()
        at, status = next((t, s) for t, s in seen if s["state"] == "STOPPED")
        running_until = max((t for t, s in seen if s["state"] == "RUNNING"), default=last_sent)
        assert running_until >= last_sent  # it was still running after the station died...
        assert at >= last_sent + lease  # ...never stopped before the lease ran out (wall time, at 40x)
        period = TICK_S / SPEED
        bound = lease + period + late.worst + STALL_S  # the poll's own 20 ms are inside STALL_S
        assert at - last_sent <= bound, (at - last_sent, bound)
        assert status["lease_remaining_s"] is None and status["waiting"] is False
        ticks = status["ticks"]
        assert wait_until(lambda: operator.status()["ticks"] > ticks + 5, 10)  # alive, ticking, stopped
        assert operator.status()["state"] == "STOPPED"
        code = stop_agent(agent)
    finally:
        if agent.poll() is None:
            agent.kill()
            agent.wait()
    text = log.read_text()
    lines = expired_lines(log)
    assert code == 0 and len(lines) == 1 and "WARNING" in lines[0], text[-3000:]
    past = float(re.search(r"\(([\d.]+) s past its end\)", lines[0]).group(1))
    assert past <= period + late.worst + STALL_S, lines[0]  # the robot's own count: the next tick
    assert "Traceback" not in text


def _answers(operator: Operator) -> bool:
    try:
        return operator.status()["state"] == "IDLE"
    except AssertionError:
        return False


@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a pty")
def test_lease_expiry_stops_the_real_motors_on_the_kobot_backend(link: dict[str, Any], station: Any) -> None:
    """The kobot backend on the emulated microcontroller: the wheels really stop when the lease ends."""
    pytest.importorskip("serial")
    from hal.kobot.mcu_emulator import McuEmulator, SensorValues

    floor, bright = [100] * 4, [900] * 4
    wheels: list[tuple[int, int]] = []
    log = link["tmp"] / "agent.log"
    lease = 1.5
    with McuEmulator(lambda: SensorValues(tuple(floor), 0, 0), lambda l, r: wheels.append((l, r))) as emu:
        kobot = {
            "serial": {"port": emu.path, "start_timeout_s": 3.0},
            "odometry": {"ticks_per_rev": 1000},
            "floor": {"floor": floor, "bright": bright},
            "camera": {"enabled": False},
        }
        config = agent_config(
            link, controller={"method": "beeclust"}, hal={"backend": "kobot", "kobot": kobot}
        )
        agent = start_agent(config, log=log)
        try:
            operator = Operator(link)
            assert wait_until(lambda: _answers(operator), 20, every=0.1), log.read_text()
            renewals_then_kill(station, operator, lease, 0.25, hold_s=2 * lease)
            assert any(l != 0 or r != 0 for l, r in wheels)  # it drove while the lease held
            assert wait_until(lambda: operator.status()["state"] == "STOPPED", lease + 10, every=0.05)
            count = len(wheels)
            assert wait_until(lambda: len(wheels) > count + 3, 5)  # commands keep coming: zeros
            assert emu.wheels == (0, 0) and set(wheels[count:]) == {(0, 0)}
            assert operator.status()["hal"]["wheels_mm_s"] == [0, 0]
            code = stop_agent(agent)
        finally:
            if agent.poll() is None:
                agent.kill()
                agent.wait()
    assert code == 0 and len(expired_lines(log)) == 1, log.read_text()[-3000:]
