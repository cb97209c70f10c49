"""The agent's configuration: one YAML file plus ``--set KEY=VALUE`` overrides.

On a robot the file is ``/etc/kobot-agent/config.yaml``; anywhere else pass
``--config FILE``.  Each default is defined once, in the dataclasses below (for the
controller in :mod:`kobot_agent.params`, for each backend in the settings class it
registers with :mod:`hal.registry`).  :func:`load_config` is the public way to read and
check a config (the deploy tool validates a robot's config with it before copying).
"""

from __future__ import annotations

import dataclasses
import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from hal.config import apply_overrides, build, field_notes, read_yaml_file, require
from hal.registry import BACKENDS, settings_class
from hal.robot import RobotSpec
from kobot_agent.files import user_state_home
from kobot_agent.link.wire import DEFAULT_PORT
from kobot_agent.params import ControllerParams

DEFAULT_CONFIG_PATH = Path("/etc/kobot-agent/config.yaml")
#: the state directory of the robot's service (the unit's StateDirectory=kobot-agent) and of root
SYSTEM_STATE_DIR = "/var/lib/kobot-agent"
#: a robot id: a safe file name (the deploy tool makes a folder of it), 1-64 characters
ROBOT_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
#: trace.csv's default rotation size: 4 MiB, about 80 000 rows (at an action every 5 s, 110 hours)
TRACE_MAX_BYTES = 4 << 20
#: the backend a config without hal.backend runs (a laptop twin; robots get kobot from the installer)
DEFAULT_BACKEND = "sim"


@dataclass(frozen=True)
class RobotSection:
    """Who this robot is and its body."""

    #: the robot's name in logs, STATUS replies and the fleet inventory
    id: str = "kobot-0"
    body: RobotSpec = field(default_factory=RobotSpec)

    def __post_init__(self) -> None:
        ok = ROBOT_ID.fullmatch(self.id) is not None
        require(ok, "id", self.id, "1-64 characters of A-Za-z0-9._-, starting with a letter or digit")


@dataclass(frozen=True)
class AgentSection:
    """The tick loop: its period, whether it starts running, how often it reports."""

    #: start RUNNING (true) or IDLE, waiting for START over the link (false)
    autostart: bool = True
    #: the control period (s); the paper's kinematics use 0.512
    tick_s: float = 0.512
    #: a status line every this many seconds of robot time, at most one per second of wall time
    status_every_s: float = 300.0
    #: the controller's random seed (null: fresh entropy at every start)
    seed: int | None = None

    def __post_init__(self) -> None:
        require(0.001 <= self.tick_s <= 10, "tick_s", self.tick_s, "0.001..10 s")
        require(self.status_every_s > 0, "status_every_s", self.status_every_s, "> 0")
        seed = self.seed
        require(seed is None or 0 <= seed <= 2**64 - 1, "seed", seed, "null or 0..2^64 - 1")


def _hal_section() -> type:
    """``hal``: the backend's name and one typed section per registered backend (hal.registry)."""
    names = tuple(BACKENDS)
    doc = (
        "which backend drives the robot: sim (a simulated robot among simulated peers) or kobot"
        " (the real robot; needs the hal.kobot calibration keys)"
    )
    fields: list[Any] = [("backend", Literal[names], field(default=DEFAULT_BACKEND, metadata={"doc": doc}))]
    for name in names:
        cls = settings_class(name)
        fields.append((name, cls, field(default_factory=cls)))
    section = dataclasses.make_dataclass("HalSection", fields, frozen=True)
    section.__doc__ = "Which backend drives the robot and the settings of each backend."
    section.__module__ = __name__
    return section


HalSection = _hal_section()


@dataclass(frozen=True)
class LinkSection:
    """The optional authenticated UDP command link (docs/link-protocol.md)."""

    #: listen for signed START / STOP / STATUS / RESET-LEARNING datagrams
    enabled: bool = False
    #: the address to listen on (0.0.0.0: every interface)
    bind: str = "0.0.0.0"
    port: int = DEFAULT_PORT
    #: the shared fleet key: a regular file owned by the agent's user (or root), no group or other
    #: permission bits (chmod 600)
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

    #: learning state and link counters live here; null: systemd's $STATE_DIRECTORY, else
    #: /var/lib/kobot-agent for root, else $XDG_STATE_HOME/kobot-agent (~/.local/state/kobot-agent)
    dir: str | None = None
    #: save after learning updates at most this often (s)
    save_every_s: float = 5.0
    #: trace.csv (one row per finished landmark action) is rotated to trace.csv.1 at this size
    #: (bytes; at most two files); 0: no trace
    trace_max_bytes: int = TRACE_MAX_BYTES

    def __post_init__(self) -> None:
        require(self.dir is None or bool(self.dir.strip()), "dir", self.dir, "a directory path or null")
        require(self.save_every_s >= 0, "save_every_s", self.save_every_s, ">= 0")
        ok = self.trace_max_bytes == 0 or 4096 <= self.trace_max_bytes <= 1 << 30
        require(ok, "trace_max_bytes", self.trace_max_bytes, "0 (no trace) or 4096..2^30 bytes")


