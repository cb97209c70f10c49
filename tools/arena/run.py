"""Running an experiment: check the robots, start them under a lease, feed the station, stop them.

:func:`run_experiment` is ``kobot-arena run`` and ``kobot-arena watch`` (``control=False``: STATUS
only, no lease, nothing started or stopped); :func:`replay_folder` is ``kobot-arena replay``.
The order of a run (docs/arena.md "A run"):

1. the pose source is opened (a bad URL, a port or group that cannot be had: exit 2);
2. every robot is asked its STATUS; one that does not answer is left out with ``--allow-missing``
   and refuses the run without it; one that is RUNNING refuses it always (stop it first);
3. the stream is read for ``wait_s``: a robot whose body is not in it refuses the run (or, with
   ``--allow-missing``, runs untracked and flagged);
4. START ``{"lease_s": L}`` to every robot at once; the run begins at the next pose frame;
5. the loop: pose frames into the station, STATUS ``{"lease_s": L}`` every ``poll_s`` (renewing
   the lease), until ``--until`` (seconds, or the steady state), Ctrl-C, SIGTERM or SIGHUP, the
   pose source's silence for ``max_silence_s``, or every robot no longer RUNNING;
6. STOP to every robot (again to any that does not confirm), a last STATUS, summary.json, and
   ``--collect`` (deploy/fleet collect).

Exit status: 0 for a run that ended as asked; 1 when the fleet was not ready, a robot did not
confirm STOP, or the run ended on the source's silence or with no robot running; 128 + N when a
signal N ended it (every robot stopped and the folder written all the same); 2 for bad usage
(cli.py).
"""

from __future__ import annotations

import contextlib
import math
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hal.cliutil import rounded, strict_json
from kobot_agent import __version__
from tools.arena.console import ConsoleView
from tools.arena.fleetlink import READY_STATES, FleetLink, StatusPoller, describe, ok, stopped
from tools.arena.live import LiveFeed, OperatorDesk, Request
from tools.arena.record import RunFolder
from tools.arena.sources import PoseSource
from tools.arena.station import ArenaRobot, Station
from tools.arena.truth import TruthStream

PROG = "kobot-arena"
#: the source's problem counters worth an event when they grow (at most one event per REPORT_S)
PROBLEMS = ("truncated", "oversized", "garbage", "unknown_version", "unknown_bodies", "nonfinite", "bad_rows")
REPORT_S = 10.0
#: polls in a row in which no robot is RUNNING before the run gives up on them
IDLE_POLLS = 2


class Refused(Exception):
    """The fleet or the stream is not ready for a run: one line, exit 1."""


@dataclass
class Experiment:
    """What ``run`` / ``watch`` needs, resolved from the command line (cli.py)."""

    robots: list[ArenaRobot]
    station: Station
    source: PoseSource
    link: FleetLink | None
    until_steady: bool
    out: Path | None = None
    allow_missing: bool = False
    control: bool = True
    collect: Path | None = None
    inventory: Path | None = None
    quiet: bool = False
    info: dict[str, Any] = field(default_factory=dict)
    #: the live views (--web, --tui), the operator's requests from the page (run only) and a
    #: rehearsal's ground truth (--truth)
    live: LiveFeed | None = None
    desk: OperatorDesk | None = None
    truth: TruthStream | None = None
    #: the status and event lines on stderr (off under --tui, which shows them itself)
    console: bool = True


class Signals:
    """SIGINT, SIGTERM and SIGHUP set ``caught`` (main thread); the old handlers come back on exit."""

    NAMES = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self.caught: int | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> Signals:
        for sig in self.NAMES:
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        self.caught = signum

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)


def say(text: str) -> None:
    print(f"{PROG}: {text}", file=sys.stderr, flush=True)


