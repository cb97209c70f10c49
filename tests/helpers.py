"""Small helpers shared by the tests."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable


def wait_until(condition: Callable[[], object], timeout: float = 2.0) -> bool:
    """Poll ``condition`` every 5 ms until it is truthy or ``timeout`` passes."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def one_line_exit_2(p: subprocess.CompletedProcess[str], *needles: str) -> str:
    """Assert a tool refused with exit 2 and one stderr line (no traceback) holding every needle."""
    assert p.returncode == 2, p.stderr[-2000:]
    assert "Traceback" not in p.stderr, p.stderr[-2000:]
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr[-2000:]
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]
