"""The world a HIL robot lives in: robot 0 of a private swarm, or a slot of a world server.

Both give the HIL driver the same things: the scenario, the landmarks, robot 0's controller and
its random generator, and per tick the sim's sensor frame and the robot's true pose (the
emulated microcontroller reports the one, the rendered camera looks from the other).
:meth:`step` moves the robot as its wheels do and advances to the next tick; it returns False
once the world has ended the run.

A HIL rig is part of the simulator, so its join (kind ``hil``, docs/world-protocol.md) asks for
ground truth that an agent's sim backend never gets: its robot's true pose in every frame, and
the scenario and landmarks with the welcome.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hal.commands import MotionCommand
from hal.config import build
from hal.frames import Pose, SensorFrame
from kobot_agent.controller import Controller, make_controller
from kobot_agent.params import ControllerParams
from sim_hal.recorder import Recorder, mean_reward
from sim_hal.scenario import Scenario
from sim_hal.serve.client import RunEnded, WorldClient
from sim_hal.swarm import Swarm
from sim_hal.world import Landmark

ROBOT = 0


class LocalWorld:
    """Robot 0 of a swarm of plain simulated peers (``kobot-hil`` without ``--world``)."""

    def __init__(self, scenario: Scenario, seed: int) -> None:
        self.swarm = Swarm(scenario, seed, external=(ROBOT,))
        self.scenario = scenario
        self.controller_params = self.swarm.controller_params
        self.landmarks: list[Landmark] = self.swarm.world.landmarks
        self.controller: Controller = self.swarm.controllers[ROBOT]
        self.rng: np.random.Generator = self.swarm.rngs[ROBOT]
        self.first_tick = 0
        self._sense()

    @property
    def t(self) -> float:
        return self.swarm.t

    @property
    def tick(self) -> int:
        return self.swarm.ticks

    def nas(self) -> float | None:
        return self.swarm.world.nas()

    def step(self, command: MotionCommand) -> bool:
        self.swarm.step({ROBOT: command})
        self._sense()
        return True

    def _sense(self) -> None:
        self.frame: SensorFrame = self.swarm.senses.frame(ROBOT, self.swarm.t)
        self.pose: Pose = self.swarm.world.pose(ROBOT)

    def summary(self) -> dict[str, Any]:
        return self.swarm.summary()

    def close(self) -> None:
        pass


class RemoteWorld:
    """A slot of a world server (``kobot-hil --world URL --id ID``): the join kind ``hil``."""

    def __init__(self, url: str, robot_id: str) -> None:
        self.client = WorldClient(url, kind="hil", robot_id=robot_id, tick_s=None, body=None)
        try:
            welcome = self.client.welcome
            self.url, self.robot_id, self.slot = url, robot_id, int(welcome["slot"])
            self.scenario = build(Scenario, welcome["world"])
            self.controller_params = build(ControllerParams, welcome["controller"], "controller.")
            self.landmarks = [Landmark(**lm) for lm in welcome["landmarks"]]
            seed = welcome["seed"]
            self.rng = np.random.default_rng(
                np.random.SeedSequence(seed["entropy"], spawn_key=tuple(seed["spawn_key"]))
            )
        except (KeyError, TypeError, ValueError) as exc:
            self.client.close()
            raise ValueError(f"{url} sent a welcome a HIL rig cannot use ({exc})") from None
        self.recorder = Recorder()
        sc = self.scenario
        self.controller = make_controller(self.controller_params, sc.robot, sc.dt, observer=self.recorder)
        self.ended: str | None = None
        self._take(self.client.next_frame(-1))  # waits for the run to start
        self.first_tick = self.tick

    @property
    def t(self) -> float:
        return self.frame.t

    def nas(self) -> float | None:
        return None  # ground truth of the others: the server's

    def step(self, command: MotionCommand) -> bool:
        if self.ended is not None:
            return False
        self.client.send(self.tick, command)
        try:
            self._take(self.client.next_frame(self.tick))
        except RunEnded as exc:
            self.ended = str(exc)
            return False
        return True

    def _take(self, got: Any) -> None:
        if got is None or got.truth is None:
            raise RunEnded("the world server sent a frame without the true pose a HIL rig needs")
        self.tick, self.frame, self.pose = got.tick, got.frame, got.truth

    def summary(self) -> dict[str, Any]:
        """The HIL robot's own figures; the world's are in the server's summary."""
        return {
            "world": self.url,
            "robot_id": self.robot_id,
            "slot": self.slot,
            "scenario": self.scenario.name,
            "sim_seconds": self.t,
            "ticks": self.tick - self.first_tick,
            "actions": self.recorder.chosen,
            "mean_reward": mean_reward([self.recorder]),
            "ended": self.ended,
        }

    def close(self) -> None:
        self.client.close()
