"""systemd service notifications (sd_notify) with no dependency: one datagram to ``$NOTIFY_SOCKET``.

With ``Type=notify`` systemd waits for READY=1 before it considers the agent
started, and with ``WatchdogSec=`` it kills and restarts the agent unless
WATCHDOG=1 arrives in time.  Outside systemd (no ``$NOTIFY_SOCKET``) every call
is a no-op returning False, so the agent runs the same from a shell.
"""

from __future__ import annotations

import logging
import os
import socket

log = logging.getLogger(__name__)


def _address(value: str) -> str | None:
    if value.startswith("@"):  # abstract namespace socket
        return "\0" + value[1:]
    if value.startswith("/"):
        return value
    return None  # e.g. vsock: addresses, which the agent never runs under


def notify(message: str) -> bool:
    """Send ``message`` (newline-separated VAR=value lines) to systemd; True when sent."""
    value = os.environ.get("NOTIFY_SOCKET", "")
    address = _address(value) if value else None
    if address is None:
        return False
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
            sock.sendto(message.encode("utf-8"), address)
    except OSError as e:
        log.debug("sd_notify to %s failed: %s", value, e)
        return False
    return True


def ready() -> bool:
    """Tell systemd start-up is complete (ends ``Type=notify``'s start timeout)."""
    return notify("READY=1")


def watchdog() -> bool:
    """Keep-alive ping; send at least every half of :func:`watchdog_interval`."""
    return notify("WATCHDOG=1")


def stopping() -> bool:
    """Tell systemd a clean shutdown has begun."""
    return notify("STOPPING=1")


def status(text: str) -> bool:
    """One-line free-form status shown by ``systemctl status``."""
    return notify("STATUS=" + " ".join(text.splitlines()))


def watchdog_interval() -> float | None:
    """The watchdog timeout in seconds, or None when no watchdog applies to this process.

    From ``$WATCHDOG_USEC``; when ``$WATCHDOG_PID`` is set it must be this process's
    pid (a child that inherited the environment must not ping for its parent).
    """
    pid = os.environ.get("WATCHDOG_PID")
    if pid is not None and pid.strip() != str(os.getpid()):
        return None
    try:
        usec = int(os.environ.get("WATCHDOG_USEC", ""))
    except ValueError:
        return None
    return usec / 1e6 if usec > 0 else None
