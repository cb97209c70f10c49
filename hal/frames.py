"""Immutable sensor frames: what one robot perceives in one tick.

The same types are produced by every backend (simulated or real), so the
controller cannot tell where a frame came from.  They are ``NamedTuple``s:
immutable, cheap to build in the simulator's hot loop, and shareable (a frame
with nothing in range reuses the module-level constants below).
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

#: Bearings of the eight proximity (IR range-and-bearing) sensors, robot frame, degrees.
PROXIMITY_BEARINGS_DEG: tuple[int, ...] = (0, 45, 90, 135, 180, 225, 270, 315)


class Kind(IntEnum):
    """What a proximity sensor reports."""

    NONE = 0
    OBSTACLE = 1
    ROBOT = 2


class ProximityReading(NamedTuple):
    """One proximity sensor: what it sees and the gap to that object's surface (m)."""

    kind: Kind
    range_m: float


class LandmarkSighting(NamedTuple):
    """One landmark seen by the camera, in the robot frame (docs/model.md §1).

    ``range_m`` and ``bearing_rad`` locate the marker centre; ``yaw_rad`` is the
    direction of the marker's inward normal (into the arena).
    """

    marker_id: int
    range_m: float
    bearing_rad: float
    yaw_rad: float


class Pose(NamedTuple):
    """A planar pose: position (m) and heading (rad)."""

    x: float
    y: float
    theta: float


class SensorFrame(NamedTuple):
    """Everything a controller may know about the world at one instant.

    ``floor_raw`` holds the four floor IR readings (front, back, left, right) after
    calibration to 0..255, ``intensity`` their mean (the cue intensity I).
    ``odometry`` is the pose dead-reckoned by the robot itself, in its own
    odometry frame: it drifts away from the truth under noise.
    """

    t: float
    floor_raw: tuple[float, float, float, float]
    intensity: float
    proximity: tuple[ProximityReading, ...]
    landmarks: tuple[LandmarkSighting, ...]
    odometry: Pose


NOTHING = ProximityReading(Kind.NONE, float("inf"))
#: All eight proximity sensors reporting nothing.
CLEAR: tuple[ProximityReading, ...] = (NOTHING,) * len(PROXIMITY_BEARINGS_DEG)
#: The four floor sensors on plain floor.
DARK_FLOOR: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
NO_LANDMARKS: tuple[LandmarkSighting, ...] = ()
