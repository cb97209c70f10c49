"""One robot's measurements, built from its controller's events (kobot_agent.events).

The swarm attaches one :class:`Recorder` per robot as the controller's observer.  It counts
what the summary reports (``actions``: actions chosen; ``mean_reward``: the mean of the
rewards the method gave) and, when asked to ``keep`` them, one :class:`TraceRow` per
finished action (the row type of the robot's own trace, kobot_agent.trace): the rows of
``trace.csv`` and of the experiments' epsilon and reward statistics.  Nothing here reads a
method's attributes.
"""

from __future__ import annotations

import math

from kobot_agent.events import ActionChosen, ActionFinished, Event
from kobot_agent.trace import TraceRow

__all__ = ["Recorder", "TraceRow", "mean_reward"]


class Recorder:
    """Counts one robot's events; with ``keep`` also its trace rows."""

    def __init__(self, keep: bool = False) -> None:
        #: actions chosen (the epoch a fresh learning state reaches)
        self.chosen = 0
        #: the sum and the number of the rewards given (NaN rewards left out)
        self.reward_sum = 0.0
        self.rewarded = 0
        self.rows: list[TraceRow] | None = [] if keep else None
        self._epsilon = math.nan

    def __call__(self, event: Event) -> None:
        kind = type(event)
        if kind is ActionChosen:
            self.chosen += 1
            self._epsilon = event.epsilon
        elif kind is ActionFinished:
            reward = event.reward
            if not math.isnan(reward):
                self.reward_sum += reward
                self.rewarded += 1
            if self.rows is not None:
                self.rows.append(
                    TraceRow(
                        event.t,
                        self.chosen,
                        event.landmark,
                        event.action,
                        self._epsilon,
                        event.outcome,
                        reward,
                    )
                )


def mean_reward(recorders: list[Recorder]) -> float | None:
    """The mean reward per rewarded action over the swarm; None (JSON null) when no action was
    rewarded (BEECLUST, a run too short): undefined, not 0."""
    rewarded = sum(r.rewarded for r in recorders)
    return sum(r.reward_sum for r in recorders) / rewarded if rewarded else None
