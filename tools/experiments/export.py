"""The raw results as CSV: one row per run (results.csv), one row per NAS window (series.csv)."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

from tools.experiments.grids import Experiment, Run

RUN_COLUMNS = (
    "nas_steady",
    "nas_mean",
    "nas_steady_before_change",
    "nas_steady_after_change",
    "actions",
    "mean_reward",
    "wall_seconds",
)


def _tags(cond_tags: tuple[tuple[str, Any], ...]) -> str:
    return ";".join(f"{k}={v}" for k, v in cond_tags)


def write_csv(out: Path, experiments: list[Experiment], results: dict[Run, dict[str, Any]]) -> None:
    """results.csv and series.csv under ``out``; a run shared by experiments appears under each."""
    with open(out / "results.csv", "w", newline="") as fr, open(out / "series.csv", "w", newline="") as fs:
        rows, series = csv.writer(fr), csv.writer(fs)
        rows.writerow(("experiment", "condition", "scenario", "seed", "duration", *RUN_COLUMNS))
        series.writerow(("experiment", "condition", "seed", "t", "nas"))
        for e in experiments:
            for c in e.conditions:
                for run in c.runs(e.trials):
                    res = results.get(run)
                    if res is None:
                        continue
                    s = res["summary"]
                    tag = _tags(c.tags)
                    rows.writerow(
                        (e.name, tag, run.scenario, run.seed, run.duration, *(s.get(k) for k in RUN_COLUMNS))
                    )
                    for t, v in zip(res["nas"]["t"], res["nas"]["v"], strict=True):
                        series.writerow((e.name, tag, run.seed, t, v))
