"""The raw results as CSV: one row per run (results.csv), one row per NAS window (series.csv).

Each condition key (``method``, ``noise``, ``period``, ``amp``, ``sigma``, ``fov``: the tags of
the grids' conditions) has a column of its own, empty where a condition does not set it, so a
spreadsheet or ``pandas.read_csv`` filters on it directly.
"""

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
    "wall_seconds",
)
#: rounding to what the numbers mean: NAS and rewards to 4 decimals, seconds to milliseconds
DIGITS = {"actions": 0, "blocked_s": 3, "wall_seconds": 3}


def rounded(key: str, value: Any) -> Any:
    """A summary value as a CSV cell: numbers rounded (``DIGITS``, else 4 decimals), None empty."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return value
    return round(value, DIGITS.get(key, 4))


def condition_keys(experiments: list[Experiment]) -> list[str]:
    """Every condition tag of these experiments, in first-seen order (``scenario`` has its own column)."""
    keys: dict[str, None] = {}
    for e in experiments:
        for c in e.conditions:
            keys.update((k, None) for k, _ in c.tags if k != "scenario")
    return list(keys)


def write_csv(out: Path, experiments: list[Experiment], results: dict[Run, dict[str, Any]]) -> None:
    """results.csv and series.csv under ``out``; a run shared by experiments appears under each."""
    keys = condition_keys(experiments)
    with open(out / "results.csv", "w", newline="") as fr, open(out / "series.csv", "w", newline="") as fs:
        rows, series = csv.writer(fr), csv.writer(fs)
        rows.writerow(("experiment", *keys, "scenario", "seed", "duration", *RUN_COLUMNS))
        series.writerow(("experiment", *keys, "scenario", "seed", "t", "nas"))
        for e in experiments:
            for c in e.conditions:
                tags = dict(c.tags)
                cond = [tags.get(k, "") for k in keys]
                for run in e.runs_of(c):
                    res = results.get(run)
                    if res is None:
                        continue
                    s = res["summary"]
                    cells = (rounded(k, s.get(k)) for k in RUN_COLUMNS)
                    rows.writerow((e.name, *cond, run.scenario, run.seed, run.duration, *cells))
                    for t, v in zip(res["nas"]["t"], res["nas"]["v"], strict=True):
                        series.writerow((e.name, *cond, run.scenario, run.seed, t, rounded("nas", v)))
