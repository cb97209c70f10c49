"""A dress rehearsal for the station's tests: ``kobot-sim serve`` with its NatNet stream, N real
``kobot-agent`` processes joined to it (each with its own link, key and state directory, as
docs/rehearsal.md starts them) and ``kobot-arena`` runs against them.

Everything binds on 127.0.0.1: the world on port 0 (its URL from the ``listening`` event), the
agents' links and the NatNet data port on free ports picked here (their configs need numbers).
Every wait is bounded and :meth:`Rehearsal.close` kills whatever is left.
"""

from __future__ import annotations

import contextlib
import csv
import json
import queue
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import yaml
from helpers import free_port, wait_until
from world_rig import ServerProcess, agent, tool

from kobot_agent.link import LinkClient, Target

KEY = "0123456789abcdef0123456789abcdef"


def free_data_port() -> int:
    """A free UDP port whose neighbour below is free too (the NatNet command port: data port - 1)."""
    for _ in range(50):
        port = free_port()
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.bind(("127.0.0.1", port - 1))
        except OSError:
            continue
        return port
    raise AssertionError("no free pair of UDP ports on 127.0.0.1")


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def station_vs_truth(
    run: Path, truth: list[tuple[float, float]], interval_s: float = 10.0
) -> list[tuple[float, float, float]]:
    """(run t, station NAS, true NAS) per station sample; the truth's sample of the same 10 s slot.

    Both sample at the first tick at or after each multiple of ``interval_s`` of simulated time
    (the station with ``align_samples``, on the stream's timestamps); the station's frame is that
    tick's unless the 120 Hz stream sent no frame during it (a late world steps ticks back to
    back), and then the next tick's.
    """
    by_slot = {round(t / interval_s): nas for t, nas in truth}
    return [
        (float(r["t"]), float(r["nas"]), by_slot[round(float(r["source_t"]) / interval_s)])
        for r in read_csv(run / "series.csv")
        if r["nas"]
    ]


def exact_share(run: Path, truth: list[tuple[float, float]]) -> float:
    """The share of the station's samples taken on a frame of the truth sample's own tick."""
    times = {round(t, 3) for t, _ in truth}
    rows = [r for r in read_csv(run / "series.csv") if r["nas"]]
    return sum(round(float(r["source_t"]), 3) in times for r in rows) / len(rows)


