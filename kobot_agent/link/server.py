"""The robot's end of the link: a non-blocking socket polled from the tick loop.

Replay defence by session (link protocol 2, docs/link-protocol.md): the robot draws a random
64-bit session at every start and hands it out in the reply to a *hello* (a request with session
0).  Within a session it remembers, per sender, the last counter it accepted; a request must
carry the current session and a higher counter.  A request recorded in an earlier session is
dead for good, whatever the counters say, so nothing needs to be remembered across restarts and
nothing is written to disk.  The sender table holds at most MAX_SENDERS senders; a new sender
beyond that starts a new session (every request of the old one dies with it) instead of
forgetting anyone, so no sequence of authentic requests can shut a fresh sender id out.

Datagrams are screened by their header before any HMAC is computed (size, magic, version, kind,
sender, a stale session, a replayed counter of a known sender), so junk costs a few comparisons.
Requests that change state must name this robot (``to``); ``"*"`` is for STATUS only.  Whatever
else arrives is dropped and counted by reason, never raised.
"""

from __future__ import annotations

import contextlib
import logging
import secrets
import socket
import time
from collections.abc import Callable, Mapping
from typing import Any

from kobot_agent.link.wire import (
    COMMANDS,
    HELLO,
    KIND_REPLY,
    KIND_REQUEST,
    MAX_DATAGRAM,
    MAX_SENDERS,
    REJECT_REASONS,
    STATE_CHANGING,
    Frame,
    Mac,
    body_of,
    encode_frame,
    old_reply,
    old_request,
    screen,
)

log = logging.getLogger("kobot_agent.link")

Handler = Callable[[str, dict[str, Any]], Mapping[str, Any]]
#: the receive buffer asked of the kernel (it gives at most net.core.rmem_max): datagrams that
#: arrive while a tick runs wait here instead of being dropped
RECEIVE_BUFFER = 1 << 22
#: an old (version 1) client is told to upgrade at most this often (s): the reply must not
#: become an amplifier for replayed version-1 datagrams
OLD_VERSION_REPLY_EVERY_S = 1.0


def new_session() -> int:
    """A fresh random session: 64 bits from the OS's generator, never 0 (that is a hello)."""
    while not (session := secrets.randbits(64)):
        pass
    return session


