"""The simulated world (docs/model.md §2): arena, cue, landmarks and robot bodies.

Ground truth lives here and nowhere else: true poses (``xs``, ``ys``, ``ths``),
the cue's position, the landmarks.  Robots perceive it only through
``sim_hal.sensing``.  Kinematics follow Eq. 6 and resolve contact: a move is
cut short where it would touch a wall or another robot, so bodies never
overlap.  Neighbours are found through a uniform grid, never all pairs.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import NamedTuple

import numpy as np

from hal.commands import MotionCommand
from hal.frames import Pose
from hal.nas import nas
from sim_hal.noise import OdometryNoise
from sim_hal.scenario import Scenario

#: builds a Pose from a tuple without NamedTuple's Python-level __new__ (the same object, faster)
_pose = tuple.__new__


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
        """Whether point (px, py) is on the cue (edge included), as :func:`hal.nas.nas` counts it."""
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
        self.xs: list[float] = []
        self.ys: list[float] = []
        self.ths: list[float] = []
        self.cell_of: list[int] = []
        self._place()
        #: cos and sin of each true heading, kept in step with ``ths``
        self.ux = [math.cos(t) for t in self.ths]
        self.uy = [math.sin(t) for t in self.ths]
        #: each robot's odometry pose, in its own odometry frame (starts at the origin)
        self.odometry = [Pose(0.0, 0.0, 0.0)] * self.n
        self._odo_cos = [1.0] * self.n
        self._odo_sin = [0.0] * self.n
        self._turning = [False] * self.n
        #: robots taken out of the world (the world server's idle slots): no body, not sensed,
        #: not counted in NAS; empty in every kobot-sim run
        self.absent: set[int] = set()
        #: the tick being integrated (set by the swarm runner) and the freeze check
        self.tick = 0
        self.blocked = BlockedMeter(self.n, self.dt)
        self._half_speed = 0.5 * self.max_speed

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
        for _ in range(self.n):
            for _attempt in range(100000):
                x = float(self.rng.uniform(r, self.width - r))
                y = float(self.rng.uniform(r, self.height - r))
                if self._free(x, y):
                    break
            else:  # pragma: no cover - guarded by the density check above
                raise ValueError("could not place the robots without overlap")
            self.xs.append(x)
            self.ys.append(y)
            self.ths.append(float(self.rng.uniform(-math.pi, math.pi)))
            self.cell_of.append(-1)
            self._enter(len(self.xs) - 1, self.cell_index(x, y))

    def put(self, i: int, x: float, y: float, theta: float) -> None:
        """Place robot i at a true pose (set-up and tests; odometry is not told)."""
        self.xs[i], self.ys[i], self.ths[i] = x, y, theta
        self.ux[i], self.uy[i] = math.cos(theta), math.sin(theta)
        c = self.cell_index(x, y)
        if c != self.cell_of[i]:
            self._enter(i, c)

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

    # -- bodies that leave and come back (the world server's idle slots) --------------------

    def remove(self, i: int) -> None:
        """Take robot i's body out of the world: not in the grid (so neither sensed nor touched)
        and not counted in NAS.  It must not move while out (its command is a stop).  The
        compiled kernel knows no absent bodies: a swarm with one steps in Python."""
        if i in self.absent:
            return
        c = self.cell_of[i]
        self.cells[c].remove(i)
        for d in self.block:
            self.crowd[c + d] -= 1
        self.cell_of[i] = -1
        self.absent.add(i)

    def restore(self, i: int, rng: np.random.Generator, attempts: int = 10000) -> bool:
        """Put robot i's body back: where it was when free, else at a uniform random free pose
        drawn from ``rng`` (never the world's own generator).  False when no free place was found."""
        if i not in self.absent:
            return True
        r = self.radius
        x, y = self.xs[i], self.ys[i]
        for _ in range(attempts + 1):
            if self._free(x, y):
                self.absent.discard(i)
                self.xs[i], self.ys[i] = x, y
                self._enter(i, self.cell_index(x, y))
                return True
            x = float(rng.uniform(r, self.width - r))
            y = float(rng.uniform(r, self.height - r))
        return False

    def _free(self, x: float, y: float) -> bool:
        """Whether a body at (x, y) would overlap no body in the world."""
        sep2 = (2 * self.radius) ** 2
        c = self.cell_index(x, y)
        return all(
            (self.xs[j] - x) ** 2 + (self.ys[j] - y) ** 2 > sep2
            for d in self.block
            for j in self.cells[c + d]
        )

    # -- ground truth -------------------------------------------------------------

    def nas(self) -> float:
        """Normalized aggregation size: robots whose centre is on the cue, over N.

        With bodies out of the world (:meth:`remove`), over the robots in it (0 when none is).
        """
        cue = self.cue
        if self.absent:
            inside = [i for i in range(self.n) if i not in self.absent]
            if not inside:
                return 0.0
            return nas([self.xs[i] for i in inside], [self.ys[i] for i in inside], cue.x, cue.y, cue.radius2)
        return nas(self.xs, self.ys, cue.x, cue.y, cue.radius2)

    def pose(self, i: int) -> Pose:
        """Robot i's true pose (simulation ground truth, never given to a controller)."""
        return Pose(self.xs[i], self.ys[i], self.ths[i])

    # -- kinematics -----------------------------------------------------------------

    def integrate(self, robots: Iterable[int], commands: list[MotionCommand]) -> None:
        """Integrate ``commands[i]`` for each of ``robots``, in that order, over one tick.

        The same as :meth:`apply` for each, with the commonest case inlined: a forward move
        of at least 1 mm with nothing within reach (no wall, no other body in the robot's grid
        block), which is exactly what :meth:`_drive` does then.
        """
        # Ticks so short that a free move at half speed is under 1 mm (dt < 14 ms): such a move
        # counts for the blocked-time meter, which only _drive keeps, as in the kernel.
        if self.noise.drift_active or self._half_speed * self.dt < 0.001:
            for i in robots:
                command = commands[i]
                if command.v or command.omega:
                    self.apply(i, command)
            return
        xs = self.xs
        ys = self.ys
        ux = self.ux
        uy = self.uy
        crowd = self.crowd
        cell_of = self.cell_of
        odometry = self.odometry
        odo_cos = self._odo_cos
        odo_sin = self._odo_sin
        turning = self._turning
        vmax = self.max_speed
        dt = self.dt
        r = self.radius
        width = self.width
        height = self.height
        k = self._per_cell
        ny = self._ny
        full = vmax * dt  # the step of a full-speed move, and the box it is free in
        lo = r + full
        x_hi = width - lo
        y_hi = height - lo
        for i in robots:
            command = commands[i]
            v = command.v
            if v > 0.0 and command.omega == 0.0:
                x = xs[i]
                y = ys[i]
                if v >= vmax:
                    s = full
                    free = lo < x < x_hi and lo < y < y_hi
                else:
                    s = v * dt
                    m = r + s
                    free = m < x < width - m and m < y < height - m
                if free and crowd[cell_of[i]] == 1:
                    turning[i] = False
                    px = x + s * ux[i]
                    py = y + s * uy[i]
                    xs[i] = px
                    ys[i] = py
                    c = (int(px * k) + 1) * ny + int(py * k) + 1  # cell_index, inlined
                    if c != cell_of[i]:
                        self._enter(i, c)
                    ox, oy, oth = odometry[i]
                    odometry[i] = _pose(Pose, (ox + s * odo_cos[i], oy + s * odo_sin[i], oth))
                    continue
            if v or command.omega:
                self.apply(i, command)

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
            o = self.odometry[i]
            theta = o.theta + turn
            self.odometry[i] = Pose(o.x, o.y, theta)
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
        x = self.xs[i]
        y = self.ys[i]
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
        self.xs[i] = px
        self.ys[i] = py
        k = self._per_cell
        c = (int(px * k) + 1) * self._ny + int(py * k) + 1  # cell_index, inlined
        if c != self.cell_of[i]:
            self._enter(i, c)
        if v < 0.0:
            s = -s
        ox, oy, oth = self.odometry[i]
        self.odometry[i] = _pose(Pose, (ox + s * self._odo_cos[i], oy + s * self._odo_sin[i], oth))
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
        xs = self.xs
        ys = self.ys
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
