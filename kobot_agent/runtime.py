"""The agent's tick loop: HAL read, agent/controller step, HAL drive, at a fixed period.

Time, sleeping, signals, files and sockets live here, never in the controller.
The loop runs on the monotonic clock; at ``speed`` > 1 it paces ``speed`` times
faster than ``tick_s`` (simulated backends), with ``speed=None`` it does not
sleep.  Between ticks it waits in ``select`` on the command link and a signal
wake-up pipe, so commands are answered at once and SIGTERM ends the wait.

Every tick: count overruns, save the learning state when it changed (at most
every ``save_every_s``), feed the systemd watchdog (also while a backend waits inside ``read``
for its world: ``set_wait_hook``).  Any exception from the HAL
or the controller stops the motors first, is logged, and ``run`` returns 1.

A failed save is never taken for a saved state: the state stays unsaved, the save
is retried with backoff (1 s doubling to 60 s), the failure is logged once per
episode (one line) and its end once, and STATUS shows ``last_save_ok`` and
``unsaved_s`` (how long learning has been in memory only).  The periodic status
line comes every ``status_every_s`` of robot time but at most once per second of
wall time, so ``--speed max`` does not flood the log.

The run lease (docs/link-protocol.md#the-run-lease): a request carrying ``lease_s`` L (START
takes one; any later request renews it) keeps the robot RUNNING until L seconds of the
monotonic clock, wall time whatever the speed, pass without a renewal; then the agent stops
itself as STOP would (motors off, learning saved) and says so once.  STOP clears it.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import select
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from hal.backend import Backend, BackendFault, backend_status
from hal.config import show
from kobot_agent import notify
from kobot_agent.agent import Agent, RunState
from kobot_agent.controller import State
from kobot_agent.files import RETRY_MAX_S, retry_delay
from kobot_agent.store import SaveThrottle, StateStore

log = logging.getLogger("kobot_agent")

#: how many datagrams one wake-up may handle: bounded so junk never delays a tick
LINK_BATCH = 16
#: status lines are at least this far apart in wall time (s), whatever the speed
STATUS_MIN_WALL_S = 1.0
#: the longest run lease a request may ask for (s)
MAX_LEASE_S = 3600.0


def lease_from(args: dict[str, Any]) -> float | None:
    """The ``lease_s`` a request's args carry (None: none); ValueError naming it when it is bad."""
    if "lease_s" not in args:
        return None
    value = args["lease_s"]
    # comparisons, not float(): a 400-digit integer is refused, not overflowed
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 < value <= MAX_LEASE_S:
        raise ValueError(f"lease_s: got {show(value)}, expected seconds in (0, {MAX_LEASE_S:g}]")
    return float(value)


