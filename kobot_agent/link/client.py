"""The tools' end of the link: signed requests to one or many robots, matched signed replies."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import select
import socket
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from kobot_agent.files import write_json_atomic
from kobot_agent.link.wire import (
    COMMANDS,
    KIND_REPLY,
    KIND_REQUEST,
    MAX_DATAGRAM,
    MAX_SENDER_LEN,
    SENDER_RE,
    FrameError,
    LinkError,
    LinkTimeout,
    Target,
    decode_frame,
    encode_frame,
)


class LinkClient:
    """The tools' end: signed requests, matched signed replies.

    Counters are ``max(time.time_ns(), floor + 1)`` where ``floor`` is the last counter
    this client used; with ``counter_path`` the floor is persisted (under an flock) before
    anything is sent, so counters rise across restarts even if the wall clock steps back.
    """

    def __init__(
        self, key: bytes, sender_id: str, counter_path: str | os.PathLike[str] | None = None
    ) -> None:
        if not SENDER_RE.fullmatch(sender_id):
            raise ValueError(
                f"sender id {sender_id!r}: expected 1-{MAX_SENDER_LEN} characters of A-Za-z0-9._@:-"
            )
        self._key = key
        self.sender_id = sender_id
        self._counter_path = Path(counter_path) if counter_path is not None else None
        self._last = 0
        self._lock = threading.Lock()
        self.ignored_replies = 0

    def next_counters(self, n: int = 1) -> range:
        """Reserve ``n`` consecutive fresh counters (persisted first when counter_path is set)."""
        with self._lock:
            start = max(time.time_ns(), self._last + 1)
            if self._counter_path is not None:
                with _flocked(self._counter_path):
                    start = max(start, _read_floor(self._counter_path) + 1)
                    write_json_atomic(
                        self._counter_path, {"sender": self.sender_id, "counter": start + n - 1}
                    )
            self._last = start + n - 1
            return range(start, start + n)

    def request(
        self,
        host: str,
        port: int,
        command: str,
        timeout: float = 2.0,
        *,
        args: Mapping[str, Any] | None = None,
    ) -> dict[str, Any]:
        """Send one command and return the reply body; raises LinkTimeout / LinkError."""
        (result,) = self.request_many([Target(host, port)], command, timeout, args=args)
        if isinstance(result, LinkError):
            raise result
        return result

    def request_many(
        self,
        targets: Sequence[Target],
        command: str,
        timeout: float,
        *,
        args: Mapping[str, Any] | None = None,
    ) -> list[dict[str, Any] | LinkError]:
        """Send to every target at once, wait up to ``timeout`` s; a reply body or an error each."""
        command = command.upper()
        if command not in COMMANDS:
            raise ValueError(f"unknown command {command!r} (known: {', '.join(COMMANDS)})")
        results: list[dict[str, Any] | LinkError | None] = [None] * len(targets)
        pending: dict[int, int] = {}  # counter -> index into targets
        socks: dict[int, socket.socket] = {}
        try:
            for i, (target, counter) in enumerate(
                zip(targets, self.next_counters(len(targets)), strict=True)
            ):
                body = {"cmd": command, "args": dict(args or {}), "to": target.to}
                data = encode_frame(self._key, KIND_REQUEST, self.sender_id, counter, body)
                try:
                    family, sockaddr = _resolve(target.host, target.port)
                    if family not in socks:
                        socks[family] = socket.socket(family, socket.SOCK_DGRAM)
                        socks[family].setblocking(False)
                    socks[family].sendto(data, sockaddr)
                except OSError as exc:
                    results[i] = LinkError(f"cannot send to {target.host}:{target.port}: {exc}")
                    continue
                pending[counter] = i
            deadline = time.monotonic() + timeout
            while pending and (remaining := deadline - time.monotonic()) > 0:
                readable, _, _ = select.select(list(socks.values()), [], [], remaining)
                for sock in readable:
                    self._receive(sock, pending, results)
        finally:
            for sock in socks.values():
                sock.close()
        for i in pending.values():
            results[i] = LinkTimeout(f"no reply within {timeout:g} s")
        return [r if r is not None else LinkError("not sent") for r in results]

    def _receive(self, sock: socket.socket, pending: dict[int, int], results: list[Any]) -> None:
        for _ in range(64):  # bounded drain per wake-up
            try:
                data, _addr = sock.recvfrom(MAX_DATAGRAM + 1)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # an ICMP error on some platforms; the timeout will report it
                return
            try:
                frame = decode_frame(self._key, data)
            except FrameError:
                self.ignored_replies += 1
                continue
            if frame.kind != KIND_REPLY or frame.sender != self.sender_id or frame.counter not in pending:
                self.ignored_replies += 1  # forged, stale or duplicate
                continue
            results[pending.pop(frame.counter)] = frame.body


def _resolve(host: str, port: int) -> tuple[int, Any]:
    family, _, _, _, sockaddr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
    return family, sockaddr


def _read_floor(path: Path) -> int:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return 0
    except (OSError, ValueError) as exc:
        raise LinkError(
            f"counter file {path}: unreadable ({exc}); delete it to restart from the clock"
        ) from None
    counter = data.get("counter") if isinstance(data, dict) else None
    if not isinstance(counter, int) or isinstance(counter, bool) or counter < 0:
        raise LinkError(f"counter file {path}: no counter; delete it to restart from the clock")
    return counter


@contextlib.contextmanager
def _flocked(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    fd = os.open(path.with_name(path.name + ".lock"), os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)
