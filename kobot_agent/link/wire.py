"""The link's wire format: constants, errors, the signed frame, the fleet key file.

    "KL" | 0x02 | kind "Q"/"R" | n | sender (n bytes) | session (u64 BE) | counter (u64 BE) | JSON body | tag

The tag (32 bytes) is HMAC-SHA256 under the fleet key over everything before it.  The session
is the robot's: a random number it draws at every start (and when its sender table fills), handed
out in the reply to a request with session 0 (a *hello*), so a request recorded in one session is
dead in every later one (docs/link-protocol.md has every byte).  Version 1 frames (no session)
are recognised, so an old client gets one clear error instead of silence.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import re
import stat
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

from hal.inputfile import InputFileError, open_input, read_fd

MAGIC = b"KL"
VERSION = 2
#: the version before sessions: recognised only to tell its clients to upgrade
OLD_VERSION = 1
KIND_REQUEST = ord("Q")
KIND_REPLY = ord("R")
TAG_LEN = 32
#: a datagram's largest size, either way (protocol 1: 1024, which a kobot robot's STATUS nearly
#: filled): the widest STATUS a kobot robot can send is 1885 bytes (tests/test_robot_path.py)
MAX_DATAGRAM = 2048
MAX_SENDER_LEN = 64
#: magic, version, kind, n, a 1-byte sender, session, counter, "{}", tag
MIN_FRAME = len(MAGIC) + 3 + 1 + 8 + 8 + 2 + TAG_LEN
#: a version-1 frame's minimum (no session)
MIN_OLD_FRAME = MIN_FRAME - 8
MAX_COUNTER = 2**64 - 1
#: a request's session field when the sender does not know the robot's session yet (a hello)
HELLO = 0
COMMANDS = ("START", "STOP", "STATUS", "RESET-LEARNING")
#: commands that change a robot: they must name it in ``to`` (``"*"`` is for STATUS only)
STATE_CHANGING = ("START", "STOP", "RESET-LEARNING")
DEFAULT_PORT = 47800
MIN_KEY_LEN = 16
MAX_KEY_FILE = 4096
#: senders a robot remembers per session; one more starts a new session
MAX_SENDERS = 1024
#: every reason a server drops a datagram; ``link_rejected`` is their sum.  The first seven are
#: decided from the header alone, before the tag is computed, so junk costs no HMAC.
REJECT_REASONS = (
    "oversized",
    "truncated",
    "bad_header",
    "old_version",
    "not_request",
    "stale_session",
    "replayed",
    "bad_mac",
    "malformed",
    "wrong_target",
    "bad_command",
)
SENDER_RE = re.compile(rf"[A-Za-z0-9._@:-]{{1,{MAX_SENDER_LEN}}}")
_SENDER_BYTES = re.compile(rb"[A-Za-z0-9._@:-]+")


class LinkError(Exception):
    """A link operation failed (one-line message)."""


class KeyFileError(LinkError):
    """The fleet key file is missing, unsafe (group/other access, another owner), empty or too short."""


class CounterError(LinkError):
    """A client's counter file holds no valid counter, or its sender's counters are used up."""


class LinkStateError(LinkError):
    """Kept for callers of link protocol 1, whose robots persisted counters; version 2 keeps nothing
    on disk and never raises it."""


class LinkTimeout(LinkError):
    """No valid reply arrived within the timeout."""


class FrameError(ValueError):
    """A datagram is not a valid frame; ``reason`` is one of :data:`REJECT_REASONS`."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@dataclass(frozen=True)
class Frame:
    """A decoded, authenticated frame; ``session`` is the robot's (0 in a hello)."""

    kind: int
    sender: str
    counter: int
    body: dict[str, Any]
    session: int = HELLO


class Target(NamedTuple):
    """Where to send a request; ``to`` names the robot it is for (``"*"``: any robot)."""

    host: str
    port: int
    to: str = "*"


