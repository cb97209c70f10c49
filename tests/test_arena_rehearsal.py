"""Issue 23's end-to-end acceptance, on one machine: the world server (issue 22, ``kobot-sim serve``)
with 4 real kobot-agent processes (real-4, RLA), tracked by kobot-arena over the server's NatNet
stream, started and stopped over the link; the station's NAS series against the server's ground
truth (mean absolute difference <= 0.01, steady NAS within 0.005), plain and with 2 mm of pose
jitter and 1 % dropout.

It skips, saying so, until ``kobot-sim serve`` exists (the world server lands on its own branch);
the flags used are the ones issue 22 names.  Slow (1800 simulated s at --speed 20: about 90 s
each): the lead runs it once both branches are in.
"""

from __future__ import annotations

import csv
import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from helpers import wait_until

from kobot_agent.link import LinkClient, Target

KEY = "0123456789abcdef0123456789abcdef"
UNTIL_S = 1800
SPEED = 20


def serve_available() -> bool:
    p = subprocess.run(
        [sys.executable, "-m", "sim_hal.cli", "serve", "--help"], capture_output=True, text=True, timeout=60
    )
    return p.returncode == 0 and "--mocap" in p.stdout


pytestmark = pytest.mark.skipif(
    not serve_available(), reason="kobot-sim serve (the world server, issue 22) is not in this tree yet"
)


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def read_series(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize("noise", [(0.0, 0.0), (0.002, 0.01)], ids=["plain", "2mm-jitter-1pct-dropout"])
def test_the_stations_nas_matches_the_world_servers_ground_truth(tmp_path: Path, monkeypatch, noise) -> None:
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "xdg"))
    key = tmp_path / "fleet.key"
    key.write_text(KEY)
    key.chmod(0o600)
    world, mocap = free_port(socket.SOCK_STREAM), free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "sim_hal.cli", "serve", "--scenario", "real-4", "--robots", "4",
         "--listen", f"127.0.0.1:{world}", "--speed", str(SPEED), "--seed", "2303",
         "--mocap", f"natnet://127.0.0.1:{mocap}", "--mocap-rate", "120",
         "--mocap-noise-m", str(noise[0]), "--mocap-dropout", str(noise[1]),
         "--out", str(tmp_path / "truth")],
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    agents: list[subprocess.Popen] = []
    robots = []
    try:
        listening = server.stderr.readline()  # the agents join a world that is there
        assert "listening on" in listening, listening + server.stderr.read()[-2000:]
        for k in range(1, 5):
            rid, port = f"kobot-{k:02d}", free_port()
            cfg = {
                "robot": {"id": rid},
                "agent": {"autostart": False, "status_every_s": 60},
                "controller": {"method": "rla"},
                "hal": {"backend": "sim", "sim": {"world": f"tcp://127.0.0.1:{world}"}},
                "link": {"enabled": True, "bind": "127.0.0.1", "port": port, "key_file": str(key)},
                "state": {"dir": str(tmp_path / f"state-{rid}")},
            }
            path = tmp_path / f"{rid}.yaml"
            path.write_text(yaml.safe_dump(cfg))
            agents.append(
                subprocess.Popen(
                    [sys.executable, "-m", "kobot_agent.cli", "--config", str(path)],
                    stderr=subprocess.DEVNULL,
                )
            )
            robots.append({"id": rid, "host": "127.0.0.1", "link_port": port, "mocap_id": k})
        client = LinkClient(KEY.encode(), "test@rehearsal")
        for r in robots:
            assert wait_until(
                lambda r=r: isinstance(
                    client.request_many([Target("127.0.0.1", r["link_port"], r["id"])], "STATUS", 0.3)[0],
                    dict,
                ),
                timeout=30,
            )
        inv = tmp_path / "FLEET.yaml"
        inv.write_text(yaml.safe_dump({"robots": robots}))
        run = subprocess.run(
            [sys.executable, "-m", "tools.arena", "run", "--inventory", str(inv), "--key-file", str(key),
             "--source", f"natnet://127.0.0.1:{mocap}?version=4.1", "--scenario", "real-4",
             "--until", str(UNTIL_S), "--set", "station.align_samples=true", "--out", str(tmp_path / "run"),
             "--quiet", "--json"],
            capture_output=True, text=True, timeout=UNTIL_S / SPEED * 3 + 120,
        )  # fmt: skip
        assert run.returncode == 0, run.stderr[-3000:]
    finally:
        for proc in [*agents, server]:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 20
        for proc in [*agents, server]:
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    summary = json.loads(run.stdout.strip().splitlines()[-1])
    assert summary["ended"] == "until" and summary["robots"] == 4
    station = read_series(tmp_path / "run" / "series.csv")
    truth = {
        round(float(r["t"]) / 10): float(r["nas"]) for r in read_series(tmp_path / "truth" / "series.csv")
    }
    pairs = [(float(r["nas"]), truth[round(float(r["source_t"]) / 10)]) for r in station if r["nas"]]
    assert len(pairs) >= UNTIL_S / 10 - 2
    mad = sum(abs(a - b) for a, b in pairs) / len(pairs)
    steady_station = sum(a for a, _ in pairs[-100:]) / len(pairs[-100:])
    steady_truth = sum(b for _, b in pairs[-100:]) / len(pairs[-100:])
    print(f"rehearsal {noise}: MAD {mad:.4f}, steady {steady_station:.4f} vs truth {steady_truth:.4f}")
    assert mad <= 0.01 and abs(steady_station - steady_truth) <= 0.005
