"""How many ticks a robot under a promise can coast: the swarm runner's look-ahead.

A robot that walks (or drives a landmark action at full speed) under a promise
(``MotionCommand.while_silent``, docs/controller.md) keeps its command as long as
the promised sensors stay silent.  The look-ahead bounds, from geometry alone,
the number of ticks K from now for which surely

- each of its next K moves is a free straight move (no wall, no body in the way),
- at each of its next K - 1 sensings the promised sensors report nothing, and
- no other robot comes close enough to sense it, touch it or be touched by it.

Other robots are known by a *model* (:class:`Motion`) that is a guarantee: a
coasting robot goes straight until its coast ends, a waiting one stands still
until it wakes, and after that (or from now, for any other) a robot is *free*:
it may move up to a full step per tick in any direction.

Near a robot that goes straight or stands still, "close" means within ``touch``
= 2 r + max(r_col, one step) of its centre at a tick's start, or of where it is
while the other one moves (robots move in index order); near a free one, within
``touch`` plus one more step.  Every bound errs on the safe side by a margin far
above rounding error, so a coasting robot does exactly what plain stepping would
have it do.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from hal.commands import SILENT_CAMERA, SILENT_FLOOR, SILENT_PROXIMITY
from hal.frames import PROXIMITY_BEARINGS_DEG
from sim_hal.sensing import Senses
from sim_hal.world import World

#: safety margins: distances (m) and angles (rad), far above the rounding of a few hundred operations
EPS = 1e-7
EPS_ANGLE = 1e-7

_RAYS = [(math.cos(math.radians(b)), math.sin(math.radians(b))) for b in PROXIMITY_BEARINGS_DEG]


class Motion(NamedTuple):
    """What is sure of a robot's motion: at tick ``t0`` it is at (x, y) and moves (dx, dy) per
    tick until tick ``until``; from then on it is free.  ``until <= t0``: free from ``t0``."""

    x: float
    y: float
    t0: int
    dx: float
    dy: float
    until: int


def _first_out(x0: float, v: float, lo: float, hi: float) -> float:
    """The first integer j >= 1 with x0 + j v outside (lo, hi) (inf if none)."""
    x = x0 + v
    if not lo < x < hi:
        return 1
    if v > 0.0:
        return max(1, math.ceil((hi - x0) / v))
    if v < 0.0:
        return max(1, math.ceil((lo - x0) / v))
    return math.inf


def _first_in(a0: float, h: float, s: float, radius: float, a_lo: float | None) -> float:
    """The first integer j >= 1 at which a point moving s per tick straight ahead may be inside
    the disc of ``radius`` around a centre that lies a0 ahead and h aside of it now (inf if never);
    with ``a_lo``, only where the centre is at least a_lo ahead (a field-of-view cone)."""
    if h >= radius:
        return math.inf
    half = math.sqrt(radius * radius - h * h)
    lo = -half if a_lo is None else a_lo
    if lo > half:
        return math.inf
    # ahead distance after j ticks: a0 - j s, inside while lo <= a0 - j s <= half
    j = max(1, math.ceil((a0 - half) / s))
    return j if j <= (a0 - lo) / s else math.inf


def _approach(rx: float, ry: float, ex: float, ey: float, d2: float) -> float:
    """The first integer m >= 0 with |r + m e|^2 <= d2 (inf if none)."""
    c = rx * rx + ry * ry - d2
    if c <= 0.0:
        return 0
    b = rx * ex + ry * ey
    if b >= 0.0:
        return math.inf
    disc = b * b - (ex * ex + ey * ey) * c
    if disc <= 0.0:
        return math.inf
    return math.ceil(c / (math.sqrt(disc) - b))


class Lookahead:
    """Coasting horizons in one world; ``motions[j]`` is what is sure of robot j (None: free now).

    A coasting robot's *line* keeps what was worked out for it: the tick the arena, landmarks
    and cue end it at (``line_end``), and per other robot the tick it stays clear of that one
    until, with the version of that one's motion it was worked out from.  Every bound is a
    guarantee, so it holds for as long as the robot stays on its line.
    """

    def __init__(self, world: World, senses: Senses) -> None:
        self.world = world
        n = world.n
        self.motions: list[Motion | None] = [None] * n
        #: bumped whenever ``motions[j]`` changes (a free robot has no fixed version: -1)
        self.versions = [0] * n
        self.line_end = [0] * n
        self._bounds: list[dict[int, tuple[int, int]]] = [{} for _ in range(n)]
        r = world.radius
        self.step_max = world.max_speed * world.dt
        #: closer than this at a tick's start, two robots might sense or touch each other
        self.touch = 2.0 * r + max(senses.r_col, self.step_max) + EPS
        #: the same for a free robot, which may also be a step closer when the other moves
        self.touch_free = self.touch + self.step_max
        self._wall_reach = senses.wall_reach
        self._drive_box = (r + EPS, world.width - r - EPS, r + EPS, world.height - r - EPS)
        half_fov = senses.half_fov + EPS_ANGLE
        self._cone = math.tan(half_fov) if half_fov < 0.5 * math.pi - 1e-3 else None
        self._lm_range = senses.lm_range + EPS
        self._floor_reach = world.cue.radius + senses.floor_offset + EPS

    def horizon(self, i: int, v: float, sensors: int, kmax: int) -> int:
        """How many ticks (at most ``kmax``) robot i can drive forward at ``v`` from ``world.tick``
        with its ``sensors`` (``while_silent`` bits) silent after this tick, as far as the arena,
        the landmarks and the cue go (0 if fewer than 2); :meth:`clear_of` does the robots."""
        w = self.world
        x = w._xs[i]
        y = w._ys[i]
        ux = w.ux[i]
        uy = w.uy[i]
        s = (w.max_speed if v > w.max_speed else v) * w.dt
        dx = s * ux
        dy = s * uy
        # moves: after each of the next K moves the body is still clear of every wall
        x_lo, x_hi, y_lo, y_hi = self._drive_box
        k = min(kmax, _first_out(x, dx, x_lo, x_hi) - 1, _first_out(y, dy, y_lo, y_hi) - 1)
        mask = sensors & SILENT_PROXIMITY
        if mask and k > 1:
            k = min(k, self._walls_silent(x, y, ux, uy, dx, dy, mask))
        if sensors & SILENT_CAMERA and k > 1:
            cone = self._cone
            for lm in w.landmarks:
                lx = lm.x - x
                ly = lm.y - y
                h = abs(lx * uy - ly * ux)
                a_lo = None if cone is None else h / cone
                k = min(k, _first_in(lx * ux + ly * uy, h, s, self._lm_range, a_lo))
        if sensors & SILENT_FLOOR and k > 1:
            cx = w.cue.x - x
            cy = w.cue.y - y
            k = min(k, _first_in(cx * ux + cy * uy, abs(cx * uy - cy * ux), s, self._floor_reach, None))
        return 0 if k < 2 else int(k)

    def _walls_silent(
        self, x: float, y: float, ux: float, uy: float, dx: float, dy: float, mask: int
    ) -> float:
        """The first tick j >= 1 at which a ray of a sensor in ``mask`` may meet a wall."""
        w = self.world
        reach = self._wall_reach
        # a ray with direction (cx, cy) meets x = 0 within reach iff x <= -cx reach, etc.
        left = right = down = up = 0.0
        for k, (c, s) in enumerate(_RAYS):
            if mask >> k & 1:
                cx = ux * c - uy * s
                cy = ux * s + uy * c
                if cx < left:
                    left = cx
                elif cx > right:
                    right = cx
                if cy < down:
                    down = cy
                elif cy > up:
                    up = cy
        x_lo = -left * reach + EPS
        x_hi = w.width - right * reach - EPS
        y_lo = -down * reach + EPS
        y_hi = w.height - up * reach - EPS
        return min(_first_out(x, dx, x_lo, x_hi), _first_out(y, dy, y_lo, y_hi))

    def set_motion(self, j: int, motion: Motion | None) -> None:
        """What is now sure of robot j."""
        self.motions[j] = motion
        self.versions[j] = self.versions[j] + 1 if motion is not None else -1

    def start_line(self, i: int, line: Motion, end: int, provisional: frozenset[int] | set[int] = frozenset()) -> int:
        """Robot i sets off on ``line``, which the arena, landmarks and cue end at tick ``end``;
        how many ticks it may coast (0: fewer than 2).  What is known of the robots in
        ``provisional`` is not sure yet: nothing about them is kept."""
        self.line_end[i] = end
        bounds = self._bounds[i] = {}
        return self._clear(i, line, end - self.world.tick, range(self.world.n), bounds, 2, provisional)

    def recheck(self, i: int, line: Motion, k: int, j: int) -> int:
        """``k`` cut down so that robot i on ``line`` stays clear of robot j (as j is known now)."""
        return self._clear(i, line, k, (j,), None, 2)

    def limit(self, i: int, j: int, k: int) -> int:
        """How many of its ``k`` remaining ticks coasting robot i stays clear of robot j."""
        return self._clear(i, self.motions[i], k, (j,), self._bounds[i], 1)

    def extend(self, i: int) -> int:
        """Coasting robot i is at the end of its coast: how many more ticks it may coast on its line."""
        now = self.world.tick
        k = self.line_end[i] - now
        if k < 1:
            return 0
        return self._clear(i, self.motions[i], k, range(self.world.n), self._bounds[i], 1)

    def _clear(
        self,
        i: int,
        line: Motion,
        k: int,
        others: range | tuple[int, ...],
        bounds: dict[int, tuple[int, int]] | None,
        least: int,
        provisional: frozenset[int] | set[int] = frozenset(),
    ) -> int:
        """``k`` cut down so that robot i on ``line`` stays clear of each robot in ``others``
        (0 if that leaves fewer than ``least`` ticks); ``bounds`` keeps each pair's result, but
        for the robots in ``provisional``."""
        w = self.world
        now = w.tick
        lx, ly, lt0, dx, dy, _ = line
        x = lx + (now - lt0) * dx
        y = ly + (now - lt0) * dy
        motions = self.motions
        versions = self.versions
        xs = w._xs
        ys = w._ys
        touch2 = self.touch * self.touch
        smax = self.step_max
        sep = self.touch_free
        sep2 = sep * sep
        closing = math.sqrt(dx * dx + dy * dy) + smax
        a = dx * dx + dy * dy - smax * smax
        if a > 0.0:
            a = 0.0
        reach = sep + closing * k
        reach2 = reach * reach
        for j in others:
            if j == i:
                continue
            keep = bounds is not None and not (provisional and j in provisional)
            if keep:
                known_bound = bounds.get(j)
                if known_bound is not None:
                    # worked out before, from what is still assumed of j
                    until, version = known_bound
                    if version == versions[j] and version >= 0:
                        if until - now < k:
                            k = until - now
                            if k < least:
                                return 0
                            reach = sep + closing * k
                            reach2 = reach * reach
                        continue
            kj = k
            m = motions[j]
            if m is None:  # free from now, wherever it is
                rx = x - xs[j]
                ry = y - ys[j]
                known = 0
            else:
                mx, my, mt0, wx, wy, until = m
                q = now - mt0
                rx = x - (mx + q * wx)
                ry = y - (my + q * wy)
                known = until - now
                if known < 0:
                    known = 0
            r2 = rx * rx + ry * ry
            if r2 <= reach2:
                if known > 0:
                    # both known: apart at the start of each of those ticks ...
                    ex = dx - wx
                    ey = dy - wy
                    bad = _approach(rx, ry, ex, ey, touch2)
                    if bad <= kj and bad <= known:
                        kj = bad - 1
                    if wx or wy:
                        # ... and while the second of the two to move in a tick moves, from where
                        # the first one went
                        if i < j:
                            bad = _approach(rx + dx, ry + dy, ex, ey, touch2)
                        else:
                            bad = _approach(rx - wx, ry - wy, ex, ey, touch2)
                        if bad < kj and bad < known:
                            kj = bad
                    if known < kj:
                        rx += known * ex
                        ry += known * ey
                        r2 = rx * rx + ry * ry
                    else:
                        known = -1  # settled within the known stretch
                if known >= 0:
                    # from tick `known` on it is free: |r + m d| - m smax > touch_free, every tick m
                    c = r2 - sep2
                    if c <= 0.0:
                        kj = known - 1
                    else:
                        b = rx * dx + ry * dy - sep * smax
                        den = math.sqrt(b * b - a * c) - b
                        if den > 0.0:
                            bad = known + math.ceil(c / den)
                            if bad <= kj:
                                kj = bad - 1
            if keep:
                bounds[j] = (now + kj, versions[j])
            if kj < k:
                k = kj
                if k < least:
                    return 0
                reach = sep + closing * k
                reach2 = reach * reach
        return k
