"""The robot's end of the link: a non-blocking socket polled from the tick loop.

A request's counter must exceed the last one accepted from its sender; those
counters are persisted atomically before a command runs, so a captured datagram
stays dead after a restart.  A fresh counter advances in memory even when it cannot
be persisted: a state-changing request is then refused (STATUS, which changes nothing,
is still answered), a replay of it is dead at once, and the counters are written as soon
as the disk takes them again.
The sender table holds at most MAX_SENDERS entries; a full table forgets the sender
with the lowest counter and raises a floor that every unknown sender must beat, so
no replay comes back to life and a new operator is never shut out.  Requests that
change state must name this robot (``to``); ``"*"`` is for STATUS only.
Whatever else arrives is dropped and counted by reason, never raised.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import socket
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from kobot_agent.files import retry_delay, write_json_atomic
from kobot_agent.link.wire import (
    COMMANDS,
    KIND_REPLY,
    KIND_REQUEST,
    MAX_COUNTER,
    MAX_DATAGRAM,
    MAX_SENDERS,
    REJECT_REASONS,
    SENDER_RE,
    STATE_CHANGING,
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
    the handler propagate: it is the agent's own code.  ``robot_id`` is this robot's id:
    a request addressed to another robot, or a state-changing one addressed to ``"*"``,
    fails with ``wrong_target``.
    """

    def __init__(
        self,
        bind: str,
        port: int,
        key: bytes,
        state_path: str | os.PathLike[str],
        handler: Handler,
        *,
        robot_id: str,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not key:
            raise ValueError("empty link key")
        if not isinstance(robot_id, str) or not robot_id:
            raise ValueError("the link needs this robot's id")
        self._key = key
        self._handler = handler
        self._robot_id = robot_id
        self._clock = clock
        self._state_path = Path(state_path)
        self._state_path.parent.mkdir(parents=True, exist_ok=True)
        for stale in self._state_path.parent.glob(f".{self._state_path.name}.*.tmp"):
            with contextlib.suppress(OSError):
                stale.unlink()
        self._last, self._floor = _load_counters(self._state_path)
        while len(self._last) > MAX_SENDERS:  # a hand-made file: keep the bound
            self._evict()
        self.rejections: dict[str, int] = dict.fromkeys(REJECT_REASONS, 0)
        self.accepted = 0
        self.send_errors = 0
        self.socket_errors = 0
        #: replies sent shortened because they did not fit in a datagram
        self.shortened = 0
        #: senders forgotten because the table was full (their counters live on in the floor)
        self.evicted = 0
        #: counters accepted in memory but not yet on disk (a failed write); retried with backoff
        self.unpersisted = False
        self.persist_failures = 0
        self._retry_at = 0.0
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
        if self.unpersisted and self._clock() >= self._retry_at:
            self._persist()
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
        """Write counters still in memory only (one last try), close the socket (idempotent)."""
        if self.unpersisted:
            self._persist()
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
        if frame.counter <= self._last.get(frame.sender, self._floor):
            self._reject("replayed", addr, frame)
            return
        command, args, to = frame.body.get("cmd"), frame.body.get("args", {}), frame.body.get("to", "*")
        if not isinstance(args, dict) or not isinstance(to, str):
            self._reject("malformed", addr, frame)
            return
        # Every authentic fresh request advances its sender's counter before anything runs:
        # in memory always, so a replay of it is dead from now on whatever the disk does.
        if frame.sender not in self._last and len(self._last) >= MAX_SENDERS:
            self._evict()
        self._last[frame.sender] = frame.counter
        self.unpersisted = True
        durable = self._persist()
        if to != self._robot_id and (to != "*" or command in STATE_CHANGING):
            self._reject("wrong_target", addr, frame)
            error = f"addressed to {to}, this is {self._robot_id}"
            if to == "*":
                error = f"{command} must be addressed to this robot ({self._robot_id}); '*' is for STATUS"
            self._reply(frame, addr, {"ok": False, "error": error})
            return
        if command not in COMMANDS:
            self._reject("bad_command", addr, frame)
            self._reply(frame, addr, {"ok": False, "error": f"unknown command {command!r}"})
            return
        if not durable and command != "STATUS":  # STATUS changes nothing: a replay of it is harmless
            self._reject("persist_failed", addr, frame)
            self._reply(frame, addr, {"ok": False, "error": "cannot persist replay counters: refused"})
            return
        self.accepted += 1
        level = logging.DEBUG if command == "STATUS" else logging.INFO  # a station polls STATUS at 1 Hz
        log.log(level, "link: %s from %s (counter %d)", command, frame.sender, frame.counter)
        self._reply(frame, addr, {"ok": True, **self._handler(command, dict(args))})

    def _persist(self) -> bool:
        """Write the counters now; False (logged once per failure episode) when they stay in memory."""
        doc = {"format": STATE_FORMAT, "version": 1, "senders": self._last, "floor": self._floor}
        try:
            write_json_atomic(self._state_path, doc)
        except OSError as exc:
            self.persist_failures += 1
            self._retry_at = self._clock() + retry_delay(self.persist_failures)
            if self.persist_failures == 1:
                log.error(
                    "link: cannot persist replay counters to %s (%s); START, STOP and RESET-LEARNING "
                    "are refused until it can be written again (replays stay dead)",
                    self._state_path,
                    exc,
                )
            return False
        if self.persist_failures:
            log.warning("link: replay counters persisted again after %d failures", self.persist_failures)
        self.unpersisted = False
        self.persist_failures = 0
        return True

    def _evict(self) -> None:
        """Forget the sender with the lowest counter; the floor keeps its old requests dead."""
        sender = min(self._last, key=self._last.__getitem__)
        self._floor = max(self._floor, self._last.pop(sender))
        self.evicted += 1
        level = logging.WARNING if self.evicted == 1 else logging.DEBUG
        log.log(
            level, "link: sender table full (%d): forgot %s, floor now %d", MAX_SENDERS, sender, self._floor
        )

    def _reject(self, reason: str, addr: Any, frame: Frame | None = None) -> None:
        self.rejections[reason] += 1
        level = logging.WARNING if self.rejections[reason] == 1 else logging.DEBUG
        who = f" sender {frame.sender} counter {frame.counter}" if frame else ""
        log.log(level, "link: dropped datagram from %s: %s%s", addr[0], reason, who)

    def _reply(self, frame: Frame, addr: Any, body: dict[str, Any]) -> None:
        body["link_rejected"] = self.rejected
        data = None
        for depth in (2, 1, 0):  # the whole reply; without objects inside objects; scalars only
            try:
                data = encode_frame(self._key, KIND_REPLY, frame.sender, frame.counter, _pruned(body, depth))
                break
            except (TypeError, ValueError) as exc:
                error = exc
        if data is None or depth < 2:
            self.shortened += 1
            level = logging.ERROR if self.shortened == 1 else logging.DEBUG
            log.log(
                level, "link: reply to %s %s: %s", frame.sender, "shortened" if data else "dropped", error
            )
        if data is None:
            err = {"ok": False, "error": "reply not encodable", "link_rejected": self.rejected}
            data = encode_frame(self._key, KIND_REPLY, frame.sender, frame.counter, err)
        try:
            self._sock.sendto(data, addr)
        except OSError as exc:
            self.send_errors += 1
            log.warning("link: reply to %s failed: %s", addr[0], exc)


def _pruned(body: dict[str, Any], depth: int) -> dict[str, Any]:
    """``body`` with objects and lists nested deeper than ``depth`` left out, and named.

    A reply that does not fit in a datagram (a STATUS after a long fault message) keeps its
    top-level figures and says in ``shortened`` what it left out, instead of being lost.
    """
    if depth >= 2:
        return body
    out: dict[str, Any] = {}
    left: list[str] = []
    for key, value in body.items():
        if isinstance(value, dict) and depth > 0:
            inner = {k: v for k, v in value.items() if not isinstance(v, (dict, list))}
            left += [f"{key}.{k}" for k in value if k not in inner]
            out[key] = inner
        elif isinstance(value, (dict, list)) and depth == 0:
            left.append(key)
        else:
            out[key] = value
    out["shortened"] = left
    return out


def _load_counters(path: Path) -> tuple[dict[str, int], int]:
    """(sender -> last counter, floor) from the counter file; a missing file is empty."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return {}, 0
    except (OSError, ValueError) as exc:
        raise LinkStateError(f"{path}: unreadable replay counters ({exc}); move it aside to reset") from None
    senders = data.get("senders") if isinstance(data, dict) else None
    floor = data.get("floor", 0) if isinstance(data, dict) else None
    ok = (
        isinstance(senders, dict)
        and data.get("format") == STATE_FORMAT
        and data.get("version") == 1
        and _is_counter(floor, 0)
        and all(
            isinstance(k, str) and SENDER_RE.fullmatch(k) and _is_counter(v, 1) for k, v in senders.items()
        )
    )
    if not ok:
        raise LinkStateError(f"{path}: not a valid {STATE_FORMAT} file; move it aside to reset")
    return dict(senders), floor


def _is_counter(value: Any, lowest: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and lowest <= value <= MAX_COUNTER
