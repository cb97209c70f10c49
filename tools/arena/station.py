"""The station's core: poses in, live NAS, steady state, the robots' STATUS and an event log out.

:class:`Station` holds the experiment's state and nothing else: it reads no socket, sends no
command and writes no file.  The run loop (tools/arena/run.py) feeds it pose frames
(:meth:`Station.on_frame`) and STATUS replies (:meth:`Station.on_statuses`); whatever wants to
see the experiment subscribes as a :class:`StationObserver` (the run folder's writer, the
terminal line, a web view) and is told of every sample, pose record, STATUS round and event.
:meth:`Station.snapshot` is the whole state as plain JSON-able data.

Times are the source's clock, relative to the frame at which the run began (``t``, seconds,
kept to the millisecond); poses are kept to 0.1 mm, the precision poses.csv records, so that a
replay of a run folder recomputes exactly the live series.

NAS (docs/arena.md, "NAS from tracked poses"): at every sample time (the first frame at or after
each multiple of the scenario's ``nas.interval_s``) over the robots *counted*: a robot is counted
while it is tracked, and for ``hold_s`` after its last tracked pose (holding that pose); after
that it is left out (flagged, an event) until it is tracked again.  NAS is then the share of the
counted robots whose centre is on the cue (hal/nas.py, the simulator's own function); with no
robot counted there is no sample value (None).  The self-reported NAS is the share of the robots
answering STATUS with a cue intensity whose intensity is above 0.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from hal.nas import change_figures, nas, steady_figures
from tools.arena.config import StationConfig
from tools.arena.sources import PoseFrame
from tools.arena.steady import SteadyDetector

#: the event log keeps this many events in memory (all of them go to events.jsonl)
EVENTS_KEPT = 2000
#: STATUS fields copied into the robots table
STATUS_FIELDS = (
    "state",
    "method",
    "version",
    "backend",
    "epoch",
    "behaviour",
    "intensity",
    "waiting",
    "actions",
    "rewards",
    "last_reward",
    "epsilon",
    "lease_remaining_s",
    "trace_rows",
    "last_save_ok",
    "save_failures",
    "uptime_s",
    "hal",
)


@dataclass(frozen=True)
class ArenaRobot:
    """A robot of the experiment: its inventory id, its body id in the tracker and its link address."""

    id: str
    body: int
    host: str = ""
    port: int = 0


@dataclass
class Track:
    """What the tracker says of one robot now."""

    robot: ArenaRobot
    x: float | None = None
    y: float | None = None
    theta: float | None = None
    tracked: bool = False  #: tracked in the latest frame
    seen: float | None = None  #: source time of the last tracked pose (absolute)
    counted: bool = False  #: in NAS now (tracked, or held within hold_s)
    flagged: bool = False  #: left out of NAS now (lost for longer than hold_s, or never tracked)
    frames: int = 0  #: frames in which it was tracked
    losses: int = 0  #: times it was left out after being counted
    excluded_s: float = 0.0  #: run time spent left out
    _frame: int = -1
    _out_since: float | None = None


@dataclass
class RobotStatus:
    """A robot's latest STATUS (``fields``: those of :data:`STATUS_FIELDS` it sent) and its link."""

    id: str
    ok: bool | None = None  #: None: never asked
    error: str | None = None
    fields: dict[str, Any] = field(default_factory=dict)
    last_seen: float | None = None  #: wall time (time.time()) of the last good reply
    link_lost: bool = False
    in_run: bool = True


@dataclass(frozen=True)
class NasSample:
    """One NAS sample: a row of series.csv."""

    t: float  #: run time (s)
    nas: float | None  #: tracked NAS over the counted robots (None: none counted)
    nas_self: float | None  #: self-reported NAS from STATUS (None: no robot reports an intensity)
    tracked: int  #: robots tracked in the sample's frame
    counted: int  #: robots counted (tracked or held)
    robots: int  #: robots in the run
    nas_window: float | None  #: the steady-state rule's moving mean (None before a full window)
    t_source: float  #: the source's own time of the sample's frame
    latency_s: float  #: from the frame's arrival to the sample (s)
    #: a rehearsal's ground truth at the sample's source time (``Station.truth``), else None;
    #: recorded beside the tracked NAS, never used for it
    nas_truth: float | None = None