def check_fleet(exp: Experiment) -> list[str]:
    """Step 2: the ids of the robots that take part (run); every robot's STATUS into the station."""
    assert exp.link is not None
    ids = [r.id for r in exp.robots]
    results = exp.link.status(ids)
    exp.station.on_statuses(results, time.time())
    missing = [rid for rid, res in results if not ok(res)]
    busy = [(rid, res) for rid, res in results if ok(res) and res.get("state") not in READY_STATES]
    for rid, res in results:
        fields = res if not isinstance(res, Exception) else {}
        say(
            f"{rid}: {describe(res)}"
            + (f" ({fields.get('method')} {fields.get('version')})" if ok(res) else "")
        )
    if not exp.control:
        return ids
    if busy:
        rid, res = busy[0]
        raise Refused(
            f"{rid} is {res.get('state')}: a robot running outside the experiment would disturb it; "
            f"stop it first (kobot-fleet --inventory ... stop)"
        )
    if missing and not exp.allow_missing:
        raise Refused(
            f"{', '.join(missing)}: no good STATUS reply ({describe(dict(results)[missing[0]])}); "
            "--allow-missing runs without them"
        )
    for rid in missing:
        exp.station.leave_out(rid, "no STATUS reply")
    return [rid for rid in ids if rid not in missing]


def check_stream(exp: Experiment, wait_s: float, ids: Sequence[str], stop: Callable[[], bool]) -> None:
    """Step 3: read the stream for ``wait_s``; every taking-part robot's body must be tracked."""
    deadline = time.monotonic() + wait_s
    frames = 0
    while time.monotonic() < deadline and not stop():
        frame = exp.source.read(min(0.1, max(0.0, deadline - time.monotonic())))
        if frame is None:
            if getattr(exp.source, "ended", False):
                break
            continue
        frames += 1
        _take_frame(exp, frame)
        if all(exp.station.tracks[_body(exp, rid)].frames for rid in ids):
            break
    if frames == 0:
        stats = {k: v for k, v in exp.source.stats().items() if v}
        raise Refused(
            f"no pose frame from the source in {wait_s:g} s (its counts: {stats or 'nothing received'})"
        )
    unseen = [rid for rid in ids if not exp.station.tracks[_body(exp, rid)].frames]
    if unseen and not exp.allow_missing:
        bodies = ", ".join(f"{rid} (body {_body(exp, rid)})" for rid in unseen)
        raise Refused(f"not tracked in the stream: {bodies}; --allow-missing runs them untracked and flagged")
    for rid in unseen:
        exp.station.log("never_tracked", f"body {_body(exp, rid)} not in the stream at the start", robot=rid)


def _body(exp: Experiment, rid: str) -> int:
    return next(r.body for r in exp.robots if r.id == rid)


def _take_frame(exp: Experiment, frame: Any) -> None:
    """A pose frame into the station: the truth that came before it first, the views after."""
    if exp.truth is not None:
        exp.truth.poll()
    exp.station.on_frame(frame)
    if exp.live is not None:
        exp.live.poll(exp.station)


