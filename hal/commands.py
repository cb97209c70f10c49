"""Motion commands: what a controller asks of the motors for one tick."""

from __future__ import annotations

from typing import NamedTuple

#: bits of ``MotionCommand.while_silent`` (plain ints: they are tested in the simulator's hot loop).
#: Bits 0-7 are the proximity sensors, in the order of ``hal.frames.PROXIMITY_BEARINGS_DEG``.
SILENT_PROXIMITY = 0xFF  # every proximity sensor reports NONE
SILENT_CAMERA = 1 << 8  # no landmark is in view
SILENT_FLOOR = 1 << 9  # every floor sensor reads 0 (the robot is off the cue)


def silent_sensor(k: int) -> int:
    """The ``while_silent`` bit of proximity sensor ``k`` alone (it reports NONE)."""
    return 1 << k


class MotionCommand(NamedTuple):
    """Forward speed ``v`` (m/s) and turn rate ``omega`` (rad/s), held for one tick.

    Two optional promises from the controller, which a backend may use to skip
    work (they never change behaviour; a robot's runtime ignores them):

    - ``hold_until`` alone: until that time the controller ignores its sensors and
      keeps issuing this same command (a BEECLUST wait);
    - ``while_silent`` alone (bits above): as long as those sensors stay silent, the
      controller keeps issuing this same command (walking);
    - both: until ``hold_until`` *and* as long as those sensors stay silent (the
      full-speed stretch of a landmark action's drive; ``hold_until`` is +inf for an
      open-ended drive, which goes on until a sensor speaks).

    While a promise holds, each tick's step would return a command with the same
    ``v`` and ``omega``, change nothing in the controller and draw nothing from its
    random generator, so a backend may skip the step (and the sensing) entirely.
    "Until t" means for every tick that starts strictly before t.
    """

    v: float
    omega: float
    hold_until: float = 0.0
    while_silent: int = 0


STOP = MotionCommand(0.0, 0.0)
