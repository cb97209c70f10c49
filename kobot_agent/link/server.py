"""The robot's end of the link: a non-blocking socket polled from the tick loop.

A request's counter must exceed the last one accepted from its sender; those
counters are persisted atomically before a command runs, so a captured datagram
stays dead after a restart.  Whatever else arrives is dropped and counted by
reason, never raised.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import socket
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from kobot_agent.files import write_json_atomic
from kobot_agent.link.wire import (
    COMMANDS,
    KIND_REPLY,
    KIND_REQUEST,
    MAX_DATAGRAM,
    MAX_SENDERS,
    REJECT_REASONS,
    STATE_FORMAT,
    Frame,
    FrameError,
    LinkStateError,
    decode_frame,
    encode_frame,
)

log = logging.getLogger("kobot_agent.link")

Handler = Callable[[str, dict[str, Any]], Mapping[str, Any]]


class LinkServer:
    """The robot's end: ``poll()`` once per tick handles at most a few datagrams.

    ``handler(command, args)`` runs for authentic, fresh requests and returns the reply
    body; the server adds ``ok`` (default true) and ``link_rejected``.  Exceptions from
    the handler propagate: it is the agent's own code.  ``robot_id`` (optional) makes
    requests addressed to another robot fail with ``wrong_target``.
    """

    def __init__(
        self,
        bind: str,
        port: int,
        key: bytes,
        state_path: str | os.PathLike[str],
        handler: Handler,
        *,
        robot_id: str | None = None,
    ) -> None:
        if not key:
            raise ValueError("empty link key")
        self._key = key
        self._handler = handler
        self._robot_id = robot_id
        self._state_path = Path(state_path)
        self._state_path.parent.mkdir(parents=True, exist_ok=True)
        for stale in self._state_path.parent.glob(f".{self._state_path.name}.*.tmp"):
            with contextlib.suppress(OSError):
                stale.unlink()
        self._last = _load_counters(self._state_path)
        self.rejections: dict[str, int] = dict.fromkeys(REJECT_REASONS, 0)
        self.accepted = 0
        self.send_errors = 0
        self.socket_errors = 0
        family, _, _, _, sockaddr = socket.getaddrinfo(
            bind or None, port, type=socket.SOCK_DGRAM, flags=socket.AI_PASSIVE
        )[0]
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._sock.setblocking(False)
            self._sock.bind(sockaddr)
        except OSError:
            self._sock.close()
            raise

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port); the real port when 0 asked for an ephemeral one."""
        host, port = self._sock.getsockname()[:2]
        return host, port

    @property
    def rejected(self) -> int:
        """Datagrams dropped so far, all reasons together (STATUS's ``link_rejected``)."""
        return sum(self.rejections.values())

    def fileno(self) -> int:
        """The socket's descriptor, for callers that want to select() on it."""
        return self._sock.fileno()

    def poll(self, max_datagrams: int = 16) -> int:
        """Handle what is queued, at most ``max_datagrams``; never blocks. Returns the count."""
        handled = 0
        while handled < max_datagrams and self._sock.fileno() >= 0:
            try:
                data, addr = self._sock.recvfrom(MAX_DATAGRAM + 1)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. an ICMP error queued on the socket
                self.socket_errors += 1
                log.debug("link: socket error %s", exc)
                handled += 1
                continue
            handled += 1
            self._handle(data, addr)
        return handled

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self._sock.close()

    def __enter__(self) -> LinkServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _handle(self, data: bytes, addr: Any) -> None:
        try:
            frame = decode_frame(self._key, data)
        except FrameError as exc:
            self._reject(exc.reason, addr)
            return
        if frame.kind != KIND_REQUEST:
            self._reject("not_request", addr)
            return
        if frame.counter <= self._last.get(frame.sender, 0):
            self._reject("replayed", addr, frame)
            return
        command, args, to = frame.body.get("cmd"), frame.body.get("args", {}), frame.body.get("to", "*")
        if not isinstance(args, dict) or not isinstance(to, str):
            self._reject("malformed", addr, frame)
            return
        if frame.sender not in self._last and len(self._last) >= MAX_SENDERS:
            self._reject("too_many_senders", addr, frame)
            return
        # Every authentic fresh request advances its sender's counter before anything runs.
        last = {**self._last, frame.sender: frame.counter}
        try:
            write_json_atomic(self._state_path, {"format": STATE_FORMAT, "version": 1, "senders": last})
        except OSError as exc:
            log.error("link: cannot persist %s (%s); refusing %s", self._state_path, exc, command)
            self._reject("persist_failed", addr, frame)
            self._reply(frame, addr, {"ok": False, "error": "cannot persist replay counters"})
            return
        self._last = last
        if to != "*" and self._robot_id is not None and to != self._robot_id:
            self._reject("wrong_target", addr, frame)
            self._reply(frame, addr, {"ok": False, "error": f"addressed to {to}, this is {self._robot_id}"})
            return
        if command not in COMMANDS:
            self._reject("bad_command", addr, frame)
            self._reply(frame, addr, {"ok": False, "error": f"unknown command {command!r}"})
            return
        self.accepted += 1
        log.info("link: %s from %s (counter %d)", command, frame.sender, frame.counter)
        self._reply(frame, addr, {"ok": True, **self._handler(command, dict(args))})

    def _reject(self, reason: str, addr: Any, frame: Frame | None = None) -> None:
        self.rejections[reason] += 1
        level = logging.WARNING if self.rejections[reason] == 1 else logging.DEBUG
        who = f" sender {frame.sender} counter {frame.counter}" if frame else ""
        log.log(level, "link: dropped datagram from %s: %s%s", addr[0], reason, who)

    def _reply(self, frame: Frame, addr: Any, body: dict[str, Any]) -> None:
        body["link_rejected"] = self.rejected
        try:
            data = encode_frame(self._key, KIND_REPLY, frame.sender, frame.counter, body)
        except (TypeError, ValueError) as exc:
            log.error("link: cannot encode reply: %s", exc)
            err = {"ok": False, "error": "reply not encodable", "link_rejected": self.rejected}
            data = encode_frame(self._key, KIND_REPLY, frame.sender, frame.counter, err)
        try:
            self._sock.sendto(data, addr)
        except OSError as exc:
            self.send_errors += 1
            log.warning("link: reply to %s failed: %s", addr[0], exc)


def _load_counters(path: Path) -> dict[str, int]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return {}
    except (OSError, ValueError) as exc:
        raise LinkStateError(f"{path}: unreadable replay counters ({exc}); move it aside to reset") from None
    senders = data.get("senders") if isinstance(data, dict) else None
    ok = (
        isinstance(senders, dict)
        and data.get("format") == STATE_FORMAT
        and all(
            isinstance(k, str) and isinstance(v, int) and not isinstance(v, bool) and v > 0
            for k, v in senders.items()
        )
    )
    if not ok:
        raise LinkStateError(f"{path}: not a {STATE_FORMAT} file; move it aside to reset")
    return dict(senders)