@dataclass(frozen=True)
class AgentConfig:
    """Everything the agent reads at start."""

    robot: RobotSection = field(default_factory=RobotSection)
    agent: AgentSection = field(default_factory=AgentSection)
    controller: ControllerParams = field(default_factory=ControllerParams)
    hal: HalSection = field(default_factory=HalSection)
    link: LinkSection = field(default_factory=LinkSection)
    state: StateSection = field(default_factory=StateSection)


def resolve_state_dir(
    configured: str | None, environ: Mapping[str, str] | None = None, euid: int | None = None
) -> tuple[str, str]:
    """(directory, why) for the learning state and link counters (docs/agent.md#state-directory).

    First match wins: an explicit ``state.dir`` (config file or ``--set``; ``~`` expanded), then
    systemd's ``$STATE_DIRECTORY`` (the unit's ``StateDirectory=``; the first of several), then
    /var/lib/kobot-agent when running as root, then the user's XDG state directory
    (``$XDG_STATE_HOME/kobot-agent``, by default ``~/.local/state/kobot-agent``).
    """
    environ = os.environ if environ is None else environ
    euid = os.geteuid() if euid is None else euid
    if configured is not None:
        if (configured == "~" or configured.startswith("~/")) and environ.get("HOME"):
            return environ["HOME"] + configured[1:], "state.dir"
        return os.path.expanduser(configured), "state.dir"
    systemd = environ.get("STATE_DIRECTORY", "").split(":")[0]
    if systemd:
        return systemd, "$STATE_DIRECTORY"
    if euid == 0:
        return SYSTEM_STATE_DIR, "root"
    why = "$XDG_STATE_HOME" if os.path.isabs(environ.get("XDG_STATE_HOME", "")) else "~/.local/state"
    return str(user_state_home(environ) / "kobot-agent"), why


def with_state_dir(cfg: AgentConfig, environ: Mapping[str, str] | None = None) -> tuple[AgentConfig, str]:
    """``cfg`` with ``state.dir`` resolved here and now (:func:`resolve_state_dir`), and why."""
    directory, why = resolve_state_dir(cfg.state.dir, environ)
    return dataclasses.replace(cfg, state=dataclasses.replace(cfg.state, dir=directory)), why


def load_config(
    path: str | Path | None, overrides: Iterable[tuple[str, Any]] = (), *, complete: bool = True
) -> AgentConfig:
    """The config file at ``path`` (None: defaults only) with dotted overrides applied.

    Every key is typed, the backends' sections included.  With ``complete`` (the default), the
    selected backend's own check runs too: its required keys (the kobot backend's calibration)
    must be set and, for sim, the scenario must load.  Any problem is a one-line ConfigError.
    """
    data = read_yaml_file(path, "config file") if path is not None else {}
    cfg = build(AgentConfig, apply_overrides(data, overrides))
    if complete:
        check_backend(cfg)
    return cfg


def check_backend(cfg: AgentConfig) -> None:
    """The selected backend's settings check (ConfigError naming the key)."""
    settings = getattr(cfg.hal, cfg.hal.backend)
    check = getattr(settings, "check", None)
    if check is not None:
        check()


def default_config_yaml(backend: str | None = None) -> str:
    """The full default config as YAML, each section and key with its comment.

    ``backend`` sets ``hal.backend`` (the robot installer writes the kobot one).
    """
    cfg = AgentConfig()
    if backend is not None:
        cfg = dataclasses.replace(cfg, hal=dataclasses.replace(cfg.hal, backend=backend))
    lines = [
        "# kobot-agent configuration (defaults). On a robot: /etc/kobot-agent/config.yaml.",
        "# Any key can also be set with --set KEY=VALUE (the value is read as YAML).",
        "# hal.backend kobot needs hal.kobot.odometry.ticks_per_rev and hal.kobot.floor (kobot-calibrate).",
    ]
    _emit(cfg, lines, 0)
    return "\n".join(lines) + "\n"


def _emit(obj: Any, lines: list[str], depth: int) -> None:
    pad = "  " * depth
    notes = field_notes(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            doc = [notes[f.name]] if f.name in notes else (type(value).__doc__ or "").strip().splitlines()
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
