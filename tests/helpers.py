"""Small helpers shared by the tests."""

from __future__ import annotations

import os
import re
import subprocess
import threading
import time
from collections.abc import Callable
from datetime import datetime
from typing import TypeVar

T = TypeVar("T")


def provided(available: bool, reason: str, env: str) -> bool:
    """Whether an optional part of a test can run: False when not ``available`` (the test goes on
    without it), but a failure naming ``reason`` when ``env`` is "1" (.ci/run provides the thing)."""
    if not available and os.environ.get(env) == "1":
        import pytest

        pytest.fail(f"{reason}, but {env}=1 (.ci/run provides it)", pytrace=False)
    return available


#: A thread or process that did not run for this long is stalled (a blocked write, a deadlock),
#: not merely late: timing checks that add the measured lateness to their bound require less.
STALL_S = 0.5


class Lateness:
    """How late this process's threads run: a thread sleeping 1 ms at a time keeps its worst wake-up.

    A timing check on a shared machine adds :attr:`worst` to the bound its design gives, instead
    of a guess at how loaded the machine (CI's two cores) will be; at normal load it is ~1 ms.
    """

    def __init__(self) -> None:
        self.worst = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lateness", daemon=True)

    def _run(self) -> None:
        before = time.monotonic()
        while not self._stop.wait(0.001):
            now = time.monotonic()
            self.worst, before = max(self.worst, now - before - 0.001), now

    def __enter__(self) -> Lateness:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(1.0)


def wait_until(condition: Callable[[], T], timeout: float = 2.0, every: float = 0.005) -> T | None:
    """Poll ``condition`` every ``every`` s: its first truthy value, or None after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not (value := condition()):
        if time.monotonic() > deadline:
            return None
        time.sleep(every)
    return value


def one_line_exit_2(p: subprocess.CompletedProcess[str], *needles: str) -> str:
    """Assert a tool refused with exit 2 and one short stderr line (no traceback) holding every needle.

    Short: under 700 characters, so an error never echoes a huge value back (issue 12 item 5).
    """
    assert p.returncode == 2, p.stderr[-2000:]
    assert "Traceback" not in p.stderr, p.stderr[-2000:]
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr[-2000:]
    assert len(lines[0]) < 700, f"{len(lines[0])} characters"
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def lease_expiry(log: str) -> tuple[datetime, float]:
    """An agent log's one "lease expired" line: its time stamp (local) and how late past the lease's end."""
    lines = [line for line in log.splitlines() if "lease expired" in line]
    assert len(lines) == 1, log[-2000:]
    late = re.search(r"\(([0-9.]+) s past its end\)", lines[0])
    assert late is not None, lines[0]
    return datetime.fromisoformat(lines[0].split()[0]), float(late.group(1))
