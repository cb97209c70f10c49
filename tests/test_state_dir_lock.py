"""One agent per state directory (issue 26 item 1), with real agent subprocesses on the sim backend.

Two RLA agents on one state directory raced on ``state.json.tmp`` and one's learning was lost
(and, before the link's session redesign, one rewrote the other's replay counters).  Now the
first holds an flock on ``STATE/agent.lock`` for its life and a second exits 2 at once naming its
pid; a lock left by an agent killed with SIGKILL does not block the next; ``--show-state`` needs no
lock and leaves a running agent alone.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from helpers import one_line_exit_2

from kobot_agent.lock import LOCK_NAME, StateDirInUse, StateDirLock

#: a refusal is at once; starting python and reading the config takes a second or two
REFUSED_WITHIN_S = 15


def agent(state: Path, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "kobot_agent.cli",
        "--hal",
        "sim",
        "--set",
        "controller.method=rla",
        "--set",
        f"state.dir={state}",
        "--set",
        "state.save_every_s=0",
        *extra,
    ]


def start(state: Path) -> subprocess.Popen[str]:
    """A running agent, once it has loaded its state and ticks (its first status line)."""
    proc = subprocess.Popen(
        agent(state, "--speed", "20", "--set", "agent.status_every_s=1"), stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if " status " in line or not line:
            break
    assert proc.poll() is None, "the first agent did not start"
    return proc


def stop(proc: subprocess.Popen[str]) -> int:
    proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_second_agent_on_a_locked_state_directory_exits_2_at_once_naming_the_holder(tmp_path: Path) -> None:
    state = tmp_path / "state"
    first = start(state)
    try:
        t0 = time.monotonic()
        second = subprocess.run(
            agent(state, "--speed", "max", "--duration", "600"),
            capture_output=True,
            text=True,
            timeout=REFUSED_WITHIN_S * 2,
        )
        took = time.monotonic() - t0
        line = one_line_exit_2(second, "is in use by another kobot-agent", f"(pid {first.pid})")
        assert took < REFUSED_WITHIN_S, (took, line)
        assert "one agent per state directory" in line
        # read-only: --show-state needs no lock and does not disturb the running agent
        show = subprocess.run(agent(state, "--show-state"), capture_output=True, text=True, timeout=60)
        assert show.returncode == 0 and json.loads(show.stdout)["status"] == "loaded", show.stderr
        assert first.poll() is None
    finally:
        assert stop(first) == 0
    saved = json.loads((state / "state.json").read_text())
    assert saved["format"] == "kobot-agent-state-file"
    assert not list(state.glob("*.tmp"))


def test_a_lock_left_by_an_agent_killed_with_sigkill_does_not_block(tmp_path: Path) -> None:
    state = tmp_path / "state"
    killed = start(state)
    killed.kill()
    killed.wait(timeout=10)
    assert (state / LOCK_NAME).read_text().strip() == str(killed.pid)  # the file stays, the lock does not
    after = subprocess.run(
        agent(state, "--speed", "max", "--duration", "200"), capture_output=True, text=True, timeout=120
    )
    assert after.returncode == 0, after.stderr[-2000:]


def test_the_lock_in_process(tmp_path: Path) -> None:
    with StateDirLock(tmp_path) as held:
        assert (tmp_path / LOCK_NAME).exists()
        try:
            StateDirLock(tmp_path).acquire()
        except StateDirInUse as exc:
            assert exc.pid is not None and str(exc.pid) in str(exc)
        else:
            raise AssertionError("a second lock on a held directory was granted")
        held.release()
        StateDirLock(tmp_path).acquire().release()  # free again
