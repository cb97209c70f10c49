"""One agent per state directory: an flock on ``STATE/agent.lock``, held for the process's life.

Two agents on one state directory (a user's default ``~/.local/state/kobot-agent`` is shared by
every agent that user starts) would race on the learning state's files and lose one agent's
learning.  The agent that learns takes this lock before it reads anything there; a second one
exits 2 at once, naming the holder's pid (written into the lock file).  The lock is the kernel's:
it dies with the process, so an agent killed with SIGKILL or a power cut leaves no stale lock.
Readers that change nothing (``kobot-agent --show-state``, ``deploy/fleet collect``) need no lock:
saves are atomic renames, so they see either generation whole.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import stat
from pathlib import Path

from hal.config import show

LOCK_NAME = "agent.lock"


class StateDirInUse(RuntimeError):
    """Another live process holds the state directory's lock (``pid``, None if it has not said)."""

    def __init__(self, directory: Path, pid: int | None) -> None:
        who = f"pid {pid}" if pid is not None else "a process that has not written its pid yet"
        super().__init__(
            f"state.dir {show(str(directory))} is in use by another kobot-agent ({who}): one agent per "
            "state directory; stop that one or give this one another state.dir"
        )
        self.pid = pid


class StateDirLock:
    """The lock on one state directory; :meth:`acquire` once, :meth:`release` (or exit) ends it."""

    def __init__(self, directory: str | os.PathLike[str]) -> None:
        self.directory = Path(directory)
        self.path = self.directory / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> StateDirLock:
        """Take the lock now or raise :class:`StateDirInUse`; OSError if the file cannot be made."""
        flags = os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW | os.O_NONBLOCK
        fd = os.open(self.path, flags, 0o600)
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                raise OSError(errno.EINVAL, f"{self.path} is not a regular file")
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise StateDirInUse(self.directory, _pid_in(fd)) from None
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd
        return self

    def release(self) -> None:
        """Let go (idempotent); the file stays, holding a pid nobody locks any more."""
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = None

    def __enter__(self) -> StateDirLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def _pid_in(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii").strip()
    except (OSError, UnicodeDecodeError):
        return None
    return int(text) if text.isdigit() else None
