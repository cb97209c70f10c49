"""The simulated world (docs/model.md §2): arena, cue, landmarks and robot bodies.

Ground truth lives here and nowhere else: true poses (``xs``, ``ys``, ``ths``),
the cue's position, the landmarks.  Robots perceive it only through
``sim_hal.sensing``.  Kinematics follow Eq. 6 and resolve contact: a move is
cut short where it would touch a wall or another robot, so bodies never
overlap.  Neighbours are found through a uniform grid, never all pairs.

A robot may *coast* (:meth:`World.coast`): the swarm runner has proved that
its next ticks are free straight moves that touch nothing and that nobody
senses, so the world stops integrating it tick by tick and catches it up
lazily, with the very same additions, when anyone asks (``xs``, ``pose``,
``nas``) or when the coast ends.  Coasting robots are out of the grid.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from hal.commands import MotionCommand
from hal.frames import Pose
from sim_hal.noise import OdometryNoise
from sim_hal.scenario import Scenario


class Landmark(NamedTuple):
    """A marker on a wall: id, centre (m) and inward unit normal."""

    marker_id: int
    x: float
    y: float
    nx: float
    ny: float


def place_landmarks(width: float, height: float, per_wall: int) -> list[Landmark]:
    """``per_wall`` markers on each of the two long walls, facing into the arena.

    The walls x = 0 and x = width when the arena is at least as tall as wide,
    else y = 0 and y = height; ids run along the first wall, then the second.
    """
    marks = []
    fractions = [(k + 1) / (per_wall + 1) for k in range(per_wall)]
    if height >= width:
        marks += [Landmark(k, 0.0, height * f, 1.0, 0.0) for k, f in enumerate(fractions)]
        marks += [Landmark(per_wall + k, width, height * f, -1.0, 0.0) for k, f in enumerate(fractions)]
    else:
        marks += [Landmark(k, width * f, 0.0, 0.0, 1.0) for k, f in enumerate(fractions)]
        marks += [Landmark(per_wall + k, width * f, height, 0.0, -1.0) for k, f in enumerate(fractions)]
    return marks


class Cue:
    """The cue disc: I(d) = peak exp(-d^2 / (2 s^2)) inside radius R, 0 outside."""

    def __init__(self, x: float, y: float, radius: float, sigma_fraction: float, peak: float) -> None:
        self.x, self.y, self.radius, self.peak = x, y, radius, peak
        self.radius2 = radius * radius
        s = sigma_fraction * radius
        self._k = -1.0 / (2.0 * s * s)

    def intensity(self, px: float, py: float) -> float:
        """The cue's intensity at point (px, py), 0..peak."""
        d2 = (px - self.x) ** 2 + (py - self.y) ** 2
        if d2 > self.radius2:
            return 0.0
        return self.peak * math.exp(self._k * d2)

    def contains(self, px: float, py: float) -> bool:
        return (px - self.x) ** 2 + (py - self.y) ** 2 <= self.radius2


class BlockedMeter:
    """Robot-time spent pushing against something: the check that no robot freezes.

    A robot is *blocked* in a tick when it commands at least half its top speed
    forward but moves less than 1 mm.  Only stretches longer than ``min_s`` count,
    so a tick of contact before the controller reacts is not a freeze.
    """

    def __init__(self, n: int, dt: float, min_s: float = 5.0) -> None:
        self.dt = dt
        self._min_ticks = min_s / dt
        self._run = [0] * n
        self._last = [-2] * n
        self.ticks = 0
        self.episodes = 0
        self.longest_s = 0.0

    def blocked(self, i: int, tick: int) -> None:
        """Robot i was blocked in tick ``tick``."""
        if self._last[i] == tick - 1:
            self._run[i] += 1
        else:
            self._close(i)
            self._run[i] = 1
        self._last[i] = tick

    def _close(self, i: int) -> None:
        run = self._run[i]
        if run > self._min_ticks:
            self.ticks += run
            self.episodes += 1
            self.longest_s = max(self.longest_s, run * self.dt)
        self._run[i] = 0

    @property
    def blocked_s(self) -> float:
        """Robot-seconds in stretches longer than ``min_s``, open stretches included."""
        open_ticks = sum(r for r in self._run if r > self._min_ticks)
        return (self.ticks + open_ticks) * self.dt


