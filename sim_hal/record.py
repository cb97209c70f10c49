"""Watching a run from outside: true poses and behaviour states at chosen times.

The recorder never touches the stepping.  It drives the run in chunks with ``Swarm.run(t)`` (which
runs until the absolute simulated time ``t`` and continues the run when called again) and, between
chunks, reads only public accessors: ``world.xs``, ``ys``, ``ths``, ``world.nas()``, the cue's
position and each controller's ``state``.  So a recorded run is the same run as an unrecorded
one (same seed, same summary).

- :func:`record`: run a swarm to a time and keep a :class:`Recording` (the notebook's call);
- :func:`run_observed`: run a swarm and feed :class:`Sample` s to observers, each at its own
  times (a :class:`Recording` in memory, a :class:`TrajectoryCsv` streamed to a file).

A sample asked for at time ``t`` is taken at the first tick at or after ``t`` (the time it holds
is that tick's), as the swarm's own NAS samples are; docs/python-api.md has the CSV format.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from hal.cliutil import csv_line
from kobot_agent.controller import State
from sim_hal.swarm import Swarm

#: the trajectory CSV's columns: time (s), robot index, true pose (m, m, rad), behaviour state
TRAJECTORY_COLUMNS = ("t", "robot", "x", "y", "theta", "state")
#: the controller's behaviour states (docs/controller.md), in the order the legend shows them
STATES = tuple(s.name for s in State)


@dataclass(frozen=True)
class Sample:
    """The swarm at one moment, as an outside observer sees it (simulation ground truth)."""

    t: float  #: simulated time (s)
    nas: float  #: normalized aggregation size (docs/model.md §7)
    cue: tuple[float, float]  #: the cue's centre (m); it moves in dynamic scenarios
    x: tuple[float, ...]  #: true positions (m), one per robot
    y: tuple[float, ...]
    theta: tuple[float, ...]  #: true headings (rad)
    state: tuple[str, ...]  #: each robot's behaviour state by name (:data:`STATES`)


def observe(swarm: Swarm) -> Sample:
    """The swarm now (at ``swarm.t``), read through its public accessors only."""
    world = swarm.world
    return Sample(
        t=swarm.t,
        nas=float(world.nas()),
        cue=(float(world.cue.x), float(world.cue.y)),
        x=tuple(float(v) for v in world.xs),
        y=tuple(float(v) for v in world.ys),
        theta=tuple(float(v) for v in world.ths),
        state=tuple(_state_name(c.state) for c in swarm.controllers),
    )


def _state_name(state: Any) -> str:
    return getattr(state, "name", str(state))


def times_between(start: float, end: float, every: float) -> list[float]:
    """``start``, ``start + every``, ... up to ``end`` (included when it falls on the grid)."""
    count = math.floor((end - start) / every + 1e-9)
    return [start + k * every for k in range(count + 1)]


class Observer(Protocol):
    """Something that wants a :class:`Sample` at each of its ``times`` (ascending, simulated s)."""

    times: Sequence[float]

    def add(self, sample: Sample) -> None: ...


class Recording:
    """Samples kept in memory; the series as numpy arrays (rows: samples, columns: robots)."""

    def __init__(self, times: Sequence[float]) -> None:
        self.times = list(times)
        self.samples: list[Sample] = []

    def add(self, sample: Sample) -> None:
        self.samples.append(sample)

    @property
    def t(self) -> np.ndarray:
        """Sample times (s), shape (samples,)."""
        return np.array([s.t for s in self.samples], dtype=float)

    @property
    def nas(self) -> np.ndarray:
        """NAS at each sample, shape (samples,)."""
        return np.array([s.nas for s in self.samples], dtype=float)

    @property
    def x(self) -> np.ndarray:
        """True x (m), shape (samples, robots)."""
        return self._stack("x")

    @property
    def y(self) -> np.ndarray:
        """True y (m), shape (samples, robots)."""
        return self._stack("y")

    @property
    def theta(self) -> np.ndarray:
        """True heading (rad), shape (samples, robots)."""
        return self._stack("theta")

    @property
    def state(self) -> np.ndarray:
        """Behaviour state names, shape (samples, robots)."""
        return np.array([s.state for s in self.samples], dtype=str).reshape(len(self.samples), -1)

    def _stack(self, name: str) -> np.ndarray:
        return np.array([getattr(s, name) for s in self.samples], dtype=float).reshape(len(self.samples), -1)

    def rows(self) -> Iterable[tuple[Any, ...]]:
        """The trajectory CSV's rows (:data:`TRAJECTORY_COLUMNS`), sample by sample, robot by robot."""
        for sample in self.samples:
            yield from sample_rows(sample)

    def to_dataframe(self) -> Any:
        """The trajectory CSV's table as a pandas DataFrame (``t, robot, x, y, theta, state``, one row
        per robot per sample, full precision).  pandas is not a dependency: ``ImportError`` with the
        fix when it is not installed."""
        return dataframe(list(self.rows()), TRAJECTORY_COLUMNS)

    def write_csv(self, path: str | os.PathLike[str]) -> None:
        """Write the samples as a trajectory CSV (header and one row per robot per sample)."""
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(",".join(TRAJECTORY_COLUMNS) + "\n")
            fh.writelines(csv_line(TRAJECTORY_COLUMNS, row) for row in self.rows())