@dataclass(frozen=True)
class Event:
    """One line of events.jsonl."""

    kind: str
    message: str
    t: float | None  #: run time (None before the run began)
    wall: float  #: time.time()
    robot: str | None = None
    data: Mapping[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        out = {"t": self.t, "wall": round(self.wall, 3), "kind": self.kind, "robot": self.robot}
        return {**out, "message": self.message, **self.data}


class StationObserver:
    """Subscribe to a station (``station.observers.append(obs)``); override what you need."""

    def on_event(self, station: Station, event: Event) -> None:
        """An event was logged."""

    def on_sample(self, station: Station, sample: NasSample) -> None:
        """A NAS sample was taken."""

    def on_poses(self, station: Station, t: float) -> None:
        """The poses at run time ``t`` are worth recording (every ``poses_every_s`` and every sample)."""

    def on_status(self, station: Station) -> None:
        """A STATUS round came back (``station.status``)."""

    def on_end(self, station: Station) -> None:
        """The run is over (``station.summary()`` is final)."""


class Station:
    """The experiment's state (module docstring).

    ``robots``: the robots in the run; ``cue``: (x, y, radius) of the cue; ``move``: where and when
    (run time) the cue moves, if it does; ``interval_s`` and ``steady_samples`` the scenario's NAS
    sampling; ``settings`` the station's config (hold_s, poses_every_s, the steady rule);
    ``planned_s`` the run's planned duration, which the steady rule's minimum is a fraction of
    (None: no minimum).
    """

    def __init__(
        self,
        robots: Sequence[ArenaRobot],
        cue: tuple[float, float, float],
        settings: StationConfig,
        *,
        interval_s: float = 10.0,
        steady_samples: int = 100,
        move: tuple[float, float, float] | None = None,
        planned_s: float | None = None,
        info: Mapping[str, Any] | None = None,
        clock: Any = time.monotonic,
    ) -> None:
        self.robots = list(robots)
        self.settings = settings
        self.hold_s = settings.hold_s
        self.interval_s = interval_s
        self.steady_samples = steady_samples
        self.cue_start = cue
        self.cue = cue
        self.move = move  # (x, y, run time)
        self.change_time = move[2] if move is not None else None
        self.cue_moved = False
        self.info: dict[str, Any] = dict(info or {})
        self._clock = clock
        self.tracks: dict[int, Track] = {r.body: Track(r) for r in self.robots}
        self.status: dict[str, RobotStatus] = {r.id: RobotStatus(r.id) for r in self.robots}
        self.observers: list[StationObserver] = []
        #: robots the operator stopped during the run (the live page's Stop): their leaving RUNNING
        #: is no fault, and the run does not end because they are not running
        self.held: set[str] = set()
        #: a rehearsal's ground truth, ``truth(source_t) -> NAS or None`` (tools/arena/truth.py): only
        #: recorded beside the samples (``NasSample.nas_truth``), never part of the station's NAS
        self.truth: Callable[[float], float | None] | None = None
        self.planned_s = planned_s
        first = self.change_time if self.change_time is not None else planned_s
        self.steady = settings.steady.detector(steady_samples, 0.0, first)
        self.steady_after: SteadyDetector | None = None
        self.samples: list[NasSample] = []
        self.events: deque[Event] = deque(maxlen=EVENTS_KEPT)
        self.event_counts: dict[str, int] = {}
        self.t0: float | None = None  #: source time the run began at
        self.t = 0.0  #: run time of the latest frame
        self.t_source: float | None = None  #: the source's own time of the latest frame
        self.frames = 0
        self.unknown_bodies: set[int] = set()
        self.nas_self: float | None = None
        self.started_wall: float | None = None
        self.ended: str | None = None  #: why the run ended, once it has
        #: the run ends at the first frame at or after this run time (None: when told)
        self.until: float | None = None
        self._begin = False
        #: with ``align_samples``: the source time the sample grid counts from (a replay sets the
        #: recorded run's; live: the first frame's)
        self.grid_t0: float | None = None
        self._next_sample = 0.0
        self._next_poses = 0.0
        self._last_frame_wall: float | None = None

    @classmethod
    def for_scenario(
        cls,
        robots: Sequence[ArenaRobot],
        scenario: Any,
        settings: StationConfig,
        duration: float | None = None,
        info: Mapping[str, Any] | None = None,
    ) -> Station:
        """A station for a kobot-sim scenario (its cue, its move, its NAS sampling).

        A moving cue moves at ``change_at`` x the run's ``duration`` (the scenario's own without one),
        and the steady rule's minimum is a fraction of each phase of that duration.
        """
        c = scenario.cue
        move = None
        total = duration if duration is not None else scenario.duration
        if c.move_to is not None:
            move = (float(c.move_to[0]), float(c.move_to[1]), total * c.change_at)
        return cls(
            robots,
            (c.x, c.y, c.radius),
            settings,
            interval_s=scenario.nas.interval_s,
            steady_samples=scenario.nas.steady_samples,
            move=move,
            planned_s=total,
            info={"scenario": scenario.name, **(info or {})},
        )

    # -- the run's frame -------------------------------------------------------------------

    @property
    def running(self) -> bool:
        return self.t0 is not None and self.ended is None

    def begin(self) -> None:
        """The run begins at the next frame (its time is run time 0)."""
        self._begin = True
        self.started_wall = time.time()

    def end(self, why: str, t: float | None = None) -> None:
        """The run is over (``why``: until, steady, signal, silence, source-ended, robots, error);
        ``t``: the run time it ended at, when not the latest frame's (a replay's recorded end)."""
        if self.ended is not None:
            return
        if t is not None:
            self.t = t
        self.ended = why
        self._close_exclusions()
        for obs in self.observers:
            obs.on_end(self)

    def leave_out(self, robot_id: str, why: str) -> None:
        """Take a robot out of the run (not started): no longer tracked nor in NAS; its STATUS is kept."""
        self.robots = [r for r in self.robots if r.id != robot_id]
        self.tracks = {b: tr for b, tr in self.tracks.items() if tr.robot.id != robot_id}
        self.status[robot_id].in_run = False
        self._event("robot_missing", f"left out of the run: {why}", robot=robot_id)

    def rel(self, source_t: float) -> float:
        """A source time as run time (ms)."""
        return round(source_t - (self.t0 or 0.0), 3)

    # -- poses -----------------------------------------------------------------------------

    def on_frame(self, frame: PoseFrame) -> None:
        """Take one pose frame: update the tracks; sample NAS and record poses when due."""
        self.frames += 1
        k = self.frames
        self._last_frame_wall = self._clock()
        self.t_source = frame.t
        if self._begin:
            self._begin = False
            self.t0 = frame.t
            if self.grid_t0 is None:
                self.grid_t0 = frame.t
            if self.settings.align_samples:  # the first multiple of the interval on the source's clock
                self._next_sample = math.ceil(self.grid_t0 / self.interval_s) * self.interval_s
            self._event("start", "run begins", t=0.0, data={"t_source": frame.t})
        started = self.t0 is not None and self.ended is None
        tracks = self.tracks
        for p in frame.bodies:
            tr = tracks.get(p.body)
            if tr is None:
                self.unknown_bodies.add(p.body)
                continue
            tr._frame = k
            if p.tracked or p.seen is not None:  # kept to 0.1 mm: what poses.csv records
                tr.x, tr.y, tr.theta = round(p.x, 4), round(p.y, 4), p.theta
                tr.seen = frame.t if p.seen is None else p.seen
            if p.tracked:
                tr.frames += 1
            tr.tracked = p.tracked
        for tr in tracks.values():
            if tr._frame != k:
                tr.tracked = False
        if not started:
            return
        t = self.rel(frame.t)
        if self.until is not None and t >= self.until:
            self.end("until", t)  # as kobot-sim: the sample at the end time is not taken
            return
        self.t = t
        self._account(t)
        if self.move is not None and not self.cue_moved and t >= self.move[2]:
            self._move_cue(t)
        sampled = False
        clock = self.grid_t0 + t if self.settings.align_samples else t  # type: ignore[operator]
        if clock >= self._next_sample:
            self._sample(t, frame)
            sampled = True
            while self._next_sample <= clock:
                self._next_sample += self.interval_s
        if sampled or t >= self._next_poses:
            for obs in self.observers:
                obs.on_poses(self, t)
            while self._next_poses <= t:
                self._next_poses += self.settings.poses_every_s

    def _account(self, t: float) -> None:
        """Which robots are counted now; an event when one is left out or comes back."""
        hold = self.hold_s
        for tr in self.tracks.values():
            counted = tr.tracked or (tr.seen is not None and t - self.rel(tr.seen) <= hold)
            if counted == tr.counted and tr.flagged != counted:
                continue
            if counted and tr.flagged:
                out = t - tr._out_since if tr._out_since is not None else 0.0
                tr.excluded_s += out
                tr._out_since = None
                self._event("tracking_back", f"tracked again after {out:.1f} s", t=t, robot=tr.robot.id)
            elif not counted and not tr.flagged:
                tr._out_since = t
                if tr.counted:
                    tr.losses += 1
                    what = f"tracking lost for more than {hold:g} s: left out of NAS"
                    self._event("tracking_lost", what, t=t, robot=tr.robot.id)
                else:
                    self._event(
                        "never_tracked",
                        f"body {tr.robot.body} not tracked: left out of NAS until it is",
                        t=t,
                        robot=tr.robot.id,
                    )
            tr.counted, tr.flagged = counted, not counted

    def _close_exclusions(self) -> None:
        for tr in self.tracks.values():
            if tr._out_since is not None:
                tr.excluded_s += self.t - tr._out_since
                tr._out_since = None

    def _move_cue(self, t: float) -> None:
        assert self.move is not None
        x, y, _ = self.move
        self.cue = (x, y, self.cue[2])
        self.cue_moved = True
        start = self.move[2]  # the phase after the move: from the planned move to the planned end
        rest = None if self.planned_s is None else self.planned_s - start
        self.steady_after = self.settings.steady.detector(self.steady_samples, start, rest)
        self._event(
            "cue_moved", f"the cue moves to ({x:g}, {y:g}): move the light now", t=t, data={"x": x, "y": y}
        )

    def _sample(self, t: float, frame: PoseFrame) -> None:
        xs, ys = [], []
        tracked = 0
        for tr in self.tracks.values():
            if tr.counted:
                xs.append(tr.x)
                ys.append(tr.y)
            tracked += tr.tracked
        cx, cy, r = self.cue
        value = nas(xs, ys, cx, cy, r * r) if xs else None
        detector = self.steady_after if self.steady_after is not None else self.steady
        if value is not None and detector.add(t, value):
            after = detector is self.steady_after
            self._event(
                "steady",
                f"steady{' after the move' if after else ''}: NAS {detector.level:.3f} over the last "
                f"{detector.window * self.interval_s:g} s",
                t=t,
                data={"nas_window": detector.level, "after_change": after},
            )
        sample = NasSample(
            t=t,
            nas=value,
            nas_self=self.nas_self,
            tracked=tracked,
            counted=len(xs),
            robots=len(self.tracks),
            nas_window=detector.moving_mean,
            t_source=frame.t,
            latency_s=max(0.0, time.monotonic() - frame.received) if frame.received else 0.0,
            nas_truth=self.truth(frame.t) if self.truth is not None else None,
        )
        self.samples.append(sample)
        for obs in self.observers:
            obs.on_sample(self, sample)

    def nas_now(self) -> float | None:
        """NAS over the robots counted at the latest frame (for live displays; the series samples it)."""
        pts = [(tr.x, tr.y) for tr in self.tracks.values() if tr.counted]
        if not pts:
            return None
        cx, cy, r = self.cue
        return nas([p[0] for p in pts], [p[1] for p in pts], cx, cy, r * r)

    @property
    def t_steady(self) -> float | None:
        return self.steady.t_steady

    @property
    def steady_reached(self) -> bool:
        """The steady state the run waits for: after the move in a dynamic run, else the first."""
        if self.move is not None:
            return self.steady_after is not None and self.steady_after.t_steady is not None
        return self.steady.t_steady is not None

    def silent_for(self) -> float:
        """Seconds (monotonic) since the last frame; inf before any."""
        return math.inf if self._last_frame_wall is None else self._clock() - self._last_frame_wall

    # -- STATUS ----------------------------------------------------------------------------

    def on_statuses(
        self,
        results: Sequence[tuple[str, Mapping[str, Any] | Exception]],
        wall: float,
        expected: bool = False,
    ) -> None:
        """Take one STATUS round: (robot id, reply body or the link's error) per robot.

        ``expected``: the replies to the station's own START or STOP, whose state changes are no news.
        """
        for rid, result in results:
            rs = self.status.get(rid)
            if rs is None:
                continue
            if isinstance(result, Exception) or result.get("ok") is not True:
                error = (
                    str(result) if isinstance(result, Exception) else str(result.get("error") or "refused")
                )
                if not rs.link_lost:
                    rs.link_lost = True
                    self._event("link_lost", f"no good STATUS reply: {error}", robot=rid)
                rs.ok, rs.error = False, error
                continue
            if rs.link_lost:
                rs.link_lost = False
                self._event("link_back", "answers STATUS again", robot=rid)
            before = dict(rs.fields)
            rs.ok, rs.error, rs.last_seen = True, None, wall
            rs.fields = {k: result[k] for k in STATUS_FIELDS if k in result}
            if not expected:
                self._status_events(rid, before, rs.fields)
        reporting = [
            rs.fields["intensity"]
            for rs in self.status.values()
            if rs.in_run and rs.ok and _number(rs.fields.get("intensity"))
        ]
        self.nas_self = sum(v > 0 for v in reporting) / len(reporting) if reporting else None
        for obs in self.observers:
            obs.on_status(self)

    def _status_events(self, rid: str, before: dict[str, Any], now: dict[str, Any]) -> None:
        state = now.get("state")
        if before and before.get("state") != state:
            fault = self.running and state != "RUNNING" and rid not in self.held
            kind = "robot_fault" if fault else "robot_state"
            self._event(kind, f"state {before.get('state')} -> {state}", robot=rid, data={"state": state})
        if now.get("last_save_ok") is False and before.get("last_save_ok") is not False:
            self._event("robot_fault", "its last learning-state save failed", robot=rid)

    # -- events ----------------------------------------------------------------------------

    def log(self, kind: str, message: str, robot: str | None = None, **data: Any) -> Event:
        """Log an event from outside the pose loop (start, stop, link errors ...): its run time is now."""
        return self._event(kind, message, t=self.t if self.t0 is not None else None, robot=robot, data=data)

    def _event(
        self,
        kind: str,
        message: str,
        *,
        t: float | None = None,
        robot: str | None = None,
        data: Mapping[str, Any] | None = None,
    ) -> Event:
        if t is None and self.t0 is not None:
            t = self.t
        event = Event(kind, message, t, time.time(), robot, dict(data or {}))
        self.events.append(event)
        self.event_counts[kind] = self.event_counts.get(kind, 0) + 1
        for obs in self.observers:
            obs.on_event(self, event)
        return event

    # -- views -----------------------------------------------------------------------------

    def series(self) -> list[tuple[float, float]]:
        """(t, nas) of the samples that have a NAS: what the summary's figures read."""
        return [(s.t, s.nas) for s in self.samples if s.nas is not None]

    def tracking_stats(self) -> dict[str, Any]:
        """Per robot and overall: frames tracked, losses, run time left out of NAS."""
        per = {
            tr.robot.id: {
                "body": tr.robot.body,
                "frames_tracked": tr.frames,
                "losses": tr.losses,
                "excluded_s": round(
                    tr.excluded_s + (self.t - tr._out_since if tr._out_since is not None else 0), 3
                ),
                "never_tracked": tr.frames == 0,
            }
            for tr in self.tracks.values()
        }
        counted = [s.counted for s in self.samples]
        return {
            "frames": self.frames,
            "samples": len(self.samples),
            "samples_without_nas": sum(s.nas is None for s in self.samples),
            "samples_with_robots_left_out": sum(c < len(self.tracks) for c in counted),
            "mean_counted": (sum(counted) / len(counted)) if counted else None,
            "unknown_bodies": sorted(self.unknown_bodies),
            "robots": per,
        }

    def summary(self) -> dict[str, Any]:
        """The run's summary.json: kobot-sim's keys first (same meaning), then the station's own."""
        series = self.series()
        k = self.steady.window
        end = self.t
        methods = sorted(
            {str(rs.fields.get("method")) for rs in self.status.values() if rs.fields.get("method")}
        )
        out: dict[str, Any] = {
            "scenario": self.info.get("scenario"),
            "method": methods[0] if len(methods) == 1 else ("mixed" if methods else self.info.get("method")),
            "seed": None,
            "robots": len(self.robots),
            **steady_figures(series, k, end),
        }
        actions = [rs.fields.get("actions") for rs in self.status.values()]
        rewards = [rs.fields.get("rewards") for rs in self.status.values()]
        if actions and all(_number(a) for a in actions):
            # the robots count finished actions (kobot-sim chosen ones: at most one per robot more)
            out["actions"] = int(sum(actions))
            # not kobot-sim's mean_reward (per rewarded action): STATUS does not say which were rewarded
            out["mean_reward_per_action"] = (
                sum(rewards) / sum(actions) if all(_number(r) for r in rewards) and sum(actions) else None
            )
        if self.change_time is not None:
            out.update(change_figures(series, k, end, self.change_time))
            out["change_time"] = self.change_time
        out["wall_seconds"] = round(time.time() - self.started_wall, 3) if self.started_wall else None
        out["duration_s"] = end
        out["t_steady"] = self.steady.t_steady
        out["nas_at_steady"] = self.steady.level
        if self.steady_after is not None or self.change_time is not None:
            out["t_steady_after_change"] = self.steady_after.t_steady if self.steady_after else None
        selfs = [s.nas_self for s in self.samples if s.nas_self is not None]
        out["nas_self_mean"] = sum(selfs) / len(selfs) if selfs else None
        pairs = [(s.nas, s.nas_self) for s in self.samples if s.nas is not None and s.nas_self is not None]
        out["nas_self_mean_abs_diff"] = sum(abs(a - b) for a, b in pairs) / len(pairs) if pairs else None
        if self.truth is not None:  # a rehearsal: how far the tracked NAS is from the world's truth
            truth = [
                (s.nas, s.nas_truth) for s in self.samples if s.nas is not None and s.nas_truth is not None
            ]
            out["nas_truth_samples"] = len(truth)
            out["nas_truth_mean_abs_diff"] = sum(abs(a - b) for a, b in truth) / len(truth) if truth else None
        out["ended"] = self.ended
        out["tracking"] = self.tracking_stats()
        out["robots_status"] = {
            rid: {
                "in_run": rs.in_run,
                "ok": rs.ok,
                "error": rs.error,
                **{k: rs.fields.get(k) for k in ("method", "version", "state")},
            }
            for rid, rs in self.status.items()
        }
        out["inventory"] = [asdict(r) for r in self.robots]
        out["settings"] = {
            "hold_s": self.hold_s,
            "interval_s": self.interval_s,
            "steady": {
                "window": k,
                "lag": self.steady.lag,
                "tol": self.steady.tol,
                "min_fraction": self.settings.steady.min_fraction,
                "planned_s": self.planned_s,
                "not_before": self.steady.not_before,
            },
            "poses_every_s": self.settings.poses_every_s,
            "align_samples": self.settings.align_samples,
            "t0_source": self.grid_t0 if self.settings.align_samples else self.t0,
            "cue": {"x": self.cue_start[0], "y": self.cue_start[1], "radius": self.cue_start[2]},
            "move": None if self.move is None else {"x": self.move[0], "y": self.move[1], "t": self.move[2]},
        }
        out["events"] = dict(sorted(self.event_counts.items()))
        out.update({k: v for k, v in self.info.items() if k not in out})
        return out

    def snapshot(self) -> dict[str, Any]:
        """The whole state now as JSON-able data (a web view's message)."""
        last = self.samples[-1] if self.samples else None
        return {
            "t": self.t if self.t0 is not None else None,
            "running": self.running,
            "ended": self.ended,
            "cue": {"x": self.cue[0], "y": self.cue[1], "radius": self.cue[2]},
            "nas": last.nas if last else None,
            "nas_now": self.nas_now(),
            "nas_self": self.nas_self,
            "nas_window": last.nas_window if last else None,
            "t_steady": self.steady.t_steady,
            "t_steady_after_change": self.steady_after.t_steady if self.steady_after else None,
            "robots": [
                {
                    "id": tr.robot.id,
                    "body": tr.robot.body,
                    "x": tr.x,
                    "y": tr.y,
                    "theta": tr.theta,
                    "tracked": tr.tracked,
                    "counted": tr.counted,
                    "flagged": tr.flagged,
                    "link_ok": self.status[tr.robot.id].ok,
                    "last_seen": self.status[tr.robot.id].last_seen,
                    **self.status[tr.robot.id].fields,
                }
                for tr in self.tracks.values()
            ],
            "events": [e.as_dict() for e in list(self.events)[-20:]],
        }


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
