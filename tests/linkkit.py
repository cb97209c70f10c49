"""Raw link-protocol-2 traffic for the tests: a hello, a request in a session, a key holder's flood.

The tests build their datagrams with the project's ``encode_frame`` (the independent decoder of
the documented layout is in tests/test_link.py's version-1 test and docs/link-protocol.md's
example); these helpers only add the session handshake a hand-made request needs.
"""

from __future__ import annotations

import contextlib
import itertools
import socket
import time
from typing import Any

from kobot_agent.link import HELLO, KIND_REQUEST, FrameError, decode_frame, encode_frame

_spies = itertools.count(1)


def session_of(key: bytes, address: tuple[str, int], sock: socket.socket, timeout: float = 5.0) -> int:
    """The robot's current session, asked with a hello from a throwaway sender (``sock`` non-blocking
    or with a timeout; other datagrams that arrive meanwhile are skipped)."""
    spy = f"spy-{next(_spies)}-{time.time_ns() % 10**9}"
    sock.sendto(encode_frame(key, KIND_REQUEST, spy, 1, {"cmd": "HELLO"}, HELLO), address)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            frame = decode_frame(key, sock.recv(2048))
        except (BlockingIOError, TimeoutError):
            time.sleep(0.0005)
            continue
        except FrameError:  # not a frame: skip it
            continue
        if frame.sender == spy and frame.body.get("hello"):
            return frame.session
    raise AssertionError(f"no hello reply from {address} within {timeout} s")


def request(key: bytes, session: int, sender: str, counter: int, cmd: str, to: str, **args: Any) -> bytes:
    """A request as a client sends it in ``session``."""
    return encode_frame(key, KIND_REQUEST, sender, counter, {"cmd": cmd, "args": args, "to": to}, session)


def lock_out_attack(
    key: bytes, address: tuple[str, int], ids: int, per_id: int, counter: int
) -> tuple[int, int]:
    """A key holder trying to shut operators out: ``per_id`` STATUS requests (the same one) at
    ``counter`` from each of ``ids`` sender ids.  Like a real attacker it learns the session by a
    hello, and sends the ids that a new session dropped again in the new one (at most 3 times).
    Returns (datagrams sent, ids whose request was answered)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    todo = [f"mallory-{i:05d}" for i in range(ids)]
    tries = dict.fromkeys(todo, 0)
    answered: set[str] = set()
    sent = 0
    try:
        while todo:
            session = session_of(key, address, sock)
            chunk, todo = todo[:50], todo[50:]
            for sender in chunk:
                tries[sender] += 1
                data = request(key, session, sender, counter, "STATUS", "*")
                for _ in range(per_id):
                    sock.sendto(data, address)
                    sent += 1
            _collect(key, sock, answered, chunk)
            todo = [s for s in chunk if s not in answered and tries[s] < 3] + todo
        _collect(key, sock, answered, [])
    finally:
        sock.close()
    return sent, len(answered)


def _collect(key: bytes, sock: socket.socket, answered: set[str], waiting: list[str]) -> None:
    """Add the senders answered ``ok`` to ``answered``, until all of ``waiting`` are or 0.3 s pass quietly."""
    quiet = time.monotonic() + 0.3
    while time.monotonic() < quiet and not all(s in answered for s in waiting):
        try:
            frame = decode_frame(key, sock.recv(2048))
        except BlockingIOError:
            time.sleep(0.0005)
            continue
        with contextlib.suppress(AttributeError):
            if frame.body.get("ok") is True and not frame.body.get("hello"):
                answered.add(frame.sender)
        quiet = time.monotonic() + 0.3
