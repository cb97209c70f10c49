"""The station's config file (``kobot-arena ... --config FILE``, docs/arena.md "The config file").

One YAML mapping, read by the project's one config machinery (hal/config.py: typed dataclasses,
dotted ``--set KEY=VALUE`` overrides, one-line errors naming the key).  ``kobot-arena calibrate``
prints the ``transform`` (and ``up``, ``source``) part of it.  Command-line flags
(``--source``, ``--up``, ``--hold-s``, ...) win over the file.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from hal.config import ConfigError, apply_overrides, build, read_yaml_file, require
from tools.arena.sources import Transform2D
from tools.arena.steady import SteadyRule


@dataclass(frozen=True)
class StationConfig:
    """Every setting of the station; each default lives here and nowhere else."""

    #: the pose source URL (natnet://..., overhead:..., replay:...), when --source is not given
    source: str | None = None
    #: which of the tracker's axes points up: y (Motive's default) or z
    up: Literal["y", "z"] = "y"
    #: the tracker's floor plane -> the arena frame (kobot-arena calibrate prints it)
    transform: Transform2D = field(default_factory=Transform2D)
    #: a robot whose tracking is lost keeps its last pose this long (s), then it is left out of NAS
    hold_s: float = 1.0
    #: the run lease sent with START and renewed by every STATUS poll (s): how long the robots go on
    #: running if the station dies
    lease_s: float = 10.0
    #: STATUS poll period (s)
    poll_s: float = 1.0
    #: how long each link request waits for its reply (s)
    link_timeout_s: float = 0.5
    #: before START: how long to read the stream to see every robot's body (s)
    wait_s: float = 3.0
    #: the run stops (the robots too) after this long without a pose frame (s)
    max_silence_s: float = 30.0
    #: NAS samples at multiples of nas.interval_s on the source's own clock (a rehearsal: the world
    #: server's ground truth samples at those times) instead of counting from the run's start
    align_samples: bool = False
    #: poses.csv: a row per robot every this many source seconds (and at every NAS sample)
    poses_every_s: float = 0.2
    #: NatNet: how long to wait for the server's answer to NAT_CONNECT (s)
    connect_timeout_s: float = 1.0
    #: the steady-state rule (tools/arena/steady.py)
    steady: SteadyRule = field(default_factory=SteadyRule)
    #: the overhead camera's settings (tools/arena/sources/overhead.py, docs/arena.md)
    overhead: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        require(0 <= self.hold_s <= 3600, "hold_s", self.hold_s, "0..3600 s")
        require(0 < self.lease_s <= 3600, "lease_s", self.lease_s, "0 < lease_s <= 3600 (the robots' limit)")
        require(0.1 <= self.poll_s <= 60, "poll_s", self.poll_s, "0.1..60 s")
        require(0 < self.link_timeout_s <= 10, "link_timeout_s", self.link_timeout_s, "0 < s <= 10")
        require(
            self.poll_s < self.lease_s,
            "poll_s",
            self.poll_s,
            "less than lease_s (every poll renews the lease)",
        )
        require(0 <= self.wait_s <= 600, "wait_s", self.wait_s, "0..600 s")
        require(self.max_silence_s > 0, "max_silence_s", self.max_silence_s, "> 0")
        require(self.poses_every_s > 0, "poses_every_s", self.poses_every_s, "> 0")
        require(0 < self.connect_timeout_s <= 60, "connect_timeout_s", self.connect_timeout_s, "0 < s <= 60")


def load_station_config(path: str | Path | None, overrides: Iterable[tuple[str, Any]] = ()) -> StationConfig:
    """The config file (none: the defaults) with dotted overrides applied; ConfigError on any problem."""
    data = read_yaml_file(path, "config file") if path is not None else {}
    try:
        return build(StationConfig, apply_overrides(data, overrides))
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:  # pragma: no cover - build wraps these
        raise ConfigError(str(exc)) from None
