"""Differential-drive odometry from the microcontroller's cumulative encoder counts.

The MCU reports cumulative tick counts per wheel that wrap at int32 (docs/mcu-protocol.md);
differences are taken modulo 2**32, so a wrap is an ordinary step.  Each update integrates
the step as an arc (exact for constant wheel speeds between two reports).  A step longer
than ``max_step_m`` cannot be motion (an MCU reset restarts the counts at zero): the counts
become the new baseline and the pose stays where it was.
"""

from __future__ import annotations

import logging
import math

from hal.frames import Pose
from hal.robot import KOBOT

log = logging.getLogger(__name__)

_WRAP = 1 << 32
_HALF = 1 << 31


def count_delta(new: int, old: int) -> int:
    """``new - old`` for int32 counters that wrap (the shortest signed step)."""
    return (new - old + _HALF) % _WRAP - _HALF


def wrap_int32(value: int) -> int:
    """``value`` folded into the int32 range, as a wrapping counter holds it."""
    return (value + _HALF) % _WRAP - _HALF


class Odometry:
    """Dead reckoning in the robot's own odometry frame, which starts at (0, 0, 0)."""

    def __init__(
        self,
        ticks_per_rev: float,
        axle_m: float = KOBOT.axle_m,
        wheel_radius_m: float = KOBOT.wheel_radius_m,
        max_step_m: float = 1.0,
    ) -> None:
        if ticks_per_rev <= 0 or axle_m <= 0 or wheel_radius_m <= 0:
            raise ValueError("ticks_per_rev, axle_m and wheel_radius_m must be > 0")
        self.axle_m = float(axle_m)
        #: metres of wheel surface travel per encoder tick
        self.m_per_tick = 2.0 * math.pi * wheel_radius_m / ticks_per_rev
        self.max_step_m = float(max_step_m)
        self.pose = Pose(0.0, 0.0, 0.0)
        self.rebases = 0
        self._last: tuple[int, int] | None = None

    def ticks(self, distance_m: float) -> float:
        """Encoder ticks for ``distance_m`` of wheel travel (the inverse, for emulators)."""
        return distance_m / self.m_per_tick

    def rebase(self) -> None:
        """Take the next counts as the new baseline (after a reconnect or an MCU reset)."""
        self._last = None

    def update(self, left: int, right: int) -> Pose:
        """Integrate the step from the previous counts to these; the pose now."""
        last, self._last = self._last, (left, right)
        if last is None:
            return self.pose
        dl = count_delta(left, last[0]) * self.m_per_tick
        dr = count_delta(right, last[1]) * self.m_per_tick
        if max(abs(dl), abs(dr)) > self.max_step_m:
            self.rebases += 1
            log.warning("encoder step of %.2f m / %.2f m: counts restarted, odometry rebased", dl, dr)
            return self.pose
        self.pose = integrate(self.pose, 0.5 * (dl + dr), (dr - dl) / self.axle_m)
        return self.pose


def integrate(pose: Pose, ds: float, dth: float) -> Pose:
    """``pose`` moved along an arc of length ``ds`` that turns by ``dth`` (rad)."""
    x, y, th = pose
    if abs(dth) < 1e-9:
        return Pose(x + ds * math.cos(th), y + ds * math.sin(th), th + dth)
    chord = 2.0 * ds / dth * math.sin(0.5 * dth)  # the straight line from start to end of the arc
    mid = th + 0.5 * dth
    return Pose(x + chord * math.cos(mid), y + chord * math.sin(mid), th + dth)