def run_experiment(exp: Experiment, settings: Any, json_out: bool = False) -> int:
    """``kobot-arena run`` (control) or ``watch``; the exit status (module docstring)."""
    station = exp.station
    folder = RunFolder(exp.out) if exp.out is not None else None
    if folder is not None:
        station.observers.append(folder)
    if exp.console:
        station.observers.append(ConsoleView(PROG, quiet=exp.quiet))
    if exp.live is not None:
        station.observers.append(exp.live)
    if exp.truth is not None:
        station.truth = exp.truth.at
        _check_truth(exp)
    code = 0
    with Signals() as signals:
        try:
            ids = check_fleet(exp) if exp.link is not None else []
            if exp.control:
                check_stream(exp, settings.wait_s, ids, lambda: signals.caught is not None)
        except Refused as exc:
            say(f"error: {' '.join(str(exc).split())}")
            _close(exp, folder, f"the run did not start: {exc}")
            return 1
        if signals.caught is not None:
            _close(exp, folder, "the run did not start: interrupted")
            return 130
        started: list[str] = []
        if exp.control:
            assert exp.link is not None
            started, code = _start(exp, ids, settings.lease_s)
            if not started:
                _close(exp, folder, "the run did not start: the robots did not")
                return 1
        station.begin()
        poller = None
        if exp.link is not None:
            args = {"lease_s": settings.lease_s} if exp.control else None
            poller = StatusPoller(exp.link, started if exp.control else ids, settings.poll_s, args)
            poller.start()
        operating = None
        if exp.desk is not None and exp.control and poller is not None:
            operating = _Operating(exp.desk, poller, settings.lease_s)
        try:
            why = _loop(exp, poller, signals, settings.max_silence_s, started, operating)
        finally:
            if operating is not None:  # no operator request runs beside the run's last STOP
                operating.close(exp, "the run is over")
            if poller is not None:
                poller.stop()
                for wall, results in poller.drain():
                    station.on_statuses(results, wall)
        station.end(why)
        station.log("end", f"the run ends: {why}", why=why)
        if exp.control and started:
            stop_code, results = _stop(exp, started)
            code = max(code, stop_code)
            if operating is not None and operating.ending is not None:  # Stop all: answered now
                operating.ending.finish(_answer("stop-all", None, results))
        if why in ("silence", "error", "robots"):
            code = max(code, 1)
        if signals.caught is not None:  # stopped cleanly, but not as asked: 128 + the signal, as a shell says
            code = max(code, 128 + signals.caught)
    if exp.link is not None:  # a last look at every robot, for the summary (no lease)
        station.on_statuses(exp.link.status([r.id for r in exp.robots]), time.time())
    summary = station.summary()
    summary.update(_extras(exp))
    if folder is not None:
        folder.write_summary(summary)
        folder.close()
    exp.source.close()
    if exp.truth is not None:
        exp.truth.close()
    if exp.live is not None:
        exp.live.close()
    if exp.collect is not None:
        code = max(code, collect(exp))
    print_summary(summary, json_out)
    return code


def _start(exp: Experiment, ids: list[str], lease_s: float) -> tuple[list[str], int]:
    """Step 4: START under the lease; robots that do not start are stopped again unless --allow-missing."""
    assert exp.link is not None
    station = exp.station
    results = exp.link.start(ids, lease_s)
    station.on_statuses(results, time.time(), expected=True)
    started = [rid for rid, res in results if ok(res) and res.get("state") == "RUNNING"]
    failed = [(rid, res) for rid, res in results if rid not in started]
    for rid, res in results:
        if rid in started:
            station.log("start", f"START with a {lease_s:g} s lease: RUNNING", robot=rid, lease_s=lease_s)
            if res.get("lease_remaining_s") is None:  # type: ignore[union-attr]
                station.log(
                    "warning",
                    "reports no run lease: it will NOT stop by itself if the station dies "
                    "(update its kobot-agent)",
                    robot=rid,
                )
        else:
            station.log("robot_fault", f"START failed: {describe(res)}", robot=rid)
    if failed and not exp.allow_missing:
        say(f"error: {failed[0][0]} did not start ({describe(failed[0][1])}): stopping the others")
        _stop(exp, started)
        return [], 1
    for rid, _ in failed:
        station.leave_out(rid, "START failed")
    return started, 0


