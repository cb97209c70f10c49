"""The authenticated UDP command link: START, STOP, STATUS, RESET-LEARNING.

Every datagram, both ways, is one frame signed with HMAC-SHA256 under the shared fleet
key (wire format, counter and replay rules: ``docs/link-protocol.md``)::

    "KL" | 0x01 | kind "Q"/"R" | n | sender (n bytes) | counter (u64 BE) | JSON body | tag (32 bytes)

A request's counter must exceed the last one accepted from its sender; the server
persists those counters atomically, so a captured datagram stays dead after a restart.
A reply echoes the request's sender and counter, which is how the client matches it.

:class:`LinkServer` sits in the tick loop: a non-blocking socket and a bounded
:meth:`LinkServer.poll`.  Whatever arrives is dropped and counted by reason, never
raised.  :class:`LinkClient` is the tools' side.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import hmac
import json
import logging
import os
import re
import select
import socket
import stat
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

log = logging.getLogger(__name__)

MAGIC = b"KL"
VERSION = 1
KIND_REQUEST = ord("Q")
KIND_REPLY = ord("R")
TAG_LEN = 32
MAX_DATAGRAM = 1024
MAX_SENDER_LEN = 64
MIN_FRAME = len(MAGIC) + 3 + 1 + 8 + 2 + TAG_LEN  # magic, version, kind, n, sender, counter, "{}", tag
MAX_COUNTER = 2**64 - 1
COMMANDS = ("START", "STOP", "STATUS", "RESET-LEARNING")
DEFAULT_PORT = 47800
MIN_KEY_LEN = 16
MAX_KEY_FILE = 4096
MAX_SENDERS = 1024
#: every reason a server drops a datagram; ``link_rejected`` is their sum
REJECT_REASONS = (
    "oversized",
    "truncated",
    "bad_header",
    "bad_mac",
    "malformed",
    "not_request",
    "replayed",
    "too_many_senders",
    "persist_failed",
    "wrong_target",
    "bad_command",
)
SENDER_RE = re.compile(rf"[A-Za-z0-9._@:-]{{1,{MAX_SENDER_LEN}}}")
STATE_FORMAT = "kobot-link-counters"

Handler = Callable[[str, dict[str, Any]], Mapping[str, Any]]


class LinkError(Exception):
    """A link operation failed (one-line message)."""


class KeyFileError(LinkError):
    """The fleet key file is missing, unsafe (group/other access), empty or too short."""


class LinkStateError(LinkError):
    """A persisted counter file cannot be read; refusing it keeps replays rejected."""


class LinkTimeout(LinkError):
    """No valid reply arrived within the timeout."""


class FrameError(ValueError):
    """A datagram is not a valid frame; ``reason`` is one of :data:`REJECT_REASONS`."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@dataclass(frozen=True)
class Frame:
    """A decoded, authenticated frame."""

    kind: int
    sender: str
    counter: int
    body: dict[str, Any]


class Target(NamedTuple):
    """Where to send a request; ``to`` names the robot it is for (``"*"``: any robot)."""

    host: str
    port: int
    to: str = "*"


def load_key(path: str | os.PathLike[str]) -> bytes:
    """The fleet key: the file's content, whitespace-stripped, used as raw bytes.

    Refused (:class:`KeyFileError`) unless the file is a regular file with no group or
    other permission bits (mode 0600 or 0400) holding at least :data:`MIN_KEY_LEN` bytes.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as exc:
        raise KeyFileError(f"key file {path}: {exc.strerror}") from None
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(f.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise KeyFileError(f"key file {path}: not a regular file")
        mode = stat.S_IMODE(st.st_mode)
        if mode & 0o077:
            raise KeyFileError(
                f"key file {path}: mode {mode:04o} gives group/others access; run chmod 600 {path}"
            )
        data = f.read(MAX_KEY_FILE + 1)
    if len(data) > MAX_KEY_FILE:
        raise KeyFileError(f"key file {path}: larger than {MAX_KEY_FILE} bytes")
    key = data.strip()
    if not key:
        raise KeyFileError(f"key file {path}: empty")
    if len(key) < MIN_KEY_LEN:
        raise KeyFileError(f"key file {path}: key is {len(key)} bytes, need at least {MIN_KEY_LEN}")
    return key


def encode_frame(key: bytes, kind: int, sender: str, counter: int, body: Mapping[str, Any]) -> bytes:
    """One signed frame; ValueError if a field is invalid or it exceeds MAX_DATAGRAM."""
    if kind not in (KIND_REQUEST, KIND_REPLY):
        raise ValueError(f"kind {kind!r}: expected KIND_REQUEST or KIND_REPLY")
    if not SENDER_RE.fullmatch(sender):
        raise ValueError(f"sender {sender!r}: expected 1-{MAX_SENDER_LEN} characters of A-Za-z0-9._@:-")
    if not 1 <= counter <= MAX_COUNTER:
        raise ValueError(f"counter {counter}: expected 1..2**64-1")
    text = json.dumps(dict(body), separators=(",", ":"), allow_nan=False)
    head = MAGIC + bytes((VERSION, kind, len(sender))) + sender.encode("ascii")
    signed = head + counter.to_bytes(8, "big") + text.encode("ascii")
    frame = signed + hmac.new(key, signed, hashlib.sha256).digest()
    if len(frame) > MAX_DATAGRAM:
        raise ValueError(f"frame of {len(frame)} bytes exceeds {MAX_DATAGRAM}")
    return frame


def decode_frame(key: bytes, data: bytes) -> Frame:
    """Check and parse one datagram; :class:`FrameError` names why it is refused."""
    if len(data) > MAX_DATAGRAM:
        raise FrameError("oversized", f"{len(data)} bytes")
    if len(data) < MIN_FRAME:
        raise FrameError("truncated", f"{len(data)} bytes")
    if data[:2] != MAGIC or data[2] != VERSION:
        raise FrameError("bad_header")
    signed, tag = data[:-TAG_LEN], data[-TAG_LEN:]
    if not hmac.compare_digest(hmac.new(key, signed, hashlib.sha256).digest(), tag):
        raise FrameError("bad_mac")
    # Authentic from here on: a malformed frame is a key holder's bug, still dropped.
    kind, n = signed[3], signed[4]
    if kind not in (KIND_REQUEST, KIND_REPLY) or not 1 <= n <= MAX_SENDER_LEN or 5 + n + 8 + 2 > len(signed):
        raise FrameError("malformed", "header")
    try:
        sender = signed[5 : 5 + n].decode("ascii")
        body = json.loads(signed[13 + n :].decode("ascii"), parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError, RecursionError):
        raise FrameError("malformed", "body") from None
    counter = int.from_bytes(signed[5 + n : 13 + n], "big")
    if not SENDER_RE.fullmatch(sender) or counter == 0 or not isinstance(body, dict):
        raise FrameError("malformed", "fields")
    return Frame(kind, sender, counter, body)


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")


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
            _write_json_atomic(self._state_path, {"format": STATE_FORMAT, "version": 1, "senders": last})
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
                    _write_json_atomic(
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


def _write_json_atomic(path: Path, obj: Any) -> None:
    """Temp file, fsync, rename over ``path``, fsync the directory: old or new, never half."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(obj, f, separators=(",", ":"))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    dfd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)
