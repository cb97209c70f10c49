"""A robot's end of the world protocol: connect, join, take frames, send commands.

:class:`WorldClient` is shared by the sim backend (``hal.sim.world``) and ``kobot-hil --world``.
It blocks only in :meth:`WorldClient.next_frame`, in ``select`` on its socket and a wake-up
pipe (:meth:`WorldClient.interrupt` is signal-safe), and never raises from :meth:`send`: a
connection that broke is reported by the next read, with the reason.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import socket
import time
from collections.abc import Callable
from typing import Any

from hal.commands import MotionCommand
from sim_hal.serve import wire
from sim_hal.serve.wire import parse_world_url

#: the server sends at least a HEARTBEAT this often (s) ...
HEARTBEAT_S = 1.0
#: ... so this long without a byte means it is gone (s)
SILENCE_S = 10.0
CONNECT_TIMEOUT_S = 5.0
#: while a robot waits for its next frame, its wait hook runs this often (s)
WAIT_HOOK_S = 0.05
WELCOME_TIMEOUT_S = 10.0


class WorldGone(Exception):
    """The world went away: closed, ended the run, silent, or sent what cannot be read."""


class VersionMismatch(WorldGone):
    """The server's messages carry another protocol version."""


class RunEnded(WorldGone):
    """The server ended the run (a BYE): the end of a rehearsal, not a failure of the world."""


