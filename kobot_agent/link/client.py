"""The tools' end of the link: signed requests to one or many robots, matched signed replies."""

from __future__ import annotations

import contextlib
import fcntl
import getpass
import json
import os
import re
import select
import socket
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from hal.inputfile import read_input
from kobot_agent.files import user_state_home, write_json_atomic
from kobot_agent.link.wire import (
    COMMANDS,
    KIND_REPLY,
    KIND_REQUEST,
    MAX_COUNTER,
    MAX_DATAGRAM,
    MAX_SENDER_LEN,
    SENDER_RE,
    STATE_CHANGING,
    CounterError,
    FrameError,
    LinkError,
    LinkTimeout,
    Target,
    decode_frame,
    encode_frame,
)

#: a counter file is refused above this size (it holds one small JSON object)
MAX_COUNTER_FILE = 4096


def default_sender() -> str:
    """The sender id a tool uses when not told: ``USER@HOST``, made safe for the wire (SENDER_RE).

    kobot-fleet and deploy/fleet both default to it, so an operator's commands share one
    counter floor (:func:`default_counter_file`) whichever tool sends them.
    """
    try:
        user = getpass.getuser()
    except (KeyError, OSError):
        user = "fleet"
    return re.sub(r"[^A-Za-z0-9._@:-]", "-", f"{user}@{socket.gethostname()}")[:MAX_SENDER_LEN]


def default_counter_file(sender: str) -> Path:
    """Where a tool persists ``sender``'s counter floor: ``$XDG_STATE_HOME/kobot-fleet/SENDER.counter.json``
    (``~/.local/state`` without ``XDG_STATE_HOME``), the operator's own state, not a robot's."""
    return user_state_home() / "kobot-fleet" / f"{sender}.counter.json"


class LinkClient:
    """The tools' end: signed requests, matched signed replies.

    Counters are ``max(time.time_ns(), floor + 1)`` where ``floor`` is the last counter
    this client used; with ``counter_path`` the floor is persisted (under an flock) before
    anything is sent, so counters rise across restarts even if the wall clock steps back.
    A sender whose counters would pass 2**64 - 1 gets :class:`CounterError` (use another
    sender id), never a request it cannot sign.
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
                    self._check_room(start, n)
                    write_json_atomic(
                        self._counter_path, {"sender": self.sender_id, "counter": start + n - 1}
                    )
            self._check_room(start, n)
            self._last = start + n - 1
            return range(start, start + n)

    def _check_room(self, start: int, n: int) -> None:
        if start + n - 1 > MAX_COUNTER:
            raise CounterError(
                f"sender {self.sender_id}: counters used up (the next would pass 2**64 - 1); "
                "use another sender id (kobot-fleet --sender)"
            )

    def request(
        self,
        host: str,
        port: int,
        command: str,
        timeout: float = 2.0,
        *,
        args: Mapping[str, Any] | None = None,
        to: str = "*",
    ) -> dict[str, Any]:
        """Send one command to robot ``to`` and return the reply body; raises LinkTimeout / LinkError."""
        (result,) = self.request_many([Target(host, port, to)], command, timeout, args=args)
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
        """Send to every target at once, wait up to ``timeout`` s; a reply body or an error each.

        A state-changing command to a target addressed to ``"*"`` first asks that robot
        its id with a STATUS (a robot refuses such a command unless it is named), so it
        may take up to twice ``timeout``.
        """
        command = command.upper()
        if command not in COMMANDS:
            raise ValueError(f"unknown command {command!r} (known: {', '.join(COMMANDS)})")
        if command in STATE_CHANGING and any(t.to == "*" for t in targets):
            return self._named(targets, command, timeout, args)
        return self._send_all(targets, command, timeout, args)

    def _named(
        self, targets: Sequence[Target], command: str, timeout: float, args: Mapping[str, Any] | None
    ) -> list[dict[str, Any] | LinkError]:
        """``command`` to each target under the id its STATUS reply names."""
        unnamed = [i for i, t in enumerate(targets) if t.to == "*"]
        results: list[dict[str, Any] | LinkError | None] = [None] * len(targets)
        named = list(targets)
        for i, reply in zip(
            unnamed, self._send_all([targets[i] for i in unnamed], "STATUS", timeout), strict=True
        ):
            robot_id = reply.get("robot_id") if isinstance(reply, dict) else None
            if isinstance(reply, LinkError) or reply.get("ok") is not True:
                results[i] = reply
            elif not isinstance(robot_id, str) or not robot_id or robot_id == "*":
                results[i] = LinkError("the robot's STATUS reply names no robot_id")
            else:
                named[i] = targets[i]._replace(to=robot_id)
        send = [i for i in range(len(targets)) if results[i] is None]
        for i, reply in zip(
            send, self._send_all([named[i] for i in send], command, timeout, args), strict=True
        ):
            results[i] = reply
        return [r if r is not None else LinkError("not sent") for r in results]

    def _send_all(
        self, targets: Sequence[Target], command: str, timeout: float, args: Mapping[str, Any] | None = None
    ) -> list[dict[str, Any] | LinkError]:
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
        data = json.loads(read_input(path, MAX_COUNTER_FILE))
    except FileNotFoundError:
        return 0
    except OSError as exc:  # a FIFO or a device is refused before it is opened (hal.inputfile)
        raise CounterError(
            f"counter file {path}: unreadable ({exc.strerror or exc}); delete it to restart from the clock"
        ) from None
    except (ValueError, RecursionError) as exc:
        raise CounterError(
            f"counter file {path}: unreadable ({exc}); delete it to restart from the clock"
        ) from None
    counter = data.get("counter") if isinstance(data, dict) else None
    if not isinstance(counter, int) or isinstance(counter, bool) or counter < 0:
        raise CounterError(f"counter file {path}: no counter; delete it to restart from the clock")
    if counter > MAX_COUNTER:
        raise CounterError(
            f"counter file {path}: counter beyond 2**64 - 1, which no robot can have accepted; "
            "delete it to restart from the clock"
        )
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
