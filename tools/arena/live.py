"""The station in its live views (``--web``, ``--tui``): the experiment as the views' messages, and
the operator's Start and Stop from the page (docs/arena.md "The live view").

:class:`LiveFeed` is a :class:`~tools.arena.station.StationObserver`: the run loop calls
:meth:`LiveFeed.poll` after every pose frame (and every idle turn), and it publishes an update
(tools/arena/web/messages.py) at most ``rate_hz`` times a wall second, whatever the source's
rate; events go to the views as they happen.  Publishing never waits for a viewer (the views
queue and coalesce), so the pose loop costs the same with 0 or 100 pages open.

:class:`OperatorDesk` is the web view's control callback for ``kobot-arena run``.  The web
server calls it in a worker thread of its own; the desk never touches the link there: it queues
the request for the run loop, which owns the experiment, and waits (bounded) for the loop's
answer.  What each button does is the run's (tools/arena/run.py, ``_operate``).
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from tools.arena.station import Event, Station, StationObserver
from tools.arena.web import messages

#: updates a wall second at most (the page coalesces anything faster anyway)
RATE_HZ = 10.0
#: how long the page's request waits for the run loop to carry it out (s)
CONTROL_TIMEOUT_S = 15.0


class LiveFeed(StationObserver):
    """Publishes a station to ``views`` (WebView, TerminalView): the scene, updates and events.

    ``truth(source_t)``: a rehearsal's ground truth (tools/arena/truth.py), shown beside the
    tracked NAS as ``nas_truth``.
    """

    def __init__(
        self,
        views: Sequence[Any],
        scene: dict[str, Any],
        *,
        truth: Callable[[float], float | None] | None = None,
        rate_hz: float = RATE_HZ,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz {rate_hz}: expected a positive number")
        self.views = list(views)
        self.scene = scene
        self.truth = truth
        self.period = 1.0 / rate_hz
        self._clock = clock
        self._next = 0.0
        self.published = 0
        for view in self.views:
            view.publish_scene(scene)

    def poll(self, station: Station) -> None:
        """Publish an update if one is due (called by the run loop at every turn)."""
        now = self._clock()
        if now < self._next:
            return
        self._next += self.period
        if self._next <= now:  # behind (a slow turn, the first one): the next a period from now
            self._next = now + self.period
        self.publish(station)

    def publish(self, station: Station) -> None:
        """Publish the station's state now."""
        msg = update_from(station, self.truth)
        for view in self.views:
            view.publish(msg)
        self.published += 1

    def on_event(self, station: Station, event: Event) -> None:
        msg = messages.event(event.t, event.kind, event.message, event.robot)
        for view in self.views:
            view.event(msg)

    def on_status(self, station: Station) -> None:
        self._next = 0.0  # the rows changed: the next turn publishes them

    def on_end(self, station: Station) -> None:
        self.publish(station)

    def close(self) -> None:
        for view in self.views:
            view.close()


def update_from(station: Station, truth: Callable[[float], float | None] | None = None) -> dict[str, Any]:
    """The station's state (``station.snapshot()``) as an update message.

    ``nas`` is the NAS over the robots counted at the latest frame (``nas_now``: it moves with
    the poses; series.csv samples it every ``nas.interval_s``), ``nas_truth`` the world's NAS at
    that frame's source time in a rehearsal, ``last_seen_s`` the wall seconds since the robot's
    last good STATUS reply.
    """
    snap = station.snapshot()
    wall = time.time()
    poses, rows = [], []
    for r in snap["robots"]:
        if r["x"] is not None:
            poses.append(messages.pose(r["id"], r["x"], r["y"], r["theta"], r["tracked"]))
        seen = r.get("last_seen")
        rows.append(
            messages.row_from_status(
                r["id"],
                r if r.get("link_ok") is not None else None,
                last_seen_s=round(wall - seen, 1) if seen is not None else None,
                link_ok=r.get("link_ok") is not False,
                tracked=r["tracked"],
            )
        )
    source_t = station.t_source
    t_steady = snap["t_steady_after_change"] or snap["t_steady"]
    return messages.update(
        snap["t"],  # None before the run's first frame
        poses,
        nas=snap["nas_now"],
        nas_truth=truth(source_t) if truth is not None and source_t is not None else None,
        nas_self=snap["nas_self"],
        t_steady=t_steady,
        cue={"x": snap["cue"]["x"], "y": snap["cue"]["y"]},
        robots=rows,
    )


# -- the operator's requests ---------------------------------------------------------------------


class OperatorRefused(Exception):
    """A request the station cannot carry out now (the run is over, it took too long): one line."""


@dataclass
class Request:
    """One operator request from the page, answered by the run loop."""

    action: str
    robot: str | None
    done: threading.Event = field(default_factory=threading.Event)
    result: dict[str, Any] | None = None
    error: str | None = None
    cancelled: bool = False

    def finish(self, result: dict[str, Any]) -> None:
        self.result = result
        self.done.set()

    def refuse(self, why: str) -> None:
        self.error = why
        self.done.set()


class OperatorDesk:
    """The web view's ``control(action, robot)`` for a run: queued for the run loop (module docstring)."""

    def __init__(self, timeout_s: float = CONTROL_TIMEOUT_S) -> None:
        self.timeout_s = timeout_s
        self._queue: queue.Queue[Request] = queue.Queue()
        self._lock = threading.Lock()
        self._closed: str | None = None

    def __call__(self, action: str, robot: str | None) -> dict[str, Any]:
        """Called by the web server (a worker thread): the loop's answer, or OperatorRefused."""
        req = Request(action, robot)
        with self._lock:
            if self._closed is not None:
                raise OperatorRefused(self._closed)
            self._queue.put(req)
        if not req.done.wait(self.timeout_s):
            req.cancelled = True  # the loop skips it if it has not taken it yet
            raise OperatorRefused(f"the station did not carry out {action} within {self.timeout_s:g} s")
        if req.error is not None:
            raise OperatorRefused(req.error)
        assert req.result is not None
        return req.result

    def take(self) -> Request | None:
        """The next request for the run loop (never waits), or None."""
        while True:
            try:
                req = self._queue.get_nowait()
            except queue.Empty:
                return None
            if not req.cancelled:
                return req

    def close(self, why: str) -> None:
        """No more requests: the queued ones and any later one are refused with ``why``."""
        with self._lock:
            self._closed = why
        while (req := self.take()) is not None:
            req.refuse(why)
