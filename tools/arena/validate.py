"""``kobot-arena validate-steady``: the online steady-state rule against the offline reading, simulated.

For every scenario, method and seed, one simulation (the scenario's duration, its NAS samples);
the online rule (:class:`tools.arena.steady.SteadyDetector`, fed sample by sample as the station
feeds it) gives t_steady, the offline reading (MSER-5) gives its own, and the table says how far
apart they are and how far the moving mean at the online t_steady is from the series' stationary
level.  docs/arena.md quotes its output.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from tools.arena.steady import (
    AGREEMENT,
    TOLERANCE_WINDOWS,
    SteadyRule,
    offline_t_steady,
    online_t_steady,
    steady_level,
)


def parse_seeds(text: str) -> list[int]:
    """``"100..119"`` or ``"1,2,5"``; ValueError otherwise."""
    try:
        if ".." in text:
            a, b = text.split("..")
            seeds = list(range(int(a), int(b) + 1))
        else:
            seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise ValueError(f"--seeds {text!r}: expected A..B or a comma-separated list") from None
    if not seeds or min(seeds) < 0:
        raise ValueError(f"--seeds {text!r}: expected one or more seeds >= 0")
    return seeds


def simulate(job: tuple[str, str, int]) -> dict[str, Any]:
    """One kobot-sim run: its (t, nas) samples and the scenario's sampling."""
    from sim_hal.scenario import load_scenario
    from sim_hal.swarm import Swarm

    scenario_name, method, seed = job
    scenario = load_scenario(scenario_name, [("controller.method", method)])
    swarm = Swarm(scenario, seed)
    swarm.run(scenario.duration)
    return {
        "scenario": scenario_name,
        "method": method,
        "seed": seed,
        "samples": swarm.samples,
        "interval_s": scenario.nas.interval_s,
        "window": scenario.nas.steady_samples,
    }


def compare(run: dict[str, Any], rule: SteadyRule) -> dict[str, Any]:
    """Online against offline for one simulated series."""
    samples = run["samples"]
    window = rule.window or run["window"]
    online = online_t_steady(samples, window, rule.lag, rule.tol)
    offline = offline_t_steady(samples, window)
    level = steady_level(samples)
    at = None
    if online is not None:
        k = next(i for i, (t, _) in enumerate(samples) if t == online)
        at = sum(v for _, v in samples[k - window + 1 : k + 1]) / window
    return {
        "scenario": run["scenario"],
        "method": run["method"],
        "seed": run["seed"],
        "online": online,
        "offline": offline,
        "diff_s": None if online is None or offline is None else online - offline,
        "level": level,
        "level_error": None if at is None else abs(at - level),
        "tolerance_s": [k * window * run["interval_s"] for k in TOLERANCE_WINDOWS],
    }


def validate(
    scenarios: Sequence[str],
    methods: Sequence[str],
    seeds: Sequence[int],
    *,
    lag: int | None = None,
    tol: float | None = None,
    workers: int = 1,
) -> dict[str, Any]:
    """Run the grid and compare (module docstring); ``agrees``: every group meets :data:`AGREEMENT`."""
    base = SteadyRule()
    rule = SteadyRule(base.window, lag if lag is not None else base.lag, tol if tol is not None else base.tol)
    jobs = [(s, m, seed) for s in scenarios for m in methods for seed in seeds]
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            runs = list(pool.map(simulate, jobs))
    else:
        runs = [simulate(j) for j in jobs]
    rows = [compare(r, rule) for r in runs]
    groups = []
    for s in scenarios:
        for m in methods:
            groups.append(_group(f"{s} {m}", [r for r in rows if r["scenario"] == s and r["method"] == m]))
        groups.append(_group(f"{s} (all methods)", [r for r in rows if r["scenario"] == s]))
    everything = _group("all", rows)
    return {
        "rule": {"window": rule.window, "lag": rule.lag, "tol": rule.tol},
        "seeds": [min(seeds), max(seeds)]
        if seeds == list(range(min(seeds), max(seeds) + 1))
        else list(seeds),
        "agreement_required": AGREEMENT,
        "groups": groups,
        "all": everything,
        "agrees": all(g["within"] is not None and g["within"] >= AGREEMENT for g in [*groups, everything]),
        "runs": rows,
    }


def _group(name: str, rows: list[dict[str, Any]]) -> dict[str, Any]:
    diffs = np.array([r["diff_s"] for r in rows if r["diff_s"] is not None], dtype=float)
    errs = np.array([r["level_error"] for r in rows if r["level_error"] is not None], dtype=float)
    lo, hi = rows[0]["tolerance_s"] if rows else (math.nan, math.nan)
    return {
        "name": name,
        "runs": len(rows),
        "never_steady": sum(r["online"] is None for r in rows),
        "diff_median_s": float(np.median(diffs)) if len(diffs) else None,
        "diff_q10_s": float(np.percentile(diffs, 10)) if len(diffs) else None,
        "diff_q90_s": float(np.percentile(diffs, 90)) if len(diffs) else None,
        "within": float(np.sum((diffs >= lo) & (diffs <= hi))) / len(rows) if len(diffs) else None,
        "early": float(np.sum(diffs < lo)) / len(rows) if len(diffs) else None,
        "level_error_median": float(np.median(errs)) if len(errs) else None,
        "level_error_q90": float(np.percentile(errs, 90)) if len(errs) else None,
    }


def format_table(report: dict[str, Any]) -> str:
    """The report as a Markdown table."""
    r = report["rule"]
    lines = [
        f"rule: window {r['window'] or 'nas.steady_samples'} samples, lag {r['lag'] or 'one window'}, "
        f"tol {r['tol']}; seeds {report['seeds']}; agreement required: {report['agreement_required']:.0%} "
        f"of the runs from {TOLERANCE_WINDOWS[0]:g} to {TOLERANCE_WINDOWS[1]:g} windows of the offline "
        "reading",
        "",
        "| runs | online - offline t_steady: median [10 %, 90 %] (s) | within the tolerance | early | "
        "moving mean at online t_steady - stationary level: median, 90 % |",
        "| --- | --- | --- | --- | --- |",
    ]
    for g in [*report["groups"], report["all"]]:

        def f(x: Any, d: int = 0) -> str:
            return "-" if x is None else f"{x:.{d}f}"

        lines.append(
            f"| {g['name']} ({g['runs']}) | {f(g['diff_median_s'])} "
            f"[{f(g['diff_q10_s'])}, {f(g['diff_q90_s'])}] | "
            f"{f(g['within'] * 100 if g['within'] is not None else None)} % | "
            f"{f(g['early'] * 100 if g['early'] is not None else None)} % | "
            f"{f(g['level_error_median'], 3)}, {f(g['level_error_q90'], 3)} |"
        )
    return "\n".join(lines)
