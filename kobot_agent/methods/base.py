"""The seam between the controller's state machine and what a method learns.

The state machine (``kobot_agent.controller``) owns BEECLUST's behaviour and the
landmark-action layer: turning towards a target and driving to it by odometry,
and telling how it ended.  A method decides what a landmark sighting means
(``choose``) and learns from how an action ended (``finish``) and from robot
encounters (``encounter``).  BEECLUST is the method that ignores landmarks.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Any, NamedTuple

import numpy as np

from hal.frames import SensorFrame


class Outcome(IntEnum):
    """How a landmark action ended (docs/model.md §5)."""

    REACHED = 0
    WALL = 1
    ROBOT = 2


class Target(NamedTuple):
    """Go to (x, y), robot frame, for landmark ``landmark``; ``action`` is the chosen index.

    With ``open_ended`` the robot heads towards (x, y) and drives on until a robot or an
    obstacle stops it (LBA's trips, docs/model.md §6): only the direction matters.
    """

    x: float
    y: float
    landmark: int
    action: int
    open_ended: bool = False


class RandomTurn(NamedTuple):
    """Turn at random and move on (LBA meeting an unlearned landmark)."""

    landmark: int


Decision = Target | RandomTurn | None


class Method:
    """BEECLUST: no landmark use, nothing learned.  Subclasses override the hooks."""

    name = "beeclust"
    uses_landmarks = False
    #: bumped whenever the learning state changes (the runtime saves when it moves)
    revision = 0

    def choose(self, frame: SensorFrame, now: float, rng: np.random.Generator) -> Decision:
        """What to do about the landmarks in ``frame`` (called only while walking)."""
        return None

    def finish(self, outcome: Outcome, frame: SensorFrame, max_intensity: float, now: float) -> None:
        """The current action ended with ``outcome``; ``frame`` is the frame at its end."""

    def encounter(self, frame: SensorFrame, now: float) -> None:
        """A robot encounter that starts a BEECLUST wait (any state but escape)."""

    def learning_state(self) -> Any:
        """The method's learning state (``None`` when it learns nothing)."""
        return None
