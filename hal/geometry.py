"""The project's one geometry module: angles and the frames of docs/model.md §1.

Robot frame: x forward, y left, angles counter-clockwise, radians.  Landmark
frame: origin at the marker centre, x along the wall, y the inward normal.
"""

from __future__ import annotations

import math

from hal.frames import LandmarkSighting, Pose

TAU = 2.0 * math.pi
HALF_PI = 0.5 * math.pi


def wrap_angle(a: float) -> float:
    """Angle ``a`` folded into [-pi, pi)."""
    return (a + math.pi) % TAU - math.pi


def polar(length: float, angle: float) -> tuple[float, float]:
    """The vector of ``length`` pointing at ``angle``."""
    return length * math.cos(angle), length * math.sin(angle)


def rotate(x: float, y: float, angle: float) -> tuple[float, float]:
    """Vector (x, y) rotated counter-clockwise by ``angle``."""
    c, s = math.cos(angle), math.sin(angle)
    return c * x - s * y, s * x + c * y


def landmark_to_robot(sighting: LandmarkSighting, ax: float, ay: float) -> tuple[float, float]:
    """Point (ax, ay) given in the sighted landmark's frame, in the robot frame.

    T = R + Rot(yaw - 90 deg) a  (docs/model.md §1; the paper's T = R + a of §3.1).
    """
    rx, ry = polar(sighting.range_m, sighting.bearing_rad)
    tx, ty = rotate(ax, ay, sighting.yaw_rad - HALF_PI)
    return rx + tx, ry + ty


def robot_to_frame(pose: Pose, x: float, y: float) -> tuple[float, float]:
    """Point (x, y) in the robot frame, in the frame ``pose`` is expressed in."""
    dx, dy = rotate(x, y, pose.theta)
    return pose.x + dx, pose.y + dy


def frame_to_robot(pose: Pose, x: float, y: float) -> tuple[float, float]:
    """Point (x, y) of the frame ``pose`` is expressed in, in the robot frame."""
    return rotate(x - pose.x, y - pose.y, -pose.theta)
