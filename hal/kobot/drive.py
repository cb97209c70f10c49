"""Differential-drive kinematics: a MotionCommand (v, omega) to wheel surface speeds (mm/s).

left = v - omega * axle / 2, right = v + omega * axle / 2.  When a wheel would exceed
``max_wheel_mm_s``, both are scaled down by the same factor, so the robot keeps the commanded
curvature (a turn in place stays a turn in place) and only goes slower; the controller closes
its turns and drives by odometry, so it finishes them in the following ticks.
"""

from __future__ import annotations

from hal.commands import MotionCommand
from hal.robot import KOBOT


class DiffDrive:
    """Wheel speeds from body velocities and back, with a wheel speed limit."""

    def __init__(self, axle_m: float = KOBOT.axle_m, max_wheel_mm_s: float = KOBOT.max_wheel_mm_s) -> None:
        if axle_m <= 0 or max_wheel_mm_s <= 0:
            raise ValueError("axle_m and max_wheel_mm_s must be > 0")
        self.axle_m = float(axle_m)
        self.max_wheel_mm_s = float(max_wheel_mm_s)

    def wheel_speeds(self, command: MotionCommand) -> tuple[int, int]:
        """(left, right) in whole mm/s, both within +-max_wheel_mm_s, curvature kept."""
        half = 0.5 * command.omega * self.axle_m
        left, right = 1000.0 * (command.v - half), 1000.0 * (command.v + half)
        peak = max(abs(left), abs(right))
        if peak > self.max_wheel_mm_s:
            scale = self.max_wheel_mm_s / peak
            left, right = left * scale, right * scale
        return round(left), round(right)

    def motion(self, left_mm_s: float, right_mm_s: float) -> MotionCommand:
        """The body velocities (m/s, rad/s) that wheel speeds (mm/s) produce."""
        return MotionCommand(
            0.0005 * (left_mm_s + right_mm_s), 0.001 * (right_mm_s - left_mm_s) / self.axle_m
        )
