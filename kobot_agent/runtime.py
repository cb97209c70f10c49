"""The agent's tick loop: HAL read, agent/controller step, HAL drive, at a fixed period.

Time, sleeping, signals, files and sockets live here, never in the controller.
The loop runs on the monotonic clock; at ``speed`` > 1 it paces ``speed`` times
faster than ``tick_s`` (simulated backends), with ``speed=None`` it does not
sleep.  Between ticks it waits in ``select`` on the command link and a signal
wake-up pipe, so commands are answered at once and SIGTERM ends the wait.

Every tick: count overruns, save the learning state when it changed (at most
every ``save_every_s``), feed the systemd watchdog (also while waiting for the next tick, so a
tick longer than ``WatchdogSec`` does not get a healthy agent killed).  Any exception from the HAL
or the controller stops the motors first, is logged, and ``run`` returns 1.

A failed save is never taken for a saved state: the state stays unsaved, the save
is retried with backoff (1 s doubling to 60 s), the failure is logged once per
episode (one line) and its end once, and STATUS shows ``last_save_ok`` and
``unsaved_s`` (how long learning has been in memory only).  The periodic status
line comes every ``status_every_s`` of robot time but at most once per second of
wall time, so ``--speed max`` does not flood the log.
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
from kobot_agent import notify
from kobot_agent.agent import Agent
from kobot_agent.files import RETRY_MAX_S, retry_delay
from kobot_agent.store import SaveThrottle, StateStore

log = logging.getLogger("kobot_agent")

#: how many datagrams one wake-up may handle: bounded so junk never delays a tick
LINK_BATCH = 16
#: status lines are at least this far apart in wall time (s), whatever the speed
STATUS_MIN_WALL_S = 1.0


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
        self.started = clock()
        self._stop = False
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        watchdog = notify.watchdog_interval()
        self._watchdog_every = watchdog / 3 if watchdog else None
        self._last_watchdog = -math.inf

    # -- control from outside -------------------------------------------------------

    def request_stop(self, *_: Any) -> None:
        """Ask the loop to stop at once (signal-safe; ends the current wait)."""
        self._stop = True
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"\0")

    def install_signal_handlers(self) -> None:
        """SIGINT and SIGTERM stop the loop cleanly (main thread only)."""
        if threading.current_thread() is not threading.main_thread():
            return
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self.request_stop)

    def handle(self, command: str, args: dict[str, Any]) -> dict[str, Any]:
        """The link's handler: the agent's reply plus the runtime's own figures."""
        before = self.agent.state
        body = self.agent.command(command)
        if command == "STOP" and before is not self.agent.state:
            self.backend.stop()
        if command in ("STOP", "RESET-LEARNING"):
            self.save()
        body.update(
            uptime_s=round(self.clock() - self.started, 3),
            ticks=self.ticks,
            overruns=self.overruns,
            last_save_ok=self.last_save_ok,
            save_failures=self.save_failures,
            unsaved_s=round(self.unsaved_s(), 3),
            hal=backend_status(self.backend),
        )
        return body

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
                if start is None:
                    start = frame.t
                elapsed = frame.t - start
                if duration is not None and elapsed >= duration:
                    break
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
            now = self.clock()
            delay = deadline - now
            if delay <= 0.0:
                break
            if self._watchdog_every is not None:  # a tick may be longer than WatchdogSec: feed it here too
                self._feed_watchdog(now)
                delay = min(delay, self._last_watchdog + self._watchdog_every - now)
            ready, _, _ = select.select(watch, [], [], delay)
            if self._wake_r in ready:
                with contextlib.suppress(OSError):
                    os.read(self._wake_r, 64)
            if link is not None and (link.fileno() in ready):
                link.poll(LINK_BATCH)
        return deadline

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
        if self.store is not None:
            fields["save_ok"] = self.last_save_ok
            fields["unsaved_s"] = round(self.unsaved_s(), 1)
        if self.link is not None:
            fields["link_rejected"] = self.link.rejected
        extra = getattr(self.backend, "diagnostics", None)
        if extra is not None:
            fields.update(extra())
        log.info("status %s", " ".join(f"{k}={v}" for k, v in fields.items()))
