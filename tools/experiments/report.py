"""REPORT.md: per experiment, the paper's values next to the measured ones and a verdict on each claim.

Every claim is judged twice, on the paper's steady NAS and on the tail mean
(claims.py); the report counts the verdicts of each reading and lists the claims on
which the two readings disagree.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hal.robot import KOBOT
from tools.experiments import bootstrap, claims_dynamic, claims_static, grids
from tools.experiments.claims import FLAT, NEAR, READINGS, STEADY, Check, Claim, Reading, Value, values_of
from tools.experiments.grids import Experiment
from tools.experiments.stats import Results

CHECKS: dict[str, Check] = {
    "environment": claims_dynamic.environment,
    "noise": claims_static.noise,
    "sensitivity": claims_dynamic.sensitivity,
    "period": claims_dynamic.period,
    "traces": claims_dynamic.traces,
    "policy": claims_static.policy,
    "real": claims_static.real,
    "late-move": claims_dynamic.late_move,
    "fov": claims_static.fov,
}
#: how a count of each verdict reads: "3 hold", "1 does not hold"
COUNT_TEXT = {
    bootstrap.HOLDS: ("holds", "hold"),
    bootstrap.FAILS: ("does not hold", "do not hold"),
    bootstrap.INCONCLUSIVE: ("inconclusive", "inconclusive"),
    bootstrap.TOO_FEW: ("has too few trials", "have too few trials"),
    bootstrap.NA: ("n/a", "n/a"),
}
VERDICT_TEXT = {
    bootstrap.HOLDS: "holds",
    bootstrap.FAILS: "**does not hold**",
    bootstrap.INCONCLUSIVE: "*inconclusive*",
    bootstrap.TOO_FEW: "too few trials",
    bootstrap.NA: "n/a",
}

Checked = dict[str, dict[Reading, tuple[list[Value], list[Claim]]]]


def _fmt(q: tuple[float, float, float] | str) -> str:
    if isinstance(q, str):
        return q
    if any(math.isnan(x) for x in q):
        return "-"
    return f"{q[1]:.3f} [{q[0]:.3f}, {q[2]:.3f}]"


def _cpu_seconds(results: Results) -> float:
    return sum(r["summary"].get("wall_seconds", 0.0) for r in results.values())


def _duration(seconds: float) -> str:
    if math.isnan(seconds):
        return "?"
    return f"{seconds:.0f} s" if seconds < 600 else f"{seconds / 60:.1f} min"


def _load(load: Sequence[float] | None) -> str:
    return "/".join(f"{x:.2f}" for x in load) if load else "?"


def _beeclust_after(experiments: Sequence[Experiment], results: Results, rd: Reading) -> np.ndarray | None:
    for e in experiments:
        if e.name == "environment":
            return values_of(e, e.select(method="beeclust", noise=0.0)[0], results, rd.after)
    return None


def evaluate(experiments: Sequence[Experiment], results: Results) -> Checked:
    """Per experiment name and reading: (values, claims); the claims of both readings pair up by index."""
    out: Checked = {}
    for e in experiments:
        out[e.name] = {}
        for rd in READINGS:
            if e.name == "sensitivity":
                out[e.name][rd] = claims_dynamic.sensitivity(
                    e, results, rd, _beeclust_after(experiments, results, rd)
                )
            else:
                out[e.name][rd] = CHECKS[e.name](e, results, rd)
    return out


def _numbered(checked: Checked) -> list[tuple[str, str, list[Claim]]]:
    """(label C1.., experiment, [claim per reading]) for every claim, in report order."""
    rows, k = [], 0
    for name, by_reading in checked.items():
        per = [by_reading[rd][1] for rd in READINGS]
        for cl in zip(*per, strict=True):
            k += 1
            rows.append((f"C{k}", name, list(cl)))
    return rows


def _count(rows: list[tuple[str, str, list[Claim]]], i: int) -> str:
    verdicts = [cl[i].verdict for _, _, cl in rows]
    parts = [f"{n} {COUNT_TEXT[v][n != 1]}" for v in COUNT_TEXT if (n := verdicts.count(v))]
    return ", ".join(parts) + f" (of {len(verdicts)})"


def _claim_lines(label: str, cl: list[Claim]) -> list[str]:
    first = cl[0]
    lines = [f"**{label}. {first.text}**. Paper: {first.paper}.", ""]
    readings = list(zip(READINGS, cl, strict=True)) if first.reads_nas else [(None, first)]
    for rd, c in readings:
        head = rd.name if rd is not None else "both readings (reads no steady NAS)"
        tests = "; ".join(t.text() for t in c.tests) or "no data"
        note = ""
        if c.verdict == bootstrap.FAILS:
            note = f" {c.why_not[:1].upper()}{c.why_not[1:]}"
        elif c.verdict == bootstrap.INCONCLUSIVE:
            note = " The interval straddles the threshold: these trials cannot decide."
        elif c.verdict == bootstrap.TOO_FEW:
            note = f" No verdict below {bootstrap.MIN_TRIALS} trials."
        lines.append(f"- {head}: {c.measured}; {tests}: {VERDICT_TEXT[c.verdict]}.{note}")
    return [*lines, ""]


def _presets_fov() -> str:
    fov = {s: grids.preset_fov(s) for s in (grids.STATIC, grids.DYNAMIC, *grids.REAL_SCENARIOS)}
    real = ", ".join(f"{s} {fov[s]:g}" for s in grids.REAL_SCENARIOS)
    pi_camera = KOBOT.camera_hfov_deg
    keep = all(fov[s] == pi_camera for s in grids.REAL_SCENARIOS)
    return (
        f"Camera field of view (`sensing.fov_deg`): paper-static {fov[grids.STATIC]:g} deg, paper-dynamic "
        f"{fov[grids.DYNAMIC]:g} deg (docs/model.md §7.3); {real} deg"
        + (f" (they keep the Pi camera's {pi_camera:g} deg, the real robot's optics)." if keep else ".")
    )


def _header(experiments: Sequence[Experiment], results: Results, meta: dict[str, Any]) -> list[str]:
    trials = sorted({e.trials for e in experiments})
    seeds = sorted({(e.seeds.start, e.seeds.stop - 1) for e in experiments})
    wall = meta.get("wall_s", meta.get("sim_wall_s", math.nan))
    return [
        "# Reproduction report",
        "",
        f"`{meta.get('command', 'kobot-experiments')}` at git {meta.get('git', '?')}, code version "
        f"`{meta.get('code_version', '?')}`: {meta.get('runs', '?')} runs ({meta.get('computed', '?')} "
        f"computed, {meta.get('cached', '?')} from the cache) on {meta.get('workers', '?')} workers; "
        f"wall time {_duration(wall)} (simulations {_duration(meta.get('sim_wall_s', math.nan))}; "
        f"{_duration(_cpu_seconds(results))} of simulation summed over the runs); load average (1/5/15 min) "
        f"{_load(meta.get('load_start'))} at the start, {_load(meta.get('load'))} at the end"
        + ("; **quick mode: shortened runs, the numbers are a smoke test only**" if meta.get("quick") else "")
        + ".",
        "",
        f"**{'/'.join(map(str, trials))} trial{'' if trials == [1] else 's'} per grid point**, seeds "
        + ", ".join(f"{a}..{b}" for a, b in seeds)
        + ". "
        + _presets_fov(),
        "",
    ]


def render(
    experiments: Sequence[Experiment],
    results: Results,
    meta: dict[str, Any],
    figures: Sequence[Path] | dict[Path, str] = (),
) -> str:
    """The report as Markdown."""
    checked = evaluate(experiments, results)
    rows = _numbered(checked)
    disagree = [(lab, cl) for lab, _, cl in rows if cl[0].reads_nas and cl[0].verdict != cl[1].verdict]
    lines = _header(experiments, results, meta)
    paper = [r for r in rows if r[1] not in grids.BEYOND]
    beyond = [r for r in rows if r[1] in grids.BEYOND]
    if paper:
        lines += [f"**The paper's claims: steady NAS {_count(paper, 0)}; tail mean {_count(paper, 1)}.**", ""]
    if beyond:
        apart = " (not counted above)" if paper else ""
        lines += [
            f"Claims beyond the paper{apart}: steady NAS {_count(beyond, 0)}; tail mean {_count(beyond, 1)}.",
            "",
        ]
    lines += [
        "How to read: each claim's line gives the medians over the trials, then the quantity it tests "
        "against a threshold fixed in advance "
        f"('above' is a difference of medians > 0, 'near' within {NEAR} NAS, 'flat' a range of medians of "
        f"at most {FLAT}). The bracket after the quantity is its 95 % bootstrap interval: {bootstrap.N_BOOT} "
        f"resamples (seed {bootstrap.SEED}) of the trials with replacement, the same trial indices in every "
        "condition (trial t has the same seed everywhere) and both halves of a run kept together; the "
        "quantity is recomputed from the resampled medians, and the interval is the bias-corrected "
        "percentile interval (docs/experiments.md). "
        "A claim *holds* when the whole interval satisfies the threshold, *does not hold* when the whole "
        "interval violates it, and is *inconclusive* when the interval straddles it. Every claim about NAS "
        f"is read on the paper's steady NAS ({STEADY.static}: mean of the last 100 samples, a 1000 s "
        "window) and on the tail mean (nas_tail_mean: mean over the second half of the run, or of each "
        "half around the cue move), docs/model.md §7.1.",
        "",
        "| # | claim | steady NAS | tail mean |",
        "| --- | --- | --- | --- |",
    ]
    for lab, name, cl in rows:
        tail = VERDICT_TEXT[cl[1].verdict] if cl[0].reads_nas else "(same)"
        text = cl[0].text + (" *(beyond the paper)*" if name in grids.BEYOND else "")
        lines.append(f"| {lab} | {text} | {VERDICT_TEXT[cl[0].verdict]} | {tail} |")
    lines += [""]
    if disagree:
        lines.append(
            "The two readings disagree on "
            + "; ".join(
                f"{lab} (steady NAS {cl[0].verdict}, tail mean {cl[1].verdict})" for lab, cl in disagree
            )
            + "."
        )
    else:
        lines.append("The two readings agree on every claim.")
    paths = {Path(p).stem: Path(p) for p in figures}
    captions = figures if isinstance(figures, dict) else {}
    by_name = {}
    for lab, name, cl in rows:
        by_name.setdefault(name, []).append((lab, cl))
    for e in experiments:
        lines += ["", f"## {e.title}", ""]
        for fig in (f for f in (e.figure, "fig13_reward") if f in paths):
            if fig == "fig13_reward" and e.name != "traces":
                continue
            path = paths[fig]
            lines += [
                f"![{fig}]({path.name})" if path.suffix != ".pdf" else f"[{fig} (PDF)]({path.name})",
                "",
            ]
            if captions.get(path):
                lines += [f"*{fig}.* {captions[path]}", ""]
        for lab, cl in by_name.get(e.name, []):
            lines += _claim_lines(lab, cl)
        values = [checked[e.name][rd][0] for rd in READINGS]
        if values[0]:
            lines += [
                "| quantity | paper | steady NAS: median [q1, q3] | tail mean: median [q1, q3] |",
                "| --- | --- | --- | --- |",
            ]
            for v, t in zip(*values, strict=True):
                lines.append(
                    f"| {v.quantity} | {v.paper} | {_fmt(v.q)} | {_fmt(t.q) if v.reads_nas else '(same)'} |"
                )
    return "\n".join(lines) + "\n"


def write(
    path: Path,
    experiments: Sequence[Experiment],
    results: Results,
    meta: dict[str, Any],
    figures: Sequence[Path] | dict[Path, str] = (),
    notes: str | None = None,
) -> None:
    """Write REPORT.md (see ``render``), with ``notes`` (Markdown) appended as its last section."""
    text = render(experiments, results, meta, figures)
    if notes:
        text += "\n" + notes.rstrip() + "\n"
    Path(path).write_text(text)
