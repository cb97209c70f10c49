"""A dress rehearsal for the tests (docs/rehearsal.md): a world server streaming NatNet, N real
``kobot-agent`` processes joined to it with their links on 127.0.0.1, their inventory and key,
and ``kobot-arena`` runs against them.

Everything binds ephemeral ports on 127.0.0.1 (a UDP or TCP port for a process's command line is
bound to 0 and released at once) and every wait is bounded; :meth:`Rehearsal.close` kills what is
left.
"""

from __future__ import annotations

import contextlib
import queue
import socket
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import yaml
from helpers import wait_until
from world_rig import ServerProcess, agent, stop_all

from kobot_agent.link import LinkClient, Target

KEY = "0123456789abcdef0123456789abcdef"


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Rehearsal:
    """``kobot-sim serve`` (real time at ``speed``, NatNet out) and ``robots`` agents, IDLE until started."""

    def __init__(
        self,
        tmp: Path,
        *,
        robots: int = 4,
        scenario: str = "real-4",
        method: str = "rla",
        speed: float = 20.0,
        seed: int = 2404,
        mocap_args: tuple[str, ...] = (),
    ) -> None:
        self.tmp = tmp
        self.key = tmp / "fleet.key"
        self.key.write_text(KEY)
        self.key.chmod(0o600)
        self.mocap_port = free_port()
        self.ids = [f"kobot-{k:02d}" for k in range(1, robots + 1)]
        # --ids: robot k holds slot k (its rigid body k, the inventory's mocap_id), whatever the join order
        self.world = ServerProcess(
            "--scenario", scenario, "--robots", str(robots), "--method", method, "--speed", str(speed),
            "--seed", str(seed), "--mocap", f"natnet://127.0.0.1:{self.mocap_port}", *mocap_args,
            "--ids", ",".join(self.ids), "--out", str(tmp / "truth"),
        )  # fmt: skip
        self.ports: dict[str, int] = {}
        self.agents: list[subprocess.Popen] = []
        self.client = LinkClient(KEY.encode(), "test@rehearsal")
        try:
            for rid in self.ids:
                port = free_port()
                self.ports[rid] = port
                self.agents.append(
                    agent(
                        self.world.url, rid, tmp / rid, "agent.autostart=false",
                        f"controller.method={method}", "link.enabled=true", "link.bind=127.0.0.1",
                        f"link.port={port}", f"link.key_file={self.key}", "agent.status_every_s=600",
                    )
                )  # fmt: skip
            for rid in self.ids:
                assert wait_until(lambda rid=rid: self.status(rid) is not None, 60.0, 0.1), f"{rid} is silent"
        except BaseException:
            self.close()
            raise
        self.inventory = tmp / "FLEET.yaml"
        self.inventory.write_text(
            yaml.safe_dump(
                {
                    "robots": [
                        {"id": rid, "host": "127.0.0.1", "link_port": self.ports[rid], "mocap_id": k + 1}
                        for k, rid in enumerate(self.ids)
                    ]
                }
            )
        )

    def status(self, rid: str) -> dict[str, Any] | None:
        """The agent's STATUS reply, asked by this test (its own sender), or None."""
        (reply,) = self.client.request_many([Target("127.0.0.1", self.ports[rid], rid)], "STATUS", 0.3)
        return reply if isinstance(reply, dict) and reply.get("ok") else None

    def states(self) -> dict[str, str | None]:
        return {rid: (s or {}).get("state") for rid in self.ids for s in [self.status(rid)]}

    def arena(self, *args: str) -> Station:
        """``kobot-arena run`` against this rehearsal (``args`` added), its output read as it comes."""
        cmd = [
            sys.executable, "-m", "tools.arena", "run", "--inventory", str(self.inventory),
            "--key-file", str(self.key), "--counter-file", str(self.tmp / "station.counter.json"),
            "--source", f"natnet://127.0.0.1:{self.mocap_port}?version=4.1", "--scenario", "real-4",
            "--set", "station.align_samples=true", "--truth", self.world.url, *args,
        ]  # fmt: skip
        return Station(cmd)

    def close(self) -> None:
        stop_all(self.agents)
        self.world.stop()

    def __enter__(self) -> Rehearsal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Station:
    """A ``kobot-arena`` process: its stdout lines as they come, stderr kept."""

    def __init__(self, cmd: list[str]) -> None:
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: queue.Queue[str] = queue.Queue()
        self.out: list[str] = []
        self.err: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()
        threading.Thread(target=self._read_err, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.out.append(line)
            self.lines.put(line)

    def _read_err(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.err.append(line)

    def line_with(self, needle: str, timeout: float) -> str:
        """The first stdout line holding ``needle`` (from now on), within ``timeout`` s."""
        deadline = threading.Event()
        timer = threading.Timer(timeout, deadline.set)
        timer.start()
        try:
            while not deadline.is_set():
                try:
                    line = self.lines.get(timeout=0.2)
                except queue.Empty:
                    if self.proc.poll() is not None and self.lines.empty():
                        break
                    continue
                if needle in line:
                    return line.strip()
        finally:
            timer.cancel()
        raise AssertionError(f"no {needle!r} on the station's stdout: {self.stderr()[-3000:]}")

    def operator_url(self, timeout: float = 60.0) -> str:
        return self.line_with("operator page", timeout).rsplit(" ", 1)[-1]

    def stderr(self) -> str:
        return "".join(self.err)

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(10)
