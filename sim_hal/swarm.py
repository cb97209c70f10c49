"""The swarm runner: N robots, each with its own controller, in one world.

Each tick every robot senses the same world state, its controller decides,
then the world integrates all commands in robot order.  This is the runtime's
tick (HAL read, controller, HAL drive) for N robots at once, without the runtime.

Two ways to step, with bit-identical results (tests/test_fast_path.py):

- plain (``sim.exact: true``): every robot is sensed and stepped every tick;
- fast (the default): the controllers' promises (``MotionCommand.hold_until``,
  ``while_silent``) are kept instead of stepping, a waiting robot sleeps until
  its wait ends, and a robot whose promise surely holds for a while *coasts*: the
  look-ahead (``sim_hal.lookahead``) proves its next K moves free and unseen, and
  the world catches it up lazily.  Ticks in which no robot is awake are jumped.
"""

from __future__ import annotations

import bisect
import dataclasses
import heapq
import math
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from hal.commands import SILENT_FLOOR, STOP, MotionCommand
from kobot_agent.controller import make_controller
from sim_hal.lookahead import Lookahead, Motion
from sim_hal.scenario import Scenario
from sim_hal.sensing import Senses
from sim_hal.world import World

#: the longest coast planned at once (ticks); a longer walk is planned again at its end
MAX_COAST = 1000
#: what is assumed of a coasting or waiting robot's future: that it goes on as it is
FOREVER = 1 << 62
CROWD_SKIP = True
MIN_COAST = 2
RETRY = 2


