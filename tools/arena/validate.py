"""``kobot-arena validate-steady``: the online steady-state rule on simulated runs, judged by what it costs.

For every scenario, method and seed, one simulation of the scenario's full duration T (its NAS
samples).  Each phase of it (the whole run; a dynamic scenario's before and after the cue's move)
is fed sample by sample to the rule as the station feeds it (:meth:`SteadyRule.detector`, the
planned duration being the scenario's), and judged as docs/arena.md "Steady state" says: the
shortfall S - M(t_stop) of the steady NAS read at the rule's stop against the run's own (the last
window of the phase), within when the rule fires before the phase's end and the shortfall is at
most ``WITHIN_SPREADS`` times s, the spread of one window's reading within a settled run of the
same scenario and method (:func:`tools.arena.steady.window_spread`).  The table also gives the
bias (median shortfall with a 90 % bootstrap interval), the cost |S - M|, when the rule stops as a
fraction of the phase, and its lateness against the offline MSER-5 reading.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from typing import Any

import numpy as np

from tools.arena.steady import (
    AGREEMENT,
    WITHIN_SPREADS,
    SteadyRule,
    offline_t_steady,
    pooled_spread,
    window_means,
)

#: the method names validate-steady takes: the controller's, and RLA with a given epsilon schedule
METHODS: dict[str, list[tuple[str, Any]]] = {
    "beeclust": [("controller.method", "beeclust")],
    "lba": [("controller.method", "lba")],
    "rla": [("controller.method", "rla")],  # the scenario's own schedule
    "rla-cyclical": [("controller.method", "rla"), ("controller.rla.schedule", "cyclical")],
    "rla-vdbe": [("controller.method", "rla"), ("controller.rla.schedule", "vdbe")],
}
BOOTSTRAP = 2000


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


def parse_methods(text: str) -> list[str]:
    """``"beeclust,rla-vdbe"``: names of :data:`METHODS`; ValueError otherwise."""
    methods = [m.strip() for m in text.split(",") if m.strip()]
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise ValueError(f"--methods {text!r}: expected some of {', '.join(METHODS)}")
    return methods


def simulate(job: tuple[str, str, int]) -> dict[str, Any]:
    """One kobot-sim run: its (t, nas) samples, the scenario's sampling and its phases."""
    from sim_hal.scenario import load_scenario
    from sim_hal.swarm import Swarm

    scenario_name, method, seed = job
    scenario = load_scenario(scenario_name, METHODS[method])
    swarm = Swarm(scenario, seed)
    swarm.run(scenario.duration)
    change = scenario.change_time
    if change is None:
        phases = [("", 0.0, float(scenario.duration))]
    else:
        phases = [("before the move", 0.0, change), ("after the move", change, float(scenario.duration))]
    return {
        "scenario": scenario_name,
        "method": method,
        "seed": seed,
        "samples": [(float(t), float(v)) for t, v in swarm.samples],
        "window": scenario.nas.steady_samples,
        "phases": phases,
    }


def judge_phase(
    samples: Sequence[tuple[float, float]], window: int, rule: SteadyRule, start: float, end: float
) -> dict[str, Any]:
    """The rule over one phase's samples (``start`` < t <= ``end``), as the station runs it."""
    phase = [(t, v) for t, v in samples if start < t <= end]
    values = [v for _, v in phase]
    detector = rule.detector(window, start, end - start)
    k_stop = next((k for k, (t, v) in enumerate(phase) if detector.add(t, v)), None)
    w = detector.window
    final = math.fsum(values[-w:]) / w if len(values) >= w else math.nan
    at = detector.level if k_stop is not None else None
    offline = offline_t_steady(phase, w)
    online = phase[k_stop][0] if k_stop is not None else None
    return {
        "online": online,
        "offline": offline,
        "late_s": None if online is None or offline is None else online - offline,
        "stop_fraction": None if online is None else (online - start) / (end - start),
        "nas_final": final,
        "nas_at_stop": at,
        "shortfall": None if at is None else final - at,
        "window_means": window_means(values, w),
    }


def validate(
    scenarios: Sequence[str],
    methods: Sequence[str],
    seeds: Sequence[int],
    *,
    rule: SteadyRule | None = None,
    workers: int = 1,
) -> dict[str, Any]:
    """Run the grid and judge it (module docstring); ``agrees``: every group meets :data:`AGREEMENT`."""
    rule = rule or SteadyRule()
    jobs = [(s, m, seed) for s in scenarios for m in methods for seed in seeds]
    one = partial(_simulated_rows, rule=rule)
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            rows = [row for rs in pool.map(one, jobs, chunksize=4) for row in rs]
    else:
        rows = [row for job in jobs for row in one(job)]
    return report(rows, rule, seeds)


def judge(runs: Sequence[dict[str, Any]], rule: SteadyRule, seeds: Sequence[int]) -> dict[str, Any]:
    """The rule over simulated runs already in hand (:func:`simulate`'s)."""
    return report([row for run in runs for row in _rows(run, rule)], rule, seeds)


