"""RLA (docs/model.md §5): per landmark, an epsilon-greedy bandit over displacement vectors.

A sighting of landmark s picks action a = (l, psi) in s's frame; the controller
turns towards T = R + a and drives |T| by odometry.  Reaching the end gives the
cue intensity there as reward, a wall -1, a robot nothing (or 0, ``on_interrupt``).  Eq. 2 with gamma = 0:
Q(s, a) <- (1 - alpha) Q(s, a) + alpha r.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from hal.frames import SensorFrame
from hal.geometry import landmark_to_robot
from kobot_agent.learning import LearningState
from kobot_agent.methods.base import Decision, Method, Outcome, Target
from kobot_agent.params import RlaParams
from kobot_agent.schedules import cyclical, vdbe_update

if TYPE_CHECKING:
    from kobot_agent.params import ControllerParams

WALL_REWARD = -1.0
#: the reward of an action another robot cut short, under ``on_interrupt: zero_reward``
INTERRUPT_REWARD = 0.0


class Rla(Method):
    """Q-learning over landmark states; the learning state is ``self.state``."""

    name = "rla"
    params_class = RlaParams
    state_class = LearningState
    uses_landmarks = True
    params: RlaParams
    state: LearningState

    def __init__(self, params: ControllerParams, state: LearningState | None = None) -> None:
        super().__init__(params, state)
        self._row = {marker: k for k, marker in enumerate(self.state.landmark_ids)}
        self._vectors = [
            (l * math.cos(math.radians(a)), l * math.sin(math.radians(a))) for l, a in self.state.actions
        ]
        self._delta = 1.0 / len(self._vectors)
        self._pending: tuple[int, int] | None = None

    def epsilon(self, row: int) -> float:
        """The exploration rate for state ``row`` now."""
        p = self.params
        if p.schedule == "cyclical":
            return cyclical(p.amp, p.period, self.state.epoch)
        if p.schedule == "vdbe":
            return self.state.epsilon[row]
        return p.epsilon

    def choose(self, frame: SensorFrame, now: float, rng: np.random.Generator) -> Decision:
        seen = [s for s in frame.landmarks if s.marker_id in self._row]
        if not seen:
            return None
        sighting = seen[int(rng.integers(len(seen)))] if len(seen) > 1 else seen[0]
        row = self._row[sighting.marker_id]
        eps = self.epsilon(row)
        q = self.state.q[row]
        if rng.random() < eps:
            action = int(rng.integers(len(q)))
        else:
            best = max(q)
            ties = [k for k, v in enumerate(q) if v == best]
            action = ties[int(rng.integers(len(ties)))] if len(ties) > 1 else ties[0]
        self.state.next_epoch()
        self._pending = (row, action)
        ax, ay = self._vectors[action]
        tx, ty = landmark_to_robot(sighting, ax, ay)
        return Target(tx, ty, sighting.marker_id, action, epsilon=eps)

    def finish(self, outcome: Outcome, frame: SensorFrame, max_intensity: float, now: float) -> float | None:
        """The reward of Eq. 2: the intensity at the end, -1 at a wall; for a robot met on the way
        none (no update) or 0 (``on_interrupt: zero_reward``), docs/model.md §5."""
        if self._pending is None:
            return None
        row, action = self._pending
        self._pending = None
        if outcome is Outcome.ROBOT:
            if self.params.on_interrupt == "no_update":
                return None
            reward = INTERRUPT_REWARD
        else:
            reward = frame.intensity if outcome is Outcome.REACHED else WALL_REWARD
        self.update(row, action, reward)
        return reward

    def update(self, row: int, action: int, reward: float) -> None:
        """Eq. 2 for (row, action), then VDBE's epsilon update (Eq. 3–4) for the state."""
        state = self.state
        old = state.q[row][action]
        new = (1.0 - self.params.alpha) * old + self.params.alpha * reward
        state.set_q(row, action, new)  # refuses a non-finite value before anything changes
        if self.params.schedule == "vdbe":
            state.set_epsilon(row, vdbe_update(state.epsilon[row], new - old, self.params.sigma, self._delta))
