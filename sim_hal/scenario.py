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

from hal.config import ConfigError, apply_overrides, build, parse_yaml, ranged, read_yaml_file, require, show
from hal.robot import KOBOT, RobotSpec
from kobot_agent.params import ControllerParams
from sim_hal.settings import MAX_ROBOTS

PRESETS = ("paper-static", "paper-dynamic", "real-4", "real-6")
#: the largest arena side (m); 1000 robots at the paper's density need 28 x 57 m
MAX_ARENA_M = 100.0
#: the world's neighbour grid (cells of about a robot's reach) may have this many cells (~50 MB)
MAX_GRID_CELLS = 250_000
#: NAS samples a run may take (memory: ~80 MB)
MAX_SAMPLES = 1_000_000


@dataclass(frozen=True)
class ArenaConfig:
    """A rectangle [0, width] x [0, height] (m) walled on all sides."""

    width: float = ranged(2.82, 0.2, MAX_ARENA_M, "m")
    height: float = ranged(5.65, 0.2, MAX_ARENA_M, "m")


#: the cue's Gaussian width s (m) when neither ``cue.sigma_m`` nor ``cue.sigma_fraction`` is given:
#: a physical width, the same on every cue, R_c / 3 on the paper's R_c = 1 m (docs/model.md §2)
CUE_SIGMA_M = 1.0 / 3.0


@dataclass(frozen=True)
class CueConfig:
    """The cue: a circle with a Gaussian intensity profile, optionally moving once.

    I(d) = peak exp(-d^2 / (2 s^2)) for d <= radius, 0 outside.  The width s is given in
    metres (``sigma_m``) or as a fraction of the radius (``sigma_fraction``, s = f R), not
    both; with neither it is :data:`CUE_SIGMA_M`.
    """

    #: the cue's centre (m; inside the arena)
    x: float = ranged(1.41, 0, MAX_ARENA_M, "m")
    y: float = ranged(1.41, 0, MAX_ARENA_M, "m")
    radius: float = ranged(1.0, 0.001, MAX_ARENA_M, "m")
    #: the Gaussian's width s (m): I(d) = 255 exp(-d^2 / (2 s^2)); null: 1/3 m, unless sigma_fraction gives it
    sigma_m: float | None = ranged(None, 0.001, MAX_ARENA_M, "m")
    #: the alternative: the width as a fraction of the radius, s = sigma_fraction * radius
    sigma_fraction: float | None = ranged(None, 0.001, 10)
    peak: float = ranged(255.0, 0, 255, lo_open=True)
    #: where the cue jumps to (null: it never moves; inside the arena)
    move_to: tuple[float, float] | None = ranged(None, 0, MAX_ARENA_M, "m")
    #: when it jumps, as a fraction of the run's duration
    change_at: float = ranged(0.5, 0, 1)

    def __post_init__(self) -> None:
        if self.sigma_m is not None and self.sigma_fraction is not None:
            raise ConfigError(
                f"sigma_m: got {show(self.sigma_m)} and sigma_fraction {show(self.sigma_fraction)}, "
                "expected one of the two widths, not both (set the other to null)"
            )

    @property
    def sigma(self) -> float:
        """The Gaussian's width s (m), whichever key gave it."""
        if self.sigma_fraction is not None:
            return self.sigma_fraction * self.radius
        return CUE_SIGMA_M if self.sigma_m is None else self.sigma_m


@dataclass(frozen=True)
class LandmarkConfig:
    """Markers on the two long walls, ``per_wall`` each, evenly at i / (per_wall + 1)."""

    per_wall: int = ranged(3, 0, 100)


@dataclass(frozen=True)
class SensingConfig:
    """What a robot can perceive (docs/model.md §2)."""

    #: the proximity ring's reach (m)
    r_col: float = ranged(KOBOT.proximity_range_m, 0, 2, "m", lo_open=True)
    #: landmarks are seen up to this distance (m)
    landmark_range: float = ranged(KOBOT.landmark_range_m, 0, MAX_ARENA_M, "m", lo_open=True)
    #: the camera's horizontal field of view (deg)
    fov_deg: float = ranged(KOBOT.camera_hfov_deg, 0, 360, "deg", lo_open=True)
    #: the floor sensor's distance ahead of the robot's centre (m)
    floor_offset: float = ranged(0.03, 0, 0.5, "m")


