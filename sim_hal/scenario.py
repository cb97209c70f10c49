"""Scenario configuration: the simulated world's parameters and the shipped presets.

A scenario is one YAML document (``sim_hal/scenarios/NAME.yaml``) that overrides
the defaults below (docs/model.md §2, Table 1) and the controller's (kobot_agent.params).
Every key can be overridden again with dotted ``--set KEY=VALUE``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import yaml

from hal.config import ConfigError, apply_overrides, build, read_yaml_file, require
from hal.robot import KOBOT, RobotSpec
from kobot_agent.params import ControllerParams

PRESETS = ("paper-static", "paper-dynamic", "real-4", "real-6")


@dataclass(frozen=True)
class ArenaConfig:
    """A rectangle [0, width] x [0, height] (m) walled on all sides."""

    width: float = 2.82
    height: float = 5.65

    def __post_init__(self) -> None:
        require(self.width > 0, "width", self.width, "> 0")
        require(self.height > 0, "height", self.height, "> 0")


@dataclass(frozen=True)
class CueConfig:
    """The cue: a circle with a Gaussian intensity profile, optionally moving once."""

    x: float = 1.41
    y: float = 1.41
    radius: float = 1.0
    #: Gaussian width as a fraction of the radius: I(d) = 255 exp(-d^2 / (2 s^2)), s = f R
    sigma_fraction: float = 1.0 / 3.0
    peak: float = 255.0
    #: where the cue jumps to (null: it never moves)
    move_to: tuple[float, float] | None = None
    #: when it jumps, as a fraction of the run's duration
    change_at: float = 0.5

    def __post_init__(self) -> None:
        require(self.radius > 0, "radius", self.radius, "> 0")
        require(self.sigma_fraction > 0, "sigma_fraction", self.sigma_fraction, "> 0")
        require(0 < self.peak <= 255, "peak", self.peak, "0 < peak <= 255")
        require(0 <= self.change_at <= 1, "change_at", self.change_at, "0..1")


@dataclass(frozen=True)
class LandmarkConfig:
    """Markers on the two long walls, ``per_wall`` each, evenly at i / (per_wall + 1)."""

    per_wall: int = 3

    def __post_init__(self) -> None:
        require(self.per_wall >= 0, "per_wall", self.per_wall, ">= 0")


@dataclass(frozen=True)
class SensingConfig:
    """What a robot can perceive (docs/model.md §2)."""

    r_col: float = KOBOT.proximity_range_m
    landmark_range: float = KOBOT.landmark_range_m
    fov_deg: float = KOBOT.camera_hfov_deg
    floor_offset: float = 0.03

    def __post_init__(self) -> None:
        require(self.r_col > 0, "r_col", self.r_col, "> 0")
        require(self.landmark_range > 0, "landmark_range", self.landmark_range, "> 0")
        require(0 < self.fov_deg <= 360, "fov_deg", self.fov_deg, "0 < fov <= 360")
        require(self.floor_offset >= 0, "floor_offset", self.floor_offset, ">= 0")


@dataclass(frozen=True)
class NoiseConfig:
    """Odometry noise (docs/model.md §3): the model and its strength sigma_n (deg).

    ``paper`` and ``independent``: each turn off by U[-sigma_n, sigma_n].  ``drift``:
    per-tick Gaussian wheel slip, sigma_n deg of heading per square-root metre driven.
    """

    model: Literal["paper", "independent", "drift"] = "paper"
    sigma_deg: float = 0.0

    def __post_init__(self) -> None:
        require(0 <= self.sigma_deg <= 180, "sigma_deg", self.sigma_deg, "0..180")

    @property
    def sigma_rad(self) -> float:
        return math.radians(self.sigma_deg)


@dataclass(frozen=True)
class NasConfig:
    """NAS sampling: every ``interval_s``; steady state = mean of the last ``steady_samples``."""

    interval_s: float = 10.0
    steady_samples: int = 100

    def __post_init__(self) -> None:
        require(self.interval_s > 0, "interval_s", self.interval_s, "> 0")
        require(self.steady_samples >= 1, "steady_samples", self.steady_samples, ">= 1")


@dataclass(frozen=True)
class SimConfig:
    """How the simulator steps the world; the results are bit-identical either way."""

    #: plain stepping: sense and step every robot every tick, ignore the controllers'
    #: promises and never skip ahead (several times slower; the fast path is tested against it)
    exact: bool = False
    #: which implementation steps it: ``auto`` (the compiled kernel when it is installed and
    #: ``exact`` is false, else Python), ``python``, or ``compiled`` (required; ``pip install .``
    #: builds it where a C compiler is there); bit-identical results whichever (sim_hal/kernel.py)
    kernel: Literal["auto", "python", "compiled"] = "auto"


@dataclass(frozen=True)
class Scenario:
    """One simulated experiment: the world, the swarm and the controller."""

    name: str = "custom"
    dt: float = 0.512
    duration: float = 50000.0
    robots: int = 10
    arena: ArenaConfig = field(default_factory=ArenaConfig)
    cue: CueConfig = field(default_factory=CueConfig)
    landmarks: LandmarkConfig = field(default_factory=LandmarkConfig)
    robot: RobotSpec = field(default_factory=RobotSpec)
    sensing: SensingConfig = field(default_factory=SensingConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    nas: NasConfig = field(default_factory=NasConfig)
    controller: ControllerParams = field(default_factory=ControllerParams)
    sim: SimConfig = field(default_factory=SimConfig)

    def __post_init__(self) -> None:
        require(self.dt > 0, "dt", self.dt, "> 0")
        require(self.duration >= 0, "duration", self.duration, ">= 0")
        require(self.robots >= 1, "robots", self.robots, ">= 1")

    @property
    def change_time(self) -> float | None:
        """When the cue moves, or None for a static run."""
        if self.cue.move_to is None:
            return None
        return self.duration * self.cue.change_at


def preset_data(name: str) -> dict[str, Any]:
    """A shipped preset's YAML as data."""
    if name not in PRESETS:
        raise ConfigError(f"unknown scenario {name!r} (known: {', '.join(PRESETS)})")
    text = resources.files("sim_hal").joinpath("scenarios", f"{name}.yaml").read_text()
    data = yaml.safe_load(text) or {}
    data.setdefault("name", name)
    return data


