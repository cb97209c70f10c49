"""What a robot's runs leave for the paper's plots: STATUS counters and an on-robot ``trace.csv``.

:class:`RunMeter` is the agent's observer of its controller's events (kobot_agent.events):
it counts the finished landmark actions and their rewards since the run started, keeps the
exploration rate of the latest choice, and hands one :class:`TraceRow` per finished action
to a sink.  :class:`TraceFile` is that sink on a robot: ``trace.csv`` in the state directory,
in the simulator's trace schema (:data:`TRACE_COLUMNS`, what ``kobot-sim --out`` writes), one
row appended and handed to the kernel as each action finishes, rotated to ``trace.csv.1`` at
``max_bytes`` (so at most two files).  A write that fails is logged once per failure episode
and reported (``error``); it never raises into the tick.  docs/state-files.md has the format.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from hal.cliutil import csv_line
from kobot_agent.events import ActionChosen, ActionFinished, Event
from kobot_agent.methods.base import Outcome

log = logging.getLogger("kobot_agent")

#: trace.csv's columns, the robot's and the simulator's (numbers rounded by hal.cliutil's policy)
TRACE_COLUMNS = ("robot", "t", "epoch", "landmark", "action", "epsilon", "outcome", "reward")
TRACE_HEADER = ",".join(TRACE_COLUMNS) + "\n"
#: how far back from the end a cut-short last line is looked for when a trace is reopened
_TAIL_BYTES = 4096


class TraceRow(NamedTuple):
    """One finished action: when, the robot's epoch (actions chosen so far), what and how it ended."""

    t: float
    epoch: int
    landmark: int
    action: int
    #: the exploration rate it was chosen with (NaN: the method has none)
    epsilon: float
    outcome: Outcome
    #: NaN: no reward (no update)
    reward: float


def trace_line(robot: int | str, row: TraceRow) -> str:
    """``row`` of robot ``robot`` as one line of trace.csv (newline included)."""
    values = (robot, row.t, row.epoch, row.landmark, row.action, row.epsilon, row.outcome.name.lower())
    return csv_line(TRACE_COLUMNS, (*values, row.reward))


TraceSink = Callable[[TraceRow], bool]


class RunMeter:
    """Counts one robot's finished actions and rewards since :meth:`restart` (the run's start).

    ``epoch()`` gives the learning state's epoch (read when an action is chosen: the epoch the
    choice opened); ``sink``, when given, receives each finished action's row and says whether
    it was written.
    """

    def __init__(self, epoch: Callable[[], int], sink: TraceSink | None = None) -> None:
        self._epoch_of = epoch
        self.sink = sink
        self.restart()

    def restart(self) -> None:
        """A new run: every counter back to zero (the latest epsilon and epoch are kept)."""
        #: finished landmark actions
        self.actions = 0
        #: the sum of the rewards given (actions without a reward left out)
        self.rewards = 0.0
        #: the latest reward given (None: none yet in this run)
        self.last_reward: float | None = None
        #: rows the sink wrote
        self.trace_rows = 0
        if not hasattr(self, "_epoch"):
            self._epoch = 0
            #: the exploration rate of the latest choice (NaN: none yet, or the method has none)
            self.epsilon = math.nan

    def __call__(self, event: Event) -> None:
        kind = type(event)
        if kind is ActionChosen:
            self.epsilon = event.epsilon
            self._epoch = self._epoch_of()
        elif kind is ActionFinished:
            self.actions += 1
            reward = event.reward
            if not math.isnan(reward):
                self.rewards += reward
                self.last_reward = reward
            if self.sink is not None:
                row = TraceRow(
                    event.t, self._epoch, event.landmark, event.action, self.epsilon, event.outcome, reward
                )
                if self.sink(row):
                    self.trace_rows += 1


