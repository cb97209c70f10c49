"""The world server's motion-capture output: true poses as NatNet frames at a camera's rate.

The encoder and its command port are ``sim_hal.mocap.natnet`` (docs/natnet.md); this module
only paces it in wall time (``--mocap-rate`` frames a second, however fast the world runs) and
hands it every slot's pose: rigid-body id = slot number, an idle slot's body untracked (not on
the floor).  The encoder is imported when ``--mocap`` is given, never otherwise.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping, Sequence
from typing import Any

from hal.frames import Pose

MODULE = "sim_hal.mocap.natnet"


class MocapUnavailable(RuntimeError):
    """The NatNet encoder is not in this install."""


def parse_url(url: str) -> tuple[str, int]:
    """Check a ``natnet://HOST:PORT`` URL with the encoder's own parser (ValueError, one line)."""
    return _module().parse_mocap_url(url)


def _module() -> Any:
    try:
        return importlib.import_module(MODULE)
    except ImportError as exc:
        raise MocapUnavailable(f"the NatNet encoder ({MODULE}) cannot be loaded here: {exc}") from None


class MocapOutput:
    """A NatNet streamer published ``rate`` times per wall second (call :meth:`publish` when due)."""

    def __init__(
        self,
        url: str,
        rate: float,
        *,
        noise_m: float = 0.0,
        dropout: float = 0.0,
        seed: int | None = None,
        names: Mapping[int, str] | None = None,
    ) -> None:
        natnet = _module()
        self._body = natnet.MocapBody
        self.streamer = natnet.NatNetStreamer(url, noise_m=noise_m, dropout=dropout, seed=seed, names=names)
        self.period = 1.0 / rate
        self.next_due = 0.0

    def due(self, now: float) -> float:
        """Seconds until the next frame is due (<= 0: now)."""
        return self.next_due - now

    def publish(self, now: float, t: float, poses: Sequence[Pose | None]) -> None:
        """One frame of every slot's pose (None: untracked), slot numbers from 1; schedules the next."""
        bodies = [
            self._body(k + 1, p.x, p.y, p.theta, True)
            if p is not None
            else self._body(k + 1, 0.0, 0.0, 0.0, False)
            for k, p in enumerate(poses)
        ]
        self.streamer.publish(t, bodies)
        self.next_due += self.period
        if self.next_due < now - self.period:  # fell behind (a busy loop): no burst to catch up
            self.next_due = now

    @property
    def command_port(self) -> int:
        """The UDP port the encoder answers NAT_CONNECT and NAT_REQUEST_MODELDEF on."""
        return int(self.streamer.command_port)

    def set_name(self, slot: int, name: str) -> None:
        """Rigid body ``slot``'s name in the model definitions from now on (its robot's id)."""
        self.streamer.set_name(slot, name)

    def fileno(self) -> int:
        return self.streamer.fileno()

    def poll(self) -> None:
        self.streamer.poll()

    def stats(self) -> dict[str, int]:
        return dict(self.streamer.stats())

    def close(self) -> None:
        self.streamer.close()
