"""The tools' end of the link: signed requests to one or many robots, matched signed replies."""

from __future__ import annotations

import contextlib
import dataclasses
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
    HELLO,
    KIND_REPLY,
    KIND_REQUEST,
    MAX_COUNTER,
    MAX_DATAGRAM,
    MAX_SENDER_LEN,
    SENDER_RE,
    STATE_CHANGING,
    CounterError,
    Frame,
    FrameError,
    LinkError,
    LinkTimeout,
    Target,
    decode_frame,
    encode_frame,
)

#: a counter file is refused above this size (it holds one small JSON object)
MAX_COUNTER_FILE = 4096
#: an unanswered request is sent again (the same datagram) this often (s): a datagram lost to a
#: flood or a full buffer costs this much, not the request
RESEND_S = 0.1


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
    """The tools' end: signed requests, matched signed replies (link protocol 2: a hello, then the request).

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
        #: the session of the last reply matched (informational: a robot's session changes at restart)
        self.last_session = HELLO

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
        """Send to every target at once, wait up to ``timeout`` s in all; a reply body or an error each.

        Each robot is first asked its session (a hello, link protocol 2), then sent the command in
        that session; a state-changing command to a target addressed to ``"*"`` goes to the id the
        hello's reply names (a robot refuses such a command unless it is named).  A request still
        unanswered is sent again (the same datagram) every :data:`RESEND_S` s until the timeout,
        so a datagram lost to a flood or a busy robot costs a moment, not the request.
        """
        command = command.upper()
        if command not in COMMANDS:
            raise ValueError(f"unknown command {command!r} (known: {', '.join(COMMANDS)})")
        deadline = time.monotonic() + timeout
        results: list[dict[str, Any] | LinkError | None] = [None] * len(targets)
        n = len(targets)
        counters = self.next_counters(2 * n) if n else range(0)  # a hello and a request per robot
        pending: dict[int, _Job] = {}  # counter -> what it is
        with _Sockets() as socks:
            for i, target in enumerate(targets):
                job = _Job(i, target, counters[n + i])
                body = {"cmd": "HELLO", "args": {}, "to": target.to}
                self._send(socks, job, counters[i], HELLO, body, pending, results)
            resend = time.monotonic() + RESEND_S
            while pending and (now := time.monotonic()) < deadline:
                if now >= resend:  # the same datagrams again: a lost one costs RESEND_S, not the request
                    for job in pending.values():
                        with contextlib.suppress(OSError):
                            job.sock.sendto(job.data, job.sockaddr)
                    resend = now + RESEND_S
                readable, _, _ = select.select(socks.all(), [], [], max(0.0, min(deadline, resend) - now))
                for sock in readable:
                    for frame in self._receive(sock, pending):
                        job = pending.pop(frame.counter)
                        self._answer(socks, job, frame, command, args, pending, results)
        for job in pending.values():
            results[job.index] = LinkTimeout(f"no reply within {timeout:g} s")
        return [r if r is not None else LinkError("not sent") for r in results]

    def _send(
        self,
        socks: _Sockets,
        job: _Job,
        counter: int,
        session: int,
        body: dict[str, Any],
        pending: dict[int, _Job],
        results: list[Any],
    ) -> None:
        job.data = encode_frame(self._key, KIND_REQUEST, self.sender_id, counter, body, session)
        try:
            job.sock, job.sockaddr = socks.to(job.target)
            job.sock.sendto(job.data, job.sockaddr)
        except (OSError, UnicodeError) as exc:  # UnicodeError: a host name IDNA cannot encode
            results[job.index] = LinkError(f"cannot send to {job.target.host}:{job.target.port}: {exc}")
            return
        pending[counter] = job

    def _answer(
        self,
        socks: _Sockets,
        job: _Job,
        frame: Frame,
        command: str,
        args: Mapping[str, Any] | None,
        pending: dict[int, _Job],
        results: list[Any],
    ) -> None:
        """The next step for ``job`` after ``frame``: its request after the hello, a retry, or done."""
        body = frame.body
        if job.stage == "hello":
            to = job.target.to
            if command in STATE_CHANGING and to == "*":
                robot_id = body.get("robot_id")
                if not isinstance(robot_id, str) or not robot_id or robot_id == "*":
                    results[job.index] = LinkError("the robot's hello reply names no robot_id")
                    return
                to = robot_id
            job.stage, job.body = "request", {"cmd": command, "args": dict(args or {}), "to": to}
            self._send(socks, job, job.counter, frame.session, job.body, pending, results)
        elif body.get("session_changed") is True and job.stage == "request":
            # the robot started a new session in between (its sender table filled): once more in it
            job.stage = "again"
            (counter,) = self.next_counters(1)
            self._send(socks, job, counter, frame.session, job.body, pending, results)
        else:
            results[job.index] = body

    def _receive(self, sock: socket.socket, pending: Mapping[int, Any]) -> list[Frame]:
        """The replies queued on ``sock`` that answer a pending request (bounded drain)."""
        out = []
        for _ in range(64):
            try:
                data, _addr = sock.recvfrom(MAX_DATAGRAM + 1)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # an ICMP error on some platforms; the timeout will report it
                break
            try:
                frame = decode_frame(self._key, data)
            except FrameError:
                self.ignored_replies += 1
                continue
            if frame.kind != KIND_REPLY or frame.sender != self.sender_id or frame.counter not in pending:
                self.ignored_replies += 1  # forged, stale or duplicate
                continue
            if any(f.counter == frame.counter for f in out):
                self.ignored_replies += 1
                continue
            self.last_session = frame.session
            out.append(frame)
        return out


@dataclasses.dataclass
class _Job:
    """One robot's exchange: a hello, then the request (and once more if the session changed)."""

    index: int
    target: Target
    counter: int  # the request's (the hello's comes before it)
    stage: str = "hello"
    body: dict[str, Any] = dataclasses.field(default_factory=dict)
    data: bytes = b""
    sock: Any = None
    sockaddr: Any = None


class _Sockets:
    """The client's sockets for one exchange: one per address family, closed at the end."""

    def __init__(self) -> None:
        self._by_family: dict[int, socket.socket] = {}
        self._addresses: dict[tuple[str, int], tuple[int, Any]] = {}

    def to(self, target: Target) -> tuple[socket.socket, Any]:
        """The socket and address to reach ``target`` (resolved once per exchange)."""
        key = (target.host, target.port)
        if key not in self._addresses:
            self._addresses[key] = _resolve(target.host, target.port)
        family, sockaddr = self._addresses[key]
        if family not in self._by_family:
            sock = socket.socket(family, socket.SOCK_DGRAM)
            sock.setblocking(False)
            self._by_family[family] = sock
        return self._by_family[family], sockaddr

    def all(self) -> list[socket.socket]:
        return list(self._by_family.values())

    def __enter__(self) -> _Sockets:
        return self

    def __exit__(self, *exc: object) -> None:
        for sock in self._by_family.values():
            sock.close()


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
