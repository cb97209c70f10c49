"""The sim backend joined to a world server (``hal.sim.world: tcp://HOST:PORT``).

``read`` returns this robot's newest frame from the server (waiting for it: the world paces the
robot), ``drive`` sends the command answering it.  The agent around it is unchanged: same
runtime, link, state store and systemd notifications.

- The join carries ``robot.id``, ``agent.tick_s`` and ``robot.body``; a tick or body that is not
  the world's, a taken id, a full arena or another protocol version is refused by the server
  and becomes a ConfigError here (one line, the agent exits 2).
- The controller's random generator: with ``agent.seed: null`` the agent seeds it from the
  welcome, ``SeedSequence(world seed, spawn_key=(slot,))``, the very sequence ``kobot-sim``'s
  Swarm gives its robot ``slot - 1`` (:attr:`WorldBackend.controller_seed`); an explicit
  ``agent.seed`` wins.
- Controller parameters that differ from the world's scenario are named in one warning
  (``kobot-sim serve --print-agent-config`` writes a config that matches).
- A world that goes away (closed, silent for 10 s, ended the run, garbage on the socket) is a
  BackendFault with one line: the runtime stops the motors and exits 1, as a robot whose
  microcontroller falls silent.  Numbers from the wire pass the HAL's finite check like any
  backend's.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np

from hal.backend import BackendFault
from hal.commands import STOP, MotionCommand
from hal.config import ConfigError, to_dict
from hal.frames import CLEAR, DARK_FLOOR, NO_LANDMARKS, Pose, SensorFrame
from hal.robot import RobotSpec
from sim_hal.serve import wire
from sim_hal.serve.client import JoinRefused, WorldClient, WorldGone

log = logging.getLogger("kobot_agent")
KEY = "hal.sim.world"


class WorldBackend:
    """One robot of a world server's arena."""

    def __init__(self, client: WorldClient) -> None:
        self.client = client
        welcome = client.welcome
        self.slot = int(welcome["slot"])
        #: the tick of the last frame read (-1: none yet)
        self.tick = -1
        self._hook: Callable[[], None] | None = None
        self._last = SensorFrame(
            float(welcome.get("t", 0.0)), DARK_FLOOR, 0.0, CLEAR, NO_LANDMARKS, Pose(0, 0, 0)
        )
        seed = welcome.get("seed") or {}
        self.controller_seed: np.random.SeedSequence | None = None
        if isinstance(seed.get("entropy"), int) and isinstance(seed.get("spawn_key"), list):
            self.controller_seed = np.random.SeedSequence(seed["entropy"], spawn_key=tuple(seed["spawn_key"]))

    def set_wait_hook(self, hook: Callable[[], None]) -> None:
        """Run ``hook`` every 50 ms while :meth:`read` waits for the world (the runtime's link)."""
        self._hook = hook

    def read(self) -> SensorFrame:
        try:
            got = self.client.next_frame(self.tick, self._hook)
        except WorldGone as exc:
            raise BackendFault(str(exc)) from None
        if got is None:  # a stop was requested while waiting: the runtime ends without acting on it
            return self._last
        self.tick = got.tick
        self._last = got.frame
        return got.frame

    def drive(self, command: MotionCommand) -> None:
        if self.tick >= 0:
            self.client.send(self.tick, command)

    def stop(self) -> None:
        """Motors off now: a stop answers the current frame (the world has not stepped it yet)."""
        self.drive(STOP)

    def interrupt(self) -> None:
        """End a wait for the world's next frame (the runtime's stop request; signal-safe)."""
        self.client.interrupt()

    def close(self) -> None:
        self.client.close()

    def status(self) -> dict[str, Any]:
        """STATUS ``hal``: where this robot is joined and how it keeps up."""
        c = self.client
        return {"world": c.url, "slot": self.slot, "world_tick": self.tick, "frames_skipped": c.skipped}

    def diagnostics(self) -> dict[str, Any]:
        return {"sim_t": round(self._last.t, 1), "slot": self.slot}


def join_world(
    url: str, controller: Any = None, tick_s: float | None = None, robot: Any = None
) -> WorldBackend:
    """Join the world server at ``url`` as robot ``robot.id`` (ConfigError / BackendFault, one line)."""
    robot_id = getattr(robot, "id", "kobot-0")
    body = getattr(robot, "body", None) or RobotSpec()
    try:
        client = WorldClient(url, kind="agent", robot_id=robot_id, tick_s=tick_s, body=to_dict(body))
    except JoinRefused as exc:
        text = f"{KEY}: {url} refused robot {robot_id}: {exc} ({exc.code})"
        if exc.code in wire.REFUSALS:
            raise ConfigError(text) from None
        raise BackendFault(text) from None
    except WorldGone as exc:
        raise BackendFault(f"{KEY}: {exc}") from None
    welcome = client.welcome
    if controller is not None:
        differ = differing_keys(to_dict(controller), welcome.get("controller"))
        if differ:
            log.warning(
                "%s: this agent's controller differs from the world's scenario in %s (kobot-sim serve "
                "--print-agent-config writes a config that matches)",
                KEY,
                ", ".join(differ[:6]) + (f" and {len(differ) - 6} more" if len(differ) > 6 else ""),
            )
    log.info(
        "joined the world at %s as slot %d of %d (%s, t = %.1f s)",
        url,
        welcome["slot"],
        welcome.get("robots", 0),
        welcome.get("stepping"),
        welcome.get("t", 0.0),
    )
    return WorldBackend(client)


def differing_keys(mine: Any, theirs: Any, prefix: str = "controller") -> list[str]:
    """The dotted keys where two plain config trees differ."""
    if isinstance(mine, dict) and isinstance(theirs, dict):
        out = []
        for key in sorted(set(mine) | set(theirs)):
            out += differing_keys(mine.get(key), theirs.get(key), f"{prefix}.{key}")
        return out
    return [] if mine == theirs else [prefix]