class LinkServer:
    """The robot's end: ``poll()`` between ticks handles what is queued, a bounded batch at a time.

    ``handler(command, args)`` runs for authentic, fresh requests of the current session and
    returns the reply body; the server adds ``ok`` (default true) and ``link_rejected``.
    Exceptions from the handler propagate: it is the agent's own code.  ``robot_id`` is this
    robot's id: a request addressed to another robot, or a state-changing one addressed to
    ``"*"``, fails with ``wrong_target``.  ``LinkServer(bind, port, key, handler, robot_id=...)``;
    the form of protocol 1, ``LinkServer(bind, port, key, state_path, handler, ...)``, is still
    accepted and ``state_path`` ignored (nothing is kept on disk any more).
    """

    def __init__(
        self,
        bind: str,
        port: int,
        key: bytes,
        *handler_args: Any,
        robot_id: str,
        clock: Callable[[], float] = time.monotonic,
        handler: Handler | None = None,
    ) -> None:
        if handler is None:
            if not handler_args or len(handler_args) > 2:
                raise TypeError("LinkServer(bind, port, key, handler, robot_id=...)")
            handler = handler_args[-1]
        if not key:
            raise ValueError("empty link key")
        if not isinstance(robot_id, str) or not robot_id:
            raise ValueError("the link needs this robot's id")
        self._key = key
        self._mac = Mac(key)
        self._handler = handler
        self._robot_id = robot_id
        self._clock = clock
        #: the current session (a hello's reply hands it out) and the senders' last counters in it
        self.session = new_session()
        self._last: dict[str, int] = {}
        self.rejections: dict[str, int] = dict.fromkeys(REJECT_REASONS, 0)
        self.accepted = 0
        #: hellos answered (a client asking the session before its request)
        self.hellos = 0
        #: exact repeats of a sender's last accepted request (a client's retransmission): no reply,
        #: nothing runs, not counted as rejected
        self.duplicates = 0
        #: sessions started because the sender table was full
        self.rotations = 0
        self.send_errors = 0
        self.socket_errors = 0
        #: replies sent shortened because they did not fit in a datagram
        self.shortened = 0
        self._old_reply_at = -float("inf")
        family, _, _, _, sockaddr = socket.getaddrinfo(
            bind or None, port, type=socket.SOCK_DGRAM, flags=socket.AI_PASSIVE
        )[0]
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._sock.setblocking(False)
            with contextlib.suppress(OSError):  # a kernel that refuses the option keeps its default
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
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

    @property
    def receive_buffer(self) -> int:
        """The socket's receive buffer as the kernel set it (bytes)."""
        return self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)

    def fileno(self) -> int:
        """The socket's descriptor, for callers that want to select() on it."""
        return self._sock.fileno()

    def poll(self, max_datagrams: int = 16) -> int:
        """Handle what is queued, at most ``max_datagrams``; never blocks. Returns the count."""
        handled = 0
        recv = self._sock.recvfrom
        while handled < max_datagrams:
            try:
                data, addr = recv(MAX_DATAGRAM + 1)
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

    # -- one datagram -----------------------------------------------------------------------

    def _handle(self, data: bytes, addr: Any) -> None:
        head = screen(data)
        if isinstance(head, str):
            if head == "old_version":
                self._old_client(data, addr)
            self._reject(head, addr)
            return
        kind, sender, session, counter = head
        if kind != KIND_REQUEST:
            self._reject("not_request", addr)
            return
        if session != self.session and session != HELLO:
            self._reject("stale_session", addr)  # recorded in an earlier session: dead for good
            return
        last = self._last.get(sender)
        if last is not None and counter <= last:  # known sender, old counter: no HMAC needed
            if counter == last:
                self.duplicates += 1
            else:
                self._reject("replayed", addr, sender, counter)
            return
        if not self._mac.verify(data):
            self._reject("bad_mac", addr)
            return
        body = body_of(data, len(sender))
        if body is None:
            self._reject("malformed", addr, sender, counter)
            return
        command, args, to = body.get("cmd"), body.get("args", {}), body.get("to", "*")
        if not isinstance(args, dict) or not isinstance(to, str):
            self._reject("malformed", addr, sender, counter)
            return
        # Authentic and fresh: its counter is spent from now on, in memory, before anything runs.
        if last is None and len(self._last) >= MAX_SENDERS:
            self._rotate()
            if session != HELLO:  # its session just ended: the sender asks again (nothing ran)
                self._last[sender] = counter
                error = "the robot's link session changed (its sender table was full): ask again"
                self._reply(sender, counter, addr, {"ok": False, "error": error, "session_changed": True})
                return
        self._last[sender] = counter
        frame = Frame(KIND_REQUEST, sender, counter, body, session)
        if session == HELLO:
            self.hellos += 1
            self._reply(sender, counter, addr, {"ok": True, "hello": True, "robot_id": self._robot_id})
            return
        self._run(frame, command, args, to, addr)

    def _run(self, frame: Frame, command: Any, args: dict[str, Any], to: str, addr: Any) -> None:
        sender, counter = frame.sender, frame.counter
        if to != self._robot_id and (to != "*" or command in STATE_CHANGING):
            self._reject("wrong_target", addr, sender, counter)
            error = f"addressed to {to}, this is {self._robot_id}"
            if to == "*":
                error = f"{command} must be addressed to this robot ({self._robot_id}); '*' is for STATUS"
            self._reply(sender, counter, addr, {"ok": False, "error": error})
            return
        if command not in COMMANDS:
            self._reject("bad_command", addr, sender, counter)
            self._reply(sender, counter, addr, {"ok": False, "error": f"unknown command {command!r}"})
            return
        self.accepted += 1
        # what changes the robot is worth a line; a STATUS (a station polls it) only at debug level
        log.log(
            logging.INFO if command in STATE_CHANGING else logging.DEBUG,
            "link: %s from %s (counter %d)",
            command,
            sender,
            counter,
        )
        self._reply(sender, counter, addr, {"ok": True, **self._handler(command, dict(args))})

    def _rotate(self) -> None:
        """A new session: every request of the old one is dead, every sender starts afresh."""
        self.session = new_session()
        self._last.clear()
        self.rotations += 1
        level = logging.WARNING if self.rotations == 1 else logging.DEBUG
        log.log(
            level, "link: sender table full (%d senders): new session, every sender asks again", MAX_SENDERS
        )

    def _old_client(self, data: bytes, addr: Any) -> None:
        """An authentic version-1 request: one signed error it can read, at most once a second."""
        now = self._clock()
        if now - self._old_reply_at < OLD_VERSION_REPLY_EVERY_S:
            return
        old = old_request(self._key, data)
        if old is None:
            return
        self._old_reply_at = now
        body = {
            "ok": False,
            "error": "this robot speaks link protocol 2 (sessions); upgrade kobot-agent on this computer",
        }
        if self.rejections["old_version"] == 0:
            log.warning("link: a link protocol 1 client at %s: told it to upgrade", addr[0])
        try:
            self._sock.sendto(old_reply(self._key, *old, body), addr)
        except OSError:
            self.send_errors += 1

    def _reject(self, reason: str, addr: Any, sender: str | None = None, counter: int = 0) -> None:
        count = self.rejections[reason] = self.rejections[reason] + 1
        level = logging.WARNING if count == 1 else logging.DEBUG
        if log.isEnabledFor(level):
            who = f" sender {sender} counter {counter}" if sender else ""
            log.log(level, "link: dropped datagram from %s: %s%s", addr[0], reason, who)

    def _reply(self, sender: str, counter: int, addr: Any, body: dict[str, Any]) -> None:
        body["link_rejected"] = self.rejected
        data = None
        for depth in (2, 1, 0):  # the whole reply; without objects inside objects; scalars only
            try:
                data = encode_frame(
                    self._key, KIND_REPLY, sender, counter, _pruned(body, depth), self.session
                )
                break
            except (TypeError, ValueError) as exc:
                error = exc
        if data is None or depth < 2:
            self.shortened += 1
            level = logging.ERROR if self.shortened == 1 else logging.DEBUG
            log.log(level, "link: reply to %s %s: %s", sender, "shortened" if data else "dropped", error)
        if data is None:
            err = {"ok": False, "error": "reply not encodable", "link_rejected": self.rejected}
            data = encode_frame(self._key, KIND_REPLY, sender, counter, err, self.session)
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
