"""What a controller reports as it runs: typed events for whoever measures (Mesa's DataCollector).

Measurement stays outside the methods: the controller emits one of these at each seam of
its state machine, with what the method returned there, to an observer the runner attaches
(``Controller.observer``, any callable taking one event).  With no observer (the default)
nothing is built and nothing is kept.  The simulator's recorder (``sim_hal.recorder``) turns
them into ``trace.csv``, the summary's ``actions`` and ``mean_reward`` and the experiments'
epsilon and reward statistics; the robot's agent attaches its run meter
(``kobot_agent.trace``): STATUS's action and reward counters and the on-robot ``trace.csv``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from kobot_agent.methods.base import Outcome


class ActionChosen(NamedTuple):
    """A method chose a landmark action (a Target) for ``landmark``: one more epoch."""

    t: float
    landmark: int
    #: the method's index of the action (-1: LBA's learned vector)
    action: int
    #: the exploration rate the choice was made with (NaN: the method has none)
    epsilon: float


class ActionFinished(NamedTuple):
    """The current landmark action ended with ``outcome``; ``reward`` is what the method returned."""

    t: float
    landmark: int
    action: int
    outcome: Outcome
    #: NaN when the method gave none (RLA: a robot met on the way, no update)
    reward: float


class Encounter(NamedTuple):
    """A robot ahead while not escaping (docs/model.md §4): the method's ``encounter`` ran."""

    t: float
    intensity: float


class Wait(NamedTuple):
    """An encounter's wait started: ``seconds`` long (the method's ``wait_s``), at cue ``intensity``."""

    t: float
    seconds: float
    intensity: float


Event = ActionChosen | ActionFinished | Encounter | Wait
Observer = Callable[[Event], None]