def load_key(path: str | os.PathLike[str]) -> bytes:
    """The fleet key: the file's content, whitespace-stripped, used as raw bytes.

    Refused (:class:`KeyFileError`) unless the file is a regular file owned by this
    process's user (or root) with no group or other permission bits (0600, 0400)
    holding at least :data:`MIN_KEY_LEN` bytes: whoever else owns it could change
    its mode or content at any time.
    """
    try:
        fd = open_input(path)
    except InputFileError as exc:  # a directory, a FIFO, a device: refused before it is opened
        raise KeyFileError(f"key file {path}: {exc.kind}, expected a file holding the key") from None
    except OSError as exc:
        raise KeyFileError(f"key file {path}: {exc.strerror}") from None
    try:
        st = os.fstat(fd)
        if st.st_uid not in (os.geteuid(), 0):
            raise KeyFileError(
                f"key file {path}: owned by uid {st.st_uid}, not by this user (uid {os.geteuid()}) "
                f"or root; chown it to the user that reads it"
            )
        mode = stat.S_IMODE(st.st_mode)
        if mode & 0o077:
            raise KeyFileError(
                f"key file {path}: mode {mode:04o} gives group/others access; run chmod 600 {path}"
            )
        try:
            data = read_fd(fd, MAX_KEY_FILE)
        except InputFileError:
            raise KeyFileError(f"key file {path}: larger than {MAX_KEY_FILE} bytes") from None
        except OSError as exc:
            raise KeyFileError(f"key file {path}: {exc.strerror}") from None
    finally:
        os.close(fd)
    key = data.strip()
    if not key:
        raise KeyFileError(f"key file {path}: empty")
    if len(key) < MIN_KEY_LEN:
        raise KeyFileError(f"key file {path}: key is {len(key)} bytes, need at least {MIN_KEY_LEN}")
    return key


def encode_frame(
    key: bytes, kind: int, sender: str, counter: int, body: Mapping[str, Any], session: int = HELLO
) -> bytes:
    """One signed frame; ValueError if a field is invalid or it exceeds MAX_DATAGRAM."""
    if kind not in (KIND_REQUEST, KIND_REPLY):
        raise ValueError(f"kind {kind!r}: expected KIND_REQUEST or KIND_REPLY")
    if not SENDER_RE.fullmatch(sender):
        raise ValueError(f"sender {sender!r}: expected 1-{MAX_SENDER_LEN} characters of A-Za-z0-9._@:-")
    if not 1 <= counter <= MAX_COUNTER:
        raise ValueError(f"counter {counter}: expected 1..2**64-1")
    if not 0 <= session <= MAX_COUNTER:
        raise ValueError(f"session {session}: expected 0..2**64-1")
    text = json.dumps(dict(body), separators=(",", ":"), allow_nan=False)
    head = MAGIC + bytes((VERSION, kind, len(sender))) + sender.encode("ascii")
    signed = head + session.to_bytes(8, "big") + counter.to_bytes(8, "big") + text.encode("ascii")
    frame = signed + hmac.digest(key, signed, "sha256")
    if len(frame) > MAX_DATAGRAM:
        raise ValueError(f"frame of {len(frame)} bytes exceeds {MAX_DATAGRAM}")
    return frame


def screen(data: bytes) -> tuple[int, str, int, int] | str:
    """What the header alone says: ``(kind, sender, session, counter)``, or why the datagram is refused.

    Checks the size, magic, version, kind, sender and counter, and nothing else: the tag is not
    computed, so junk is refused for the price of a few comparisons.
    """
    size = len(data)
    if size > MAX_DATAGRAM:
        return "oversized"
    if size < MIN_OLD_FRAME:
        return "truncated"
    if data[:2] != MAGIC:
        return "bad_header"
    version = data[2]
    if version != VERSION:
        return "old_version" if version == OLD_VERSION else "bad_header"
    if size < MIN_FRAME:
        return "truncated"
    kind, n = data[3], data[4]
    if kind not in (KIND_REQUEST, KIND_REPLY) or not 1 <= n <= MAX_SENDER_LEN or 21 + n + 2 + TAG_LEN > size:
        return "bad_header"
    sender = data[5 : 5 + n]
    if not _SENDER_BYTES.fullmatch(sender):
        return "bad_header"
    counter = int.from_bytes(data[13 + n : 21 + n], "big")
    if counter == 0:
        return "bad_header"
    return kind, sender.decode("ascii"), int.from_bytes(data[5 + n : 13 + n], "big"), counter


