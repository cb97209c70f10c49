"""A world server and its robots for the tests: in-process (threads) or as real processes.

Everything binds ephemeral ports on 127.0.0.1 and stops by itself (every wait is bounded).
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from hal.config import to_dict
from kobot_agent.controller import make_controller
from sim_hal.recorder import Recorder
from sim_hal.scenario import Scenario
from sim_hal.serve.client import RunEnded, WorldClient, WorldGone
from sim_hal.serve.server import WorldServer

BIN = Path(sys.executable).parent


def tool(name: str) -> list[str]:
    script = BIN / name
    modules = {"kobot-sim": "sim_hal.cli", "kobot-agent": "kobot_agent.cli", "kobot-hil": "sim_hal.hil"}
    return [str(script)] if script.exists() else [sys.executable, "-m", modules[name]]


class ServerThread:
    """A WorldServer serving in a thread of this process; ``summary`` once it is done."""

    def __init__(self, scenario: Scenario, seed: int, **kwargs: Any) -> None:
        self.server = WorldServer(scenario, seed, **kwargs)
        self.url = self.server.url
        self.summary: dict[str, Any] | None = None
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._serve, name="world-server", daemon=True)

    def _serve(self) -> None:
        try:
            self.summary = self.server.serve()
        except BaseException as exc:  # surfaced by join()
            self.error = exc

    def __enter__(self) -> ServerThread:
        self.thread.start()
        return self

    def join(self, timeout: float = 60.0) -> dict[str, Any]:
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "the world server did not finish in time"
        if self.error is not None:
            raise self.error
        assert self.summary is not None
        return self.summary

    def __exit__(self, *exc: object) -> None:
        if self.thread.is_alive():
            self.server.request_stop("test over")
            self.thread.join(10.0)


class ThreadRobot:
    """A robot in a thread: the controller a kobot-agent runs, seeded from the welcome, on the
    frames the world sends (what an agent does, without the process)."""

    def __init__(self, url: str, robot_id: str, scenario: Scenario, answer: Any = None) -> None:
        body = to_dict(scenario.robot)
        self.client = WorldClient(url, kind="agent", robot_id=robot_id, tick_s=scenario.dt, body=body)
        welcome = self.client.welcome
        self.slot = welcome["slot"]
        from hal.config import build
        from kobot_agent.params import ControllerParams

        params = build(ControllerParams, welcome["controller"], "controller.")
        self.recorder = Recorder()
        self.controller = make_controller(params, scenario.robot, scenario.dt, observer=self.recorder)
        seed = welcome["seed"]
        self.rng = np.random.default_rng(
            np.random.SeedSequence(seed["entropy"], spawn_key=tuple(seed["spawn_key"]))
        )
        #: called with (tick, frame) before answering; return False to skip answering that frame
        self.answer = answer
        self.ended: str | None = None
        self.frames: list[tuple[int, Any]] = []
        self.thread = threading.Thread(target=self._run, name=f"robot-{robot_id}", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        tick = -1
        try:
            while True:
                got = self.client.next_frame(tick)
                if got is None:
                    continue
                tick = got.tick
                self.frames.append((tick, got.frame))
                if self.answer is not None and not self.answer(tick, got.frame):
                    continue
                self.client.send(tick, self.controller.step(got.frame, got.frame.t, self.rng))
        except RunEnded as exc:
            self.ended = str(exc)
        except WorldGone as exc:
            self.ended = f"gone: {exc}"
        finally:
            self.client.close()

    def leave(self) -> None:
        """Drop the connection (a killed process)."""
        with contextlib.suppress(OSError):
            self.client.sock.shutdown(2)
        self.client.interrupt()

    def join(self, timeout: float = 60.0) -> None:
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "a robot thread did not end"


# -- real processes ---------------------------------------------------------------------------------


class ServerProcess:
    """``kobot-sim serve --json --listen 127.0.0.1:0 ...``: its URL from the listening event, its events."""

    def __init__(self, *args: str, cwd: Path | None = None) -> None:
        cmd = [*tool("kobot-sim"), "serve", "--listen", "127.0.0.1:0", "--json", "--quiet", *args]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd)
        self.lines: queue.Queue[str] = queue.Queue()
        self.events: list[dict[str, Any]] = []
        threading.Thread(target=self._read, daemon=True).start()
        first = self.next_event(20.0)
        assert first is not None and first["event"] == "listening", self.stderr()
        self.url: str = first["url"]

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line)
        self.lines.put("")

    def next_event(self, timeout: float) -> dict[str, Any] | None:
        try:
            line = self.lines.get(timeout=timeout)
        except queue.Empty:
            return None
        if not line:
            return None
        event = json.loads(line)
        self.events.append(event)
        return event

    def wait_event(self, name: str, timeout: float = 20.0, **fields: Any) -> dict[str, Any]:
        """The first event ``name`` (with these fields) from now on."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            event = self.next_event(deadline - time.monotonic())
            if event is None:
                break
            if event.get("event") == name and all(event.get(k) == v for k, v in fields.items()):
                return event
        raise AssertionError(
            f"no {name} {fields} event within {timeout} s: {self.events[-5:]} {self.stderr()}"
        )

    def finish(self, timeout: float = 60.0) -> dict[str, Any]:
        """Wait for the end; the summary (the last line)."""
        self.proc.wait(timeout)
        summary = None
        while (event := self.next_event(2.0)) is not None:
            summary = event
        assert self.proc.returncode == 0, self.stderr()
        assert summary is not None and "nas_steady" in summary, self.events[-3:]
        return summary

    def stderr(self) -> str:
        if self.proc.poll() is None:
            return "(running)"
        assert self.proc.stderr is not None
        return self.proc.stderr.read()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


def agent(
    url: str,
    robot_id: str,
    state_dir: Path,
    *sets: str,
    config: Path | None = None,
    args: tuple[str, ...] = (),
) -> subprocess.Popen:
    """A real ``kobot-agent --hal sim`` joined to the world at ``url``, logging to its state dir."""
    state_dir.mkdir(parents=True, exist_ok=True)
    cmd = [
        *tool("kobot-agent"),
        "--hal",
        "sim",
        "--speed",
        "max",
        *(("--config", str(config)) if config else ()),
    ]
    for s in (f"hal.sim.world={url}", f"robot.id={robot_id}", f"state.dir={state_dir}", *sets):
        cmd += ["--set", s]
    log = open(state_dir / "agent.log", "ab")  # noqa: SIM115  (closed with the process's end)
    proc = subprocess.Popen(
        [*cmd, *args], stdout=log, stderr=log, env={**os.environ, "PYTHONUNBUFFERED": "1"}
    )
    log.close()
    return proc


def agent_log(state_dir: Path) -> str:
    return (state_dir / "agent.log").read_text()


def stop_all(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
    for p in procs:
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(10)
