"""Finite values only: the check between every backend and the agent.

A NaN or an infinity from the hardware (a ``solvePnP`` pose that "succeeded" with a NaN
position, a calibration that divides by zero, a garbled encoder count) must never reach
the controller: ``range_m > max_range_m`` is false for NaN, so one bad value is enough
for a method to learn NaN.  :func:`guard` wraps a backend so that every frame it reads
holds finite numbers only, whatever the backend:

- a landmark sighting with a non-finite range, bearing or yaw is dropped;
- a proximity reading that sees something (a robot or an obstacle) at a non-finite
  range, or any NaN range, reads as "nothing" (a sensor reporting nothing keeps its
  conventional infinite range);
- a non-finite odometry pose, floor reading or intensity is replaced by the last finite
  one (the start pose and a dark floor before the first);
- a frame time that is not finite is a :class:`~hal.backend.BackendFault`;
- a non-finite motion command is never sent: the motors get a stop instead.

Each drop is counted by kind; the counts are in ``status()`` (STATUS ``hal``) and the
first drop of each kind is logged once.  ``hal.registry.open_backend`` applies it to
every backend it opens.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from hal.backend import Backend, BackendFault, backend_status
from hal.commands import STOP, MotionCommand
from hal.frames import DARK_FLOOR, NOTHING, Kind, Pose, SensorFrame

log = logging.getLogger("hal.finite")

#: what is counted when it is dropped
KINDS = ("landmark", "proximity", "odometry", "floor", "command")

_isfinite = math.isfinite


class FiniteGuard:
    """A backend whose frames hold finite numbers only (see the module doc)."""

    def __init__(self, backend: Backend) -> None:
        self.backend = backend
        self.dropped: dict[str, int] = dict.fromkeys(KINDS, 0)
        self._pose = Pose(0.0, 0.0, 0.0)
        self._floor: tuple[float, float, float, float] = DARK_FLOOR
        self._intensity = 0.0

    @property
    def nonfinite_dropped(self) -> int:
        """Every non-finite value dropped so far, all kinds together."""
        return sum(self.dropped.values())

    def read(self) -> SensorFrame:
        frame = self.backend.read()
        if _all_finite(frame):  # the fast path: one sum over every number in the frame
            self._pose, self._floor, self._intensity = frame.odometry, frame.floor_raw, frame.intensity
            return frame
        return self._repair(frame)

    def drive(self, command: MotionCommand) -> None:
        # hold_until is a promise, not a motor value: +inf is an open-ended drive (no end
        # before its sensors speak), so only NaN is refused there.
        if not (_isfinite(command.v) and _isfinite(command.omega)) or math.isnan(command.hold_until):
            v, omega, until = command.v, command.omega, command.hold_until
            self._drop("command", f"v={v!r} omega={omega!r} hold_until={until!r}")
            command = STOP
        self.backend.drive(command)

    def stop(self) -> None:
        self.backend.stop()

    def close(self) -> None:
        self.backend.close()

    def status(self) -> dict[str, Any]:
        """The backend's own ``status()`` plus the drop counts."""
        return {
            **backend_status(self.backend),
            "nonfinite_dropped": self.nonfinite_dropped,
            "nonfinite_by_kind": dict(self.dropped),
        }

    def diagnostics(self) -> dict[str, Any]:
        """The backend's status-line figures, plus the drop count once there is one."""
        inner = getattr(self.backend, "diagnostics", None)
        out = dict(inner()) if inner is not None else {}
        if self.nonfinite_dropped:
            out["nonfinite"] = self.nonfinite_dropped
        return out

    def __getattr__(self, name: str) -> Any:  # anything else is the backend's own
        if name == "backend":  # not set yet (during unpickling or a failed __init__)
            raise AttributeError(name)
        return getattr(self.backend, name)

    def _repair(self, frame: SensorFrame) -> SensorFrame:
        if not _isfinite(frame.t):
            raise BackendFault(f"the backend's clock gave a frame time of {frame.t!r}")
        landmarks, bad = [], []
        for s in frame.landmarks:
            (landmarks if all(map(_isfinite, (s.range_m, s.bearing_rad, s.yaw_rad))) else bad).append(s)
        if bad:
            self._drop("landmark", f"marker {bad[0].marker_id}: {bad[0]}", len(bad))
        proximity = []
        for reading in frame.proximity:
            r = reading.range_m
            if math.isnan(r) or (reading.kind != Kind.NONE and not _isfinite(r)):
                self._drop("proximity", f"{reading}")
                reading = NOTHING
            proximity.append(reading)
        pose = frame.odometry
        if not all(_isfinite(v) for v in pose):
            self._drop("odometry", f"{pose}")
            pose = self._pose
        floor, intensity = frame.floor_raw, frame.intensity
        if not (all(_isfinite(v) for v in floor) and _isfinite(intensity)):
            self._drop("floor", f"floor {floor}, intensity {intensity!r}")
            floor, intensity = self._floor, self._intensity
        self._pose, self._floor, self._intensity = pose, floor, intensity
        return SensorFrame(frame.t, floor, intensity, tuple(proximity), tuple(landmarks), pose)

    def _drop(self, kind: str, what: str, n: int = 1) -> None:
        self.dropped[kind] += n
        if self.dropped[kind] == n:  # the first of its kind: loud once, counted always
            log.warning(
                "hal: dropped a non-finite %s from the backend (%s); further ones are only counted "
                "(STATUS hal.nonfinite_dropped)",
                kind,
                what[:200],
            )


def _all_finite(frame: SensorFrame) -> bool:
    """True when every number in ``frame`` is finite (a NONE proximity reading may be infinite)."""
    total = frame.t + frame.intensity + sum(frame.floor_raw) + sum(frame.odometry)
    for reading in frame.proximity:
        if reading.kind != Kind.NONE or reading.range_m != math.inf:
            total += reading.range_m
    for s in frame.landmarks:
        total += s.range_m + s.bearing_rad + s.yaw_rad
    return _isfinite(total)  # NaN or inf anywhere makes the sum non-finite (or it overflowed: slow path)


def guard(backend: Backend) -> FiniteGuard:
    """``backend`` behind the finite check (idempotent)."""
    return backend if isinstance(backend, FiniteGuard) else FiniteGuard(backend)
