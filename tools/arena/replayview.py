"""``kobot-arena replay DIR --web HOST:PORT``: a recorded run in the live page, with a time slider.

:class:`ReplayIndex` observes the replay's station (tools/arena/run.py ``replay_folder``) and
keeps every pose record it replays (poses.csv's rows: every ``poses_every_s`` and at every NAS
sample) with the NAS of those poses; :meth:`ReplayIndex.seek` answers the page's slider with the
update at a time t: the poses recorded at or before t, their NAS, the recorded robots' states
(from events.jsonl), the steady-state time once t has passed it.  The scene carries the whole
series (the replay's NAS and self-reported NAS, and the recorded ``nas_truth`` of a rehearsal)
for the chart.  The page is read-only: a replay steers nothing.
"""

from __future__ import annotations

import bisect
import csv
import json
import signal
import sys
import time
from array import array
from pathlib import Path
from typing import Any

from tools.arena.station import Station, StationObserver
from tools.arena.web import messages

#: the recorded events a page gets (the web view keeps this many for late pages)
EVENTS = 200
#: event kinds that say what state a robot is in from then on
STATE_OF = {"start": "RUNNING", "stop": "STOPPED"}


class ReplayIndex(StationObserver):
    """Every pose record of a replay, by time, for the page's slider (module docstring)."""

    def __init__(self, station: Station) -> None:
        self.station = station
        self.ids = [r.id for r in station.robots]
        self.times = array("d")
        self.nas = array("d")  # NaN: no robot counted
        self._x = [array("d") for _ in self.ids]
        self._y = [array("d") for _ in self.ids]
        self._theta = [array("d") for _ in self.ids]
        self._tracked = [bytearray() for _ in self.ids]
        self.states: dict[str, list[tuple[float, str]]] = {}
        self.methods: dict[str, str | None] = {}
        self.truth: dict[float, float] = {}
        self._sample_t: list[float] = []

    def on_poses(self, station: Station, t: float) -> None:
        self.times.append(t)
        value = station.nas_now()
        self.nas.append(float("nan") if value is None else value)
        tracks = {tr.robot.id: tr for tr in station.tracks.values()}
        for k, rid in enumerate(self.ids):
            tr = tracks.get(rid)
            have = tr is not None and tr.x is not None
            self._x[k].append(tr.x if have else float("nan"))  # type: ignore[union-attr,arg-type]
            self._y[k].append(tr.y if have else float("nan"))  # type: ignore[union-attr,arg-type]
            self._theta[k].append(tr.theta if have else 0.0)  # type: ignore[union-attr,arg-type]
            self._tracked[k].append(1 if have and tr.tracked else 0)  # type: ignore[union-attr]

    @property
    def end(self) -> float:
        return max(self.station.t, self.times[-1] if self.times else 0.0)

    def load_recorded(self, folder: Path, recorded: dict[str, Any]) -> list[dict[str, Any]]:
        """The run folder's own record: states from events.jsonl, methods from summary.json, the
        rehearsal's ``nas_truth`` from series.csv; the events for the page's log (the last 200)."""
        status = recorded.get("robots_status") or {}
        self.methods = {rid: (status.get(rid) or {}).get("method") for rid in self.ids}
        events: list[dict[str, Any]] = []
        log = folder / "events.jsonl"
        if log.is_file():
            for line in log.read_text(encoding="utf-8").splitlines():
                try:
                    e = json.loads(line)
                except ValueError:
                    continue
                if not isinstance(e, dict):
                    continue
                t, robot, kind = e.get("t"), e.get("robot"), str(e.get("kind"))
                state = e.get("state") if kind in ("robot_state", "robot_fault") else STATE_OF.get(kind)
                if robot in self.ids and isinstance(t, int | float) and isinstance(state, str):
                    self.states.setdefault(robot, []).append((float(t), state))
                events.append(messages.event(t, kind, str(e.get("message", "")), robot))
        series = folder / "series.csv"
        if series.is_file():
            with open(series, encoding="utf-8", newline="") as fh:
                for row in csv.DictReader(fh):
                    if row.get("nas_truth"):
                        try:
                            self.truth[round(float(row["t"]), 3)] = float(row["nas_truth"])
                        except (KeyError, ValueError):
                            continue
        return events[-EVENTS:]

    def series(self) -> dict[str, list[float | None]]:
        """The whole NAS series for the chart: the replay's, and the recorded truth where there is one."""
        samples = self.station.samples
        return {
            "t": [s.t for s in samples],
            "nas": [s.nas for s in samples],
            "nas_self": [s.nas_self for s in samples],
            "nas_truth": [self.truth.get(round(s.t, 3)) for s in samples],
        }

    def seek(self, t: float) -> dict[str, Any]:
        """The update at time ``t``: the last pose record at or before it (the first, before any)."""
        if not self.times:
            return messages.update(t, [])
        i = max(0, bisect.bisect_right(self.times, t) - 1)
        at = self.times[i]
        poses, rows = [], []
        for k, rid in enumerate(self.ids):
            x, y = self._x[k][i], self._y[k][i]
            tracked = bool(self._tracked[k][i])
            if x == x:  # not NaN: a pose was tracked by then
                poses.append(messages.pose(rid, x, y, self._theta[k][i], tracked))
            rows.append(
                messages.robot_row(
                    rid, method=self.methods.get(rid), state=self._state(rid, at), tracked=tracked
                )
            )
        samples = self.station.samples
        if len(self._sample_t) != len(samples):
            self._sample_t = [s.t for s in samples]
        j = bisect.bisect_right(self._sample_t, at) - 1
        last = samples[j] if j >= 0 else None
        steady = self.station.t_steady
        nas = self.nas[i]
        return messages.update(
            at,
            poses,
            nas=None if nas != nas else nas,
            nas_self=last.nas_self if last else None,
            nas_truth=self.truth.get(round(last.t, 3)) if last else None,
            t_steady=steady if steady is not None and at >= steady else None,
            cue={"x": self.station.cue_start[0], "y": self.station.cue_start[1]}
            if self.station.move is None or at < self.station.move[2]
            else {"x": self.station.move[0], "y": self.station.move[1]},
            robots=rows,
        )

    def _state(self, rid: str, t: float) -> str | None:
        changes = self.states.get(rid) or []
        state = None
        for when, what in changes:
            if when > t:
                break
            state = what
        return state


def serve_replay(
    views: list[Any], prog: str, index: ReplayIndex, scenario: Any, path: Path, recorded: dict[str, Any]
) -> int:
    """Serve the replay in ``views`` (opened by the caller) until Ctrl-C or SIGTERM (exit 0)."""
    from tools.arena.run import Signals

    events = index.load_recorded(path if path.is_dir() else path.parent, recorded)
    for view in views:
        view.set_replay(index.seek)
        view.publish_scene(
            messages.scene_from_scenario(
                scenario,
                index.ids,
                "replay",
                duration=index.end,
                control=False,
                series=index.series(),
                robot_radius=scenario.robot.radius,
                title=f"replay of {path}",
            )
        )
        for e in events:
            view.event(e)
        view.publish(index.seek(0.0))
    print(
        f"{prog}: serving the replay ({index.end:.0f} s, {len(index.times)} pose records); Ctrl-C ends it",
        file=sys.stderr,
        flush=True,
    )
    with Signals() as signals:
        while signals.caught is None:
            time.sleep(0.2)
    for view in views:
        view.close()
    return 0 if signals.caught in (signal.SIGINT, signal.SIGTERM) else 128 + int(signals.caught)