def _simulated_rows(job: tuple[str, str, int], rule: SteadyRule) -> list[dict[str, Any]]:
    return _rows(simulate(job), rule)


def _rows(run: dict[str, Any], rule: SteadyRule) -> list[dict[str, Any]]:
    rows = []
    for name, start, end in run["phases"]:
        row = judge_phase(run["samples"], run["window"], rule, start, end)
        row.update(scenario=run["scenario"], method=run["method"], seed=run["seed"], phase=name)
        rows.append(row)
    return rows


def report(rows: list[dict[str, Any]], rule: SteadyRule, seeds: Sequence[int]) -> dict[str, Any]:
    """Rows of :func:`judge_phase` grouped by scenario, phase and method, and the verdict."""
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    groups = []
    for s in scenarios:
        for phase in dict.fromkeys(r["phase"] for r in rows if r["scenario"] == s):
            for m in methods:
                name = " ".join(x for x in (s, m, phase and f"({phase})") if x)
                mine = [r for r in rows if (r["scenario"], r["method"], r["phase"]) == (s, m, phase)]
                groups.append(_group(name, mine))
    for r in rows:
        del r["window_means"]
    return {
        "rule": {"window": rule.window, "lag": rule.lag, "tol": rule.tol, "min_fraction": rule.min_fraction},
        "seeds": [min(seeds), max(seeds)]
        if list(seeds) == list(range(min(seeds), max(seeds) + 1))
        else list(seeds),
        "agreement_required": AGREEMENT,
        "within_spreads": WITHIN_SPREADS,
        "groups": groups,
        "agrees": all(g["within"] >= AGREEMENT for g in groups),
        "runs": rows,
    }


def _group(name: str, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """One scenario, method and phase: s from its runs, then each run within or not."""
    spread = pooled_spread([r["window_means"] for r in rows])
    bound = WITHIN_SPREADS * spread
    short = np.array([r["shortfall"] for r in rows if r["shortfall"] is not None], dtype=float)
    late = np.array([r["late_s"] for r in rows if r["late_s"] is not None], dtype=float)
    frac = np.array([r["stop_fraction"] for r in rows if r["stop_fraction"] is not None], dtype=float)
    for r in rows:
        r["within"] = r["shortfall"] is not None and r["shortfall"] <= bound
    n = len(rows)
    out: dict[str, Any] = {
        "name": name,
        "runs": n,
        "spread": spread,
        "within": sum(r["within"] for r in rows) / n if n else math.nan,
        "early": float(np.sum(short > bound)) / n if n else math.nan,
        "never": sum(r["online"] is None for r in rows) / n if n else math.nan,
    }
    if len(short):
        rng = np.random.default_rng(0)
        boot = np.median(rng.choice(short, (BOOTSTRAP, len(short))), axis=1)
        out.update(
            shortfall_median=float(np.median(short)),
            shortfall_ci90=[float(np.percentile(boot, 5)), float(np.percentile(boot, 95))],
            cost_median=float(np.median(np.abs(short))),
            cost_q90=float(np.percentile(np.abs(short), 90)),
            stop_fraction_median=float(np.median(frac)),
            stop_fraction_max=float(np.max(frac)),
        )
    if len(late):
        out.update(late_median_s=float(np.median(late)), late_max_s=float(np.max(late)))
    return out


def format_table(report: dict[str, Any]) -> str:
    """The report as a Markdown table."""
    r = report["rule"]
    lines = [
        f"rule: window {r['window'] or 'nas.steady_samples'} samples, lag {r['lag'] or 'one window'}, "
        f"tol {r['tol']}, not before {r['min_fraction']:g} of the phase; seeds {report['seeds']}; "
        f"within: fired with a shortfall <= {report['within_spreads']:g} s, required in "
        f"{report['agreement_required']:.0%} of every group's runs",
        "",
        "| runs | s | within | early | never | shortfall: median [90 % CI] | cost: median, 90 % | "
        "stop / T: median, max | late vs MSER-5: median, max (s) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]

    def f(x: Any, d: int = 0) -> str:
        return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{d}f}"

    for g in report["groups"]:
        ci = g.get("shortfall_ci90") or [None, None]
        lines.append(
            f"| {g['name']} ({g['runs']}) | {f(g['spread'], 3)} | {f(g['within'] * 100)} % | "
            f"{f(g['early'] * 100)} % | {f(g['never'] * 100)} % | "
            f"{f(g.get('shortfall_median'), 3)} [{f(ci[0], 3)}, {f(ci[1], 3)}] | "
            f"{f(g.get('cost_median'), 3)}, {f(g.get('cost_q90'), 3)} | "
            f"{f(g.get('stop_fraction_median'), 2)}, {f(g.get('stop_fraction_max'), 2)} | "
            f"{f(g.get('late_median_s'))}, {f(g.get('late_max_s'))} |"
        )
    return "\n".join(lines)
