"""One simulation, run in a worker: returns a small JSON-able result, never simulator objects.

The result carries what any figure or the report needs: the summary, the NAS
series in 500 s windows (the paper's smoothing), and for RLA the epsilon and reward
statistics around the cue move, one robot's epsilon trace and the Q-table averaged
over robots (the policy figure).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from tools.experiments.grids import Run

#: bump when the shape or meaning of a result changes: it is part of the cache key
RESULT_VERSION = 3
WINDOW_S = 500.0
MAX_TRACE_POINTS = 2000


def simulate(run: Run) -> dict[str, Any]:
    """Run one seeded simulation and reduce it to a result dict."""
    from sim_hal.scenario import load_scenario
    from sim_hal.swarm import Swarm

    scenario = load_scenario(run.scenario, [*run.overrides, ("duration", run.duration)])
    start = time.monotonic()
    swarm = Swarm(scenario, run.seed, trace=True)
    change = swarm.change_time
    at_move = None
    if change is not None and scenario.controller.method == "rla":
        swarm.run(change)  # up to the tick before the cue moves: how much was learned by then
        at_move = _at_move(swarm)
    swarm.run(scenario.duration)
    summary = swarm.summary()
    summary["wall_seconds"] = time.monotonic() - start
    t, v = _windows(swarm.samples, WINDOW_S)
    out: dict[str, Any] = {
        "summary": summary,
        "change_time": change,
        "nas": {"t": t, "v": v},
        "world": swarm.world_description(),
    }
    if scenario.controller.method == "rla":
        out["rla"] = _rla_result(swarm, change, scenario.duration)
        if at_move is not None:
            out["rla"]["at_move"] = at_move
    return out


def _at_move(swarm: Any) -> dict[str, float]:
    """Right before the cue moves: updates per (robot, state) so far and each one's epsilon.

    An update is a finished action with a reward (a robot met on the way gives none), as the
    robot's recorder saw it; epsilon is what RLA's schedule gives each state at that moment.
    """
    ids = swarm.controller_params.landmark_ids
    updates, eps = [], []
    for c, rec in zip(swarm.controllers, swarm.recorders, strict=True):
        counts = dict.fromkeys(ids, 0)
        for row in rec.rows or ():
            if not math.isnan(row.reward):
                counts[row.landmark] += 1
        updates += counts.values()
        eps += [c.method.epsilon(k) for k in range(len(ids))]
    q1, q2, q3 = (float(x) for x in np.percentile(updates, [25, 50, 75]))
    return {
        "updates_q1": q1,
        "updates_median": q2,
        "updates_q3": q3,
        "updates_mean": float(np.mean(updates)),
        "eps_mean": float(np.mean(eps)),
        "eps_median": float(np.median(eps)),
    }


def _windows(samples: list[tuple[float, float]], width: float) -> tuple[list[float], list[float | None]]:
    """Means of ``samples`` in consecutive windows [k w, (k + 1) w); window start times."""
    sums: dict[int, list[float]] = {}
    for t, v in samples:
        acc = sums.setdefault(int(t // width), [0.0, 0.0])
        acc[0] += v
        acc[1] += 1
    keys = sorted(sums)
    return [k * width for k in keys], [sums[k][0] / sums[k][1] for k in keys]


def _rla_result(swarm: Any, change: float | None, duration: float) -> dict[str, Any]:
    """Epsilon and reward around the move (from the recorded actions), robot 0's epsilon trace and
    the Q-table averaged over the robots' learning states."""
    split = change if change is not None else math.inf
    eps = {"before": [], "after": []}
    rew = {"before": [], "after": []}
    bins: dict[int, list[float]] = {}
    for rec in swarm.recorders:
        for row in rec.rows or ():
            half = "before" if row.t < split else "after"
            eps[half].append(row.epsilon)
            if not math.isnan(row.reward):
                rew[half].append(row.reward)
                acc = bins.setdefault(int(row.t // WINDOW_S), [0.0, 0.0])
                acc[0] += row.reward
                acc[1] += 1
    n_windows = math.ceil(duration / WINDOW_S)
    reward_t = [k * WINDOW_S for k in range(n_windows)]
    reward_v = [bins[k][0] / bins[k][1] if k in bins else None for k in range(n_windows)]
    trace0 = swarm.recorders[0].rows or []
    step = max(1, math.ceil(len(trace0) / MAX_TRACE_POINTS))
    picked = trace0[::step]
    states = [c.method.learning_state() for c in swarm.controllers]
    row_of = {marker: k for k, marker in enumerate(states[0].landmark_ids)}
    rows, cols = len(states[0].q), len(states[0].actions)
    q_mean = [[sum(s.q[i][j] for s in states) / len(states) for j in range(cols)] for i in range(rows)]
    return {
        "eps_before": _mean(eps["before"]),
        "eps_after": _mean(eps["after"]),
        "reward_before": _mean(rew["before"]),
        "reward_after": _mean(rew["after"]),
        "reward": {
            "t": reward_t,
            "v": reward_v,
            "n": [int(bins[k][1]) if k in bins else 0 for k in range(n_windows)],
        },
        "robot0_eps": {
            "t": [p.t for p in picked],
            "row": [row_of[p.landmark] for p in picked],
            "eps": [p.epsilon for p in picked],
        },
        "q_mean": q_mean,
        "actions": [list(a) for a in states[0].actions],
        "landmark_ids": list(states[0].landmark_ids),
    }


def _mean(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None