class Runtime:
    """Runs one agent against one backend until stopped, out of time, or failed."""

    def __init__(
        self,
        backend: Backend,
        agent: Agent,
        rng: np.random.Generator,
        tick_s: float,
        speed: float | None = 1.0,
        status_every_s: float = 300.0,
        store: StateStore | None = None,
        save_every_s: float = 5.0,
        link: Any = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.backend = backend
        self.agent = agent
        self.rng = rng
        self.period = 0.0 if speed is None else tick_s / speed
        self.status_every_s = status_every_s
        self.store = store
        self.throttle = SaveThrottle(save_every_s)
        self.link = link
        self.clock = clock
        self.ticks = 0
        self.overruns = 0
        #: None until a save was attempted, then whether the last attempt succeeded
        self.last_save_ok: bool | None = None
        #: failed attempts in the current failure episode (0 when the last save succeeded)
        self.save_failures = 0
        #: the tick loop does not try to save again before this (monotonic s; backoff after a failure)
        self.next_save_retry = -math.inf
        self._unsaved_since: float | None = None
        self._failing_since = 0.0
        #: the run lease: its length (s) and when it runs out (monotonic s); None: no lease
        self.lease_s: float | None = None
        self.lease_until: float | None = None
        #: leases that ran out (the agent stopped itself)
        self.lease_expiries = 0
        #: the cue intensity of the last frame read (None before the first tick)
        self.intensity: float | None = None
        self.started = clock()
        self._stop = False
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        watchdog = notify.watchdog_interval()
        self._watchdog_every = watchdog / 3 if watchdog else None
        self._last_watchdog = -math.inf
        # a backend whose read() may wait long (a world server's robot waits for its world) calls
        # this meanwhile, so the link is answered and the watchdog fed as between ticks
        set_hook = getattr(backend, "set_wait_hook", None)
        if set_hook is not None:
            set_hook(self._while_waiting)

    # -- control from outside -------------------------------------------------------

    def request_stop(self, *_: Any) -> None:
        """Ask the loop to stop at once (signal-safe; ends the current wait).

        A backend whose ``read`` may wait long (a world server's robot waits for its frame) has
        ``interrupt()``: it is called too, and the frame that read then returns is not acted on.
        """
        self._stop = True
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"\0")
        interrupt = getattr(self.backend, "interrupt", None)
        if interrupt is not None:
            with contextlib.suppress(Exception):
                interrupt()

    def install_signal_handlers(self) -> None:
        """SIGINT and SIGTERM stop the loop cleanly (main thread only)."""
        if threading.current_thread() is not threading.main_thread():
            return
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self.request_stop)

    def handle(self, command: str, args: dict[str, Any]) -> dict[str, Any]:
        """The link's handler: the agent's reply plus the runtime's own figures.

        ``lease_s`` in ``args``: START runs under that lease and any other request renews
        a lease that is held; STOP clears it.  A bad ``lease_s`` refuses the request, but
        never a STOP: a STOP always stops.
        """
        if self.lease_until is not None:  # a renewal that comes too late renews nothing
            self._check_lease(self.clock())
        try:
            lease = lease_from(args)
        except ValueError as exc:
            if command != "STOP":
                return {**self.agent.status(), **self._figures(), "ok": False, "error": str(exc)}
            lease = None
        before = self.agent.state
        body = self.agent.command(command)
        if command == "STOP" and before is not self.agent.state:
            self.backend.stop()
        if command in ("STOP", "RESET-LEARNING"):
            self.save()
        running = self.agent.state is RunState.RUNNING
        if command == "STOP":
            self.lease_s = self.lease_until = None
        elif lease is not None and running and (command == "START" or self.lease_until is not None):
            self.lease_s, self.lease_until = lease, self.clock() + lease
        body.update(self._figures())
        return body

    def _figures(self) -> dict[str, Any]:
        """The runtime's part of a STATUS reply."""
        agent = self.agent
        intensity, now = self.intensity, self.clock()
        until = self.lease_until
        return {
            "intensity": None if intensity is None else round(intensity, 1),
            "waiting": agent.state is RunState.RUNNING and agent.controller.state is State.WAIT,
            "lease_remaining_s": None if until is None else round(max(0.0, until - now), 3),
            "uptime_s": round(now - self.started, 3),
            "ticks": self.ticks,
            "overruns": self.overruns,
            "last_save_ok": self.last_save_ok,
            "save_failures": self.save_failures,
            "unsaved_s": round(self.unsaved_s(), 3),
            "hal": backend_status(self.backend),
        }

    def _check_lease(self, now: float) -> None:
        """Stop the robot, once, when its lease ran out without a renewal."""
        until = self.lease_until
        if until is None or now < until:
            return
        late = now - until
        lease, self.lease_s, self.lease_until = self.lease_s, None, None
        if not self.agent.stop():
            return
        self.backend.stop()
        self.lease_expiries += 1
        log.warning(
            "lease expired: no request renewed the %g s lease (%.2f s past its end): STOPPED, motors off",
            lease,
            late,
        )
        self.save()

    def unsaved_s(self) -> float:
        """For how long (monotonic seconds) learning has been in memory only; 0 when all is saved."""
        if self.store is None or not self.agent.unsaved:
            return 0.0
        if self._unsaved_since is None:
            self._unsaved_since = self.clock()
        return self.clock() - self._unsaved_since

    # -- the loop -------------------------------------------------------------------

    def run(self, duration: float | None = None) -> int:
        """Tick until stopped (0), out of ``duration`` backend seconds (0), or failed (1).

        A stop whose last save fails exits 1 too: learning was lost, so it was no clean stop.
        """
        backend = self.backend
        agent = self.agent
        rng = self.rng
        clock = self.clock
        start: float | None = None
        next_status = 0.0  # robot time
        next_status_wall = -math.inf  # and at least STATUS_MIN_WALL_S of wall time apart
        deadline = clock()
        code = 0
        if agent.unsaved:
            self.save()  # from the first tick on there is always a loadable state
        notify.ready()
        try:
            while not self._stop:
                begin = clock()
                frame = backend.read()
                if self._stop:  # stopped while reading: act on nothing more
                    break
                if start is None:
                    start = frame.t
                elapsed = frame.t - start
                if duration is not None and elapsed >= duration:
                    break
                self.intensity = frame.intensity
                if self.lease_until is not None:
                    self._check_lease(clock())
                backend.drive(agent.tick(frame, rng))
                self.ticks += 1
                if agent.unsaved:
                    if self._unsaved_since is None:
                        self._unsaved_since = begin
                    self.throttle.mark_dirty()
                if self.throttle.due(begin) and begin >= self.next_save_retry:
                    self.save()
                if elapsed >= next_status and begin >= next_status_wall:
                    while next_status <= elapsed:
                        next_status += self.status_every_s
                    next_status_wall = begin + STATUS_MIN_WALL_S
                    self._status(frame.t, frame.intensity)
                self._feed_watchdog(begin)
                deadline = self._wait(deadline)
        except BackendFault as exc:  # the hardware's designed way out: its message says it all
            with contextlib.suppress(Exception):
                backend.stop()
            log.error("tick failed: %s; motors stopped, exiting", exc)
            code = 1
        except Exception:  # a bug: the traceback is what its reader needs
            with contextlib.suppress(Exception):
                backend.stop()
            log.exception("tick failed: motors stopped, exiting")
            code = 1
        finally:
            with contextlib.suppress(Exception):
                backend.stop()
            notify.stopping()
            if not self.save():  # a stop that lost learning is not a clean stop: exit 1
                log.error(
                    "shutdown: the learning state could not be saved; the last %.1f s of learning are lost",
                    self.unsaved_s(),
                )
                code = code or 1
            os.close(self._wake_r)
            os.close(self._wake_w)
        return code

    def save(self) -> bool:
        """Write the learning state now if it changed; True when it is on disk.

        Never raises.  A failure leaves the state unsaved (so it is tried again, after
        the backoff in the tick loop; explicit saves try at once) and is logged once per
        failure episode.
        """
        learning = self.agent.learning
        if self.store is None or learning is None or not self.agent.unsaved:
            return True
        if self._unsaved_since is None:
            self._unsaved_since = self.clock()
        revision = learning.revision  # what is being written; a later change stays unsaved
        try:
            self.store.save(learning.to_dict())
        except Exception as exc:
            self._save_failed(exc)
            return False
        now = self.clock()
        if self.save_failures:
            log.warning(
                "learning state saved to %s again, after %d failed attempts over %.1f s",
                self.store.directory,
                self.save_failures,
                now - self._failing_since,
            )
        self.agent.mark_saved(learning, revision)
        self.throttle.saved(now)
        self.last_save_ok = True
        self.save_failures = 0
        self.next_save_retry = -math.inf
        self._unsaved_since = None
        return True

    def _save_failed(self, exc: Exception) -> None:
        now = self.clock()
        self.last_save_ok = False
        self.save_failures += 1
        self.next_save_retry = now + retry_delay(self.save_failures)
        if self.save_failures == 1:  # one line per episode: no traceback, no line per tick
            self._failing_since = now
            log.error(
                "saving the learning state to %s failed (%s: %s); it stays unsaved and is retried "
                "with backoff (up to every %g s) until a save succeeds",
                self.store.directory if self.store is not None else "?",
                type(exc).__name__,
                " ".join(str(exc).split())[:300],
                RETRY_MAX_S,
            )

    def _wait(self, deadline: float) -> float:
        """Sleep until the next tick, answering the link meanwhile; the next deadline."""
        link = self.link
        if self.period <= 0.0:
            if link is not None:
                link.poll(LINK_BATCH)
            return deadline
        deadline += self.period
        late = self.clock() - deadline
        if late > 0.0:  # this tick's work ran past the next tick's start
            self.overruns += 1
            if late > self.period:
                deadline = self.clock()  # far behind: do not try to catch up
        watch = [self._wake_r] if link is None else [self._wake_r, link.fileno()]
        while not self._stop:
            delay = deadline - self.clock()
            if delay <= 0.0:
                break
            ready, _, _ = select.select(watch, [], [], delay)
            if self._wake_r in ready:
                with contextlib.suppress(OSError):
                    os.read(self._wake_r, 64)
            if link is not None and (link.fileno() in ready):
                link.poll(LINK_BATCH)
        return deadline

    def _while_waiting(self) -> None:
        """What the loop does between ticks, for a backend waiting inside read()."""
        if self.link is not None:
            self.link.poll(LINK_BATCH)
        self._feed_watchdog(self.clock())

    def _feed_watchdog(self, now: float) -> None:
        if self._watchdog_every is not None and now - self._last_watchdog >= self._watchdog_every:
            self._last_watchdog = now
            notify.watchdog()

    def _status(self, t: float, intensity: float) -> None:
        agent = self.agent
        fields: dict[str, Any] = {
            "t": round(t, 1),
            "state": agent.state.value,
            "behaviour": agent.controller.state.name,
            "I": round(intensity),
            "ticks": self.ticks,
            "overruns": self.overruns,
        }
        if agent.learning is not None:
            fields["epoch"] = agent.learning.epoch
        if agent.meter.actions:
            fields["actions"] = agent.meter.actions
        if self.lease_until is not None:
            fields["lease_s"] = round(max(0.0, self.lease_until - self.clock()), 1)
        if self.store is not None:
            fields["save_ok"] = self.last_save_ok
            fields["unsaved_s"] = round(self.unsaved_s(), 1)
        if self.link is not None:
            fields["link_rejected"] = self.link.rejected
        extra = getattr(self.backend, "diagnostics", None)
        if extra is not None:
            fields.update(extra())
        log.info("status %s", " ".join(f"{k}={v}" for k, v in fields.items()))


def parse_speed(text: str) -> float | None:
    """``"max"`` -> None (no pacing); otherwise a positive factor of real time."""
    if text == "max":
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"--speed {text!r}: expected a positive number or 'max'")
    return value
