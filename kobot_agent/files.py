"""Durable file writes: what a power cut at any instant must not break.

A new file is written under a temporary name in the same directory, flushed and
fsynced, renamed over the old one, and the directory is fsynced, so the name
always points at either the old content or the new, never at half of it.
:func:`user_state_home` says where a user's (not a service's) state files go, and
:func:`retry_delay` how long a writer whose write failed waits before it tries again.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

#: after a failed durable write, the first retry comes after this; each further failure
#: doubles the delay up to the ceiling (s).  The learning-state saves and the link's
#: counter file both use it.
RETRY_FIRST_S = 1.0
RETRY_MAX_S = 60.0


def retry_delay(failures: int) -> float:
    """Seconds to wait before the next attempt after ``failures`` (>= 1) failures in a row."""
    return min(RETRY_MAX_S, RETRY_FIRST_S * 2.0 ** min(failures - 1, 16))


def fsync_dir(directory: str | os.PathLike[str]) -> None:
    """Make a rename or creation in ``directory`` durable."""
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: str | os.PathLike[str], data: bytes, mode: int = 0o600) -> None:
    """Replace ``path`` with ``data``: old or new content, never a mix."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent)


def write_json_atomic(path: str | os.PathLike[str], obj: Any) -> None:
    """``obj`` as compact JSON, written with :func:`write_atomic`."""
    write_atomic(path, json.dumps(obj, separators=(",", ":")).encode())


def user_state_home(environ: Mapping[str, str] | None = None) -> Path:
    """The user's state directory by the XDG Base Directory spec: ``$XDG_STATE_HOME`` when it is
    an absolute path, else ``~/.local/state`` (``$HOME``, else the password database)."""
    environ = os.environ if environ is None else environ
    xdg = environ.get("XDG_STATE_HOME", "")
    if os.path.isabs(xdg):
        return Path(xdg)
    home = environ.get("HOME") or str(Path.home())
    return Path(home) / ".local" / "state"