def authentic(key: bytes, data: bytes) -> bool:
    """True when the tag at the end of ``data`` is the HMAC of everything before it."""
    return hmac.compare_digest(hmac.digest(key, data[:-TAG_LEN], "sha256"), data[-TAG_LEN:])


class Mac:
    """HMAC-SHA256 under one key with its padded key blocks hashed once (RFC 2104).

    What a server checks for every datagram that passes the header: copying two SHA-256 states
    is about half the cost of ``hmac.digest``, which hashes the key pads anew each time, so junk
    with a valid-looking header drains twice as fast.
    """

    def __init__(self, key: bytes) -> None:
        if len(key) > 64:  # SHA-256's block: a longer key is hashed first
            key = hashlib.sha256(key).digest()
        block = key.ljust(64, b"\0")
        self._inner = hashlib.sha256(bytes(b ^ 0x36 for b in block))
        self._outer = hashlib.sha256(bytes(b ^ 0x5C for b in block))

    def tag(self, data: bytes | memoryview) -> bytes:
        """The HMAC of ``data``."""
        inner = self._inner.copy()
        inner.update(data)
        outer = self._outer.copy()
        outer.update(inner.digest())
        return outer.digest()

    def verify(self, data: bytes) -> bool:
        """True when the last TAG_LEN bytes of ``data`` are the HMAC of the rest."""
        return hmac.compare_digest(self.tag(memoryview(data)[:-TAG_LEN]), data[-TAG_LEN:])


def body_of(data: bytes, n: int) -> dict[str, Any] | None:
    """The JSON object between the header (sender of ``n`` bytes) and the tag; None if it is not one."""
    try:
        body = json.loads(data[21 + n : -TAG_LEN].decode("ascii"), parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError, RecursionError):
        return None
    return body if isinstance(body, dict) else None


def decode_frame(key: bytes, data: bytes) -> Frame:
    """Check and parse one datagram; :class:`FrameError` names why it is refused."""
    head = screen(data)
    if isinstance(head, str):
        raise FrameError(head)
    if not authentic(key, data):
        raise FrameError("bad_mac")
    kind, sender, session, counter = head
    body = body_of(data, len(sender))
    if body is None:  # authentic from here on: a malformed frame is a key holder's bug, still dropped
        raise FrameError("malformed", "body")
    return Frame(kind, sender, counter, body, session)


def old_request(key: bytes, data: bytes) -> tuple[str, int] | None:
    """``(sender, counter)`` of an authentic version-1 request, to answer it with :func:`old_reply`."""
    n = data[4] if len(data) > 4 else 0
    if data[3:4] != bytes((KIND_REQUEST,)) or not 1 <= n <= MAX_SENDER_LEN or 13 + n + TAG_LEN > len(data):
        return None
    sender = data[5 : 5 + n]
    if not _SENDER_BYTES.fullmatch(sender) or not authentic(key, data):
        return None
    return sender.decode("ascii"), int.from_bytes(data[5 + n : 13 + n], "big")


def old_reply(key: bytes, sender: str, counter: int, body: Mapping[str, Any]) -> bytes:
    """A version-1 reply (what an old client can read), for the error that tells it to upgrade."""
    head = MAGIC + bytes((OLD_VERSION, KIND_REPLY, len(sender))) + sender.encode("ascii")
    signed = head + counter.to_bytes(8, "big") + json.dumps(dict(body), separators=(",", ":")).encode("ascii")
    return signed + hmac.digest(key, signed, "sha256")


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")
