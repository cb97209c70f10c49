"""The station's end of the signed command link: STATUS, START and STOP to the run's robots.

The link is kobot_agent.link's (``LinkClient``, ``Target``), used as kobot-fleet uses it: the same
sender id and counter file by default, each request addressed to its robot's id.  START carries
``{"lease_s": L}`` and so does every STATUS poll of a run, which renews the lease: a robot whose
lease runs out stops itself (docs/arena.md, "If the station dies").  :class:`StatusPoller` polls
from a thread of its own so that a slow reply never holds up the pose loop.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future
from typing import Any

from kobot_agent.link import LinkClient, LinkError, Target
from tools.arena.station import ArenaRobot

Result = dict[str, Any] | LinkError
#: states in which a robot may be started: fresh, or stopped by a previous run (motors off both)
READY_STATES = ("IDLE", "STOPPED")
STOP_TRIES = 3


class FleetLink:
    """Signed requests to a set of robots, by inventory id.

    One request at a time, whichever thread asks (the STATUS poller, the operator's commands
    from the live page, the run's own START and STOP): a robot refuses a counter lower than the
    last it accepted from this sender, so two requests of one sender must not overtake each
    other on the way to a robot.
    """

    def __init__(self, robots: Sequence[ArenaRobot], client: LinkClient, timeout: float) -> None:
        self.client = client
        self.timeout = timeout
        self.targets = {r.id: Target(r.host, r.port, r.id) for r in robots}
        self._lock = threading.Lock()

    def request(
        self, command: str, ids: Sequence[str], args: Mapping[str, Any] | None = None
    ) -> list[tuple[str, Result]]:
        """``command`` to every robot in ``ids`` at once: (id, reply body or LinkError) each."""
        if not ids:
            return []
        try:
            with self._lock:
                results = self.client.request_many(
                    [self.targets[i] for i in ids], command, self.timeout, args=args
                )
        except (LinkError, OSError) as exc:  # the counter file, a sender whose counters are used up
            return [(i, LinkError(str(exc))) for i in ids]
        return list(zip(ids, results, strict=True))

    def status(self, ids: Sequence[str], lease_s: float | None = None) -> list[tuple[str, Result]]:
        return self.request("STATUS", ids, {"lease_s": lease_s} if lease_s is not None else None)

    def start(self, ids: Sequence[str], lease_s: float) -> list[tuple[str, Result]]:
        return self.request("START", ids, {"lease_s": lease_s})

    def stop(self, ids: Sequence[str], tries: int = STOP_TRIES) -> dict[str, Result]:
        """STOP every robot, again (up to ``tries`` in all) to those that did not confirm it."""
        last: dict[str, Result] = {}
        pending = list(ids)
        for _ in range(tries):
            for rid, result in self.request("STOP", pending):
                last[rid] = result
            pending = [i for i in pending if not stopped(last[i])]
            if not pending:
                break
        return last


def ok(result: Result) -> bool:
    return not isinstance(result, LinkError) and result.get("ok") is True


def stopped(result: Result) -> bool:
    """A reply that says the robot's motors are off (STOPPED or IDLE)."""
    return ok(result) and result.get("state") in READY_STATES  # type: ignore[union-attr]


def describe(result: Result) -> str:
    """One short phrase for a reply: its state, or what went wrong."""
    if isinstance(result, LinkError):
        return str(result)
    if result.get("ok") is not True:
        return f"refused: {result.get('error') or 'no reason given'}"
    return str(result.get("state"))


class StatusPoller:
    """STATUS to the robots every ``period`` s from its own thread; rounds go into ``results``.

    ``args`` go with every request (``{"lease_s": L}`` in a run, renewing the lease; none for
    ``watch``).  ``results`` holds (wall time, [(id, reply or LinkError), ...]) per round.

    :meth:`submit` runs other link work (the operator's START and STOP from the live page) in
    the same thread, between two rounds: so the link has one user during the run, and a round
    that came back before such a command is in ``results`` before the command's future is done
    (a reader that drains ``results`` first never takes an older round for news).
    """

    def __init__(
        self, link: FleetLink, ids: Sequence[str], period: float, args: Mapping[str, Any] | None = None
    ) -> None:
        self.link = link
        self.ids = list(ids)
        self.period = period
        self.args = dict(args) if args else None
        self.results: queue.Queue[tuple[float, list[tuple[str, Result]]]] = queue.Queue()
        self.rounds = 0
        self._stop = threading.Event()
        self._jobs: queue.Queue[tuple[Callable[..., Any], tuple[Any, ...], Future[Any]] | None] = (
            queue.Queue()
        )
        self._thread = threading.Thread(target=self._run, name="kobot-arena-status", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future[Any]:
        """Run ``fn(*args)`` in the poller's thread before its next round; its result as a future.

        A job submitted after :meth:`stop` is cancelled.
        """
        future: Future[Any] = Future()
        if self._stop.is_set():
            future.cancel()
        else:
            self._jobs.put((fn, args, future))
        return future

    def _run(self) -> None:
        next_at = time.monotonic()
        while not self._stop.is_set():
            if time.monotonic() >= next_at:
                results = self.link.request("STATUS", self.ids, self.args)
                self.rounds += 1
                self.results.put((time.time(), results))
                next_at += self.period
                if next_at < time.monotonic():  # a slow round: skip ahead rather than burst
                    next_at = time.monotonic()
            try:
                job = self._jobs.get(timeout=max(0.0, next_at - time.monotonic()))
            except queue.Empty:
                continue
            if job is None:  # stop() woke us
                break
            fn, args, future = job
            if future.set_running_or_notify_cancel():
                try:
                    future.set_result(fn(*args))
                except BaseException as exc:
                    future.set_exception(exc)
        while True:  # whatever was submitted and not run: cancelled
            try:
                job = self._jobs.get_nowait()
            except queue.Empty:
                break
            if job is not None:
                job[2].cancel()

    def stop(self) -> None:
        """Stop polling; returns once no request is in flight."""
        self._stop.set()
        self._jobs.put(None)
        if self._thread.is_alive():
            self._thread.join(self.link.timeout * 2 + 5.0)

    def drain(self) -> list[tuple[float, list[tuple[str, Result]]]]:
        """Every round that came back since the last drain."""
        out = []
        while True:
            try:
                out.append(self.results.get_nowait())
            except queue.Empty:
                return out
