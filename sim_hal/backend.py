"""The per-robot HAL view of a simulated swarm: backend ``sim``.

Robot 0 of a :class:`~sim_hal.swarm.Swarm` is driven from outside (by the
agent's runtime through this backend); its peers run the same controller
inside the simulation.  ``read`` senses robot 0; ``drive`` hands it a command
and advances the whole world by one tick.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from hal.commands import MotionCommand
from hal.config import ConfigError, to_dict
from hal.frames import SensorFrame
from kobot_agent.params import ControllerParams
from sim_hal.scenario import load_scenario
from sim_hal.swarm import Swarm

#: settings the sim backend accepts, with their defaults
DEFAULTS: dict[str, Any] = {"scenario": "paper-static", "robots": 10, "seed": 1, "set": {}}


class SimBackend:
    """One simulated robot among simulated peers."""

    ROBOT = 0

    def __init__(self, swarm: Swarm) -> None:
        self.swarm = swarm
        self._closed = False

    def read(self) -> SensorFrame:
        return self.swarm.senses.frame(self.ROBOT, self.swarm.t)

    def drive(self, command: MotionCommand) -> None:
        self.swarm.step({self.ROBOT: command})

    def stop(self) -> None:
        """Motors off: the robot holds still (the world does not advance)."""

    def close(self) -> None:
        self._closed = True

    def diagnostics(self) -> dict[str, Any]:
        """Simulation-only figures for status lines (never given to the controller)."""
        world = self.swarm.world
        return {"sim_t": round(self.swarm.t, 1), "swarm_nas": round(world.nas(), 2)}


def open_backend(
    settings: Mapping[str, Any],
    controller: ControllerParams | None = None,
    tick_s: float | None = None,
) -> SimBackend:
    """Build the sim backend from its settings (see :data:`DEFAULTS`)."""
    unknown = sorted(set(settings) - set(DEFAULTS))
    if unknown:
        raise ConfigError(f"hal.sim.{unknown[0]}: unknown key (known here: {', '.join(DEFAULTS)})")
    merged = {**DEFAULTS, **settings}
    overrides: list[tuple[str, Any]] = [("robots", merged["robots"])]
    overrides += list(dict(merged["set"] or {}).items())
    if tick_s is not None:
        overrides.append(("dt", tick_s))
    if controller is not None:
        overrides.append(("controller", to_dict(controller)))
    scenario = load_scenario(str(merged["scenario"]), overrides)
    seed = merged["seed"]
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise ConfigError(f"hal.sim.seed: got {seed!r}, expected an integer")
    return SimBackend(Swarm(scenario, seed, external=(SimBackend.ROBOT,)))
