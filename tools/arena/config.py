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

from hal.config import ConfigError, apply_overrides, build, ranged, read_yaml_file, require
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
    hold_s: float = ranged(1.0, 0, 3600, "s")
    #: the run lease sent with START and renewed by every STATUS poll (s): how long the robots go on
    #: running if the station dies
    lease_s: float = ranged(10.0, 0, 3600, "s", lo_open=True, doc="the robots' limit")
    #: STATUS poll period (s)
    poll_s: float = ranged(1.0, 0.1, 60, "s")
    #: how long each link request waits for its reply (s)
    link_timeout_s: float = ranged(0.5, 0, 10, "s", lo_open=True)
    #: before START: how long to read the stream to see every robot's body (s)
    wait_s: float = ranged(3.0, 0, 600, "s")
    #: the run stops (the robots too) after this long without a pose frame (s)
    max_silence_s: float = ranged(30.0, 0, 86400, "s", lo_open=True)
    #: NAS samples at multiples of nas.interval_s on the source's own clock (a rehearsal: the world
    #: server's ground truth samples at those times) instead of counting from the run's start
    align_samples: bool = False
    #: poses.csv: a row per robot every this many source seconds (and at every NAS sample)
    poses_every_s: float = ranged(0.2, 0.001, 3600, "s")
    #: NatNet: how long to wait for the server's answer to NAT_CONNECT (s)
    connect_timeout_s: float = ranged(1.0, 0, 60, "s", lo_open=True)
    #: the steady-state rule (tools/arena/steady.py)
    steady: SteadyRule = field(default_factory=SteadyRule)
    #: the overhead camera's settings (tools/arena/sources/overhead.py, docs/arena.md)
    overhead: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        require(
            self.poll_s < self.lease_s,
            "poll_s",
            self.poll_s,
            "less than lease_s (every poll renews the lease)",
        )


def load_station_config(path: str | Path | None, overrides: Iterable[tuple[str, Any]] = ()) -> StationConfig:
    """The config file (none: the defaults) with dotted overrides applied; ConfigError on any problem."""
    data = read_yaml_file(path, "config file") if path is not None else {}
    try:
        return build(StationConfig, apply_overrides(data, overrides))
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:  # pragma: no cover - build wraps these
        raise ConfigError(str(exc)) from None
