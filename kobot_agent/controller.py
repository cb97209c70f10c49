"""The tick-based controller: BEECLUST's state machine plus the landmark-action layer.

Pure: ``step(frame, now, rng)`` reads nothing but its arguments and returns a
:class:`~hal.commands.MotionCommand`.  It never reads a clock, never touches a
global random generator and imports no backend, so the same object runs on a
robot and in simulation (the ARGoS-style Init / ControlStep / Reset triple is
``__init__`` / ``step`` / ``reset``).

States: WALK (forward at full speed), TURN (to a heading, by odometry), WAIT
(BEECLUST's wait on the cue) and DRIVE (a landmark action's straight leg, by
odometry).  docs/model.md §4 fixes BEECLUST; docs/model.md §5–6 the actions; docs/controller.md
lists the choices made where both are silent.  Measurement stays outside: the controller
emits typed events (kobot_agent.events) to an optional ``observer``.
"""

from __future__ import annotations

import math
from enum import IntEnum
from typing import TYPE_CHECKING, Any

import numpy as np

from hal.commands import SILENT_CAMERA, SILENT_FLOOR, MotionCommand, silent_sensor
from hal.frames import CLEAR, PROXIMITY_BEARINGS_DEG, Kind, SensorFrame
from hal.geometry import wrap_angle
from hal.robot import RobotSpec
from kobot_agent.events import ActionChosen, ActionFinished, Encounter, Observer, Wait
from kobot_agent.methods.base import Method, Outcome, RandomTurn, Target
from kobot_agent.methods.beeclust import Beeclust

if TYPE_CHECKING:
    from kobot_agent.params import ControllerParams

_COS = [math.cos(math.radians(b)) for b in PROXIMITY_BEARINGS_DEG]
_SIN = [math.sin(math.radians(b)) for b in PROXIMITY_BEARINGS_DEG]
_BEARING = [wrap_angle(math.radians(b)) for b in PROXIMITY_BEARINGS_DEG]


class State(IntEnum):
    WALK = 0
    TURN = 1
    WAIT = 2
    DRIVE = 3


# module-level aliases: an Enum member lookup costs about 15 times a global's, and step() does dozens
_WALK, _TURN, _WAIT, _DRIVE = State.WALK, State.TURN, State.WAIT, State.DRIVE
_NONE, _ROBOT = Kind.NONE, Kind.ROBOT


