"""The agent's configuration: one YAML file plus ``--set KEY=VALUE`` overrides.

On a robot the file is ``/etc/kobot-agent/config.yaml``; anywhere else pass
``--config FILE``.  Each default is defined once, in the dataclasses below (and,
for the controller, in :mod:`kobot_agent.params`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from hal.config import ConfigError, apply_overrides, build, require
from hal.robot import RobotSpec
from kobot_agent.params import ControllerParams

DEFAULT_CONFIG_PATH = Path("/etc/kobot-agent/config.yaml")


@dataclass(frozen=True)
class RobotSection:
    """Who this robot is and its body."""

    id: str = "kobot-0"
    body: RobotSpec = field(default_factory=RobotSpec)

    def __post_init__(self) -> None:
        require(bool(self.id.strip()), "id", self.id, "a non-empty robot id")


@dataclass(frozen=True)
class AgentSection:
    """The tick loop: its period, whether it starts running, how often it reports."""

    autostart: bool = True
    tick_s: float = 0.512
    status_every_s: float = 300.0
    #: the controller's random seed (null: fresh entropy at every start)
    seed: int | None = None

    def __post_init__(self) -> None:
        require(0.001 <= self.tick_s <= 10, "tick_s", self.tick_s, "0.001..10 s")
        require(self.status_every_s > 0, "status_every_s", self.status_every_s, "> 0")


@dataclass(frozen=True)
class HalSection:
    """Which backend drives the robot and the settings of each backend."""

    backend: Literal["sim", "kobot"] = "sim"
    sim: dict = field(default_factory=dict)
    kobot: dict = field(default_factory=dict)


@dataclass(frozen=True)
class LinkSection:
    """The optional authenticated UDP command link (docs/link-protocol.md)."""

    enabled: bool = False
    bind: str = "0.0.0.0"
    port: int = 47800
    key_file: str = "/etc/kobot-agent/fleet.key"

    def __post_init__(self) -> None:
        require(1 <= self.port <= 65535, "port", self.port, "1..65535")


@dataclass(frozen=True)
class StateSection:
    """Where learning state is kept, and how often it may be saved."""

    dir: str = "/var/lib/kobot-agent"
    save_every_s: float = 5.0

    def __post_init__(self) -> None:
        require(self.save_every_s >= 0, "save_every_s", self.save_every_s, ">= 0")


@dataclass(frozen=True)
class AgentConfig:
    """Everything the agent reads at start."""

    robot: RobotSection = field(default_factory=RobotSection)
    agent: AgentSection = field(default_factory=AgentSection)
    controller: ControllerParams = field(default_factory=ControllerParams)
    hal: HalSection = field(default_factory=HalSection)
    link: LinkSection = field(default_factory=LinkSection)
    state: StateSection = field(default_factory=StateSection)


def load_config(path: str | Path | None, overrides: Iterable[tuple[str, Any]] = ()) -> AgentConfig:
    """The config file at ``path`` (None: defaults only) with dotted overrides applied."""
    data: Any = {}
    if path is not None:
        try:
            data = yaml.safe_load(Path(path).read_text(encoding="utf-8")) or {}
        except OSError as exc:
            raise ConfigError(f"config file {str(path)!r}: {exc.strerror}") from None
        except yaml.YAMLError as exc:
            raise ConfigError(
                f"config file {str(path)!r}: not valid YAML ({' '.join(str(exc).split())})"
            ) from None
        if not isinstance(data, dict):
            raise ConfigError(f"config file {str(path)!r}: expected a mapping at the top")
    return build(AgentConfig, apply_overrides(data, overrides))
