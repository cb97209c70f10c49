"""A progress bar on stderr: runs done of total, elapsed, ETA.

On a terminal it redraws one line; into a file (a nohup log) it writes a line
at most every ``log_every`` seconds so the log stays readable.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


def _clock(seconds: float) -> str:
    s = round(seconds)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class Progress:
    """Counts finished runs; the ETA extrapolates the rate of runs computed so far."""

    def __init__(self, stream: TextIO | None = None, width: int = 30, log_every: float = 30.0) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.log_every = log_every
        self.tty = self.stream.isatty()
        self.total = self.done = self.cached = 0
        self.t0 = self._last = 0.0

    def start(self, total: int, cached: int) -> None:
        self.total, self.done, self.cached = total, cached, cached
        self.t0 = time.monotonic()
        self._last = -1.0
        self._draw(force=True)

    def advance(self) -> None:
        self.done += 1
        self._draw()

    def finish(self) -> None:
        if self.tty or self._last < 0 or self.done != self.total:
            self._draw(force=True)
        if self.tty:
            self.stream.write("\n")
        self.stream.flush()

    def line(self) -> str:
        elapsed = time.monotonic() - self.t0
        computed = self.done - self.cached
        left = self.total - self.done
        eta = _clock(elapsed / computed * left) if computed else "?"
        frac = self.done / self.total if self.total else 1.0
        fill = int(frac * self.width)
        bar = "#" * fill + "." * (self.width - fill)
        cached = f" ({self.cached} cached)" if self.cached else ""
        return f"[{bar}] {self.done}/{self.total} runs{cached}  elapsed {_clock(elapsed)}  ETA {eta}"

    def _draw(self, force: bool = False) -> None:
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r" + self.line())
        elif force or now - self._last >= self.log_every or self.done == self.total:
            now = max(now, 0.0)
            self.stream.write(self.line() + "\n")
            self._last = now
        else:
            return
        self.stream.flush()
