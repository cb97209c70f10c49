"""Durable learning-state storage: atomic, checksummed saves with one previous generation.

The robot is power-cut, so every save must leave a loadable state behind at
every instant.  A save writes ``state.json.tmp`` (flush, fsync), hard-links the
current good ``state.json`` to ``state.prev.json`` (atomic replace), renames the
temporary file over ``state.json`` and fsyncs the directory after each step.
At load a file that fails its checks is renamed to ``<name>.corrupt-<UTC time>``
with a loud log line and the other generation is used.  The payload (the
learning state's ``to_dict()``) is opaque here, except through the optional
``validate`` callable: a payload it refuses counts as corrupt, exactly as a bad
checksum does.  Format: docs/state-files.md.
"""

from __future__ import annotations

import enum
import errno
import hashlib
import json
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from hal.inputfile import InputFileError, read_input
from kobot_agent.files import fsync_dir

log = logging.getLogger(__name__)

FORMAT = "kobot-agent-state-file"
FORMAT_VERSION = 1
CURRENT = "state.json"
PREVIOUS = "state.prev.json"
_TMP_SUFFIX = ".tmp"
_CORRUPT_MARK = ".corrupt-"
#: a state file is refused above this size: the largest learning state the config allows
#: (64 landmarks x 4096 actions, kobot_agent.params) is about 6 MB
MAX_STATE_BYTES = 16 << 20


class CorruptState(ValueError):
    """A state file is truncated, unparsable, of an unknown version or fails its checksum."""


class LoadStatus(enum.Enum):
    LOADED = "loaded"  # a valid generation was found
    NONE = "none"  # no state at all: nothing was ever saved here
    UNLOADABLE = "unloadable"  # state present (or moved aside before) but none valid


@dataclass(frozen=True)
class Generation:
    """One valid state file: its payload and when it was written (wall clock, informational)."""

    path: Path
    payload: dict[str, Any]
    saved_at: datetime


@dataclass(frozen=True)
class LoadResult:
    status: LoadStatus
    payload: dict[str, Any] | None = None
    path: Path | None = None
    saved_at: datetime | None = None
    moved_aside: tuple[Path, ...] = ()

    @property
    def from_previous(self) -> bool:
        """True when the current generation was unusable and the previous one was loaded."""
        return self.path is not None and self.path.name == PREVIOUS


def canonical(payload: dict[str, Any]) -> bytes:
    """The bytes the checksum covers: sorted keys, no whitespace, ASCII, no NaN/inf."""
    return json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False).encode("ascii")


def encode(payload: dict[str, Any], saved_at: datetime) -> bytes:
    """A complete state file's bytes for ``payload``."""
    if not isinstance(payload, dict):
        raise TypeError(f"payload must be a dict, got {type(payload).__name__}")
    envelope = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "saved_at": saved_at.astimezone(UTC).isoformat(timespec="milliseconds"),
        "sha256": hashlib.sha256(canonical(payload)).hexdigest(),
        "payload": payload,
    }
    return json.dumps(envelope, sort_keys=True, allow_nan=False).encode("ascii") + b"\n"


