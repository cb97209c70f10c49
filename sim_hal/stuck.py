"""The stuck meter: robot-time spent in one place without a wait (docs/model.md §4.1).

A robot is *stuck* while it is not in a BEECLUST wait and stays within :data:`RADIUS_M` (5 cm)
of where it was for more than :data:`MIN_S` (60 s): it turns in place, or pushes against
something, for minutes.  ``blocked_s`` (sim_hal.world.BlockedMeter) sees a robot that pushes
and not one that turns; this sees both.  It reads what a camera over the arena would (every
robot's position at the NAS sample times) and the commands the controllers gave (a wait is a
stop promised until a later time, see :func:`is_wait`), never a controller's inside.

The swarm calls :meth:`StuckMeter.waited` when a controller starts or holds a wait and
:meth:`StuckMeter.sample` at every NAS sample; the compiled kernel does the same arithmetic in
C (simkernel/src/world.c) on the same lists, so both give the same ``stuck_s``.
"""

from __future__ import annotations

from collections.abc import Sequence

from hal.commands import MotionCommand

#: a robot that stays this close (m) to where a stretch began has not moved on
RADIUS_M = 0.05
#: stretches longer than this (s) count, whole
MIN_S = 60.0
#: kobot-sim warns when stuck time exceeds this fraction of the robot-time
WARN_FRACTION = 0.01


def is_wait(cmd: MotionCommand, t: float) -> bool:
    """Whether ``cmd`` is a wait that lasts beyond ``t``: a stop promised until a later time."""
    return not cmd.while_silent and cmd.hold_until > t and not cmd.v and not cmd.omega


class StuckMeter:
    """Per robot, the open stretch (where it began, its first and last sample time); the total.

    Only the ``counted`` robots are measured (the swarm's own; an outside-driven robot stands
    where it is told to).
    """

    def __init__(self, counted: Sequence[bool]) -> None:
        n = len(counted)
        self.counted = [bool(c) for c in counted]
        self._ax = [0.0] * n
        self._ay = [0.0] * n
        #: sample time the open stretch began (-1: none yet) and the last one it was inside
        self._t0 = [-1.0] * n
        self._tl = [-1.0] * n
        #: a wait was started or held since the last sample
        self._waited = [False] * n
        self.total_s = 0.0
        self.episodes = 0
        self.longest_s = 0.0

    def waited(self, i: int) -> None:
        """Robot i's controller gave a wait command (it is in a BEECLUST wait)."""
        self._waited[i] = True

    def sample(
        self, t: float, xs: Sequence[float], ys: Sequence[float], commands: Sequence[MotionCommand]
    ) -> None:
        """The robots' true positions at NAS sample time ``t``, with the commands in force."""
        r2 = RADIUS_M * RADIUS_M
        ax, ay, t0, tl, waited = self._ax, self._ay, self._t0, self._tl, self._waited
        for i, counted in enumerate(self.counted):
            if not counted:
                continue
            x = xs[i]
            y = ys[i]
            if waited[i] or is_wait(commands[i], t):
                waited[i] = False
            elif t0[i] >= 0.0:
                dx = x - ax[i]
                dy = y - ay[i]
                if dx * dx + dy * dy <= r2:
                    tl[i] = t
                    continue
            self._close(i)
            ax[i] = x
            ay[i] = y
            t0[i] = t
            tl[i] = t

    def _close(self, i: int) -> None:
        if self._t0[i] < 0.0:
            return
        length = self._tl[i] - self._t0[i]
        if length > MIN_S:
            self.total_s += length
            self.episodes += 1
            self.longest_s = max(self.longest_s, length)

    @property
    def stuck_s(self) -> float:
        """Robot-seconds in stretches longer than :data:`MIN_S`, open stretches included."""
        open_s = 0.0
        for start, last in zip(self._t0, self._tl, strict=True):
            if start >= 0.0 and last - start > MIN_S:
                open_s += last - start
        return self.total_s + open_s
