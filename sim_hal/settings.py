"""The ``hal.sim`` settings: one simulated robot among simulated peers (backend ``sim``), or with
``world`` one robot of a world server's arena.

A light module (it imports no simulator): ``hal.registry`` imports it to build the agent's
config tree.  :meth:`SimSettings.check` loads the scenario with the overrides, so a bad
scenario name or ``set`` key fails when the config is loaded, not when the robot starts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hal.config import DOTTED_KEY, ConfigError, require, show

PREFIX = "hal.sim."
#: the largest simulated swarm the agent runs (kobot-sim and the benchmarks go to 1000)
MAX_ROBOTS = 1000
#: scenario keys ``set`` may not change: the agent's own settings decide them
OWN_KEYS = {"robots": "hal.sim.robots", "dt": "agent.tick_s", "controller": "controller.*"}


@dataclass(frozen=True)
class SimSettings:
    """A simulated robot (hal.backend: sim): robot 0 of a simulated swarm (docs/scenarios.md)."""

    #: a scenario preset (paper-static, paper-dynamic, real-4, real-6) or a scenario YAML file
    scenario: str = "paper-static"
    #: robots in the simulated swarm, this one included (1..1000, and they must fit the arena)
    robots: int = 10
    #: the simulated world's random seed (0..2^64 - 1)
    seed: int = 1
    #: scenario overrides by dotted key, e.g. {arena.width: 4.0}; not robots, dt or controller
    set: dict[str, Any] = field(default_factory=dict)
    #: tcp://HOST:PORT of a world server (kobot-sim serve) to join as robot robot.id instead of a
    #: private world; then the keys above are unused: the server owns the scenario
    world: str | None = None

    def __post_init__(self) -> None:
        require(bool(self.scenario.strip()), "scenario", self.scenario, "a preset name or a YAML file")
        require(1 <= self.robots <= MAX_ROBOTS, "robots", self.robots, f"1..{MAX_ROBOTS}")
        require(0 <= self.seed <= 2**64 - 1, "seed", self.seed, "0..2^64 - 1")
        for key in self.set:
            if not DOTTED_KEY.fullmatch(key) or len(key) > 200:
                raise ConfigError(f"set: key {show(key)} is not a dotted scenario key like arena.width")
            own = OWN_KEYS.get(key.split(".", 1)[0])
            if own is not None:
                raise ConfigError(f"set.{key}: not settable here (the agent sets it from {own})")
        if self.world is not None:
            from sim_hal.serve.wire import parse_world_url

            try:
                parse_world_url(self.world)
            except ValueError as exc:
                raise ConfigError(f"world: {exc}") from None

    def overrides(self) -> list[tuple[str, Any]]:
        """The scenario overrides these settings make (before the agent's tick and controller)."""
        return [("robots", self.robots), *self.set.items()]

    def check(self) -> None:
        """What must hold when this backend runs: the scenario loads with these overrides."""
        from sim_hal.scenario import load_scenario

        try:
            load_scenario(self.scenario)
        except ConfigError as exc:
            raise ConfigError(f"{PREFIX}scenario: {exc}") from None
        try:
            load_scenario(self.scenario, self.overrides())
        except ConfigError as exc:
            raise ConfigError(f"{PREFIX}set: {exc}") from None