class World:
    """Bodies in an arena, with their odometers.  Seeded by ``rng``."""

    def __init__(self, scenario: Scenario, rng: np.random.Generator, robots: int | None = None) -> None:
        self.scenario = scenario
        self.rng = rng
        self.n = robots if robots is not None else scenario.robots
        self.width = scenario.arena.width
        self.height = scenario.arena.height
        self.dt = scenario.dt
        body = scenario.robot
        self.radius = body.radius
        self.max_speed = body.max_speed
        self.max_turn = body.max_turn_rate * scenario.dt
        c = scenario.cue
        self.cue = Cue(c.x, c.y, c.radius, c.sigma_fraction, c.peak)
        self.landmarks = place_landmarks(self.width, self.height, scenario.landmarks.per_wall)
        self.noise = OdometryNoise(scenario.noise.model, scenario.noise.sigma_deg, self.n, rng)
        # grid: a cell holds every body that can touch or sense a body in its 3 x 3 block
        reach = 2.0 * self.radius + max(scenario.sensing.r_col, self.max_speed * self.dt)
        self.cell = reach * 1.0001
        self._per_cell = 1.0 / self.cell
        self._ny = int(self.height / self.cell) + 3
        nx = int(self.width / self.cell) + 3
        self.cells: list[list[int]] = [[] for _ in range(nx * self._ny)]
        ny = self._ny
        self.block = [dx * ny + dy for dx in (-1, 0, 1) for dy in (-1, 0, 1)]
        #: per cell, the (shared, live) lists of the 3 x 3 block around it
        # a step to a neighbouring cell changes the block counts of only 3 or 5 cells
        offsets = set(self.block)
        self._shift = {
            step: (
                [d for d in self.block if d - step not in offsets],
                [d for d in self.block if d + step not in offsets],
            )
            for step in self.block
            if step
        }
        inner = range(ny, len(self.cells) - ny)
        self.blocks = [
            [self.cells[c + d] for d in self.block] if c in inner and 0 < c % ny < ny - 1 else []
            for c in range(len(self.cells))
        ]
        #: per cell, how many bodies its 3 x 3 block holds (1: only the asking robot itself)
        self.crowd = [0] * len(self.cells)
        #: true positions, exact for every robot that is not coasting (for a coasting one:
        #: where its coast started); read ``xs`` and ``ys`` from outside the simulator
        self._xs: list[float] = []
        self._ys: list[float] = []
        self.ths: list[float] = []
        self.cell_of: list[int] = []
        self._place()
        #: cos and sin of each true heading, kept in step with ``ths``
        self.ux = [math.cos(t) for t in self.ths]
        self.uy = [math.sin(t) for t in self.ths]
        #: each robot's odometry pose, in its own odometry frame (starts at the origin);
        #: like ``_xs``, exact unless coasting
        self._odometry = [Pose(0.0, 0.0, 0.0)] * self.n
        self._odo_cos = [1.0] * self.n
        self._odo_sin = [0.0] * self.n
        self._turning = [False] * self.n
        #: the tick whose start the state shows (while integrating: the tick being integrated),
        #: kept by the swarm runner; and the freeze check
        self.tick = 0
        self.blocked = BlockedMeter(self.n, self.dt)
        self._half_speed = 0.5 * self.max_speed
        #: coasting robots: the tick the coast ends (-1: not coasting), the tick its stored
        #: pose is from, and the per-tick increments of position and odometry
        self.coast_end = [-1] * self.n
        self.coast_from = [0] * self.n
        self.coast_dx = [0.0] * self.n
        self.coast_dy = [0.0] * self.n
        self._coast_odx = [0.0] * self.n
        self._coast_ody = [0.0] * self.n
        self.coasting = 0

    # -- set-up -----------------------------------------------------------------

    def cell_index(self, x: float, y: float) -> int:
        """The grid cell holding point (x, y)."""
        k = self._per_cell
        return (int(x * k) + 1) * self._ny + int(y * k) + 1

    def _place(self) -> None:
        """Uniform random, non-overlapping positions and headings (docs/model.md §2)."""
        r = self.radius
        if self.width <= 2 * r or self.height <= 2 * r:
            raise ValueError("arena is smaller than one robot")
        free_area = (self.width - 2 * r) * (self.height - 2 * r)
        if self.n * math.pi * r * r > 0.5 * free_area:
            raise ValueError(f"{self.n} robots do not fit in a {self.width} x {self.height} m arena")
        sep2 = (2 * r) ** 2
        for _ in range(self.n):
            for _attempt in range(100000):
                x = float(self.rng.uniform(r, self.width - r))
                y = float(self.rng.uniform(r, self.height - r))
                c = self.cell_index(x, y)
                if all(
                    (self._xs[j] - x) ** 2 + (self._ys[j] - y) ** 2 > sep2
                    for d in self.block
                    for j in self.cells[c + d]
                ):
                    break
            else:  # pragma: no cover - guarded by the density check above
                raise ValueError("could not place the robots without overlap")
            self._xs.append(x)
            self._ys.append(y)
            self.ths.append(float(self.rng.uniform(-math.pi, math.pi)))
            self.cell_of.append(-1)
            self._enter(len(self._xs) - 1, c)

    def put(self, i: int, x: float, y: float, theta: float) -> None:
        """Place robot i at a true pose (set-up and tests; odometry is not told)."""
        if self.coast_end[i] >= 0:
            self.settle(i)
        self._xs[i], self._ys[i], self.ths[i] = x, y, theta
        self.ux[i], self.uy[i] = math.cos(theta), math.sin(theta)
        c = self.cell_index(x, y)
        if c != self.cell_of[i]:
            self._enter(i, c)

    def _leave(self, i: int) -> None:
        """Take robot i out of the grid."""
        c = self.cell_of[i]
        self.cells[c].remove(i)
        crowd = self.crowd
        for d in self.block:
            crowd[c + d] -= 1
        self.cell_of[i] = -1

    def _enter(self, i: int, c: int) -> None:
        """Move robot i's grid entry to cell c, keeping the block counts."""
        old = self.cell_of[i]
        crowd = self.crowd
        self.cells[c].append(i)
        self.cell_of[i] = c
        if old < 0:
            for d in self.block:
                crowd[c + d] += 1
            return
        self.cells[old].remove(i)
        shift = self._shift.get(c - old)
        if shift is None:
            for d in self.block:
                crowd[old + d] -= 1
                crowd[c + d] += 1
            return
        gone, new = shift
        for d in gone:
            crowd[old + d] -= 1
        for d in new:
            crowd[c + d] += 1

    def move_cue(self, x: float, y: float) -> None:
        self.cue.x, self.cue.y = x, y

    # -- ground truth -------------------------------------------------------------

    @property
    def xs(self) -> list[float]:
        """True x of every robot now (coasting robots caught up)."""
        self.sync()
        return self._xs

    @property
    def ys(self) -> list[float]:
        """True y of every robot now (coasting robots caught up)."""
        self.sync()
        return self._ys

    @property
    def odometry(self) -> list[Pose]:
        """Every robot's odometry pose now (coasting robots caught up)."""
        self.sync()
        return self._odometry

    def nas(self) -> float:
        """Normalized aggregation size: robots whose centre is on the cue, over N."""
        cue = self.cue
        if not self.coasting:
            return sum(cue.contains(x, y) for x, y in zip(self._xs, self._ys, strict=True)) / self.n
        inside = 0
        cx, cy, r2 = cue.x, cue.y, cue.radius2
        for i in range(self.n):
            if self.coast_end[i] >= 0:
                # where it is, up to rounding; only a robot on the rim needs the exact sums
                k = self.tick - self.coast_from[i]
                d2 = (self._xs[i] + k * self.coast_dx[i] - cx) ** 2 + (
                    self._ys[i] + k * self.coast_dy[i] - cy
                ) ** 2
                if abs(d2 - r2) > 1e-6:
                    inside += d2 < r2
                    continue
                self._catch_up(i)
            inside += cue.contains(self._xs[i], self._ys[i])
        return inside / self.n

    def pose(self, i: int) -> Pose:
        """Robot i's true pose (simulation ground truth, never given to a controller)."""
        if self.coast_end[i] >= 0:
            self._catch_up(i)
        return Pose(self._xs[i], self._ys[i], self.ths[i])

    # -- coasting -------------------------------------------------------------------

    def coast(self, i: int, v: float, ticks: int) -> None:
        """Robot i drives forward at ``v`` for ``ticks`` ticks from ``tick``, never cut short.

        The caller guarantees that each of these moves is free (no wall, no body within
        reach) and that no other robot senses or touches robot i meanwhile; the world
        then skips it until :meth:`settle`, which must come at ``tick + ticks`` at the latest.
        """
        if v <= 0.0 or ticks < 1 or self.noise.drift_active:
            raise ValueError("only a forward drive without wheel slip can coast")
        s = (self.max_speed if v > self.max_speed else v) * self.dt
        self.coast_dx[i] = s * self.ux[i]  # the very increments _drive adds each tick
        self.coast_dy[i] = s * self.uy[i]
        self._coast_odx[i] = s * self._odo_cos[i]
        self._coast_ody[i] = s * self._odo_sin[i]
        self.coast_from[i] = self.tick
        self.coast_end[i] = self.tick + ticks
        self._turning[i] = False
        self._leave(i)
        self.coasting += 1

    def _catch_up(self, i: int) -> None:
        """Bring coasting robot i's stored pose to ``tick``, addition by addition."""
        k = self.tick - self.coast_from[i]
        if k > self.coast_end[i] - self.coast_from[i]:
            raise RuntimeError(f"robot {i} coasted past the end of its coast")
        x, y = self._xs[i], self._ys[i]
        o = self._odometry[i]
        ox, oy = o.x, o.y
        dx, dy = self.coast_dx[i], self.coast_dy[i]
        odx, ody = self._coast_odx[i], self._coast_ody[i]
        for _ in range(k):
            x += dx
            y += dy
            ox += odx
            oy += ody
        self._xs[i], self._ys[i] = x, y
        self._odometry[i] = Pose(ox, oy, o.theta)
        self.coast_from[i] = self.tick

    def settle(self, i: int) -> None:
        """End robot i's coast at ``tick``: its pose is exact again and it is back in the grid."""
        self._catch_up(i)
        self.coast_end[i] = -1
        self.coasting -= 1
        self._enter(i, self.cell_index(self._xs[i], self._ys[i]))

    def sync(self) -> None:
        """Catch every coasting robot up to ``tick`` (their coasts go on)."""
        if self.coasting:
            for i in range(self.n):
                if self.coast_end[i] >= 0:
                    self._catch_up(i)

    # -- kinematics -----------------------------------------------------------------

    def apply(self, i: int, command: MotionCommand) -> None:
        """Integrate robot i's command over one tick (Eq. 6), truncated at contact."""
        v = command.v
        omega = command.omega
        if omega == 0.0:
            self._turning[i] = False
        if v != 0.0:
            self._drive(i, v)
        if omega != 0.0:
            turn = omega * self.dt
            limit = self.max_turn
            if turn > limit:
                turn = limit
            elif turn < -limit:
                turn = -limit
            true_turn = turn
            noise = self.noise
            if noise.turns_active and not self._turning[i]:
                true_turn += noise.turn_error(i)
            self._turning[i] = True
            self._set_heading(i, self.ths[i] + true_turn)
            o = self._odometry[i]
            theta = o.theta + turn
            self._odometry[i] = Pose(o.x, o.y, theta)
            self._odo_cos[i] = math.cos(theta)
            self._odo_sin[i] = math.sin(theta)

    def _set_heading(self, i: int, theta: float) -> None:
        theta = (theta + math.pi) % (2 * math.pi) - math.pi
        self.ths[i] = theta
        self.ux[i] = math.cos(theta)
        self.uy[i] = math.sin(theta)

    def _drive(self, i: int, v: float) -> None:
        vmax = self.max_speed
        s = (vmax if v > vmax else -vmax if v < -vmax else v) * self.dt
        x = self._xs[i]
        y = self._ys[i]
        ux = self.ux[i]
        uy = self.uy[i]
        if s < 0.0:
            ux, uy, s = -ux, -uy, -s
        r = self.radius
        m = r + s
        if not (m < x < self.width - m and m < y < self.height - m):
            s = self._wall_limit(x, y, ux, uy, s)
        if s > 0.0 and self.crowd[self.cell_of[i]] > 1:
            s = self._contact_limit(i, x, y, ux, uy, s)
        if s < 0.001 and v >= self._half_speed:
            self.blocked.blocked(i, self.tick)
        if s == 0.0:
            return
        px = x + s * ux
        py = y + s * uy
        self._xs[i] = px
        self._ys[i] = py
        k = self._per_cell
        c = (int(px * k) + 1) * self._ny + int(py * k) + 1  # cell_index, inlined
        if c != self.cell_of[i]:
            self._enter(i, c)
        if v < 0.0:
            s = -s
        o = self._odometry[i]
        self._odometry[i] = Pose(o.x + s * self._odo_cos[i], o.y + s * self._odo_sin[i], o.theta)
        noise = self.noise
        if noise.drift_active:
            self._set_heading(i, self.ths[i] + noise.slip(i, s))

    def _wall_limit(self, x: float, y: float, ux: float, uy: float, s: float) -> float:
        """The longest move up to ``s`` along (ux, uy) that keeps the body inside the walls."""
        r = self.radius
        if ux > 0.0:
            s = min(s, (self.width - r - x) / ux)
        elif ux < 0.0:
            s = min(s, (r - x) / ux)
        if uy > 0.0:
            s = min(s, (self.height - r - y) / uy)
        elif uy < 0.0:
            s = min(s, (r - y) / uy)
        return s if s > 0.0 else 0.0

    def _contact_limit(self, i: int, x: float, y: float, ux: float, uy: float, s: float) -> float:
        """The longest move up to ``s`` along (ux, uy) before robot i touches another robot."""
        xs = self._xs
        ys = self._ys
        r = self.radius
        d2 = 4.0 * r * r
        reach = s + 2.0 * r
        for cell in self.blocks[self.cell_of[i]]:
            for j in cell:
                if j == i:
                    continue
                wx = xs[j] - x
                wy = ys[j] - y
                b = wx * ux + wy * uy
                if b <= 0.0 or b > reach:
                    continue
                cc = wx * wx + wy * wy - d2
                if cc <= 0.0:
                    return 0.0
                disc = b * b - cc
                if disc > 0.0:
                    t = b - math.sqrt(disc)
                    if t < s:
                        if t <= 0.0:
                            return 0.0
                        s = t
        return s
