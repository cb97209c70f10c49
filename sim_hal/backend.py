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
from hal.config import ConfigError, build, to_dict
from hal.frames import SensorFrame
from kobot_agent.params import ControllerParams
from sim_hal.scenario import load_scenario
from sim_hal.settings import PREFIX, SimSettings
from sim_hal.swarm import Swarm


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

    def result(self) -> str:
        """One line for the end of a run: the simulated time and the swarm's NAS (docs/model.md §7.1)."""
        s = self.swarm.summary()
        return (
            f"simulated {self.swarm.t:.0f} s of {self.swarm.world.n} robots: the swarm's NAS "
            f"{self.swarm.world.nas():.2f} at the end, steady NAS {s['nas_steady']:.2f} (mean of the "
            f"last {self.swarm.scenario.nas.steady_samples} samples), {s['nas_mean']:.2f} over the run"
        )

    def diagnostics(self) -> dict[str, Any]:
        """Simulation-only figures for status lines (never given to the controller)."""
        world = self.swarm.world
        return {"sim_t": round(self.swarm.t, 1), "swarm_nas": round(world.nas(), 2)}


def open_backend(
    settings: SimSettings | Mapping[str, Any] | None,
    controller: ControllerParams | None = None,
    tick_s: float | None = None,
    robot: Any = None,
) -> Any:
    """Build the sim backend from its settings (a SimSettings or the plain ``hal.sim`` mapping).

    With ``world`` set it joins that world server as ``robot`` (the agent's ``robot`` section:
    its id and body; sim_hal/serve/backend.py), else it builds a private world.
    """
    if not isinstance(settings, SimSettings):
        settings = build(SimSettings, settings, PREFIX)
    settings.check()
    if settings.world is not None:
        from sim_hal.serve.backend import join_world

        return join_world(settings.world, controller, tick_s, robot)
    overrides = settings.overrides()
    if tick_s is not None:
        overrides.append(("dt", tick_s))
    if controller is not None:
        overrides.append(("controller", to_dict(controller)))
    scenario = load_scenario(settings.scenario, overrides)
    try:
        swarm = Swarm(scenario, settings.seed, external=(SimBackend.ROBOT,))
    except ConfigError:
        raise
    except ValueError as exc:  # the robots do not fit the arena
        raise ConfigError(f"{PREFIX}robots: {exc}") from None
    return SimBackend(swarm)
