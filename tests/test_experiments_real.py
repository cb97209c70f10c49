"""kobot-experiments real RUN_DIR...: kobot-arena run folders reported beside simulated runs of the same
preset and duration, with the report's bootstrap statistics and the paper's real-robot values."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import one_line_exit_2

from sim_hal.record import record
from sim_hal.scenario import load_scenario
from sim_hal.swarm import Swarm
from tools.arena.config import StationConfig
from tools.arena.record import RunFolder
from tools.arena.sources import PoseFrame, TrackedPose
from tools.arena.station import ArenaRobot, Station
from tools.experiments import cli
from tools.experiments.claims import PAPER_REAL


def station_run(out: Path, method: str, seed: int, duration: float = 1500.0) -> None:
    """A run folder as kobot-arena writes it, the poses being a simulated swarm's (a rehearsal)."""
    scenario = load_scenario("real-4", [("controller.method", method)])
    rec = record(Swarm(scenario, seed), duration + 10.0, every=1.0)
    robots = [ArenaRobot(f"kobot-{k + 1:02d}", k + 1) for k in range(scenario.robots)]
    station = Station.for_scenario(robots, scenario, StationConfig(), duration)
    station.until = duration
    folder = RunFolder(out)
    station.observers.append(folder)
    station.begin()
    for sample in rec.samples:
        bodies = tuple(
            TrackedPose(k + 1, x, y, th, True)
            for k, (x, y, th) in enumerate(zip(sample.x, sample.y, sample.theta, strict=True))
        )
        station.on_frame(PoseFrame(sample.t, 0.0, bodies))
        if station.ended:
            break
    station.on_statuses([(r.id, {"ok": True, "state": "STOPPED", "method": method}) for r in robots], 0.0)
    folder.write_summary(station.summary())
    folder.close()


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("real")
    out = []
    for method in ("beeclust", "lba", "rla"):
        for seed in (70, 71):
            path = root / f"{method}-{seed}"
            station_run(path, method, seed)
            out.append(path)
    return out


def test_real_runs_are_reported_beside_the_simulation_and_the_paper(runs, tmp_path, capsys) -> None:
    out = tmp_path / "report"
    code = cli.main(["real", *map(str, runs), "--out", str(out), "--trials", "3", "--workers", "1"])
    assert code == 0
    text = (out / "REAL.md").read_text()
    for path in runs:
        assert f"| {path.name} | real-4 |" in text
    for method, value in PAPER_REAL["real-4"].items():
        assert f"real-4, {method} |" in text and f"| {value:.2f} |" in text
    assert (
        "## Steady NAS" in text and "## Tail mean" in text and "BEECLUST < LBA < RLA on the real runs" in text
    )
    assert (out / "fig14_real_runs.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    doc = json.loads((out / "real.json").read_text())
    rows = [r for r in doc["rows"] if r["reading"] == "steady NAS"]
    assert {r["method"] for r in rows} == {"beeclust", "lba", "rla-cyclical"}
    assert all(r["real_n"] == 2 and r["sim_n"] == 3 and r["duration"] == 1500.0 for r in rows)
    # two real runs are below the report's five-trial floor for a verdict (tools/experiments/bootstrap.py)
    assert all(r["near_sim"] == "too few trials" for r in rows)
    again = cli.main(["real", *map(str, runs), "--out", str(out), "--trials", "3", "--workers", "1"])
    assert again == 0 and "0 computed" in (out / "REAL.md").read_text()


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tools.experiments.cli", *args], capture_output=True, text=True, timeout=60
    )


def test_a_folder_that_is_not_a_run_is_one_line_exit_2(tmp_path: Path) -> None:
    one_line_exit_2(run_cli("real", str(tmp_path), "--out", str(tmp_path / "o")), "no summary.json")
    (tmp_path / "summary.json").write_text(json.dumps({"scenario": "real-4"}))
    one_line_exit_2(run_cli("real", str(tmp_path), "--out", str(tmp_path / "o")), "no method")


def test_run_folders_go_with_real_only(tmp_path: Path) -> None:
    one_line_exit_2(run_cli("noise", str(tmp_path)), "only 'real' takes run folders")
