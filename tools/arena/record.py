"""The run folder (``--out DIR``, docs/arena.md "The run folder"), written as the run goes.

- ``poses.csv``: ``t, robot, x, y, theta, tracked, body, seen_t``: one row per robot every
  ``poses_every_s`` of run time and at every NAS sample; x, y, theta are the pose last tracked
  (held while tracking is lost; empty before the first), ``seen_t`` when it was tracked;
- ``series.csv``: ``t, nas`` as kobot-sim's, then ``nas_self, tracked, counted, robots,
  nas_window, source_t, nas_truth``; an empty cell is a value that does not exist (no robot
  counted, no robot reporting its cue intensity, the window not yet full, no ``--truth``);
- ``events.jsonl``: one JSON object per event (start, stop, steady, tracking loss, robot faults,
  link errors, ...);
- ``summary.json``: at the end, kobot-sim's summary keys first, then the station's
  (:meth:`tools.arena.station.Station.summary`).

Everything is flushed at every STATUS round (once a second), so a station that loses power
leaves a folder readable up to then (summary.json is written only at a clean end).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

from hal.cliutil import csv_number, strict_json
from tools.arena.station import Event, NasSample, Station, StationObserver

POSES_COLUMNS = ("t", "robot", "x", "y", "theta", "tracked", "body", "seen_t")
SERIES_COLUMNS = (
    "t",
    "nas",
    "nas_self",
    "tracked",
    "counted",
    "robots",
    "nas_window",
    "source_t",
    "nas_truth",
)
FILES = ("poses.csv", "series.csv", "events.jsonl", "summary.json")


def csv_row(columns: Sequence[str], values: Sequence[Any]) -> str:
    """One CSV line, numbers rounded by the project's policy (hal.cliutil), None as an empty cell."""
    return (
        ",".join("" if v is None else csv_number(c, v) for c, v in zip(columns, values, strict=True)) + "\n"
    )


def out_dir_problem(path: Path, force: bool) -> str | None:
    """Why ``path`` cannot be a new run folder (None: it can): not empty without --force, not writable."""
    if path.exists() and not path.is_dir():
        return f"--out {path}: exists and is not a folder"
    if path.is_dir() and any(path.iterdir()) and not force:
        return f"--out {path}: not empty (a run folder is never overwritten; --force to replace its files)"
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".kobot-arena-probe"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        return f"--out {path}: not writable ({exc.strerror or exc})"
    return None


class RunFolder(StationObserver):
    """Writes the run folder from a station's notifications (module docstring)."""

    def __init__(self, path: str | os.PathLike[str], *, poses: bool = True) -> None:
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        for name in FILES:  # --force: a previous run's files never mix with this one's
            (self.path / name).unlink(missing_ok=True)
        self._poses: IO[str] | None = None
        if poses:
            self._poses = open(self.path / "poses.csv", "w", encoding="utf-8")  # noqa: SIM115
            self._poses.write(",".join(POSES_COLUMNS) + "\n")
        self._series = open(self.path / "series.csv", "w", encoding="utf-8")  # noqa: SIM115
        self._series.write(",".join(SERIES_COLUMNS) + "\n")
        self._events = open(self.path / "events.jsonl", "w", encoding="utf-8")  # noqa: SIM115
        self.summary: dict[str, Any] | None = None

    def on_poses(self, station: Station, t: float) -> None:
        if self._poses is None or self._poses.closed:
            return
        rel = station.rel
        lines = []
        for tr in station.tracks.values():
            seen = None if tr.seen is None else rel(tr.seen)
            values = (t, tr.robot.id, tr.x, tr.y, tr.theta, int(tr.tracked), tr.robot.body, seen)
            lines.append(csv_row(POSES_COLUMNS, values))
        self._poses.writelines(lines)

    def on_sample(self, station: Station, sample: NasSample) -> None:
        if self._series.closed:
            return
        values = (
            sample.t,
            sample.nas,
            sample.nas_self,
            sample.tracked,
            sample.counted,
            sample.robots,
            sample.nas_window,
            sample.t_source,
            sample.nas_truth,
        )
        self._series.write(csv_row(SERIES_COLUMNS, values))

    def on_event(self, station: Station, event: Event) -> None:
        if self._events.closed:
            return
        self._events.write(strict_json(event.as_dict()) + "\n")
        self._events.flush()

    def on_status(self, station: Station) -> None:
        self.flush()

    def flush(self) -> None:
        for fh in (self._poses, self._series, self._events):
            if fh is not None and not fh.closed:
                fh.flush()

    def write_summary(self, summary: dict[str, Any]) -> None:
        """summary.json as kobot-sim writes its own (strict JSON, indented, numbers rounded)."""
        self.summary = summary
        (self.path / "summary.json").write_text(strict_json(summary, indent=2) + "\n")

    def close(self) -> None:
        for fh in (self._poses, self._series, self._events):
            if fh is not None and not fh.closed:
                fh.close()
