"""docs/rehearsal.md, run as written: a world server, three real agents and kobot-fleet on 127.0.0.1.

The page's shell blocks (up to its deploy section, which tests/test_deploy.py runs against sshd
on loopback) are one script; only the ports block is replaced, by free ports picked here.
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
from pathlib import Path

from helpers import free_port

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "rehearsal.md"
BIN = Path(sys.executable).parent


def shell_blocks(text: str) -> list[str]:
    return re.findall(r"```sh\n(.*?)```", text, re.S)


def free_data_port() -> int:
    """A free UDP port whose neighbour below (the NatNet command port) is free too."""
    for _ in range(50):
        port = free_port(socket.SOCK_DGRAM)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port - 1))
            except OSError:
                continue
        return port
    raise AssertionError("no free pair of UDP ports")


def test_the_rehearsal_page_runs_as_written(tmp_path: Path) -> None:
    text = DOC.read_text()
    one_machine = text.split("## Deploying to the same robots")[0]
    blocks = shell_blocks(one_machine)
    assert blocks[0].startswith("WORLD_PORT=") and "LINK_PORTS=" in blocks[0] and "MOCAP_PORT=" in blocks[0]
    links = " ".join(str(free_port(socket.SOCK_DGRAM)) for _ in range(3))
    ports = (
        f'WORLD_PORT={free_port(socket.SOCK_STREAM)}\nLINK_PORTS="{links}"\nMOCAP_PORT={free_data_port()}\n'
    )
    script = "set -euo pipefail\n" + ports + "".join(blocks[1:])
    env = {
        **os.environ,
        "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}",
        "XDG_STATE_HOME": str(tmp_path / "xdg"),
    }
    p = subprocess.run(
        ["bash", "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=150
    )
    here = tmp_path / "rehearsal"
    logs = {f.name: f.read_text() for f in here.glob("*.log")}
    assert p.returncode == 0, (p.stdout[-2000:], p.stderr[-2000:], logs)
    # the fleet saw three IDLE robots, then three RUNNING ones on the world's slots
    assert p.stdout.count("IDLE") >= 3
    running = json.loads((here / "running.json").read_text().strip().splitlines()[-1])
    assert sorted((r["robot"], r["state"], r["ok"]) for r in running) == [
        (f"kobot-0{i}", "RUNNING", True) for i in (1, 2, 3)
    ]
    assert {r["hal"]["slot"] for r in running} == {1, 2, 3}
    # the station ran the stopped robots again for 60 s of the world's time, tracked on its stream
    run = json.loads((here / "run.json").read_text().strip().splitlines()[-1])
    assert (
        run["ended"] == "until" and run["robots"] == 3 and run["source_info"]["server"]["app"] == "kobot-sim"
    )
    assert all(run["tracking"]["robots"][f"kobot-0{i}"]["frames_tracked"] > 0 for i in (1, 2, 3))
    after = json.loads((here / "after.json").read_text().strip().splitlines()[-1])
    assert sorted(r["state"] for r in after) == ["STOPPED"] * 3
    # the truth: kobot-sim's files plus series.csv, the id map, a clean stop
    truth = here / "truth"
    summary = json.loads((truth / "summary.json").read_text())
    assert sorted(summary["id_map"]) == ["kobot-01", "kobot-02", "kobot-03"]
    assert summary["ended"] == "stopped by SIGTERM" and summary["late_commands"] < summary["ticks"]
    assert (truth / "series.csv").read_text().startswith("t,nas,robots_in_world,connected,")
    assert (truth / "nas.csv").exists() and (truth / "world.json").exists()
    for i in (1, 2, 3):  # each robot stopped cleanly and kept what it learned
        log = logs[f"kobot-0{i}.log"]
        assert "Traceback" not in log and " ERROR " not in log, log
        assert "exit 0" in log.splitlines()[-1], log
        assert (here / f"kobot-0{i}" / "state.json").exists()
