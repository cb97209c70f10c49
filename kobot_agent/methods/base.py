"""The seam between the controller's state machine and a method: what a method may decide.

The state machine (``kobot_agent.controller``) owns BEECLUST's behaviour and the
landmark-action layer: turning towards a target and driving to it by odometry,
and telling how it ended.  A method decides what a landmark sighting means
(``choose``), how long an encounter's wait lasts (``wait_s``), and learns from how
an action ended (``finish``) and from robot encounters (``encounter``).  The hooks'
defaults are BEECLUST's (docs/model.md §4): no landmark use, the wait of Eq. 1.

A method is registered by name (``kobot_agent.methods.registry``) with its parameters
dataclass (``params_class``, the config section ``controller.<name>``) and its learning
state's class (``state_class``; None: it learns nothing).  docs/extending.md shows how.
"""

from __future__ import annotations

import math
from enum import IntEnum
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

import numpy as np

from hal.frames import SensorFrame

if TYPE_CHECKING:
    from kobot_agent.params import ControllerParams


class Outcome(IntEnum):
    """How a landmark action ended (docs/model.md §5)."""

    REACHED = 0
    WALL = 1
    ROBOT = 2


class Target(NamedTuple):
    """Go to (x, y), robot frame, for landmark ``landmark``; ``action`` is the chosen index.

    With ``open_ended`` the robot heads towards (x, y) and drives on until a robot or an
    obstacle stops it (LBA's trips, docs/model.md §6): only the direction matters.
    ``epsilon`` is the exploration rate the choice was made with (NaN: the method has none);
    it only goes into the ActionChosen event, for traces.
    """

    x: float
    y: float
    landmark: int
    action: int
    open_ended: bool = False
    epsilon: float = math.nan


class RandomTurn(NamedTuple):
    """Turn at random and move on (LBA meeting an unlearned landmark)."""

    landmark: int


Decision = Target | RandomTurn | None


class Method:
    """The hooks a method overrides; the defaults are BEECLUST's.  Built by ``cls(params, state)``.

    ``params`` is the whole controller configuration; ``self.params`` is this method's own
    section (``controller.<name>``, None when the class declares no ``params_class``) and
    ``self.state`` its learning state (None when it learns nothing).
    """

    #: the method's name: ``controller.method``, its config section and the entry point's name
    name: ClassVar[str] = ""
    #: the frozen dataclass of ``controller.<name>`` (None: no section); only a class's own counts
    params_class: ClassVar[type | None] = None
    #: the learning state's class (None: learns nothing): ``empty(params)``, ``from_dict(data)``,
    #: ``to_dict()``, ``fingerprint``, ``revision``, ``epoch`` (docs/learning-state.md)
    state_class: ClassVar[type | None] = None
    #: whether the controller shows it landmark sightings (``choose``)
    uses_landmarks: ClassVar[bool] = False

    def __init__(self, params: ControllerParams, state: Any = None) -> None:
        self.controller_params = params
        self.params: Any = getattr(params, self.name, None) if self.name else None
        if state is None and self.state_class is not None:
            state = self.state_class.empty(params)
        self.state = state

    def wait_s(self, intensity: float) -> float:
        """How long an encounter at cue intensity ``intensity`` waits (s); Eq. 1 by default."""
        return self.controller_params.beeclust.wait_s(intensity)

    def choose(self, frame: SensorFrame, now: float, rng: np.random.Generator) -> Decision:
        """What to do about the landmarks in ``frame`` (called only while walking)."""
        return None

    def finish(self, outcome: Outcome, frame: SensorFrame, max_intensity: float, now: float) -> float | None:
        """The current action ended with ``outcome`` (``frame``: the frame at its end); its reward.

        The reward (None: none, as RLA's for a robot met on the way) goes into the
        ActionFinished event only: it is what traces and ``mean_reward`` average.
        """
        return None

    def encounter(self, frame: SensorFrame, now: float) -> None:
        """A robot encounter that starts a BEECLUST wait (any state but escape)."""

    def learning_state(self) -> Any:
        """The method's learning state (``None`` when it learns nothing): what the agent saves."""
        return self.state