class Swarm:
    """A seeded swarm simulation; ``external`` robots get their commands from outside."""

    def __init__(
        self, scenario: Scenario, seed: int, external: tuple[int, ...] = (), trace: bool = False
    ) -> None:
        self.scenario = scenario
        self.seed = seed
        root = np.random.SeedSequence(seed)
        world_seq, *robot_seqs = root.spawn(scenario.robots + 1)
        self.world = World(scenario, np.random.default_rng(world_seq))
        self.senses = Senses(self.world)
        ids = tuple(lm.marker_id for lm in self.world.landmarks)
        params = dataclasses.replace(scenario.controller, landmark_ids=ids)
        self.controller_params = params
        self.controllers = [make_controller(params, scenario.robot, scenario.dt) for _ in robot_seqs]
        self.rngs = [np.random.default_rng(s) for s in robot_seqs]
        if trace:
            for c in self.controllers:
                if hasattr(c.method, "trace"):
                    c.method.trace = []
        self.external = frozenset(external)
        n = scenario.robots
        self.commands: list[MotionCommand] = [STOP] * n
        self.ticks = 0
        self.change_time = scenario.change_time
        self.cue_moved = False
        self.samples: list[tuple[float, float]] = []
        self._next_sample = 0.0
        self.exact = scenario.sim.exact
        # fast path: the robots stepped this tick (in order), the waiting ones' wake ticks and
        # a calendar of (tick, robot) for the ends of waits and coasts
        self._awake = list(range(n))
        self._calendar: list[tuple[int, int, int]] = []
        self._serial = [0] * n
        self._lookahead = Lookahead(self.world, self.senses)
        self._retry = [0] * n
        #: per robot: the tick, position and command its static horizon holds for, and its end
        self._statics: list[tuple | None] = [None] * n
        self._can_coast = not self.world.noise.drift_active
        self._change_tick = None if self.change_time is None else self._tick_at(self.change_time)

    def world_description(self) -> dict[str, Any]:
        """Arena, cue (start and now) and landmarks, for tools that draw learned actions."""
        sc, w = self.scenario, self.world
        return {
            "arena": {"width": w.width, "height": w.height},
            "cue_start": {"x": sc.cue.x, "y": sc.cue.y, "radius": sc.cue.radius},
            "cue_now": {"x": w.cue.x, "y": w.cue.y, "radius": w.cue.radius},
            "landmarks": [lm._asdict() for lm in w.landmarks],
        }

    @property
    def t(self) -> float:
        """Simulated time of the next tick (s)."""
        return self.ticks * self.scenario.dt

    def _tick_at(self, t: float) -> int:
        """The first tick whose start time (``tick * dt``, as the runner computes it) is >= t."""
        dt = self.scenario.dt
        k = max(0, math.ceil(t / dt))
        while k > 0 and (k - 1) * dt >= t:
            k -= 1
        while k * dt < t:
            k += 1
        return k

    def step(self, external: Mapping[int, MotionCommand] | None = None) -> None:
        """Advance one tick; ``external`` gives this tick's commands of external robots."""
        t = self.ticks * self.scenario.dt
        if self.change_time is not None and not self.cue_moved and t >= self.change_time:
            self.world.move_cue(*self.scenario.cue.move_to)
            self.cue_moved = True
        if t >= self._next_sample:
            self.samples.append((t, self.world.nas()))
            self._next_sample += self.scenario.nas.interval_s
        commands = self.commands
        for i in self.external:
            commands[i] = external.get(i, STOP) if external else STOP
        if self.exact:
            self._decide_all(t)
            movers = range(len(commands))
        else:
            self._decide_awake(t)
            movers = self._awake
        world = self.world
        apply = world.apply
        for i in movers:
            cmd = commands[i]
            if cmd.v or cmd.omega:
                apply(i, cmd)
        self.ticks += 1
        world.tick = self.ticks

    def _decide_all(self, t: float) -> None:
        """Plain stepping: sense and step every robot, whatever it promised."""
        frame = self.senses.frame
        commands = self.commands
        rngs = self.rngs
        external = self.external
        for i, controller in enumerate(self.controllers):
            if i not in external:
                commands[i] = controller.step(frame(i, t), t, rngs[i])

    def _decide_awake(self, t: float) -> None:
        """The fast path's decisions: wake who is due, keep promises, send sleepers to sleep."""
        world = self.world
        tick = self.ticks
        awake = self._awake
        calendar = self._calendar
        look = self._lookahead
        deviated = []
        serial = self._serial
        while calendar and calendar[0][0] <= tick:
            _, i, n = heapq.heappop(calendar)
            if n != serial[i]:
                continue  # a coast that was cut short since
            if world.coast_end[i] >= 0:
                more = look.extend(i)
                if more:  # the promise still holds now: coast on along the same line
                    world.coast_end[i] = tick + more
                    self._schedule(i, tick + more)
                    continue
                world.settle(i)
                self._retry[i] = tick + 1  # it was just checked: no better luck on a new line now
            look.set_motion(i, None)
            deviated.append(i)
            bisect.insort(awake, i)
        commands = self.commands
        silent = self.senses.silent
        frame = self.senses.frame
        controllers = self.controllers
        rngs = self.rngs
        external = self.external
        coasting = []
        for i in tuple(awake):
            if i in external:
                continue
            cmd = commands[i]
            sensors = cmd.while_silent
            until = cmd.hold_until
            # a promise holds until hold_until (0: no end) and, with while_silent, while silent
            kept = ((until == 0.0 or t < until) and silent(i, sensors)) if sensors else t < until
            if not kept:
                cmd = controllers[i].step(frame(i, t), t, rngs[i])
                commands[i] = cmd
                sensors = cmd.while_silent
                until = cmd.hold_until
            if sensors:
                if self._can_coast and cmd.v > 0.0 and cmd.omega == 0.0:
                    coasting.append(i)
            elif until > t and cmd.v == 0.0 and cmd.omega == 0.0:
                wake = self._tick_at(until)
                look.set_motion(i, Motion(world._xs[i], world._ys[i], tick, 0.0, 0.0, FOREVER))
                awake.remove(i)
                self._schedule(i, wake)
        if coasting:
            deviated += self._start_coasts(coasting, tick)
        while deviated:
            deviated += self._recheck(deviated.pop(), tick)

    def _free_near(self, i: int) -> bool:
        """Whether an awake robot (one that may go anywhere) is in robot i's grid block."""
        motions = self._lookahead.motions
        for cell in self.world.blocks[self.world.cell_of[i]]:
            for j in cell:
                if j != i and motions[j] is None:
                    return True
        return False

    def _schedule(self, i: int, tick: int) -> None:
        """Robot i's coast or wait ends at ``tick`` (any earlier entry of it is void)."""
        self._serial[i] += 1
        heapq.heappush(self._calendar, (tick, i, self._serial[i]))

    def _recheck(self, j: int, tick: int) -> list[int]:
        """Robot j no longer goes on as the coasting robots assumed: cut short every coast that
        may now meet it; the robots that stopped coasting now."""
        world = self.world
        look = self._lookahead
        ends = world.coast_end
        stopped = []
        for i in range(world.n):
            end = ends[i]
            if end > tick and i != j:
                left = look.limit(i, j, end - tick)
                if left < end - tick:
                    if left < 1:
                        world.settle(i)
                        look.set_motion(i, None)
                        self._serial[i] += 1
                        bisect.insort(self._awake, i)
                        stopped.append(i)
                    else:
                        ends[i] = tick + left
                        self._schedule(i, tick + left)
        return stopped

    def _start_coasts(self, robots: list[int], tick: int) -> list[int]:
        """Let ``robots`` coast as far as they surely can, planned together: each assumes the
        others go straight as far as the arena lets them, and is planned again against any of
        them that gets less."""
        world = self.world
        look = self._lookahead
        dt = world.dt
        lines = {}
        ends = {}
        retry = self._retry
        statics = self._statics
        crowd = world.crowd
        cell_of = world.cell_of
        for i in robots:
            cmd = self.commands[i]
            v = cmd.v
            s = (world.max_speed if v > world.max_speed else v) * dt
            dx = s * world.ux[i]
            dy = s * world.uy[i]
            x = world._xs[i]
            y = world._ys[i]
            # on the line it was on last tick, one free step on: the arena still ends it there
            known = statics[i]
            if known is not None and known[0] == tick and known[1] == x and known[2] == y and known[3] is cmd:
                end = known[4]
            elif retry[i] > tick or (CROWD_SKIP and crowd[cell_of[i]] > 1 and self._free_near(i)):
                continue
            else:
                end = tick + self._coast_ticks(i, cmd, tick)
            k = end - tick
            # (a short one may get longer on the same line: a wall behind falls out of reach)
            statics[i] = (tick + 1, x + dx, y + dy, cmd, end) if k > 1 else None
            if k > 1 and (retry[i] > tick or (CROWD_SKIP and crowd[cell_of[i]] > 1 and self._free_near(i))):
                continue
            if k > 1:
                lines[i] = Motion(world._xs[i], world._ys[i], tick, dx, dy, FOREVER)
                ends[i] = tick + k
                look.set_motion(i, lines[i])
        provisional = set(lines)
        failed = []
        started = []
        for i, line in lines.items():
            provisional.discard(i)
            k = look.start_line(i, line, ends[i], provisional)
            if k < MIN_COAST:
                retry[i] = tick + RETRY  # kept from coasting by another robot: not again next tick
                look.set_motion(i, None)
                failed.append(i)
                continue
            world.coast(i, self.commands[i].v, k)
            self._awake.remove(i)
            self._schedule(i, tick + k)
            started.append(i)
        # the ones planned before a robot that then could not coast assumed it would: check them
        stopped = []
        for j in failed:
            stopped += self._recheck(j, tick)
        return stopped

    def _coast_ticks(self, i: int, cmd: MotionCommand, tick: int) -> int:
        """How many ticks robot i can coast on ``cmd`` from ``tick`` (0 or 1: not worth it)."""
        kmax = MAX_COAST
        if cmd.hold_until:
            # the promise covers the sensings of ticks up to the last one starting before hold_until
            kmax = min(kmax, self._tick_at(cmd.hold_until) - tick)
        if cmd.while_silent & SILENT_FLOOR and self._change_tick is not None and not self.cue_moved:
            kmax = min(kmax, self._change_tick - tick)
        if kmax < 2:
            return 0
        return self._lookahead.horizon(i, cmd.v, cmd.while_silent, kmax)

    def run(self, duration: float, progress: Callable[[float], None] | None = None) -> None:
        """Run until ``duration`` simulated seconds; ``progress(t)`` each wall second and at the end."""
        dt = self.scenario.dt
        end = math.ceil(duration / dt - 1e-9)
        step = self.step
        last = time.monotonic()
        while self.ticks < end:
            chunk = min(end, self.ticks + 2000)
            while self.ticks < chunk:
                if not self._awake and not self.exact:
                    self._sleep_until(chunk)
                    if self.ticks >= chunk:
                        break
                step()
            if progress is not None and (time.monotonic() - last >= 1.0 or self.ticks >= end):
                last = time.monotonic()
                progress(self.t)

    def _sleep_until(self, limit: int) -> None:
        """Jump over the ticks in which nothing happens: nobody awake, no sample, no cue move."""
        target = limit
        if self._calendar:
            target = min(target, self._calendar[0][0])
        target = min(target, self._tick_at(self._next_sample))
        if self._change_tick is not None and not self.cue_moved:
            target = min(target, self._change_tick)
        if target > self.ticks:
            self.ticks = target
            self.world.tick = target

    def summary(self) -> dict[str, Any]:
        """The run's figures: NAS steady state and mean, sizes, and (dynamic) around the move."""
        nas = [v for _, v in self.samples]
        k = self.scenario.nas.steady_samples
        out: dict[str, Any] = {
            "scenario": self.scenario.name,
            "method": self.scenario.controller.method,
            "seed": self.seed,
            "robots": self.scenario.robots,
            "nas_steady": _mean(nas[-k:]),
            "nas_mean": _mean(nas),
            "nas_samples": len(nas),
            "sim_seconds": self.t,
            "robot_ticks": self.ticks * self.scenario.robots,
            "blocked_s": round(self.world.blocked.blocked_s, 3),
        }
        methods = [c.method for c in self.controllers]
        states = [m.learning_state() for m in methods]
        rewarded = sum(getattr(m, "rewarded", 0) for m in methods)
        out["actions"] = sum(st.epoch for st in states if st is not None)
        out["mean_reward"] = sum(getattr(m, "rewards", 0.0) for m in methods) / rewarded if rewarded else 0.0
        if self.change_time is not None:
            before = [v for t, v in self.samples if t < self.change_time]
            out["nas_steady_before_change"] = _mean(before[-k:])
            out["nas_steady_after_change"] = _mean(nas[-k:])
            out["change_time"] = self.change_time
        return out


def _mean(values: list[float]) -> float:
    return float(sum(values) / len(values)) if values else 0.0
