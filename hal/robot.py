"""The robot's body: the physical numbers every layer agrees on (Kobot, docs/model.md §2, §8).

:data:`KOBOT` is the Kobot V2 as built, the one place each of its physical constants is
written down.  The simulator (scenario defaults, world) and the real backend (``hal.kobot``
settings: wheel geometry, wheel speed limit, camera, sensing ranges) take their defaults from
it, so the two cannot drift apart.  :class:`RobotSpec` is the part the controller and the
world use, a config section (``robot.body`` for the agent, ``robot`` in a scenario).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hal.config import Range, ranged


@dataclass(frozen=True)
class Kobot:
    """The Kobot V2's physical constants (docs/model.md §2 and §8)."""

    #: body radius (m)
    radius_m: float = 0.06
    #: top wheel speed (m/s), which is also the top forward speed
    max_speed_m_s: float = 0.14
    #: the turn-rate bound the controller and the world use unless told otherwise (rad/s): the
    #: paper's kinematic simulation's (Eq. 6, [-2 pi, 2 pi] rad/s); the wheels allow less,
    #: :attr:`wheel_turn_rate`, which the real-robot presets take (docs/model.md §2)
    max_turn_rate: float = 2.0 * math.pi
    #: wheel separation (m)
    axle_m: float = 0.110
    #: wheel radius (m)
    wheel_radius_m: float = 0.019
    #: the camera's horizontal field of view (deg): the Pi camera v2
    camera_hfov_deg: float = 62.2
    #: landmarks are used up to this distance from the robot's centre (m; docs/model.md §8)
    landmark_range_m: float = 0.5
    #: the range-and-bearing ring's reach as used (m): farther counts as nothing (r_col); the
    #: paper's kinematic simulation's 0.06 (Table 1), also on the robot's agent
    proximity_range_m: float = 0.06
    #: the range-and-bearing ring's reach as built (m; paper §4.2: "a range of 20 cm"), which the
    #: real-robot presets take (docs/model.md §2)
    ring_range_m: float = 0.20

    @property
    def max_wheel_mm_s(self) -> float:
        """The wheel speed limit in the microcontroller's unit (mm/s)."""
        return self.max_speed_m_s * 1000.0

    @property
    def wheel_turn_rate(self) -> float:
        """The fastest turn in place (rad/s): both wheels at top speed, opposite ways, 2 v / axle."""
        return 2.0 * self.max_speed_m_s / self.axle_m


KOBOT = Kobot()
#: the landmarks' ArUco marker ids a config may name (controller.landmark_ids, hal.kobot.landmarks.ids)
#: and a learning state may hold: at most 64 of them, each 0..2^31 - 1
MARKER_IDS = Range(0, 2**31 - 1, items=(0, 64))


@dataclass(frozen=True)
class RobotSpec:
    """A differential-drive disc robot: radius (m), top speed (m/s), top turn rate (rad/s)."""

    #: body radius (m)
    radius: float = ranged(KOBOT.radius_m, 0.02, 0.5, "m")
    #: top forward speed (m/s)
    max_speed: float = ranged(KOBOT.max_speed_m_s, 0.001, 2, "m/s")
    #: top turn rate (rad/s)
    max_turn_rate: float = ranged(KOBOT.max_turn_rate, 0.01, 50, "rad/s")
