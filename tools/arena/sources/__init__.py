"""Pose sources of the experiment station: what a tracker sees, frame by frame, in the arena frame.

A source is opened by URL (:func:`open_source`), the scheme choosing the kind:

- ``natnet://HOST:PORT[?...]``: OptiTrack Motive's NatNet data stream (rigid bodies), unicast or a
  multicast group (:mod:`tools.arena.sources.natnet`, the URL grammar there and in docs/arena.md);
- ``overhead:DEVICE|VIDEO``: a ceiling camera and ArUco markers on the robots' tops
  (:mod:`tools.arena.sources.overhead`, OpenCV);
- ``replay:FILE``: a recorded ``poses.csv`` (or a ``kobot-sim --trajectory`` CSV), frame by frame
  (:mod:`tools.arena.sources.replay`).

Every source answers :meth:`PoseSource.read` with the next :class:`PoseFrame` (or None on a
timeout or at the end), counts what it had to drop in :meth:`PoseSource.stats` (never raising
over a bad packet) and is closed with :meth:`PoseSource.close`.  A source that cannot be opened
(bad URL, a port that cannot be bound, a multicast group that cannot be joined, a file that is not
there) raises :class:`SourceError` with one line naming the problem.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from hal.geometry import wrap_angle

SCHEMES = ("natnet", "overhead", "replay")


class SourceError(Exception):
    """A pose source cannot be opened or used (one line, naming the problem)."""


@dataclass(frozen=True, slots=True)
class TrackedPose:
    """One body in one frame, in the arena frame (after the calibration transform)."""

    body: int  #: rigid-body id (NatNet) or robot-top marker id (overhead)
    x: float  #: arena frame, m
    y: float
    theta: float  #: rad, counter-clockwise from the arena's +x
    tracked: bool  #: False: the tracker lost it in this frame (its pose is then meaningless)
    #: replay only: the source time at which this pose was last tracked (poses.csv's ``seen_t``);
    #: None from a live source, whose pose is tracked now or not at all
    seen: float | None = None


@dataclass(frozen=True, slots=True)
class PoseFrame:
    """One frame of a source."""

    t: float  #: the source's own time (NatNet timestamp, video time, replay t), s
    received: float  #: time.monotonic() when the frame was read
    bodies: tuple[TrackedPose, ...]


@runtime_checkable
class PoseSource(Protocol):
    """What the station reads poses from."""

    def read(self, timeout: float) -> PoseFrame | None:
        """The next frame, or None on timeout (a live source) or at the end (a replay)."""
        ...

    def stats(self) -> dict[str, int]:
        """Counted problems (truncated, oversized, garbage, unknown_version, unknown_bodies, ...)."""
        ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class Transform2D:
    """The rigid map from the tracker's floor plane into the arena frame (docs/arena.md).

    ``arena = R(theta_deg) floor + (tx, ty)`` and ``heading_arena = heading_floor + theta_deg``:
    the floor plane's coordinates (metres) are rotated counter-clockwise by ``theta_deg`` and then
    shifted.  ``kobot-arena calibrate`` fits it; the identity is the default.
    """

    theta_deg: float = 0.0
    tx: float = 0.0
    ty: float = 0.0

    def __post_init__(self) -> None:
        for name in ("theta_deg", "tx", "ty"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"{name}: got {value!r}, expected a finite number")

    @property
    def parts(self) -> tuple[float, float, float, float, float]:
        """(cos, sin, tx, ty, theta rad): what the hot loops use."""
        a = math.radians(self.theta_deg)
        return math.cos(a), math.sin(a), self.tx, self.ty, a

    def apply(self, x: float, y: float, heading: float) -> tuple[float, float, float]:
        """A floor-plane pose (m, m, rad) in the arena frame."""
        c, s, tx, ty, a = self.parts
        return c * x - s * y + tx, s * x + c * y + ty, wrap_angle(heading + a)


IDENTITY = Transform2D()


def open_source(
    url: str,
    *,
    up: str = "y",
    transform: Transform2D = IDENTITY,
    bodies: Collection[int] | None = None,
    overhead: Any = None,
    connect_timeout: float = 1.0,
) -> PoseSource:
    """Open the pose source ``url`` names (see the module's docstring); SourceError if it cannot be.

    ``up`` (``y``: Motive's default, or ``z``) and ``transform`` apply to NatNet; ``bodies``, when
    given, are the ids the caller knows (others are counted as ``unknown_bodies`` and dropped);
    ``overhead`` is the overhead camera's settings (a mapping of its config keys, or its
    ``OverheadSettings``); ``connect_timeout`` how long NatNet waits for the server's answer.
    """
    scheme, sep, rest = url.partition(":")
    if not sep or scheme not in SCHEMES:
        raise SourceError(
            f"--source {url!r}: expected natnet://HOST:PORT, overhead:DEVICE|VIDEO or replay:FILE"
        )
    if scheme == "natnet":
        from tools.arena.sources.natnet import NatNetSource

        return NatNetSource(url, up=up, transform=transform, bodies=bodies, connect_timeout=connect_timeout)
    if scheme == "replay":
        from tools.arena.sources.replay import ReplaySource

        return ReplaySource(rest, bodies=bodies)
    return _open_overhead(rest, overhead)


def _open_overhead(spec: str, settings: Any) -> PoseSource:
    """The overhead camera (``tools.arena.sources.overhead``), imported only when asked for."""
    try:
        from tools.arena.sources import overhead as module
    except ImportError as exc:
        raise SourceError(
            f"overhead:{spec}: the overhead-camera source is not available in this install ({exc})"
        ) from None
    if settings is None or isinstance(settings, dict):
        from hal.config import ConfigError, build

        try:
            settings = build(module.OverheadSettings, settings or {}, "overhead.")
        except ConfigError as exc:
            raise SourceError(str(exc)) from None
    return module.open_overhead(spec, settings)