def _loop(
    exp: Experiment,
    poller: StatusPoller | None,
    signals: Signals,
    max_silence_s: float,
    started: list[str],
    operating: _Operating | None = None,
) -> str:
    """Step 5: frames and STATUS rounds into the station until the run should end; why it ended."""
    station, source = exp.station, exp.source
    last_problems = _problems(source)
    next_report = time.monotonic() + REPORT_S
    silent = False
    idle_polls = 0
    truth_ended = False
    while True:
        if signals.caught is not None:
            return f"signal {signal.Signals(signals.caught).name}"
        frame = source.read(0.05)
        if frame is not None:
            _take_frame(exp, frame)
            if silent:
                silent = False
                station.log("source_back", "pose frames again")
        else:
            if exp.truth is not None:
                exp.truth.poll()
            if exp.live is not None:
                exp.live.poll(station)
            if getattr(source, "ended", False):
                return "source-ended"
        if exp.truth is not None and exp.truth.ended is not None and not truth_ended:
            truth_ended = True
            station.log("truth_ended", f"no more ground truth: {exp.truth.ended}")
        if station.ended is not None:
            return station.ended
        if exp.until_steady and station.steady_reached:
            return "steady"
        quiet_s = station.silent_for()
        if not silent and quiet_s > 1.0:
            silent = True
            station.log("source_silent", f"no pose frame for {quiet_s:.1f} s")
        if quiet_s > max_silence_s:
            station.log("error", f"no pose frame for {max_silence_s:g} s: ending the run")
            return "silence"
        # an operator's command that is done now came back after every round drained below
        command_done = operating is not None and operating.done()
        if poller is not None:
            for wall, results in poller.drain():
                station.on_statuses(results, wall)
                if exp.control and started:
                    running = [rid for rid, res in results if ok(res) and res.get("state") == "RUNNING"]
                    # robots the operator stopped are paused, not gone: only the others count here
                    paused = all(rid in station.held for rid in started)
                    idle_polls = 0 if running or paused else idle_polls + 1
                    if idle_polls >= IDLE_POLLS:
                        station.log("error", "no robot is RUNNING any more: ending the run")
                        return "robots"
                    if operating is not None:
                        operating.recheck(exp, results)
        if command_done:
            assert operating is not None
            operating.finish(exp)
        if operating is not None and operating.take(exp, started):
            return "operator"
        if time.monotonic() >= next_report:
            next_report = time.monotonic() + REPORT_S
            now = _problems(source)
            grown = {k: now[k] - last_problems.get(k, 0) for k in now if now[k] > last_problems.get(k, 0)}
            if grown:
                text = ", ".join(f"{k} +{v}" for k, v in grown.items())
                station.log("source_problem", f"the source dropped packets: {text}", counts=now)
            last_problems = now


def _problems(source: PoseSource) -> dict[str, int]:
    stats = source.stats()
    return {k: stats[k] for k in PROBLEMS if k in stats}


def _stop(exp: Experiment, ids: list[str]) -> tuple[int, dict[str, Any]]:
    """Step 6: STOP every robot (retried); 1 when one did not confirm, named in an event; the replies."""
    assert exp.link is not None
    results = exp.link.stop(ids)
    exp.station.on_statuses(list(results.items()), time.time(), expected=True)
    code = 0
    for rid in ids:
        res = results[rid]
        if stopped(res):
            exp.station.log("stop", f"STOP: {describe(res)}", robot=rid)
        else:
            code = 1
            exp.station.log(
                "error",
                f"did not confirm STOP ({describe(res)}): its lease stops it at the latest "
                f"{exp.station.settings.lease_s:g} s after the last poll",
                robot=rid,
            )
    return code, results


# -- the operator's Start and Stop from the live page --------------------------------------------


