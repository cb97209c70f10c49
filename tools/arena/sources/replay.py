"""A recorded ``poses.csv`` (or a ``kobot-sim --trajectory`` CSV) replayed frame by frame.

``replay:FILE[?speed=X]``: rows with the same ``t`` are one frame, in file order; without
``speed`` the frames come as fast as they are read (an offline replay), with ``speed=X`` they are
paced at X times the recorded time (``speed=1``: as recorded).

Columns (docs/arena.md, "The run folder"): ``t, robot, x, y, theta`` are required; ``tracked``
(0/1, default 1), ``body`` (the rigid-body id) and ``seen_t`` (when that pose was last tracked)
are read when present, and anything else (a trajectory's ``state``) is ignored.  A row's body id is
its ``body`` column; without one, an integer ``robot`` k is body k + 1 (kobot-sim's 0-based robot
index; the world server's rigid bodies are the 1-based slots), and any other label is numbered
1, 2, ... in the order the labels first appear.  Rows that cannot be read are skipped and counted
(``bad_rows``); time going backwards ends a frame there and is counted too (``out_of_order``).
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Collection, Iterator
from pathlib import Path
from typing import Any

from tools.arena.sources import PoseFrame, SourceError, TrackedPose

REQUIRED = ("t", "robot", "x", "y", "theta")


class ReplaySource:
    """Frames from a poses CSV; ``read`` returns None once the file is done (``ended`` is then True)."""

    def __init__(self, spec: str, *, bodies: Collection[int] | None = None) -> None:
        path, _, query = spec.partition("?")
        self.speed: float | None = None
        if query:
            key, _, value = query.partition("=")
            try:
                speed = float(value)
            except ValueError:
                speed = math.nan
            if key != "speed" or not (math.isfinite(speed) and speed > 0):
                raise SourceError(f"replay:{spec}: expected replay:FILE or replay:FILE?speed=X (X > 0)")
            self.speed = speed
        self.path = Path(path)
        try:
            self._fh = open(self.path, encoding="utf-8", newline="")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise SourceError(f"replay:{path}: {exc.strerror or exc}") from None
        self._reader = csv.reader(self._fh)
        header = next(self._reader, None)
        missing = [c for c in REQUIRED if header is None or c not in header]
        if missing:
            self._fh.close()
            raise SourceError(
                f"replay:{path}: not a poses CSV (no column {missing[0]!r}; needs {', '.join(REQUIRED)})"
            )
        assert header is not None
        self._col = {name: header.index(name) for name in header}
        self._known = frozenset(bodies) if bodies is not None else None
        #: body id -> robot label as the file names it
        self.labels: dict[int, str] = {}
        self._numbered: dict[str, int] = {}
        self._counts = {"frames": 0, "rows": 0, "bad_rows": 0, "out_of_order": 0, "unknown_bodies": 0}
        self._unknown: set[int] = set()
        self._pending: tuple[float, TrackedPose] | None = None
        self._rows = self._parse()
        self._start: tuple[float, float] | None = None  # (first t, monotonic then), for pacing
        self._due: PoseFrame | None = None  # a paced frame read but not yet due
        self.ended = False
        self.info: dict[str, Any] = {"url": f"replay:{spec}", "mode": "replay"}

    def _parse(self) -> Iterator[tuple[float, TrackedPose]]:
        col = self._col
        i_t, i_robot, i_x, i_y, i_th = (col[c] for c in REQUIRED)
        i_tracked, i_body, i_seen = col.get("tracked"), col.get("body"), col.get("seen_t")
        for row in self._reader:
            self._counts["rows"] += 1
            try:
                t = float(row[i_t])
                label = row[i_robot]
                body = int(row[i_body]) if i_body is not None else self._body_of(label)
                tracked = row[i_tracked].strip().lower() in ("1", "true") if i_tracked is not None else True
                seen_text = row[i_seen] if i_seen is not None else ""
                seen = float(seen_text) if seen_text else None
                if tracked or seen is not None:
                    x, y, theta = float(row[i_x]), float(row[i_y]), float(row[i_th])
                else:
                    x = y = theta = 0.0
                if not all(math.isfinite(v) for v in (t, x, y, theta)):
                    raise ValueError("not finite")
            except (ValueError, IndexError):
                self._counts["bad_rows"] += 1
                continue
            self.labels.setdefault(body, label)
            yield t, TrackedPose(body, x, y, theta, tracked, seen)

    def _body_of(self, label: str) -> int:
        if label.isdigit():
            return int(label) + 1
        if label not in self._numbered:
            self._numbered[label] = len(self._numbered) + 1
        return self._numbered[label]

    def read(self, timeout: float = 0.0) -> PoseFrame | None:
        """The next frame, or None at the end of the file (or, paced, when it is not due in ``timeout``)."""
        frame = self._due or self._assemble()
        self._due = None
        if frame is None:
            self.ended = True
            return None
        if self.speed is not None:
            now = time.monotonic()
            if self._start is None:
                self._start = (frame.t, now)
            due = self._start[1] + (frame.t - self._start[0]) / self.speed
            if due - now > timeout:
                time.sleep(max(0.0, timeout))
                self._due = frame
                return None
            if due > now:
                time.sleep(due - now)
        self._counts["frames"] += 1
        return PoseFrame(frame.t, time.monotonic(), frame.bodies)

    def _assemble(self) -> PoseFrame | None:
        """The rows of the next ``t`` as one frame (unknown bodies dropped and counted)."""
        first = self._pending or next(self._rows, None)
        self._pending = None
        if first is None:
            return None
        t, pose = first
        poses = [pose]
        for item in self._rows:
            if item[0] != t:
                if item[0] < t:
                    self._counts["out_of_order"] += 1
                self._pending = item
                break
            poses.append(item[1])
        if self._known is not None:
            kept = []
            for p in poses:
                if p.body in self._known:
                    kept.append(p)
                elif p.body not in self._unknown:
                    self._unknown.add(p.body)
                    self._counts["unknown_bodies"] = len(self._unknown)
            poses = kept
        return PoseFrame(t, 0.0, tuple(poses))

    def stats(self) -> dict[str, int]:
        return dict(self._counts)

    def close(self) -> None:
        self._fh.close()
