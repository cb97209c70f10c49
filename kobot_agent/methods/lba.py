"""LBA (docs/model.md §6; Sadeghi Amjadi et al. 2021): learn a landmark-to-cue vector by odometry.

LBA sees only a landmark's distance and bearing, so everything it learns lives
in the robot's odometry frame.  Meeting an unlearned landmark k, it notes k's
position in that frame, turns at random and moves on; at the next robot
encounter on the cue it stores V_k = (position now) - (landmark k).  Meeting a
learned landmark, it heads by odometry for landmark + V_k and drives on until a
robot or an obstacle stops it (the paper's §4.1: only the vector's direction
matters); more than tau_e fruitless trips in a row and V_k is forgotten.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from hal.frames import SensorFrame
from hal.geometry import frame_to_robot, polar, robot_to_frame
from kobot_agent.learning import MAX_VECTOR_M, LearningState
from kobot_agent.methods.base import Decision, Method, Outcome, RandomTurn, Target
from kobot_agent.params import LbaParams

if TYPE_CHECKING:
    from kobot_agent.params import ControllerParams


class Lba(Method):
    """Landmark-based aggregation; its learned vectors live in ``self.state``."""

    name = "lba"
    params_class = LbaParams
    state_class = LearningState
    uses_landmarks = True
    params: LbaParams
    state: LearningState

    def __init__(self, params: ControllerParams, state: LearningState | None = None) -> None:
        super().__init__(params, state)
        self.tau_e = self.params.tau_e
        self._open_ended = not self.params.stop_at_target
        self._known = frozenset(self.state.landmark_ids)
        #: the unlearned landmark being tracked: (id, x, y in the odometry frame)
        self.tracking: tuple[int, float, float] | None = None
        self._following: int | None = None

    def choose(self, frame: SensorFrame, now: float, rng: np.random.Generator) -> Decision:
        seen = [s for s in frame.landmarks if s.marker_id in self._known]
        if not seen:
            return None
        s = seen[int(rng.integers(len(seen)))] if len(seen) > 1 else seen[0]
        pose = frame.odometry
        lx, ly = robot_to_frame(pose, *polar(s.range_m, s.bearing_rad))
        vector = self.state.lba_vectors.get(s.marker_id)
        if vector is not None:
            tx, ty = frame_to_robot(pose, lx + vector[0], ly + vector[1])
            self._following = s.marker_id
            self.state.next_epoch()
            return Target(tx, ty, s.marker_id, -1, self._open_ended)
        if self.tracking is not None and self.tracking[0] == s.marker_id:
            return None  # still the landmark being tracked: keep going
        self.tracking = (s.marker_id, lx, ly)
        return RandomTurn(s.marker_id)

    def encounter(self, frame: SensorFrame, now: float) -> None:
        if self.tracking is None or frame.intensity <= 0.0:
            return
        marker, lx, ly = self.tracking
        self.tracking = None
        pose = frame.odometry
        dx, dy = pose.x - lx, pose.y - ly
        if max(abs(dx), abs(dy)) <= MAX_VECTOR_M:  # farther is odometry gone astray: not learned
            self.state.learn_vector(marker, dx, dy)

    def finish(self, outcome: Outcome, frame: SensorFrame, max_intensity: float, now: float) -> float | None:
        """A trip ended: 1 when it sensed the cue on the way (its error count restarts), else 0."""
        marker = self._following
        self._following = None
        if marker is None:
            return None
        state = self.state
        if max_intensity > 0.0:
            state.set_errors(marker, 0)
            return 1.0
        errors = state.lba_errors.get(marker, 0) + 1
        if errors > self.tau_e:
            state.forget_vector(marker)
        else:
            state.set_errors(marker, errors)
        return 0.0
