"""What a simulated run's folder says about how it was made (hal/rundir.py does the writing).

:func:`code_version` hashes the sources that compute a run (the controller, the HAL, the
simulator, the kernel's C sources and installed method plugins): the experiments' cache keys
use it, and every ``--out`` folder names it.  :func:`describe_run` writes a run's
``run.yaml`` and ``scenario.yaml`` (the resolved scenario and controller config, loadable
again with ``--scenario``); :func:`parameters` is every parameter that differs from the
built-in defaults, which ``summary.json`` lists.  kobot-sim, kobot-hil and anything that runs
a :class:`~sim_hal.swarm.Swarm` for a user (a server) call these.
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hal import rundir
from hal.config import to_dict
from sim_hal.scenario import Scenario

ROOT = Path(__file__).resolve().parents[1]
CODE_PACKAGES = ("kobot_agent", "hal", "sim_hal", "simkernel")  # simkernel: the compiled kernel's C
#: generated or shipped beside the code, not what computes a run
SKIP = {"__pycache__", "build", "firmware_src", "deploy_files"}
SCENARIO_FILE = "scenario.yaml"


@functools.cache
def code_version(root: Path = ROOT) -> str:
    """SHA-256 (first 16 hex) of every .py, .yaml, .c and .h file under kobot_agent/, hal/,
    sim_hal/ and simkernel/ (the kernel computes the runs when installed), and of every installed
    method plugin's sources (an edited plugin invalidates its runs)."""
    from kobot_agent.methods.registry import plugin_sources

    h = hashlib.sha256()
    for pkg in CODE_PACKAGES:
        for path in sorted((root / pkg).rglob("*")):
            if path.suffix in (".py", ".yaml", ".c", ".h") and not SKIP & set(path.relative_to(root).parts):
                h.update(str(path.relative_to(root)).encode() + b"\0")
                h.update(path.read_bytes() + b"\0")
    for path in plugin_sources():
        h.update(b"plugin:" + path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def parameters(scenario: Scenario) -> dict[str, Any]:
    """Every parameter (dotted key) whose value differs from the built-in defaults, the preset's
    own settings included: with the code version, the whole configuration of a run."""
    diff = rundir.differences(to_dict(scenario), to_dict(Scenario()))
    diff.pop("name", None)
    return diff


def describe_run(
    out: Path,
    scenario: Scenario,
    *,
    prog: str,
    argv: Sequence[str] | None,
    kernel: str,
    seed: int,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """``out/run.yaml`` (command, version, commit, code version, kernel, seed) and
    ``out/scenario.yaml`` (the resolved scenario with its controller config)."""
    return rundir.describe(
        out,
        prog=prog,
        argv=argv,
        code_version=code_version(),
        kernel=kernel,
        extra={"seed": seed, "scenario": scenario.name, **(extra or {})},
        files={SCENARIO_FILE: to_dict(scenario)},
    )