@dataclass(frozen=True)
class NoiseConfig:
    """Odometry noise (docs/model.md §3): the model and its strength sigma_n (deg).

    ``paper`` and ``independent``: each turn off by U[-sigma_n, sigma_n].  ``drift``:
    per-tick Gaussian wheel slip, sigma_n deg of heading per square-root metre driven.
    """

    model: Literal["paper", "independent", "drift"] = "paper"
    sigma_deg: float = ranged(0.0, 0, 180, "deg")

    @property
    def sigma_rad(self) -> float:
        return math.radians(self.sigma_deg)


@dataclass(frozen=True)
class NasConfig:
    """NAS sampling: every ``interval_s``; steady state = mean of the last ``steady_samples``."""

    interval_s: float = ranged(10.0, 0.001, 1e7, "s")
    steady_samples: int = ranged(100, 1, MAX_SAMPLES)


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
    #: the tick (s)
    dt: float = ranged(0.512, 0.001, 10, "s")
    #: simulated seconds (up to 116 days)
    duration: float = ranged(50000.0, 0, 1e7, "s")
    robots: int = ranged(10, 1, MAX_ROBOTS)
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
        arena, cue = self.arena, self.cue
        inside = f"inside the {arena.width:g} x {arena.height:g} m arena"
        require(cue.x <= arena.width and cue.y <= arena.height, "cue", (cue.x, cue.y), f"a centre {inside}")
        move = cue.move_to
        ok = move is None or (move[0] <= arena.width and move[1] <= arena.height)
        require(ok, "cue.move_to", move, f"a point {inside}")
        reach = 2.0 * self.robot.radius + max(self.sensing.r_col, self.robot.max_speed * self.dt)
        cells = (arena.width / reach + 3) * (arena.height / reach + 3)
        grid = (
            f"at most {MAX_GRID_CELLS} neighbour-grid cells of {reach:.3g} m (2 robot.radius + "
            f"sensing.r_col), not {cells:.0f}: a smaller arena or bigger robots"
        )
        require(cells <= MAX_GRID_CELLS, "arena", (arena.width, arena.height), grid)
        samples = self.duration / max(self.nas.interval_s, self.dt)
        require(
            samples <= MAX_SAMPLES,
            "nas.interval_s",
            self.nas.interval_s,
            f"at most {MAX_SAMPLES} NAS samples over the {self.duration:g} s run (a longer interval)",
        )

    @property
    def change_time(self) -> float | None:
        """When the cue moves, or None for a static run."""
        if self.cue.move_to is None:
            return None
        return self.duration * self.cue.change_at


def preset_data(name: str) -> dict[str, Any]:
    """A shipped preset's YAML as data."""
    if name not in PRESETS:
        raise ConfigError(f"unknown scenario {show(name)} (known: {', '.join(PRESETS)})")
    text = resources.files("sim_hal").joinpath("scenarios", f"{name}.yaml").read_text()
    data = parse_yaml(text, f"scenario {name}") or {}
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
        raise ConfigError(f"unknown scenario {show(name_or_path)} (known: {', '.join(PRESETS)})")
    data = read_yaml_file(name_or_path, "scenario file")
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str) or not base:
        raise ConfigError(
            f"scenario file {show(name_or_path)}: base: expected a preset name or a YAML file,"
            f" got {show(base)}"
        )
    if base not in PRESETS:
        base = str(Path(name_or_path).parent / base)
    key = str(Path(name_or_path).resolve())
    if key in _seen:
        raise ConfigError(f"scenario file {show(name_or_path)}: base: {show(base)} extends itself")
    inherited = scenario_data(base, (*_seen, key))
    inherited.pop("name", None)  # the file is a scenario of its own
    return _merged(inherited, data)


def load_scenario(name_or_path: str, overrides: Iterable[tuple[str, Any]] = ()) -> Scenario:
    """A preset by name (or a YAML file by path, which may extend a preset: ``base: paper-static``),
    with dotted overrides applied."""
    return build(Scenario, apply_overrides(scenario_data(name_or_path), overrides))
