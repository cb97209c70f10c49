"""Logging set-up: stdlib logging to stderr, one line per event.

Under systemd, stderr goes to journald, which stamps every line itself; there
the lines carry no timestamp but a ``<N>`` syslog-priority prefix, so
``journalctl -p warning`` works.  Whether journald is listening is read from
``$JOURNAL_STREAM`` ("device:inode"), which must match stderr's own fstat:
a shell started from a service inherits the variable, not the stream.
"""

from __future__ import annotations

import logging
import os
import sys

# logging level -> syslog priority, as journald reads it from a "<N>" line prefix
_PRIORITY = ((logging.CRITICAL, 2), (logging.ERROR, 3), (logging.WARNING, 4), (logging.INFO, 6))


def journald_on_stderr() -> bool:
    """True when ``$JOURNAL_STREAM`` names the very file that fd 2 is."""
    device, sep, inode = os.environ.get("JOURNAL_STREAM", "").partition(":")
    try:
        st = os.fstat(2)
        return bool(sep) and st.st_dev == int(device) and st.st_ino == int(inode)
    except (OSError, ValueError):
        return False


class _OneLine(logging.Formatter):
    """Folds multi-line messages and tracebacks into one line ("|" between lines)."""

    def __init__(self, fmt: str, datefmt: str | None, journald: bool) -> None:
        super().__init__(fmt, datefmt)
        self.journald = journald

    def format(self, record: logging.LogRecord) -> str:
        text = " | ".join(super().format(record).splitlines())
        if self.journald:
            prio = next((p for level, p in _PRIORITY if record.levelno >= level), 7)
            text = f"<{prio}>{text}"
        return text


def setup_logging(level: int | str = logging.INFO) -> None:
    """Route all logging to stderr at ``level`` (replacing earlier handlers)."""
    journald = journald_on_stderr()
    if journald:
        formatter = _OneLine("%(levelname)s %(name)s: %(message)s", None, journald=True)
    else:
        formatter = _OneLine(
            "%(asctime)s.%(msecs)03d %(levelname)s %(name)s: %(message)s", "%Y-%m-%dT%H:%M:%S", False
        )
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(formatter)
    if isinstance(level, str):
        level = level.upper()
    logging.basicConfig(level=level, handlers=[handler], force=True)
