"""A rehearsal's ground truth for the station: the world server's observer stream (``--truth``).

``kobot-arena run|watch --truth tcp://HOST:PORT`` joins the world server (``kobot-sim serve``)
as an *observer* (docs/world-protocol.md#observers): no slot, nothing sent but the JOIN, and a
WORLD message with the world's true NAS and poses at every tick.  The station keeps the recent
ticks and looks the truth up at a pose frame's own time (a rehearsal's NatNet timestamp is the
world's simulated time), so that every NAS sample can be recorded beside the world's NAS at
that very instant (series.csv's ``nas_truth``) and the page can draw the two side by side.

The truth never enters the station's own computation: its NAS, steady state and summary
figures come from the tracked poses alone, as in a lab, where there is no truth to read.
Rehearsal only: a lab has no world server.

Nothing here blocks after the join: :meth:`TruthStream.poll` reads what the socket holds.
The run loop polls it just before it hands a pose frame to the station; on loopback the WORLD
message of a tick is in the socket before any NatNet frame of that tick (the server sends the
truth when the tick begins, the mocap frames after), so the lookup is exact.
"""

from __future__ import annotations

import bisect
import contextlib
import math
import socket
import time
from typing import Any

from sim_hal.serve import wire

#: ticks kept for lookups (at --speed 20 and a 0.512 s tick: about 100 s of wall time)
KEEP = 4096
JOIN_TIMEOUT_S = 5.0


class TruthError(Exception):
    """The truth stream cannot be had: one line (the CLI's exit 2)."""


class TruthStream:
    """An observer of a world server: the world's NAS by simulated time (module docstring)."""

    def __init__(self, url: str, name: str = "kobot-arena", timeout: float = JOIN_TIMEOUT_S) -> None:
        try:
            host, port = wire.parse_world_url(url)
        except ValueError as exc:
            raise TruthError(f"--truth {url}: {exc}") from None
        self.url = url
        self.timeout = timeout
        try:
            self.sock = socket.create_connection((host, port), timeout=timeout)
        except OSError as exc:
            raise TruthError(f"--truth {url}: no world server there ({exc.strerror or exc})") from None
        self.reader = wire.Reader()
        self.welcome: dict[str, Any] = {}
        self._t: list[float] = []
        self._nas: list[float] = []
        self.latest: wire.WorldState | None = None
        #: why the stream ended (the run's end, an error), None while it runs
        self.ended: str | None = None
        self.counts = {"world": 0, "bytes": 0, "heartbeats": 0}
        try:
            self.sock.sendall(wire.json_message(wire.JOIN, {"kind": "observer", "id": name}))
            self._welcome(time.monotonic() + timeout)
        except (OSError, wire.WireError) as exc:
            self.close()
            raise TruthError(f"--truth {url}: {exc}") from None
        except TruthError:
            self.close()
            raise
        self.sock.setblocking(False)

    def _welcome(self, deadline: float) -> None:
        while True:
            for kind, payload in self.reader.messages():
                if kind == wire.WELCOME:
                    self.welcome = wire.decode_json(kind, payload)
                    return
                if kind == wire.ERROR:
                    body = wire.decode_json(kind, payload)
                    raise TruthError(
                        f"--truth {self.url}: the world server refused: {body.get('message')} "
                        f"({body.get('code')})"
                    )
                if kind != wire.HEARTBEAT:
                    raise TruthError(f"--truth {self.url}: a {wire.NAMES[kind]} before the WELCOME")
            left = deadline - time.monotonic()
            if left <= 0:
                raise TruthError(f"--truth {self.url}: no WELCOME within {self.timeout:g} s")
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                raise TruthError(f"--truth {self.url}: no WELCOME within {self.timeout:g} s") from None
            if not data:
                raise TruthError(f"--truth {self.url}: the world server closed the connection")
            self.reader.feed(data)

    @property
    def dt(self) -> float:
        return float(self.welcome.get("dt") or 0.0)

    def poll(self) -> int:
        """Read what the socket holds (never waits); the number of WORLD messages taken."""
        if self.ended is not None:
            return 0
        taken = 0
        try:
            while True:
                try:
                    data = self.sock.recv(1 << 18)
                except (BlockingIOError, InterruptedError):
                    break
                if not data:
                    self.ended = "the world server closed the connection"
                    break
                self.counts["bytes"] += len(data)
                self.reader.feed(data)
                taken += self._take()
                if self.ended is not None:
                    break
        except (OSError, wire.WireError) as exc:
            self.ended = f"the truth stream broke: {exc}"
        return taken

    def _take(self) -> int:
        taken = 0
        for kind, payload in self.reader.messages():
            if kind == wire.WORLD:
                state = wire.decode_world(payload)
                if self._t and state.t <= self._t[-1]:
                    continue  # the final state again (the end of the run)
                self._t.append(state.t)
                self._nas.append(state.nas)
                self.latest = state
                taken += 1
            elif kind == wire.HEARTBEAT:
                self.counts["heartbeats"] += 1
            elif kind == wire.BYE:
                body = wire.decode_json(kind, payload)
                self.ended = f"the world's run ended ({body.get('reason')})"
            elif kind == wire.ERROR:
                body = wire.decode_json(kind, payload)
                self.ended = f"the world server: {body.get('message')} ({body.get('code')})"
            else:
                raise wire.WireError("unexpected", f"a {wire.NAMES[kind]} on the truth stream")
        self.counts["world"] += taken
        if len(self._t) > 2 * KEEP:
            del self._t[:-KEEP], self._nas[:-KEEP]
        return taken

    def at(self, t: float) -> float | None:
        """The world's NAS at simulated time ``t``: the tick at ``t`` (or the newest one before it,
        if within one tick: a truth that lags by a tick); None when the truth has no such tick."""
        ts = self._t
        if not ts or not math.isfinite(t):
            return None
        i = bisect.bisect_right(ts, t + 1e-6) - 1
        if i < 0:
            return None
        if t - ts[i] > max(self.dt, 1e-6) + 1e-6:
            return None  # stale: the stream stopped, or this is not the world's clock
        return self._nas[i]

    def stats(self) -> dict[str, Any]:
        return {**self.counts, "ended": self.ended}

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()