class JoinRefused(Exception):
    """The server refused the join; ``code`` is its ERROR code (wire.REFUSALS ...)."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


class WorldClient:
    """One robot joined to a world server (``kind`` agent or hil: docs/world-protocol.md)."""

    def __init__(
        self, url: str, *, kind: str, robot_id: str, tick_s: float | None, body: dict[str, float] | None
    ) -> None:
        self.url = url
        host, port = parse_world_url(url)
        try:
            self.sock = socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S)
        except OSError as exc:
            raise WorldGone(f"no world server at {url} ({exc.strerror or exc})") from None
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.setblocking(False)
        self._reader = wire.Reader()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._interrupted = False
        self._lost: str | None = None
        self._end: WorldGone | None = None
        self._heard = time.monotonic()
        self.frames = 0
        self.skipped = 0  # frames passed over for a newer one (a late reader)
        try:
            self._send(
                wire.json_message(wire.JOIN, {"kind": kind, "id": robot_id, "tick_s": tick_s, "body": body})
            )
            try:
                self.welcome: dict[str, Any] = self._await_welcome()
            except VersionMismatch as exc:  # a configuration problem: this install against the server's
                raise JoinRefused("version", str(exc)) from None
        except BaseException:
            self.close()
            raise

    # -- the join -------------------------------------------------------------------------------

    def _await_welcome(self) -> dict[str, Any]:
        deadline = time.monotonic() + WELCOME_TIMEOUT_S
        while True:
            for kind, payload in self._messages():
                if kind == wire.WELCOME:
                    return wire.decode_json(kind, payload)
                if kind == wire.ERROR:
                    body = _error_body(payload)
                    raise JoinRefused(body["code"], body["message"])
                if kind != wire.HEARTBEAT:
                    raise WorldGone(f"{self.url} sent {wire.NAMES[kind]} before its WELCOME")
            if self._lost is not None:
                raise WorldGone(self._lost)
            left = deadline - time.monotonic()
            if left <= 0:
                raise WorldGone(f"{self.url} did not answer the join within {WELCOME_TIMEOUT_S:g} s")
            self._receive(left)

    # -- frames and commands ------------------------------------------------------------------

    def next_frame(self, after: int, hook: Callable[[], None] | None = None) -> wire.Frame | None:
        """The newest frame of a tick later than ``after``, waiting for one; None if interrupted.

        While it waits, ``hook()`` runs every WAIT_HOOK_S (the agent answers its link meanwhile).

        Raises WorldGone when the server ends the run (BYE), closes, falls silent for
        SILENCE_S, or sends what cannot be read.
        """
        if self._end is not None:
            raise self._end
        newest: wire.Frame | None = None
        hook_due = time.monotonic() + WAIT_HOOK_S
        while True:
            try:
                for kind, payload in self._messages():
                    if kind == wire.FRAME:
                        try:
                            frame = wire.decode_frame(payload)
                        except wire.WireError as exc:
                            raise WorldGone(
                                f"the world server at {self.url} sent a bad frame: {exc}"
                            ) from None
                        if frame.tick > after:
                            if newest is not None:
                                self.skipped += 1
                            newest = frame
                    elif kind != wire.HEARTBEAT:  # the end (BYE, ERROR, ...)
                        self._end = self._ending(kind, payload)
                        break
            except WorldGone as exc:  # garbage or another version in the stream
                self._end = exc
            # the frames that came before the end are still this robot's to act on
            if newest is not None:
                self.frames += 1
                return newest
            if self._end is not None:
                raise self._end
            if self._lost is not None:
                raise WorldGone(self._lost)
            if self._interrupted:
                self._interrupted = False
                return None
            now = time.monotonic()
            silent = now - self._heard
            if silent >= SILENCE_S:
                raise WorldGone(f"the world server at {self.url} went silent for {SILENCE_S:g} s")
            if hook is None:
                self._receive(SILENCE_S - silent)
                continue
            if now >= hook_due:
                hook()
                hook_due = time.monotonic() + WAIT_HOOK_S
            self._receive(min(SILENCE_S - silent, max(0.0, hook_due - time.monotonic())))

    def _ending(self, kind: int, payload: bytes) -> WorldGone:
        """What a BYE, an ERROR or an unexpected message after the join means."""
        if kind == wire.BYE:
            body = _json_or_empty(kind, payload)
            why = str(body.get("reason", "no reason given"))[:200]
            t = body.get("t")
            at = f" at t = {t:.1f} s" if isinstance(t, int | float) else ""
            return RunEnded(f"the world server ended the run{at} ({why})")
        if kind == wire.ERROR:
            body = _error_body(payload)
            return WorldGone(f"the world server said: {body['message']} ({body['code']})")
        return WorldGone(f"the world server sent an unexpected {wire.NAMES[kind]}")

    def send(self, tick: int, command: MotionCommand) -> None:
        """Send the command answering the frame of ``tick``; a broken connection is noted, not raised."""
        if self._lost is None:
            self._send(wire.encode_command(tick, command))

    def interrupt(self) -> None:
        """Make a waiting :meth:`next_frame` return None (safe in a signal handler)."""
        self._interrupted = True
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"\0")

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._wake_r = self._wake_w = -1

    # -- the socket -------------------------------------------------------------------------------

    def _messages(self) -> Any:
        try:
            yield from self._reader.messages()
        except wire.WireError as exc:
            if exc.code == "version":
                raise VersionMismatch(f"the world server at {self.url} speaks {exc}") from None
            raise WorldGone(f"the world server at {self.url} sent garbage: {exc}") from None

    def _receive(self, timeout: float) -> None:
        """Wait up to ``timeout`` for bytes (or a wake-up), then read what is there.

        A closed or broken connection is noted in ``_lost`` for the caller to report once the
        messages that came before it are read (a BYE, the last frame)."""
        ready, _, _ = select.select([self.sock, self._wake_r], [], [], max(0.0, timeout))
        if self._wake_r in ready:
            with contextlib.suppress(OSError):
                os.read(self._wake_r, 64)
        if self.sock not in ready:
            return
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self._lost = f"the connection to the world server at {self.url} broke ({exc.strerror or exc})"
                return
            if not data:
                self._lost = f"the world server at {self.url} closed the connection"
                return
            self._heard = time.monotonic()
            self._reader.feed(data)
            if len(data) < 65536:
                return

    def _send(self, data: bytes) -> None:
        view = memoryview(data)
        deadline = time.monotonic() + SILENCE_S
        while view:
            try:
                sent = self.sock.send(view)
            except (BlockingIOError, InterruptedError):
                if time.monotonic() > deadline:
                    self._lost = f"the world server at {self.url} stopped reading"
                    return
                select.select([], [self.sock], [], 0.1)
                continue
            except OSError as exc:
                if exc.errno not in (errno.EPIPE, errno.ECONNRESET, errno.ENOTCONN):
                    raise
                self._lost = f"the connection to the world server at {self.url} broke ({exc.strerror})"
                return
            view = view[sent:]


def _json_or_empty(kind: int, payload: bytes) -> dict[str, Any]:
    try:
        return wire.decode_json(kind, payload)
    except wire.WireError:
        return {}


def _error_body(payload: bytes) -> dict[str, str]:
    body = _json_or_empty(wire.ERROR, payload)
    return {
        "code": str(body.get("code", "?"))[:40],
        "message": str(body.get("message", "(no message)"))[:300],
    }
