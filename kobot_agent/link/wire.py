"""The link's wire format: constants, errors, the signed frame, the fleet key file.

    "KL" | 0x01 | kind "Q"/"R" | n | sender (n bytes) | counter (u64 BE) | JSON body | tag (32 bytes)

The tag is HMAC-SHA256 under the fleet key over everything before it
(docs/link-protocol.md has every byte).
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
VERSION = 1
KIND_REQUEST = ord("Q")
KIND_REPLY = ord("R")
TAG_LEN = 32
MAX_DATAGRAM = 1024
MAX_SENDER_LEN = 64
MIN_FRAME = len(MAGIC) + 3 + 1 + 8 + 2 + TAG_LEN  # magic, version, kind, n, sender, counter, "{}", tag
MAX_COUNTER = 2**64 - 1
COMMANDS = ("START", "STOP", "STATUS", "RESET-LEARNING")
#: commands that change a robot: they must name it in ``to`` (``"*"`` is for STATUS only)
STATE_CHANGING = ("START", "STOP", "RESET-LEARNING")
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
    "persist_failed",
    "wrong_target",
    "bad_command",
)
SENDER_RE = re.compile(rf"[A-Za-z0-9._@:-]{{1,{MAX_SENDER_LEN}}}")
STATE_FORMAT = "kobot-link-counters"


class LinkError(Exception):
    """A link operation failed (one-line message)."""


class KeyFileError(LinkError):
    """The fleet key file is missing, unsafe (group/other access, another owner), empty or too short."""


class CounterError(LinkError):
    """A client's counter file holds no valid counter, or its sender's counters are used up."""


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
