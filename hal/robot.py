"""The robot's body: the physical numbers every layer agrees on (Kobot, docs/model.md §2)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from hal.config import require


@dataclass(frozen=True)
class RobotSpec:
    """A differential-drive disc robot: radius (m), top speed (m/s), top turn rate (rad/s)."""

    radius: float = 0.06
    max_speed: float = 0.14
    max_turn_rate: float = 2.0 * math.pi

    def __post_init__(self) -> None:
        require(self.radius > 0, "radius", self.radius, "> 0")
        require(self.max_speed > 0, "max_speed", self.max_speed, "> 0")
        require(self.max_turn_rate > 0, "max_turn_rate", self.max_turn_rate, "> 0")
