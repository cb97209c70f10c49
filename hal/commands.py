"""Motion commands: what a controller asks of the motors for one tick."""

from __future__ import annotations

from typing import NamedTuple

#: bits of ``MotionCommand.while_silent`` (plain ints: they are tested in the simulator's hot loop)
SILENT_PROXIMITY = 1  # every proximity sensor reports NONE
SILENT_CAMERA = 2  # no landmark is in view


class MotionCommand(NamedTuple):
    """Forward speed ``v`` (m/s) and turn rate ``omega`` (rad/s), held for one tick.

    Two optional promises from the controller, which a backend may use to skip
    work (they never change behaviour):

    - ``hold_until``: until that time the controller ignores its sensors and keeps
      issuing this same command (a BEECLUST wait);
    - ``while_silent`` (bits SILENT_PROXIMITY, SILENT_CAMERA): as long as those
      sensors stay silent, the controller keeps issuing this same command and
      changes nothing in itself (walking).
    """

    v: float
    omega: float
    hold_until: float = 0.0
    while_silent: int = 0


STOP = MotionCommand(0.0, 0.0)