def decode(data: bytes, path: Path) -> Generation:
    """Check and unpack a state file's bytes; raises :class:`CorruptState` saying what is wrong."""
    if not data:
        raise CorruptState(f"{path}: empty file (truncated)")
    try:
        doc = json.loads(data)
    except (ValueError, RecursionError) as e:  # UnicodeDecodeError is a ValueError
        raise CorruptState(f"{path}: not valid JSON, truncated or garbled ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise CorruptState(f"{path}: not a {FORMAT} document")
    if doc.get("version") != FORMAT_VERSION:
        raise CorruptState(
            f"{path}: format version {doc.get('version')!r}, this agent reads {FORMAT_VERSION}"
        )
    payload, digest, stamp = doc.get("payload"), doc.get("sha256"), doc.get("saved_at")
    if not isinstance(payload, dict) or not isinstance(digest, str) or not isinstance(stamp, str):
        raise CorruptState(f"{path}: payload, sha256 or saved_at missing or of the wrong type")
    try:
        actual = hashlib.sha256(canonical(payload)).hexdigest()
        saved_at = datetime.fromisoformat(stamp)
    except (ValueError, RecursionError) as e:
        raise CorruptState(f"{path}: bad payload or saved_at ({e})") from None
    if actual != digest:
        raise CorruptState(f"{path}: checksum mismatch (stored {digest[:12]}..., actual {actual[:12]}...)")
    return Generation(path, payload, saved_at)


def read_file(path: Path) -> Generation:
    """Read and check one state file (OSError if it cannot be read, CorruptState if it is bad)."""
    return decode(read_input(path, MAX_STATE_BYTES), Path(path))


def _write_synced(path: Path, data: bytes) -> None:
    """Create ``path`` afresh (never writing through an old name or link) and fsync it."""
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o600)
    with open(fd, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


class StateStore:
    """The learning state's two generations in ``directory`` (created on first save).

    ``validate(payload)``, when given, raises ValueError for a payload that must not be
    loaded (a field of the wrong type or out of range): such a file is treated as corrupt.
    """

    def __init__(
        self, directory: str | os.PathLike[str], validate: Callable[[dict[str, Any]], object] | None = None
    ) -> None:
        self.directory = Path(directory)
        self.current = self.directory / CURRENT
        self.previous = self.directory / PREVIOUS
        self.validate = validate

    def check(self, data: bytes, path: Path) -> Generation:
        """:func:`decode` plus ``validate``; CorruptState when either refuses the file."""
        gen = decode(data, path)
        if self.validate is not None:
            try:
                self.validate(gen.payload)
            except ValueError as e:
                raise CorruptState(f"{path}: invalid content ({e})") from None
        return gen

    def save(self, payload: dict[str, Any]) -> None:
        """Atomically replace the current generation, keeping the old one as the previous."""
        data = encode(payload, datetime.now(UTC))
        self.directory.mkdir(parents=True, exist_ok=True, mode=0o700)
        tmp = self.current.with_name(CURRENT + _TMP_SUFFIX)
        try:
            _write_synced(tmp, data)
            self._rotate()
            os.replace(tmp, self.current)
            fsync_dir(self.directory)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise

    def _rotate(self) -> None:
        """Make a valid current generation the previous one; quarantine an invalid one."""
        try:
            old = read_input(self.current, MAX_STATE_BYTES)
        except FileNotFoundError:
            return
        except InputFileError as e:  # a FIFO, a device, a huge file: never the previous generation
            self._move_aside(self.current, e)
            return
        try:
            self.check(old, self.current)
        except CorruptState as e:
            self._move_aside(self.current, e)
            return
        tmp = self.previous.with_name(PREVIOUS + _TMP_SUFFIX)
        tmp.unlink(missing_ok=True)
        try:
            os.link(self.current, tmp)
        except OSError as e:  # no hard links on this file system: copy the checked bytes
            if e.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EMLINK):
                raise
            _write_synced(tmp, old)
        os.replace(tmp, self.previous)
        fsync_dir(self.directory)

    def _move_aside(self, path: Path, why: Exception) -> Path:
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
        target = path.with_name(f"{path.name}{_CORRUPT_MARK}{stamp}")
        n = 0
        while target.exists():
            n += 1
            target = path.with_name(f"{path.name}{_CORRUPT_MARK}{stamp}-{n}")
        os.replace(path, target)
        fsync_dir(self.directory)
        log.error("LEARNING STATE FILE CORRUPT: %s; moved aside to %s", why, target.name)
        return target

    def load(self, *, move_aside: bool = True) -> LoadResult:
        """The newest valid generation; bad files are renamed aside unless ``move_aside`` is False.

        Status NONE means nothing was ever stored here; UNLOADABLE means state files exist
        (or were moved aside earlier) but none is valid.  Leftover temporary files from an
        interrupted save are removed (they never hold the only copy).
        """
        moved: list[Path] = []
        found: Generation | None = None
        present = False
        for path in (self.current, self.previous):
            if move_aside:
                path.with_name(path.name + _TMP_SUFFIX).unlink(missing_ok=True)
            try:
                data = read_input(path, MAX_STATE_BYTES)
            except FileNotFoundError:
                continue
            except OSError as e:
                present = True
                log.error("cannot read learning state file %s: %s", path, e)
                continue
            present = True
            try:
                gen = self.check(data, path)
            except CorruptState as e:
                if move_aside:
                    moved.append(self._move_aside(path, e))
                else:
                    log.error("learning state file is corrupt: %s", e)
                continue
            if found is None:
                found = gen
        if found is not None:
            if found.path == self.previous:
                log.warning(
                    "loaded the PREVIOUS learning state generation %s (saved %s)", found.path, found.saved_at
                )
            return LoadResult(LoadStatus.LOADED, found.payload, found.path, found.saved_at, tuple(moved))
        if present or moved or self._has_quarantined():
            log.error("learning state present in %s but no generation is loadable", self.directory)
            return LoadResult(LoadStatus.UNLOADABLE, moved_aside=tuple(moved))
        return LoadResult(LoadStatus.NONE)

    def _has_quarantined(self) -> bool:
        try:
            return any(_CORRUPT_MARK in p.name for p in self.directory.iterdir())
        except FileNotFoundError:
            return False


class SaveThrottle:
    """Rate-limits saves after learning updates: at most one per ``min_interval_s``.

    The tick loop calls :meth:`mark_dirty` after each update and saves when
    :meth:`due` says so (building the payload only then), then calls :meth:`saved`.
    ``now`` is the monotonic clock; the first save after an update is immediate.
    """

    def __init__(self, min_interval_s: float) -> None:
        if min_interval_s < 0:
            raise ValueError(f"min_interval_s must be >= 0, got {min_interval_s}")
        self.min_interval_s = min_interval_s
        self.dirty = False
        self._last: float | None = None

    def mark_dirty(self) -> None:
        self.dirty = True

    def due(self, now: float) -> bool:
        return self.dirty and (self._last is None or now - self._last >= self.min_interval_s)

    def saved(self, now: float) -> None:
        self.dirty = False
        self._last = now
