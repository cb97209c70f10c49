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

from hal.config import apply_overrides, build, read_yaml_file, require
from hal.robot import RobotSpec
from kobot_agent.params import ControllerParams

DEFAULT_CONFIG_PATH = Path("/etc/kobot-agent/config.yaml")


@dataclass(frozen=True)
class RobotSection:
    """Who this robot is and its body."""

    #: the robot's name in logs, STATUS replies and the fleet inventory
    id: str = "kobot-0"
    body: RobotSpec = field(default_factory=RobotSpec)

    def __post_init__(self) -> None:
        require(bool(self.id.strip()), "id", self.id, "a non-empty robot id")


@dataclass(frozen=True)
class AgentSection:
    """The tick loop: its period, whether it starts running, how often it reports."""

    #: start RUNNING (true) or IDLE, waiting for START over the link (false)
    autostart: bool = True
    #: the control period (s); the paper's kinematics use 0.512
    tick_s: float = 0.512
    #: a status line every this many seconds of robot time
    status_every_s: float = 300.0
    #: the controller's random seed (null: fresh entropy at every start)
    seed: int | None = None

    def __post_init__(self) -> None:
        require(0.001 <= self.tick_s <= 10, "tick_s", self.tick_s, "0.001..10 s")
        require(self.status_every_s > 0, "status_every_s", self.status_every_s, "> 0")


@dataclass(frozen=True)
class HalSection:
    """Which backend drives the robot and the settings of each backend."""

    #: sim (a simulated robot among simulated peers) or kobot (the real robot)
    backend: Literal["sim", "kobot"] = "sim"
    #: sim settings: scenario (paper-static), robots (10), seed (1), set ({dotted key: value})
    sim: dict = field(default_factory=dict)
    #: kobot settings: serial port, camera, calibration (docs/kobot-backend.md)
    kobot: dict = field(default_factory=dict)


@dataclass(frozen=True)
class LinkSection:
    """The optional authenticated UDP command link (docs/link-protocol.md)."""

    #: listen for signed START / STOP / STATUS / RESET-LEARNING datagrams
    enabled: bool = False
    #: the address to listen on (0.0.0.0: every interface)
    bind: str = "0.0.0.0"
    port: int = 47800
    #: the shared fleet key; must not be readable by group or others (chmod 600)
    key_file: str = "/etc/kobot-agent/fleet.key"

    def __post_init__(self) -> None:
        require(1 <= self.port <= 65535, "port", self.port, "1..65535")
        require(
            bool(self.bind.strip()) and " " not in self.bind, "bind", self.bind, "an address or host name"
        )
        require(bool(self.key_file.strip()), "key_file", self.key_file, "a file path")


@dataclass(frozen=True)
class StateSection:
    """Where learning state is kept, and how often it may be saved."""

    #: learning state and link counters live here (systemd's StateDirectory)
    dir: str = "/var/lib/kobot-agent"
    #: save after learning updates at most this often (s)
    save_every_s: float = 5.0

    def __post_init__(self) -> None:
        require(bool(self.dir.strip()), "dir", self.dir, "a directory path")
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
    data = read_yaml_file(path, "config file") if path is not None else {}
    return build(AgentConfig, apply_overrides(data, overrides))


def default_config_yaml() -> str:
    """The full default config as YAML, each section and key with its comment."""
    lines = [
        "# kobot-agent configuration (defaults). On a robot: /etc/kobot-agent/config.yaml.",
        "# Any key can also be set with --set KEY=VALUE (the value is read as YAML).",
    ]
    _emit(AgentConfig(), lines, 0)
    return "\n".join(lines) + "\n"


def _emit(obj: Any, lines: list[str], depth: int) -> None:
    import dataclasses

    pad = "  " * depth
    notes = _field_notes(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            doc = (type(value).__doc__ or "").strip().splitlines()
            if doc:
                lines.append(f"{pad}# {doc[0]}")
            lines.append(f"{pad}{f.name}:")
            _emit(value, lines, depth + 1)
            continue
        if f.name in notes:
            lines.append(f"{pad}# {notes[f.name]}")
        text = yaml.safe_dump(value if not isinstance(value, tuple) else list(value), default_flow_style=True)
        text = text.strip().removesuffix("...").strip()
        lines.append(f"{pad}{f.name}: {text}")


def _field_notes(cls: type) -> dict[str, str]:
    """``#:`` comments written just above fields in a dataclass's source."""
    import inspect

    try:
        source = inspect.getsource(cls).splitlines()
    except (OSError, TypeError):
        return {}
    notes, pending = {}, []
    for raw in source:
        line = raw.strip()
        if line.startswith("#:"):
            pending.append(line[2:].strip())
        elif ":" in line and pending and not line.startswith(("#", '"')):
            notes[line.split(":", 1)[0].strip()] = " ".join(pending)
            pending = []
        else:
            pending = []
    return notes