def _merged(base: dict[str, Any], data: dict[str, Any]) -> dict[str, Any]:
    """``data`` over ``base``, section by section (a key ``data`` sets wins; the rest is the base's)."""
    out = dict(base)
    for key, value in data.items():
        out[key] = (
            _merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
        )
    return out


def scenario_data(name_or_path: str, _seen: tuple[str, ...] = ()) -> dict[str, Any]:
    """A scenario as data: a preset, or a YAML file, which may extend a preset or another file
    with ``base: NAME`` (a file's path relative to it); its keys then override the base's."""
    if name_or_path in PRESETS:
        return preset_data(name_or_path)
    if not name_or_path.endswith((".yaml", ".yml")):
        raise ConfigError(f"unknown scenario {name_or_path!r} (known: {', '.join(PRESETS)})")
    data = read_yaml_file(name_or_path, "scenario file")
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str) or not base:
        raise ConfigError(
            f"scenario file {name_or_path!r}: base: expected a preset name or a YAML file, got {base!r}"
        )
    if base not in PRESETS:
        base = str(Path(name_or_path).parent / base)
    key = str(Path(name_or_path).resolve())
    if key in _seen:
        raise ConfigError(f"scenario file {name_or_path!r}: base: {base!r} extends itself")
    inherited = scenario_data(base, (*_seen, key))
    inherited.pop("name", None)  # the file is a scenario of its own
    return _merged(inherited, data)


def load_scenario(name_or_path: str, overrides: Iterable[tuple[str, Any]] = ()) -> Scenario:
    """A preset by name (or a YAML file by path, which may extend a preset: ``base: paper-static``),
    with dotted overrides applied."""
    return build(Scenario, apply_overrides(scenario_data(name_or_path), overrides))