def dataframe(rows: Sequence[Any], columns: Sequence[str]) -> Any:
    """``rows`` (tuples or mappings) as a pandas DataFrame with these columns; pandas is imported
    only here, and its absence is one clear ``ImportError`` naming the fix."""
    try:
        import pandas as pd
    except ImportError:
        raise ImportError("pandas is not installed (to_dataframe needs it): pip install pandas") from None
    return pd.DataFrame.from_records(list(rows), columns=list(columns))


def sample_rows(sample: Sample) -> Iterable[tuple[Any, ...]]:
    """One trajectory CSV row per robot of ``sample``."""
    for i, row in enumerate(zip(sample.x, sample.y, sample.theta, sample.state, strict=True)):
        yield (sample.t, i, *row)


class TrajectoryCsv:
    """The trajectory CSV written as the run goes (memory stays flat on long runs).

    Use it as a context manager around the run: the header is written on entry and the file is
    closed (with every row taken so far) on exit, even when the run is interrupted.
    """

    def __init__(self, path: str | os.PathLike[str], times: Sequence[float]) -> None:
        self.path = path
        self.times = list(times)
        self.rows = 0
        self._fh: Any = None

    def __enter__(self) -> TrajectoryCsv:
        self._fh = open(self.path, "w", encoding="utf-8")  # closed in __exit__
        self._fh.write(",".join(TRAJECTORY_COLUMNS) + "\n")
        return self

    def __exit__(self, *exc: object) -> None:
        self._fh.close()

    def add(self, sample: Sample) -> None:
        lines = [csv_line(TRAJECTORY_COLUMNS, row) for row in sample_rows(sample)]
        self._fh.writelines(lines)
        self.rows += len(lines)


def run_observed(
    swarm: Swarm,
    until: float,
    observers: Sequence[Observer] = (),
    progress: Callable[[float], None] | None = None,
) -> None:
    """Run ``swarm`` until simulated time ``until``, giving each observer a sample at its times.

    A time whose first tick is already past is skipped, one after ``until`` too (the run is never
    extended); a fresh swarm's ``0`` is its start.  ``progress(t)``, as for ``Swarm.run``, is
    called at most once a wall second, and at the end.
    """
    wanted: dict[float, list[Observer]] = {}
    for obs in observers:
        for t in obs.times:
            if t <= until and swarm.tick_at(t) >= swarm.ticks:  # its first tick is not yet past
                wanted.setdefault(float(t), []).append(obs)
    last = [-math.inf]

    def throttled(t: float) -> None:
        now = time.monotonic()
        if progress is not None and (now - last[0] >= 1.0 or t >= until):
            last[0] = now
            progress(t)

    for t in sorted(wanted):
        swarm.run(t, throttled)
        sample = observe(swarm)
        for obs in wanted[t]:
            obs.add(sample)
    swarm.run(until, throttled)


def record(swarm: Swarm, until: float, every: float | None = None, start: float = 0.0) -> Recording:
    """Run ``swarm`` until ``until`` s, keeping a sample every ``every`` s from ``start`` on.

    ``every`` defaults to the scenario's NAS interval (``nas.interval_s``, 10 s in the presets),
    so the samples line up with ``swarm.samples``.  Call again with a later ``until`` to go on: the
    new recording starts with the sample the last one ended on.
    """
    every = swarm.scenario.nas.interval_s if every is None else every
    if not (math.isfinite(every) and every > 0):
        raise ValueError(f"every: got {every}, expected a number > 0")
    recording = Recording(times_between(start, until, every))
    run_observed(swarm, until, [recording])
    return recording