class Controller:
    """One robot's controller.  ``tick_s`` is the period it is stepped at.

    ``method`` defaults to BEECLUST; ``observer`` (default none) receives every event.
    """

    def __init__(
        self,
        params: ControllerParams,
        robot: RobotSpec,
        tick_s: float,
        method: Method | None = None,
        observer: Observer | None = None,
    ) -> None:
        if tick_s <= 0:
            raise ValueError(f"tick_s must be > 0, got {tick_s}")
        self.params = params
        self.robot = robot
        self.tick_s = tick_s
        self.method = method if method is not None else Beeclust(params)
        #: called with each event (kobot_agent.events); None: no measurement, no cost
        self.observer = observer
        # "ahead" is strictly within the half angle: with the default 90 deg that is the
        # sensors at 0 and +-45 deg.  The other sensors of the front half (the side ones at
        # +-90) count only for a body that touches the robot: it may block the way, so the
        # robot reacts to it as to one ahead (docs/model.md §4, the encounter model)
        half = math.radians(params.beeclust.ahead_half_angle_deg) - 1e-9
        self._ahead = [abs(b) < half for b in _BEARING]
        self._flank = [
            not a and abs(b) <= 0.5 * math.pi + 1e-9 for a, b in zip(self._ahead, _BEARING, strict=True)
        ]
        self._touch_m = params.beeclust.touch_m
        self._turn_tolerance = math.radians(params.turn_tolerance_deg)
        self._drive_tolerance = params.drive_tolerance_m
        # the sensors _react listens to: a walk or a drive goes on unchanged while they are silent
        self._watch = 0
        for k, (ahead, flank) in enumerate(zip(self._ahead, self._flank, strict=True)):
            if ahead or flank:
                self._watch |= silent_sensor(k)
        # walking holds while nothing is ahead to react to (and, for LBA/RLA, no landmark in view)
        silent = self._watch | (SILENT_CAMERA if self.method.uses_landmarks else 0)
        self._cruise = MotionCommand(robot.max_speed, 0.0, 0.0, silent)
        self.reset()

    def reset(self) -> None:
        """Forget the current behaviour (not what the method has learned)."""
        self.state = _WALK
        self._after_turn = _WALK
        self._heading_goal = 0.0
        self._wait_end = 0.0
        self._hold = MotionCommand(0.0, 0.0)
        self._escape_until = -math.inf
        self._rest_until = -math.inf  # no landmark action before this (after an action a robot cut short)
        self._target: Target | None = None
        self._drive_from = (0.0, 0.0)
        self._drive_length = 0.0
        self._drive_command = MotionCommand(self.robot.max_speed, 0.0)
        self._max_intensity = 0.0

    # -- the tick ---------------------------------------------------------------

    def step(self, frame: SensorFrame, now: float, rng: np.random.Generator) -> MotionCommand:
        """One control step: the command for the tick starting at ``now``."""
        state = self.state
        if (
            state is _WALK
            and frame.proximity is CLEAR
            and not (frame.landmarks and self.method.uses_landmarks)
        ):
            return self._cruise  # the common case, kept cheap for big swarms
        if state is _WAIT:
            if now < self._wait_end:
                return self._hold
            self._escape_until = self._wait_end + self.params.beeclust.escape_s
            return self._turn(frame, rng.uniform(-math.pi, math.pi), _WALK)
        if state is _TURN:
            remaining_angle = wrap_angle(self._heading_goal - frame.odometry.theta)
            if abs(remaining_angle) > self._turn_tolerance:
                return self._turn_command(remaining_angle)
            self.state = self._after_turn
            if self.state is _DRIVE:
                self._drive_from = (frame.odometry.x, frame.odometry.y)
                self._drive_command = self._full_speed(now)
        return self._move(frame, now, rng)

    def _move(self, frame: SensorFrame, now: float, rng: np.random.Generator) -> MotionCommand:
        remaining_m = 0.0  # of the drive
        if self.state is _DRIVE:
            if frame.intensity > self._max_intensity:
                self._max_intensity = frame.intensity
            ox, oy = frame.odometry.x, frame.odometry.y
            fx, fy = self._drive_from
            remaining_m = self._drive_length - math.hypot(ox - fx, oy - fy)
            if remaining_m <= self._drive_tolerance:
                self._end_action(Outcome.REACHED, frame, now)
        if frame.proximity is not CLEAR:
            command = self._react(frame, now, rng)
            if command is not None:
                return command
        if self.state is _WALK:
            if frame.landmarks and self.method.uses_landmarks and now >= self._rest_until:
                command = self._consider_landmarks(frame, now, rng)
                if command is not None:
                    return command
            return self._cruise
        speed = remaining_m / self.tick_s
        if speed >= self.robot.max_speed:
            return self._drive_command
        return MotionCommand(speed, 0.0)

    def _full_speed(self, now: float) -> MotionCommand:
        """The drive's full-speed command, starting at ``now``, with its promise.

        Odometry advances at most ``max_speed`` m/s, so until ``hold_until`` more than one
        tick's travel is surely left: the drive neither ends nor slows down.  It goes on
        unchanged while the sensors _react listens to are silent and the floor reads 0
        (a rising intensity would change ``_max_intensity``).
        """
        vmax = self.robot.max_speed
        slow = max(vmax * self.tick_s, self._drive_tolerance)
        until = now + (self._drive_length - slow - 1e-6) / vmax
        if until <= now:
            return MotionCommand(vmax, 0.0)
        return MotionCommand(vmax, 0.0, until, self._watch | SILENT_FLOOR)

    def _react(self, frame: SensorFrame, now: float, rng: np.random.Generator) -> MotionCommand | None:
        """BEECLUST's reactions to a robot or an obstacle ahead; None if nothing is ahead."""
        rx = ry = ox = oy = 0.0
        robot = obstacle = False
        for k, reading in enumerate(frame.proximity):
            kind = reading.kind
            if kind is _NONE or not (self._ahead[k] or (self._flank[k] and reading.range_m < self._touch_m)):
                continue
            if kind is _ROBOT:
                robot = True
                rx += _COS[k]
                ry += _SIN[k]
            else:
                obstacle = True
                ox += _COS[k]
                oy += _SIN[k]
        if robot and now >= self._escape_until:
            interrupted = self._target is not None
            if interrupted:
                self._end_action(Outcome.ROBOT, frame, now)
            self.method.encounter(frame, now)
            observer = self.observer
            if observer is not None:
                observer(Encounter(now, frame.intensity))
            wait = self.method.wait_s(frame.intensity)
            if not 0.0 <= wait < math.inf:
                raise ValueError(f"method {self.method.name!r}: wait_s gave {wait!r}, expected 0 <= s < inf")
            if interrupted:
                self._rest_until = now + wait + self.params.action_rest_s
            if wait > 0.0:
                if observer is not None:
                    observer(Wait(now, wait, frame.intensity))
                self.state = _WAIT
                self._wait_end = now + wait
                self._hold = MotionCommand(0.0, 0.0, self._wait_end)
                return self._hold
            return self._turn(frame, rng.uniform(-math.pi, math.pi), _WALK)
        if obstacle or robot:
            if self._target is not None:
                if not obstacle:
                    self._rest_until = now + self.params.action_rest_s
                self._end_action(Outcome.WALL if obstacle else Outcome.ROBOT, frame, now)
            away = math.atan2(oy, ox) if obstacle else math.atan2(ry, rx)
            away += math.pi + rng.uniform(-0.5 * math.pi, 0.5 * math.pi)
            return self._turn(frame, wrap_angle(away), _WALK)
        return None

    def _consider_landmarks(
        self, frame: SensorFrame, now: float, rng: np.random.Generator
    ) -> MotionCommand | None:
        decision = self.method.choose(frame, now, rng)
        if isinstance(decision, Target):
            if not (math.isfinite(decision.x) and math.isfinite(decision.y)):
                raise ValueError(f"method {self.method.name!r}: a target at ({decision.x!r}, {decision.y!r})")
            if self.observer is not None:
                self.observer(ActionChosen(now, decision.landmark, decision.action, decision.epsilon))
            self._target = decision
            self._drive_length = math.inf if decision.open_ended else math.hypot(decision.x, decision.y)
            self._max_intensity = frame.intensity
            return self._turn(frame, math.atan2(decision.y, decision.x), _DRIVE)
        if isinstance(decision, RandomTurn):
            return self._turn(frame, rng.uniform(-math.pi, math.pi), _WALK)
        return None

    def _end_action(self, outcome: Outcome, frame: SensorFrame, now: float) -> None:
        target = self._target
        self._target = None
        self.state = _WALK
        reward = self.method.finish(outcome, frame, self._max_intensity, now)
        if self.observer is not None and target is not None:
            value = math.nan if reward is None else float(reward)
            self.observer(ActionFinished(now, target.landmark, target.action, outcome, value))

    # -- turning ----------------------------------------------------------------

    def _turn(self, frame: SensorFrame, angle: float, then: State) -> MotionCommand:
        """Start turning by ``angle`` (by odometry), then go on in state ``then``."""
        self.state = _TURN
        self._after_turn = then
        self._heading_goal = frame.odometry.theta + angle
        return self._turn_command(wrap_angle(angle))

    def _turn_command(self, remaining_angle: float) -> MotionCommand:
        limit = self.robot.max_turn_rate
        omega = max(-limit, min(limit, remaining_angle / self.tick_s))
        return MotionCommand(0.0, omega)


def make_controller(
    params: ControllerParams,
    robot: RobotSpec,
    tick_s: float,
    state: Any = None,
    observer: Observer | None = None,
) -> Controller:
    """A controller running ``params.method`` (learning ``state`` or a fresh one), every ``tick_s``."""
    from kobot_agent.methods.registry import make_method

    return Controller(params, robot, tick_s, make_method(params, state), observer)