class TraceFile:
    """``trace.csv`` (robot ``robot``'s rows), appended one row at a time, rotated at ``max_bytes``.

    Opened at the first row (a robot that never finishes an action writes nothing).  A file
    that does not start with the header (another format) is rotated away first; a last line
    cut short (a power cut mid-write) is cut off, so rows never run together.  Each row goes
    to the kernel in one ``write`` (no buffer of ours holds rows back); a write that fails or
    comes up short is undone (truncated back), so the file holds whole rows only.
    """

    #: a failure episode ends once this much has been written since its last failed row: on a full
    #: disk a row that fits the file's last page (or the bytes a cut-short row gave back) is written,
    #: and the next fails again, which is the same episode, not a recovery to log
    RECOVERY_BYTES = 4096

    def __init__(self, path: str | os.PathLike[str], max_bytes: int, robot: str) -> None:
        if max_bytes < 2 * len(TRACE_HEADER):
            raise ValueError(f"max_bytes {max_bytes}: too small for a trace")
        self.path = Path(path)
        self.rotated = self.path.with_name(self.path.name + ".1")
        self.max_bytes = int(max_bytes)
        self.robot = robot
        #: None while writing works; the last failure's one-line reason otherwise
        self.error: str | None = None
        #: rows that could not be written in the current failure episode
        self.failed_rows = 0
        self._written_since_failure = 0
        self._fd: int | None = None
        self._size = 0

    def append(self, row: TraceRow) -> bool:
        """Write ``row``; True when it is in the file.  Never raises."""
        data = trace_line(self.robot, row).encode("ascii")
        try:
            if self._fd is None:
                self._open()
            if self._size + len(data) > self.max_bytes:
                self._rotate()
            self._write(data)
        except (OSError, ValueError) as exc:
            self._failed(exc)
            return False
        if self.error is not None:
            self._written_since_failure += len(data)
            if self._written_since_failure >= self.RECOVERY_BYTES:
                log.warning("trace %s written again, after %d rows could not be", self.path, self.failed_rows)
                self.error = None
                self.failed_rows = 0
        return True

    def close(self) -> None:
        """Flush to disk and close (idempotent; never raises)."""
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.fsync(self._fd)
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = None

    # -- inside --------------------------------------------------------------------------

    def _open(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        fd = _open_append(self.path)
        try:
            size = os.fstat(fd).st_size
            keep = _whole_rows(fd, size) if size else 0
            if keep is None:  # another format, or no line structure: kept aside, never appended to
                os.close(fd)
                fd = -1
                os.replace(self.path, self.rotated)
                log.warning("trace %s is not a trace: moved to %s", self.path, self.rotated.name)
                fd = _open_append(self.path)
                keep = 0
            elif keep != size:
                os.ftruncate(fd, keep)
        except BaseException:
            if fd >= 0:
                os.close(fd)
            raise
        self._fd, self._size = fd, keep
        if keep == 0:
            self._write(TRACE_HEADER.encode())

    def _rotate(self) -> None:
        """trace.csv becomes trace.csv.1 (the older .1 goes), and a fresh trace.csv starts."""
        self.close()
        os.replace(self.path, self.rotated)
        log.info("trace %s reached %d bytes: rotated to %s", self.path, self._size, self.rotated.name)
        self._open()

    def _write(self, data: bytes) -> None:
        assert self._fd is not None
        written = 0
        try:
            written = os.write(self._fd, data)
            if written != len(data):
                raise OSError(f"short write ({written} of {len(data)} bytes)")
        except BaseException:
            if written:  # a partial row: undo it, so the file holds whole rows only
                with contextlib.suppress(OSError):
                    os.ftruncate(self._fd, self._size)
            raise
        self._size += written

    def _failed(self, exc: Exception) -> None:
        self.failed_rows += 1
        self._written_since_failure = 0
        reason = f"{type(exc).__name__}: {' '.join(str(exc).split())[:160]}"
        if self.error is None:  # one line per failure episode, never one per row
            log.error("writing the trace %s failed (%s); its rows are lost until it works", self.path, reason)
        self.error = reason
        self.close()  # reopened (and re-checked) at the next row


def _open_append(path: Path) -> int:
    return os.open(path, os.O_RDWR | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC, 0o600)


def _whole_rows(fd: int, size: int) -> int | None:
    """How many leading bytes of a non-empty trace are whole lines (a last line without its newline,
    cut short by a power cut, is left out); None when it does not start with the header."""
    if os.pread(fd, len(TRACE_HEADER), 0) != TRACE_HEADER.encode():
        return None
    start = max(0, size - _TAIL_BYTES)
    tail = os.pread(fd, size - start, start)
    end = tail.rfind(b"\n")
    return None if end < 0 else start + end + 1
