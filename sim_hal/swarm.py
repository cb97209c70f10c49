"""The swarm runner: N robots, each with its own controller, in one world.

Each tick every robot senses the same world state, its controller decides,
then the world integrates all commands in robot order.  This is the runtime's
tick (HAL read, controller, HAL drive) for N robots at once, without the runtime.

Two ways to step, with bit-identical results (tests/test_fast_path.py):

- plain (``sim.exact: true``): every robot is sensed and stepped every tick,
  whatever its controller promised;
- fast (the default): a controller's promise (``MotionCommand.hold_until``,
  ``while_silent``, docs/controller.md) is kept instead of stepping it while it
  surely holds, which ``Senses.silent`` tells exactly and cheaply; a waiting
  robot sleeps in a calendar until its wait ends; ticks in which nobody is
  awake are jumped.

Either way runs in Python or, when the optional compiled kernel is installed
(built by ``pip install .`` where a C compiler is there; ``sim.kernel``), in C with the same results
(sim_hal/kernel.py); ``world`` stays the view in both.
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

from hal.commands import STOP, MotionCommand
from hal.nas import change_figures, steady_figures
from kobot_agent.controller import make_controller
from sim_hal.kernel import open_kernel
from sim_hal.recorder import Recorder, mean_reward
from sim_hal.scenario import Scenario
from sim_hal.sensing import Senses
from sim_hal.world import World


class Swarm:
    """A seeded swarm simulation; ``external`` robots get their commands from outside.

    Each robot's controller reports its events to ``recorders[i]``; with ``trace`` they keep
    a row per finished action.
    """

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
        self.recorders = [Recorder(keep=trace) for _ in robot_seqs]
        self.controllers = [
            make_controller(params, scenario.robot, scenario.dt, observer=r) for r in self.recorders
        ]
        self.rngs = [np.random.default_rng(s) for s in robot_seqs]
        self.external = frozenset(external)
        n = scenario.robots
        self.commands: list[MotionCommand] = [STOP] * n
        self.ticks = 0
        self.change_time = scenario.change_time
        self.cue_moved = False
        self.samples: list[tuple[float, float]] = []
        self._next_sample = 0.0
        self.exact = scenario.sim.exact
        #: fast path: the robots that are not asleep (in order), and (tick, robot) wake-ups
        self._awake = list(range(n))
        self._calendar: list[tuple[int, int]] = []
        #: the compiled kernel that steps this swarm, or None (Python)
        self.kernel = open_kernel(self)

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

    def tick_at(self, t: float) -> int:
        """The first tick whose start time (``tick * dt``, as :meth:`step` computes it) is >= t."""
        dt = self.scenario.dt
        k = max(0, math.ceil(t / dt))
        while k > 0 and (k - 1) * dt >= t:
            k -= 1
        while k * dt < t:
            k += 1
        return k

    def begin_tick(self) -> None:
        """Move the cue now if this tick is the change time (``step`` would do it first thing).

        For whoever senses external robots before stepping (the world server): their frames for
        this tick then see the cue their peers see.  Calling it or not changes nothing else.
        """
        if self.change_time is not None and not self.cue_moved and self.t >= self.change_time:
            self.world.move_cue(*self.scenario.cue.move_to)
            self.cue_moved = True

    def take_over(self, i: int) -> None:
        """From the next step on, robot i's commands come from outside (it stops until one does).

        Its own controller is left where it was.  The world server's agent taking over a peer.
        """
        if i in self.external:
            return
        self.external = self.external | {i}
        self.commands[i] = STOP
        if i not in self._awake:  # asleep: wake it, an external robot is stepped every tick
            bisect.insort(self._awake, i)
            self._calendar = [(k, j) for k, j in self._calendar if j != i]
            heapq.heapify(self._calendar)
        if self.kernel is not None:  # the kernel copies the external robots once: a fresh one
            self.kernel = open_kernel(self)

    def step(self, external: Mapping[int, MotionCommand] | None = None) -> None:
        """Advance one tick; ``external`` gives this tick's commands of external robots."""
        if self.kernel is not None:
            self.kernel.step(external)
            return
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
        self.world.tick = self.ticks
        self.world.integrate(movers, commands)
        self.ticks += 1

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
        """The fast path's decisions: wake who is due, keep promises, put waiting robots to sleep."""
        awake = self._awake
        calendar = self._calendar
        tick = self.ticks
        while calendar and calendar[0][0] <= tick:
            bisect.insort(awake, heapq.heappop(calendar)[1])
        commands = self.commands
        silent = self.senses.silent
        frame = self.senses.frame
        controllers = self.controllers
        rngs = self.rngs
        external = self.external
        asleep = False
        for i in awake:
            if external and i in external:
                continue
            cmd = commands[i]
            sensors = cmd.while_silent
            until = cmd.hold_until
            # a promise holds until hold_until (0: no end) and, with while_silent, while silent
            if sensors:
                if (until == 0.0 or t < until) and silent(i, sensors):
                    continue
            elif t < until:
                continue
            cmd = controllers[i].step(frame(i, t), t, rngs[i])
            commands[i] = cmd
            if _sleeping(cmd, t):
                # a wait: nothing to sense, step or move until it ends
                heapq.heappush(calendar, (self.tick_at(cmd.hold_until), i))
                asleep = True
        if asleep:
            self._awake = [i for i in awake if i in external or not _sleeping(commands[i], t)]

    def run(self, duration: float, progress: Callable[[float], None] | None = None) -> None:
        """Run until ``duration`` simulated seconds; ``progress(t)`` each wall second and at the end."""
        end = self.tick_at(duration)  # every tick that starts before duration, by step's own arithmetic
        step = self.step
        last = time.monotonic()
        while self.ticks < end:
            chunk = min(end, self.ticks + 2000)
            if self.kernel is not None:
                self.kernel.run(chunk)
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
        """Jump over ticks in which nothing happens: everybody asleep, no NAS sample, no cue move."""
        target = min(limit, self.tick_at(self._next_sample))
        if self._calendar:
            target = min(target, self._calendar[0][0])
        if self.change_time is not None and not self.cue_moved:
            target = min(target, self.tick_at(self.change_time))
        self.ticks = max(self.ticks, target)

    def summary(self) -> dict[str, Any]:
        """The run's figures: NAS steady state and mean, sizes, and (dynamic) around the move."""
        k = self.scenario.nas.steady_samples
        out: dict[str, Any] = {
            "scenario": self.scenario.name,
            "method": self.scenario.controller.method,
            "seed": self.seed,
            "robots": self.scenario.robots,
            **steady_figures(self.samples, k, self.t),
            "sim_seconds": self.t,
            "robot_ticks": self.ticks * self.scenario.robots,
            "blocked_s": round(self.world.blocked.blocked_s, 3),
        }
        out["actions"] = sum(r.chosen for r in self.recorders)
        out["mean_reward"] = mean_reward(self.recorders)
        if self.change_time is not None:
            out.update(change_figures(self.samples, k, self.t, self.change_time))
            out["change_time"] = self.change_time
        return out


def _sleeping(cmd: MotionCommand, t: float) -> bool:
    """Whether ``cmd`` is a wait that lasts beyond ``t`` (its robot sleeps through it)."""
    return not cmd.while_silent and cmd.hold_until > t and not cmd.v and not cmd.omega
