"""One robot's TCP connection on the server side: a reader, a bounded outbox, a lingering close.

Nothing here blocks: :meth:`Connection.send` queues and writes what the socket takes, the
server's ``select`` loop calls :meth:`Connection.flush` when the socket is writable.  A
connection being closed first shuts its sending side and reads until the peer hangs up (or
:data:`LINGER_S`), so an ERROR or BYE written just before is never lost to a reset.
"""

from __future__ import annotations

import contextlib
import socket
import time
from typing import Any

from sim_hal.serve import wire

#: a robot that lets this much of its frames pile up unread is dropped
MAX_OUTBOX = 1 << 20
#: how long a closing connection is read from before it is closed anyway (s)
LINGER_S = 1.0


class Connection:
    """A connected socket; ``slot`` once its robot has joined."""

    def __init__(self, sock: socket.socket, address: Any) -> None:
        self.sock = sock
        self.address = address
        self.reader = wire.Reader()
        self.out = bytearray()
        self.slot: Any = None
        #: the name of an observer (a join of kind observer: no slot, WORLD messages), else None
        self.observer: str | None = None
        self.opened = time.monotonic()
        self.last_sent = self.opened
        #: when set, the connection is closing: read and discarded until then, then closed
        self.linger_until: float | None = None
        self.broken = False
        sock.setblocking(False)
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    @property
    def peer(self) -> str:
        a = self.address
        return f"{a[0]}:{a[1]}" if isinstance(a, tuple) and len(a) >= 2 else str(a)

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, data: bytes) -> bool:
        """Queue ``data`` and write what the socket takes; False when the outbox overflowed."""
        if self.broken:
            return False
        self.out += data
        self.flush()
        return len(self.out) <= MAX_OUTBOX

    def flush(self) -> None:
        while self.out and not self.broken:
            try:
                sent = self.sock.send(self.out)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.broken = True
                self.out.clear()
                return
            del self.out[:sent]
            self.last_sent = time.monotonic()

    def read(self) -> bool:
        """Read what is there into the reader; False at end of stream or a broken connection."""
        try:
            data = self.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return True
        except OSError:
            self.broken = True
            return False
        if not data:
            return False
        if self.linger_until is None:
            self.reader.feed(data)
        return True

    def start_close(self, last: bytes = b"") -> None:
        """Send ``last`` (an ERROR, a BYE), shut the sending side, and linger (see the module doc)."""
        if self.linger_until is not None:
            return
        if last:
            self.out += last
        self.flush()
        self.linger_until = time.monotonic() + LINGER_S

    def linger_done(self, now: float) -> bool:
        """Whether a closing connection may be closed now; shuts its sending side once flushed."""
        if self.linger_until is None:
            return False
        if self.out and not self.broken and now < self.linger_until:
            return False
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_WR)
        return self.broken or now >= self.linger_until

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()
