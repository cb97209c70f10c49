"""When a live view's next update is due: a fixed rate that never bunches up after a slow turn."""

from __future__ import annotations

from collections.abc import Callable


class Pacer:
    """``due()`` is true at most ``rate_hz`` times a second of ``clock``; behind (a slow turn, the
    first one), the next is a full period from now instead of a burst of catch-up updates."""

    def __init__(self, rate_hz: float, clock: Callable[[], float]) -> None:
        self.period = 1.0 / rate_hz
        self._clock = clock
        self._next = 0.0

    def due(self) -> bool:
        now = self._clock()
        if now < self._next:
            return False
        self._next += self.period
        if self._next <= now:
            self._next = now + self.period
        return True

    def now(self) -> None:
        """Make the next call due (the content changed: show it at once)."""
        self._next = 0.0
