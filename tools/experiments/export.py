"""The raw results as CSV: one row per run (results.csv), one row per NAS window (series.csv)."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

from tools.experiments.grids import Experiment, Run

RUN_COLUMNS = (
    "nas_steady",
    "nas_tail_mean",
    "nas_mean",
    "nas_steady_before_change",
    "nas_steady_after_change",
    "nas_tail_mean_before_change",
    "nas_tail_mean_after_change",
    "actions",
    "mean_reward",
    "blocked_s",
    "stuck_s",
    "wall_seconds",
)
#: rounding to what the numbers mean: NAS and rewards to 4 decimals, seconds to milliseconds
DIGITS = {"actions": 0, "blocked_s": 3, "stuck_s": 3, "wall_seconds": 3}


def rounded(key: str, value: Any) -> Any:
    """A summary value as a CSV cell: numbers rounded (``DIGITS``, else 4 decimals), None empty."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return value
    return round(value, DIGITS.get(key, 4))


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
                for run in e.runs_of(c):
                    res = results.get(run)
                    if res is None:
                        continue
                    s = res["summary"]
                    tag = _tags(c.tags)
                    cells = (rounded(k, s.get(k)) for k in RUN_COLUMNS)
                    rows.writerow((e.name, tag, run.scenario, run.seed, run.duration, *cells))
                    for t, v in zip(res["nas"]["t"], res["nas"]["v"], strict=True):
                        series.writerow((e.name, tag, run.seed, t, rounded("nas", v)))