class _Operating:
    """The run loop's side of the operator's requests (docs/arena.md "Steering from the page").

    - **Start** (``start``, no robot): START with the run's lease to every robot of the run that
      is not RUNNING (by its last STATUS); a robot's own Start, to that robot;
    - **Stop** (``stop``): STOP to one robot (its row's button) or, without one, to every robot
      of the run; the run goes on (tracking, NAS, the record) and Start resumes them; a robot the
      operator stopped is *held*: its leaving RUNNING is no fault, the run does not end because
      it is not running, and if a STATUS round finds it RUNNING again it is sent STOP again;
    - **Stop all** (``stop-all``): the run ends now, as ``--until`` would end it (``ended:
      operator``, exit 0): every robot is stopped by the run's own end (STOP, retried) and the
      request is answered with those replies.

    The link calls run in the STATUS poller's thread between two rounds (one at a time, in the
    order asked), never in the pose loop and never in the web server's thread; their replies come
    back to the loop, which feeds them to the station after the rounds that came back before them.
    """

    def __init__(self, desk: OperatorDesk, poller: StatusPoller, lease_s: float) -> None:
        self.desk = desk
        self.poller = poller
        self.lease_s = lease_s
        self.busy: tuple[Request, list[str], Future[Any]] | None = None
        #: the Stop all that ends the run (answered after the run's last STOP)
        self.ending: Request | None = None

    def done(self) -> bool:
        """Whether the command in flight has come back (then :meth:`finish` it, after the rounds)."""
        return self.busy is not None and self.busy[2].done()

    def take(self, exp: Experiment, started: list[str]) -> bool:
        """Take the next request, unless one is in flight; True: Stop all, the run ends now."""
        if self.busy is not None:
            return False
        req = self.desk.take()
        if req is None:
            return False
        if req.action == "stop-all":
            self.ending = req
            exp.station.log("operator", "Stop all from the live page: the run ends")
            return True
        station, link = exp.station, exp.link
        assert link is not None
        if req.robot is not None and req.robot not in started:
            req.finish({"message": f"{req.robot} is not in this run (left out at its start)"})
            return False
        wanted = [req.robot] if req.robot is not None else list(started)
        if req.action == "stop":
            station.held.update(wanted)
            self.busy = (req, wanted, self.poller.submit(link.stop, wanted))
            return False
        targets = [r for r in wanted if station.status[r].fields.get("state") != "RUNNING"]
        if not targets:
            req.finish({"message": f"{req.robot or 'every robot'}: RUNNING already"})
            return False
        station.held.difference_update(targets)  # from now on a RUNNING reply is what was asked for
        self.busy = (req, targets, self.poller.submit(link.start, targets, self.lease_s))
        return False

    def finish(self, exp: Experiment) -> None:
        """Feed the station the replies of the command that came back, log them, answer the page."""
        assert self.busy is not None
        req, targets, future = self.busy
        self.busy = None
        station = exp.station
        try:
            replies = future.result()
        except Exception as exc:  # the link's own errors come back as replies; anything else is a bug
            req.refuse(f"the link failed: {exc!r}")
            return
        results = dict(replies) if isinstance(replies, list) else replies
        station.on_statuses(list(results.items()), time.time(), expected=True)
        for rid in targets:
            res = results[rid]
            if req.action == "stop":
                if stopped(res):
                    station.log("stop", f"STOP from the live page: {describe(res)}", robot=rid, by="operator")
                else:
                    station.log("error", f"did not confirm the live page's STOP ({describe(res)})", robot=rid)
            elif ok(res) and res.get("state") == "RUNNING":  # type: ignore[union-attr]
                station.log(
                    "start",
                    f"START from the live page with a {self.lease_s:g} s lease: RUNNING",
                    robot=rid,
                    by="operator",
                )
            else:
                station.held.add(rid)  # not running: paused as before
                station.log("robot_fault", f"the live page's START failed: {describe(res)}", robot=rid)
        req.finish(_answer(req.action, req.robot, results))

    def recheck(self, exp: Experiment, results: Sequence[tuple[str, Any]]) -> None:
        """A STATUS round found a robot the operator stopped RUNNING: STOP it again (once per round)."""
        if self.busy is not None:
            return
        again = [
            rid
            for rid, res in results
            if rid in exp.station.held and ok(res) and res.get("state") == "RUNNING"
        ]
        if again and exp.link is not None:
            exp.station.log(
                "warning", f"stopped from the live page but RUNNING: STOP again to {', '.join(again)}"
            )
            self.busy = (Request("stop", None), again, self.poller.submit(exp.link.stop, again))

    def close(self, exp: Experiment, why: str) -> None:
        """The run is over: later requests are refused, the one in flight is finished first."""
        self.desk.close(why)
        if self.busy is not None:
            with contextlib.suppress(Exception):  # bounded by the link's timeouts
                self.busy[2].result(timeout=30.0)
            if self.busy[2].done():
                self.finish(exp)
            else:
                self.busy[0].refuse("the run ended before the link answered")
                self.busy = None


