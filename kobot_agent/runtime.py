"""The agent's tick loop: HAL read, controller step, HAL drive, at a fixed period.

Time, sleeping and signals live here, never in the controller.  The loop runs
on the monotonic clock; at ``speed`` > 1 it paces ``speed`` times faster than
``tick_s`` (for simulated backends), and with ``speed=None`` it does not sleep.
"""

from __future__ import annotations

import logging
import math
import signal
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from hal.backend import Backend
from kobot_agent.controller import Controller

log = logging.getLogger("kobot_agent")


class Runtime:
    """Runs one controller against one backend until stopped or out of time."""

    def __init__(
        self,
        backend: Backend,
        controller: Controller,
        rng: np.random.Generator,
        tick_s: float,
        speed: float | None = 1.0,
        status_every_s: float = 300.0,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.backend = backend
        self.controller = controller
        self.rng = rng
        self.period = 0.0 if speed is None else tick_s / speed
        self.status_every_s = status_every_s
        self.clock = clock
        self.sleep = sleep
        self.ticks = 0
        self.overruns = 0
        self._stop = False

    def request_stop(self, *_: Any) -> None:
        """Ask the loop to stop at the end of the current tick (signal-safe)."""
        self._stop = True

    def run(self, duration: float | None = None) -> int:
        """Tick until stopped, or until ``duration`` seconds of backend time have passed."""
        backend = self.backend
        step = self.controller.step
        rng = self.rng
        start: float | None = None
        next_status = 0.0
        deadline = self.clock()
        try:
            while not self._stop:
                frame = backend.read()
                if start is None:
                    start = frame.t
                elapsed = frame.t - start
                if duration is not None and elapsed >= duration:
                    break
                backend.drive(step(frame, frame.t, rng))
                self.ticks += 1
                if elapsed >= next_status:
                    next_status += self.status_every_s
                    self._status(frame.t, frame.intensity)
                if self.period > 0.0:
                    deadline += self.period
                    delay = deadline - self.clock()
                    if delay > 0.0:
                        self.sleep(delay)
                    else:
                        self.overruns += 1
                        if delay < -self.period:
                            deadline = self.clock()  # far behind: do not try to catch up
        finally:
            backend.stop()
        return 0

    def _status(self, t: float, intensity: float) -> None:
        extra = getattr(self.backend, "diagnostics", None)
        fields: dict[str, Any] = {
            "t": round(t, 1),
            "state": self.controller.state.name,
            "I": round(intensity),
            "ticks": self.ticks,
            "overruns": self.overruns,
        }
        if extra is not None:
            fields.update(extra())
        log.info("status %s", " ".join(f"{k}={v}" for k, v in fields.items()))


def install_signal_handlers(runtime: Runtime) -> None:
    """SIGINT and SIGTERM stop the loop cleanly at the next tick boundary."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, runtime.request_stop)


def parse_speed(text: str) -> float | None:
    """``"max"`` -> None (no pacing); otherwise a positive factor of real time."""
    if text == "max":
        return None
    value = float(text)
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"--speed {text!r}: expected a positive number or 'max'")
    return value