class Rehearsal:
    """A world of ``robots`` slots (real-4 by default) and one kobot-agent per slot, all IDLE."""

    def __init__(
        self,
        tmp: Path,
        *,
        robots: int = 4,
        scenario: str = "real-4",
        method: str = "rla",
        seed: int = 2303,
        speed: float = 20,
        duration: float = 100_000,
        mocap: tuple[float, float] = (0.0, 0.0),
        group: str | None = None,
        world_args: tuple[str, ...] = (),
    ) -> None:
        """``mocap``: the stream's jitter (m) and dropout; ``group``: stream to that multicast group
        (on the loopback interface) instead of unicast to 127.0.0.1."""
        self.tmp = tmp
        self.key = tmp / "fleet.key"
        self.key.write_text(KEY)
        self.key.chmod(0o600)
        self.ids = [f"kobot-{k:02d}" for k in range(1, robots + 1)]
        self.mocap_port = free_data_port()
        self.group = group
        self.truth = tmp / "truth"
        config = tmp / "agent.yaml"
        printed = subprocess.run(
            [*tool("kobot-sim"), "serve", "--scenario", scenario, "--method", method, "--print-agent-config"],
            capture_output=True, text=True, timeout=60, check=True,
        )  # fmt: skip
        config.write_text(printed.stdout)
        self.agents: list[subprocess.Popen] = []
        self.server = ServerProcess(
            "--scenario", scenario, "--method", method, "--robots", str(robots), "--ids", ",".join(self.ids),
            "--speed", str(speed), "--seed", str(seed), "--duration", str(duration),
            "--mocap", f"natnet://{group or '127.0.0.1'}:{self.mocap_port}",
            "--mocap-noise-m", str(mocap[0]), "--mocap-dropout", str(mocap[1]),
            "--out", str(self.truth), *world_args,
        )  # fmt: skip
        self.robots: list[dict[str, Any]] = []
        #: the NatNet command port the server says it answers on (the data port - 1 here)
        self.command_port = self.server.events[0]["mocap"]["command_port"]
        try:
            for k, rid in enumerate(self.ids, 1):
                port = free_port()
                sets = ("agent.autostart=false", "link.enabled=true", "link.bind=127.0.0.1",
                        f"link.port={port}", f"link.key_file={self.key}")  # fmt: skip
                self.agents.append(agent(self.server.url, rid, self.state_dir(rid), *sets, config=config))
                self.robots.append({"id": rid, "host": "127.0.0.1", "link_port": port, "mocap_id": k})
            self.server.wait_event("started", timeout=60)
            self.client = LinkClient(KEY.encode(), "test@rehearsal")
            for r in self.robots:
                assert wait_until(lambda r=r: self.status(r["id"]), timeout=30), self.logs()
        except BaseException:
            self.close()
            raise
        self.inventory = tmp / "FLEET.yaml"
        self.inventory.write_text(yaml.safe_dump({"robots": self.robots}))

    def state_dir(self, rid: str) -> Path:
        return self.tmp / f"state-{rid}"

    def status(self, rid: str) -> dict[str, Any] | None:
        port = next(r["link_port"] for r in self.robots if r["id"] == rid)
        (reply,) = self.client.request_many([Target("127.0.0.1", port, rid)], "STATUS", 0.3)
        return reply if isinstance(reply, dict) and reply.get("ok") else None

    def states(self) -> list[str | None]:
        """Every robot's state from its STATUS (None: no good reply)."""
        return [(self.status(rid) or {}).get("state") for rid in self.ids]

    def source(self, version: str | None = None) -> str:
        """The station's URL for the stream; without ``version`` it asks the command port."""
        query = [f"version={version}"] if version else []
        if self.group is None:
            return f"natnet://127.0.0.1:{self.mocap_port}" + ("?" + "&".join(query) if query else "")
        query += ["server=127.0.0.1", "interface=127.0.0.1"]
        return f"natnet://{self.group}:{self.mocap_port}?" + "&".join(query)

    def arena_cmd(self, *args: str, out: str = "run", source: str | None = None) -> list[str]:
        """``kobot-arena run`` of this fleet on the stream (``source``: its URL, else negotiated)."""
        return [
            *tool_arena(), "run", "--inventory", str(self.inventory), "--key-file", str(self.key),
            "--counter-file", str(self.tmp / "counter.json"), "--source", source or self.source(),
            "--scenario", "real-4", "--set", "station.align_samples=true",
            "--out", str(self.tmp / out), "--quiet", "--json", *args,
        ]  # fmt: skip

    def arena(self, *args: str) -> Station:
        """``kobot-arena run`` of this fleet (``args`` added), its truth from the world's observer
        join (``--truth``), its output read as it comes."""
        cmd = [
            *tool_arena(), "run", "--inventory", str(self.inventory), "--key-file", str(self.key),
            "--counter-file", str(self.tmp / "counter.json"), "--source", self.source("4.1"),
            "--scenario", "real-4", "--set", "station.align_samples=true", "--truth", self.server.url, *args,
        ]  # fmt: skip
        return Station(cmd)

    def state_map(self) -> dict[str, str | None]:
        """Every robot's state by id (None: no good reply)."""
        return dict(zip(self.ids, self.states(), strict=True))

    def finish_world(self, timeout: float = 60.0) -> dict[str, Any]:
        """SIGTERM to the world (it writes the truth), then its summary; the agents end with it."""
        if self.server.proc.poll() is None:
            self.server.proc.send_signal(signal.SIGTERM)
        summary = self.server.finish(timeout)
        for proc in self.agents:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(20)
        return summary

    def truth_series(self) -> list[tuple[float, float]]:
        return [(float(r["t"]), float(r["nas"])) for r in read_csv(self.truth / "series.csv")]

    def logs(self) -> str:
        texts = []
        for rid in self.ids:
            path = self.state_dir(rid) / "agent.log"
            if path.exists():
                texts.append(f"--- {rid}\n" + path.read_text()[-1500:])
        return "\n".join(texts)

    def close(self) -> None:
        for proc in self.agents:
            if proc.poll() is None:
                proc.kill()
        self.server.stop()
        for proc in self.agents:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(10)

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


def tool_arena() -> list[str]:
    script = Path(sys.executable).parent / "kobot-arena"
    return [str(script)] if script.exists() else [sys.executable, "-m", "tools.arena"]


def last_json(text: str) -> dict[str, Any]:
    return json.loads(text.strip().splitlines()[-1])