def _answer(action: str, robot: str | None, results: dict[str, Any]) -> dict[str, Any]:
    """What the page shows for a carried-out request: one line and each robot's reply."""
    replies = {rid: describe(res) for rid, res in results.items()}
    who = robot or "all"
    states = ", ".join(f"{rid} {text}" for rid, text in replies.items())
    ending = "; the run ends" if action == "stop-all" else ""
    return {"message": f"{action} {who}: {states or 'nothing to do'}{ending}", "robots": replies}


def _extras(exp: Experiment) -> dict[str, Any]:
    """What the summary adds about the station itself: source, code version, the command."""
    from tools.experiments.runner import code_version

    source = exp.source
    return {
        "source": getattr(source, "info", {}).get("url"),
        "source_info": getattr(source, "info", None),
        "source_stats": source.stats(),
        "version": __version__,
        "code_version": code_version(),
        **exp.info,
    }


def collect(exp: Experiment) -> int:
    """``--collect DIR``: deploy/fleet collect of the run's robots (learning states, traces)."""
    assert exp.collect is not None and exp.inventory is not None
    tool = fleet_tool()
    if tool is None:
        say("error: --collect: deploy/fleet is not in this install (it ships with the project's checkout)")
        return 1
    ids = ",".join(r.id for r in exp.robots)
    cmd = [
        sys.executable,
        str(tool),
        "--inventory",
        str(exp.inventory),
        "--limit",
        ids,
        "collect",
        "--dest",
        str(exp.collect),
    ]
    say("collect: " + " ".join(cmd[1:]))
    p = subprocess.run(cmd, check=False)
    if p.returncode != 0:
        say(f"error: collect exited {p.returncode}")
        return 1
    return 0


def fleet_tool() -> Path | None:
    """deploy/fleet beside the installed project (a checkout), or None."""
    path = Path(__file__).resolve().parents[2] / "deploy" / "fleet"
    return path if path.is_file() else None


def _close(exp: Experiment, folder: RunFolder | None, why: str = "the run is over") -> None:
    exp.source.close()
    if folder is not None:
        folder.close()
    if exp.desk is not None:
        exp.desk.close(why)
    if exp.truth is not None:
        exp.truth.close()
    if exp.live is not None:
        exp.live.close()


def _check_truth(exp: Experiment) -> None:
    """A rehearsal's world should be the station's scenario: say so once when it is not."""
    assert exp.truth is not None
    world = exp.truth.welcome
    cue = world.get("cue") or {}
    x, y, r = exp.station.cue
    if any(
        not math.isclose(cue.get(k, math.nan), v, abs_tol=1e-9)
        for k, v in (("x", x), ("y", y), ("radius", r))
    ):
        exp.station.log(
            "warning",
            f"the world's cue {cue} is not the station's ({x:g}, {y:g}, radius {r:g}): its truth "
            "is another arena's",
        )
    if world.get("robots") != len(exp.robots):
        exp.station.log(
            "warning", f"the world has {world.get('robots')} slots, the inventory {len(exp.robots)} robots"
        )


def print_summary(summary: dict[str, Any], as_json: bool) -> None:
    """The summary's main figures one per line (rounded as the project rounds), or all of it as JSON."""
    if as_json:
        print(strict_json(summary))
        return
    shown = rounded(summary)
    for key in (
        "scenario",
        "method",
        "robots",
        "duration_s",
        "nas_steady",
        "nas_tail_mean",
        "nas_mean",
        "nas_samples",
        "t_steady",
        "nas_at_steady",
        "nas_self_mean",
        "ended",
    ):
        value = shown.get(key)
        print(f"{key:>16}: {'-' if value is None else value}")


def replay_folder(station: Station, source: PoseSource, end_t: float | None) -> None:
    """Feed a whole recorded poses.csv to a fresh station (``kobot-arena replay``)."""
    station.begin()
    while (frame := source.read(0.0)) is not None:
        station.on_frame(frame)
        if station.ended is not None:
            break
    station.end("replay", end_t if end_t is not None and math.isfinite(end_t) else None)
