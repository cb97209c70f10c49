"""Motion commands: what a controller asks of the motors for one tick."""

from __future__ import annotations

from typing import NamedTuple


class MotionCommand(NamedTuple):
    """Forward speed ``v`` (m/s) and turn rate ``omega`` (rad/s), held for one tick.

    ``hold_until`` is a promise from the controller: until that time it will
    ignore its sensors and keep issuing this same command (a BEECLUST wait).  A
    backend may use it to skip work; it never changes behaviour.
    """

    v: float
    omega: float
    hold_until: float = 0.0


STOP = MotionCommand(0.0, 0.0)
