"""REPORT.md: per experiment, the paper's values next to the measured ones and whether each claim holds."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tools.experiments import claims
from tools.experiments.grids import Experiment
from tools.experiments.stats import Results, scalar, summary_field

MARK = {True: "yes", False: "**no**", None: "n/a"}


def _fmt(q: tuple[float, float, float] | str) -> str:
    if isinstance(q, str):
        return q
    if any(math.isnan(x) for x in q):
        return "-"
    return f"{q[1]:.3f} [{q[0]:.3f}, {q[2]:.3f}]"


def _cpu_minutes(results: Results) -> float:
    return sum(r["summary"].get("wall_seconds", 0.0) for r in results.values()) / 60


def _load(meta: dict[str, Any]) -> str:
    load = meta.get("load")
    return "/".join(f"{x:.2f}" for x in load) + " (1/5/15 min) at the end" if load else "?"


def _beeclust_after(experiments: Sequence[Experiment], results: Results) -> float | None:
    for e in experiments:
        if e.name == "environment":
            c = e.select(method="beeclust", noise=0.0)[0]
            return scalar(e, c, results, summary_field("nas_steady_after_change"))[1]
    return None


def evaluate(experiments: Sequence[Experiment], results: Results) -> dict[str, tuple[list, list]]:
    """Per experiment name: (values, claims)."""
    out = {}
    for e in experiments:
        if e.name == "sensitivity":
            out[e.name] = claims.sensitivity(e, results, _beeclust_after(experiments, results))
        else:
            out[e.name] = claims.CHECKS[e.name](e, results)
    return out


def render(
    experiments: Sequence[Experiment],
    results: Results,
    meta: dict[str, Any],
    figures: Sequence[Path] = (),
) -> str:
    """The report as Markdown."""
    checked = evaluate(experiments, results)
    all_claims = [c for _, cl in checked.values() for c in cl]
    held = sum(c.holds is True for c in all_claims)
    failed = [c for c in all_claims if c.holds is False]
    lines = [
        "# Reproduction report",
        "",
        f"`{meta.get('command', 'kobot-experiments')}`: {meta.get('runs', '?')} runs "
        f"({meta.get('computed', '?')} computed, {meta.get('cached', '?')} from the cache) on "
        f"{meta.get('workers', '?')} workers; "
        f"simulation wall time of this invocation {meta.get('sim_wall_s', math.nan) / 60:.1f} min, "
        f"simulation time summed over the runs {_cpu_minutes(results):.1f} min; "
        f"code version `{meta.get('code_version', '?')}` (git {meta.get('git', '?')}); "
        f"load average {_load(meta)}"
        + ("; **quick mode: shortened runs, the numbers are a smoke test only**" if meta.get("quick") else "")
        + ".",
        "",
        f"**{held} of {len(all_claims)} claims hold**"
        + (f"; not holding: {'; '.join(c.text for c in failed)}." if failed else "."),
        "",
        "Medians over the trials, quartiles in brackets. Reading of the qualitative claims: "
        f"'near' is within {claims.NEAR} NAS, 'flat' is a range of medians of at most {claims.FLAT}.",
    ]
    names = {p.stem for p in figures}
    for e in experiments:
        values, cl = checked[e.name]
        lines += ["", f"## {e.title}", ""]
        for fig in (f for f in (e.figure, "fig13_reward") if f in names):
            if fig == "fig13_reward" and e.name != "traces":
                continue
            lines += [f"![{fig}]({fig}.png)", ""]
        lines += ["| claim | paper | measured | holds |", "| --- | --- | --- | --- |"]
        lines += [f"| {c.text} | {c.paper} | {c.measured} | {MARK[c.holds]} |" for c in cl]
        lines += [""] + [f"- Does not hold: {c.text}: {c.why_not}" for c in cl if c.holds is False]
        if values:
            lines += ["", "| quantity | paper | measured median [q1, q3] |", "| --- | --- | --- |"]
            lines += [f"| {v.quantity} | {v.paper} | {_fmt(v.q)} |" for v in values]
    return "\n".join(lines) + "\n"


def write(
    path: Path,
    experiments: Sequence[Experiment],
    results: Results,
    meta: dict[str, Any],
    figures: Sequence[Path] = (),
) -> None:
    """Write REPORT.md (see ``render``)."""
    Path(path).write_text(render(experiments, results, meta, figures))
