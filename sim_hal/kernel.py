"""The optional compiled kernel (the C sources in ``simkernel/src``).

``pip install .`` builds ``kobot_simkernel`` where it can (a C compiler and Python's headers;
an optional extension of the project, setup.py), a C extension that steps a swarm's
world exactly as :class:`~sim_hal.swarm.Swarm` does, only faster: kinematics with contact,
walls and the grid (``sim_hal.world``), frames and the ``silent`` checks
(``sim_hal.sensing``), the blocked-time meter, NAS sampling and the fast path's stepping
loop.  It calls back into Python for what stays Python: each controller's ``step`` (the
same pure-Python controller a robot runs, on the same :class:`~hal.frames.SensorFrame`
types) and the world's odometry-noise draws (``OdometryNoise.turn_error`` and ``slip``, in
the same order), so results are bit-identical to the pure-Python simulator
(tests/test_fast_path.py, tests/test_kernel.py).

The Python :class:`~sim_hal.world.World` stays the view every tool reads: each kernel call
first takes the World's and the Swarm's state (so ``World.put`` between steps counts) and
hands its own back before it returns (poses, odometry, the grid, the blocked meter, the
swarm's tick, NAS samples and commands).  A tool that reads the world at chosen times (every
robot's pose at the NAS sample times, say) runs the swarm to each of them (``Swarm.run(t)``):
every call returns with the World up to date, and the controllers are Python objects anyway.

``sim.kernel`` picks the implementation: ``auto`` (the default) uses the kernel when it is
installed and ``sim.exact`` is false; ``python`` never does; ``compiled`` requires it (and
with ``sim.exact`` the kernel steps plainly too).  The wheel ``deploy/fleet`` builds for
robots stays pure Python (``KOBOT_PURE_PYTHON=1``): without the kernel everything works as
before, only slower, and the tools say so once (:func:`notice`).
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING, Any

from hal import commands, frames
from hal.config import ConfigError
from sim_hal import sensing

if TYPE_CHECKING:
    from sim_hal.swarm import Swarm

#: the kernel interface this module speaks (kobot_simkernel.API must match)
API = 1
#: how to get it: it is built with the project when a C compiler and Python's headers are there
INSTALL = "install gcc and python3-dev, then pip install . again"
#: the distribution that carried the kernel before it was built with the project
OLD_DISTRIBUTION = "kobot-simkernel"
_log = logging.getLogger(__name__)
_warned: set[str] = set()


def _module() -> tuple[Any | None, str, bool]:
    """The kernel module, or None, why not and whether an unusable one is installed."""
    try:
        import kobot_simkernel
    except ImportError:
        return None, f"the compiled kernel is not installed ({INSTALL})", False
    found = getattr(kobot_simkernel, "API", None)
    if found != API:
        why = f"the installed compiled kernel speaks API {found}, this simulator {API} ({_reinstall()})"
        return None, why, True
    return kobot_simkernel, "", False


def _reinstall() -> str:
    """The fix for a stale kernel: an old separate distribution is removed first."""
    from importlib import metadata

    try:
        metadata.distribution(OLD_DISTRIBUTION)
    except metadata.PackageNotFoundError:
        return f"reinstall: {INSTALL}"
    return (
        f"an old {OLD_DISTRIBUTION} is installed: pip uninstall {OLD_DISTRIBUTION}, then pip install . again"
    )


def name(swarm: Swarm) -> str:
    """Which implementation steps ``swarm``: ``compiled`` or ``python`` (kobot-sim --json's ``kernel``)."""
    return "python" if swarm.kernel is None else "compiled"


def notice() -> str | None:
    """One line for a tool to print once when runs will step in Python for want of the kernel."""
    module, why, _ = _module()
    if module is not None:
        return None
    return f"{why}: stepping in pure Python (the same results, about 5 times slower)"


def available() -> bool:
    """Whether the compiled kernel is installed and matches this simulator."""
    return _module()[0] is not None


def open_kernel(swarm: Swarm) -> Any | None:
    """The kernel that steps ``swarm`` per its ``sim.kernel`` and ``sim.exact``, or None (Python)."""
    sim = swarm.scenario.sim
    if sim.kernel == "python" or (sim.kernel == "auto" and sim.exact):
        return None
    module, why, stale = _module()
    if module is None:
        if sim.kernel == "compiled":
            raise ConfigError(f"sim.kernel: compiled, but {why}")
        if stale and why not in _warned:  # loud once: a stale build is a surprise, a missing one is not
            _warned.add(why)
            _log.warning("kobot-sim: %s; stepping in Python", why)
        return None
    return module.Kernel(config(swarm))


def config(swarm: Swarm) -> dict[str, Any]:
    """Everything the kernel copies once: the world's constants, objects and callbacks."""
    w, s, sc = swarm.world, swarm.senses, swarm.scenario
    index = {id(lm): k for k, lm in enumerate(w.landmarks)}
    return {
        # world
        "n": w.n,
        "width": w.width,
        "height": w.height,
        "dt": w.dt,
        "radius": w.radius,
        "max_speed": w.max_speed,
        "max_turn": w.max_turn,
        "half_speed": w._half_speed,
        "per_cell": w._per_cell,
        "ny": w._ny,
        "ncells": len(w.cells),
        "block": list(w.block),
        "inner": [bool(b) for b in w.blocks],
        "cue_radius": w.cue.radius,
        "cue_radius2": w.cue.radius2,
        "cue_peak": w.cue.peak,
        "cue_k": w.cue._k,
        "min_ticks": w.blocked._min_ticks,
        "turns_active": w.noise.turns_active,
        "drift_active": w.noise.drift_active,
        "noise": w.noise,
        "world": w,
        "meter": w.blocked,
        # senses
        "r_col": s.r_col,
        "robot_reach2": s.robot_reach2,
        "wall_reach": s.wall_reach,
        "floor_offset": s.floor_offset,
        "half_fov": s.half_fov,
        "lm_range2": s.lm_range2,
        "lm_cell": s._lm_cell,
        "lm_ny": s._lm_ny,
        "lm_cells": [[index[id(lm)] for lm in cand] for cand in s._lm_cells],
        "landmarks": [(lm.marker_id, lm.x, lm.y, lm.nx, lm.ny) for lm in w.landmarks],
        "sector": sensing._SECTOR,
        "tau": sensing.TAU,
        "pi": math.pi,
        "half_pi": sensing._HALF_PI,
        "angles": list(sensing._SENSOR_ANGLES),
        "silent_proximity": commands.SILENT_PROXIMITY,
        "silent_camera": commands.SILENT_CAMERA,
        "silent_floor": commands.SILENT_FLOOR,
        # the frames' types and shared constants (the controller tests some by identity)
        "SensorFrame": frames.SensorFrame,
        "Pose": frames.Pose,
        "ProximityReading": frames.ProximityReading,
        "LandmarkSighting": frames.LandmarkSighting,
        "MotionCommand": commands.MotionCommand,
        "CLEAR": frames.CLEAR,
        "NOTHING": frames.NOTHING,
        "DARK_FLOOR": frames.DARK_FLOOR,
        "NO_LANDMARKS": frames.NO_LANDMARKS,
        "OBSTACLE": frames.Kind.OBSTACLE,
        "ROBOT": frames.Kind.ROBOT,
        "STOP": commands.STOP,
        # swarm
        "swarm": swarm,
        "external": sorted(swarm.external),
        "exact": sc.sim.exact,
        "interval": sc.nas.interval_s,
        "change_time": swarm.change_time,
        "move_to": sc.cue.move_to,
    }
