"""``kobot-experiments real RUN_DIR...``: real runs (kobot-arena run folders) beside simulated ones.

Each run folder's ``summary.json`` gives its scenario, method and steady NAS.  For every
(scenario, method) of the real runs, the simulator runs the same preset for the same duration
(the median of those real runs, to the NAS interval) over ``trials`` seeds; the report
(``REAL.md``) and the figure (``fig14_real_runs.png``) put the real runs beside those simulations
and the paper's real-robot medians (claims.PAPER_REAL), with REPORT.md's statistics: medians,
bootstrap-BC 95 % intervals (bootstrap.py), and verdicts on thresholds fixed in advance, read on
both the steady NAS and the tail mean.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tools.experiments import bootstrap, grids
from tools.experiments.claims import NEAR, PAPER_REAL, READINGS, Reading
from tools.experiments.grids import Run

FIGURE = "fig14_real_runs"


class RunFolderError(ValueError):
    """A folder that is not a readable kobot-arena run (one line, naming it)."""


@dataclass(frozen=True)
class RealRun:
    """One real run, as its summary.json has it."""

    path: Path
    scenario: str
    method: str  #: the grids' label (rla with the preset's schedule: rla-cyclical)
    robots: int
    duration: float
    summary: dict[str, Any]


def load_run(path: Path) -> RealRun:
    """A kobot-arena run folder's summary; RunFolderError naming what is wrong."""
    summary_path = Path(path) / "summary.json"
    try:
        summary = json.loads(summary_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RunFolderError(
            f"{path}: no summary.json (not a kobot-arena run folder, or the run did not end)"
        ) from None
    except (OSError, ValueError) as exc:
        raise RunFolderError(f"{summary_path}: not readable JSON ({exc})") from None
    missing = [k for k in ("scenario", "method", "nas_steady", "duration_s") if summary.get(k) is None]
    if missing:
        raise RunFolderError(f"{summary_path}: no {missing[0]} (not a kobot-arena run summary)")
    method = str(summary["method"])
    if method == "mixed":
        raise RunFolderError(f"{summary_path}: its robots ran different methods; one method per run")
    return RealRun(Path(path), str(summary["scenario"]), _label(method, summary["scenario"]),
                   int(summary.get("robots") or 0), float(summary["duration_s"]), summary)  # fmt: skip


def _label(method: str, scenario: str) -> str:
    """The grids' label for a method run on a preset: RLA is named with the preset's schedule."""
    if method != "rla":
        return method
    from sim_hal.scenario import load_scenario

    return f"rla-{load_scenario(scenario).controller.rla.schedule}"


def simulated_runs(real: Sequence[RealRun], trials: int, seed_base: int) -> dict[tuple[str, str], list[Run]]:
    """Per (scenario, method) of the real runs: ``trials`` simulations of that preset and duration."""
    out: dict[tuple[str, str], list[Run]] = {}
    for key in sorted({(r.scenario, r.method) for r in real}):
        runs = [r for r in real if (r.scenario, r.method) == key]
        from sim_hal.scenario import load_scenario

        interval = load_scenario(key[0]).nas.interval_s
        duration = float(np.median([r.duration for r in runs]))
        duration = max(interval, round(duration / interval) * interval)
        overrides = tuple(sorted(grids.method_overrides(key[1])))
        out[key] = [Run(key[0], overrides, seed_base + t, duration) for t in range(trials)]
    return out


def _ci(groups: Sequence[np.ndarray], stat: Any) -> bootstrap.Interval:
    return bootstrap.bootstrap(groups, stat)


def _fmt(ci: bootstrap.Interval, signed: bool = False) -> str:
    if not ci.ok:
        return "-"
    f = "+.3f" if signed else ".3f"
    return f"{ci.estimate:{f}} [{ci.lo:{f}}, {ci.hi:{f}}]"


def evaluate(
    real: Sequence[RealRun], sims: dict[tuple[str, str], list[Run]], results: dict[Run, Any]
) -> list[dict[str, Any]]:
    """Per (scenario, method) and reading: the real and simulated medians, their difference, the verdicts."""
    rows = []
    for (scen, method), runs in sims.items():
        for rd in READINGS:
            key = rd.static
            r_vals = bootstrap.clean(
                [r.summary.get(key) for r in real if (r.scenario, r.method) == (scen, method)]
            )
            s_vals = bootstrap.clean(
                [results[run]["summary"].get(key) if run in results else None for run in runs]
            )
            real_ci = _ci([r_vals], lambda m: m[0])
            sim_ci = _ci([s_vals], lambda m: m[0])
            diff = _ci([r_vals, s_vals], lambda m: np.abs(m[0] - m[1]))
            paper = PAPER_REAL.get(scen, {}).get(method)
            vs_paper = (
                _ci([r_vals], lambda m, p=paper: np.abs(m[0] - p)) if paper is not None else bootstrap.MISSING
            )
            rows.append(
                {
                    "scenario": scen,
                    "method": method,
                    "reading": rd.name,
                    "real_n": int(np.sum(~np.isnan(r_vals))),
                    "sim_n": int(np.sum(~np.isnan(s_vals))),
                    "duration": runs[0].duration,
                    "seeds": (runs[0].seed, runs[-1].seed),
                    "real": real_ci,
                    "sim": sim_ci,
                    "diff": diff,
                    "near_sim": bootstrap.verdict(diff, "<=", NEAR),
                    "paper": paper,
                    "vs_paper": vs_paper,
                    "near_paper": bootstrap.verdict(vs_paper, "<=", NEAR)
                    if paper is not None
                    else bootstrap.NA,
                }
            )
    return rows


def ordering(real: Sequence[RealRun], rd: Reading) -> dict[str, Any] | None:
    """The paper's Fig. 14 claim on the real runs of each scenario: BEECLUST < LBA < RLA (medians)."""
    out = []
    for scen in sorted({r.scenario for r in real}):
        by = {
            m: bootstrap.clean(
                [r.summary.get(rd.static) for r in real if (r.scenario, r.method) == (scen, m)]
            )
            for m in ("beeclust", "lba", "rla-cyclical")
        }
        if any(len(v) == 0 for v in by.values()):
            continue
        ci = _ci(
            [by["beeclust"], by["lba"], by["rla-cyclical"]], lambda m: np.minimum(m[1] - m[0], m[2] - m[1])
        )
        out.append({"scenario": scen, "ci": ci, "verdict": bootstrap.verdict(ci, ">", 0.0)})
    return {"reading": rd.name, "scenarios": out} if out else None


def render(
    real: Sequence[RealRun], rows: list[dict[str, Any]], meta: dict[str, Any], figure: str | None
) -> str:
    """REAL.md."""
    lines = [
        "# Real runs beside the simulation",
        "",
        f"`{meta.get('command', 'kobot-experiments real')}`, code version `{meta.get('code_version', '?')}`: "
        f"{len(real)} real run{'s' if len(real) != 1 else ''}, {meta.get('runs', '?')} simulations "
        f"({meta.get('computed', '?')} computed, {meta.get('cached', '?')} from the cache).",
        "",
        "How to read: medians over the runs with their 95 % bootstrap interval "
        f"({bootstrap.N_BOOT} resamples, seed {bootstrap.SEED}, bias-corrected percentile, as in REPORT.md); "
        "the real runs and the simulations are resampled independently. 'near' is |real - other| <= "
        f"{NEAR} NAS on the interval of that quantity: *holds* when the whole interval is within it, "
        "*does not hold* when the whole interval is beyond it, *inconclusive* otherwise. Each is read on "
        "the steady NAS "
        "(the mean of the last 100 samples) and on the tail mean (the mean over the second half of the run).",
        "",
    ]
    if figure:
        lines += [f"![{FIGURE}]({figure})", ""]
    lines += [
        "## The runs",
        "",
        "| run | scenario | method | robots | duration (s) | steady NAS | tail mean | t_steady (s) | ended |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in real:
        s = r.summary
        lines.append(
            f"| {r.path.name} | {r.scenario} | {r.method} | {r.robots} | {r.duration:.0f} | "
            f"{s['nas_steady']:.3f} | "
            f"{_num(s.get('nas_tail_mean'))} | {_num(s.get('t_steady'), 0)} | {s.get('ended', '-')} |"
        )
    lines += [""]
    for rd in READINGS:
        lines += [
            f"## {rd.name[0].upper()}{rd.name[1:]}",
            "",
            "| scenario, method | real: median [95 %] (runs) | simulated: median [95 %] (seeds) | "
            "|real - sim| | near the simulation | paper (real robots) | |real - paper| | near the paper |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for row in (x for x in rows if x["reading"] == rd.name):
            paper = "-" if row["paper"] is None else f"{row['paper']:.2f}"
            lines.append(
                f"| {row['scenario']}, {row['method']} | {_fmt(row['real'])} ({row['real_n']}) | "
                f"{_fmt(row['sim'])} ({row['sim_n']}; seeds {row['seeds'][0]}..{row['seeds'][1]}, "
                f"{row['duration']:g} s) | {_fmt(row['diff'])} | {row['near_sim']} | {paper} | "
                f"{_fmt(row['vs_paper'])} | {row['near_paper']} |"
            )
        order = ordering(real, rd)
        if order:
            for o in order["scenarios"]:
                lines += [
                    "",
                    f"{o['scenario']}: BEECLUST < LBA < RLA on the real runs (paper: yes, N = 4): "
                    f"min(LBA - BEECLUST, RLA - LBA) = {_fmt(o['ci'], True)}, needs > 0: {o['verdict']}.",
                ]
        lines += [""]
    return "\n".join(lines)


def _num(x: Any, digits: int = 3) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def draw(
    path: Path, real: Sequence[RealRun], sims: dict[tuple[str, str], list[Run]], results: dict[Run, Any]
) -> None:
    """Fig. 14 with the real runs: per scenario, boxes of the simulated steady NAS, the real runs as
    points, the paper's real-robot medians as diamonds."""
    from tools.experiments.figures import NAS_AXIS, QUARTILES, _plt, caption, label, save

    plt = _plt()
    scenarios = sorted({k[0] for k in sims})
    fig, axes = plt.subplots(1, len(scenarios), figsize=(5 * len(scenarios), 4.4), sharey=True, squeeze=False)
    for ax, scen in zip(axes[0], scenarios, strict=True):
        methods = [m for s, m in sims if s == scen]
        pos = np.arange(len(methods))
        data = [[results[r]["summary"]["nas_steady"] for r in sims[scen, m] if r in results] for m in methods]
        ax.boxplot(data, positions=pos, whis=(0, 100), widths=0.5, patch_artist=True,
                   boxprops={"facecolor": "pink"}, medianprops={"color": "k"})  # fmt: skip
        for k, m in enumerate(methods):
            vals = [r.summary["nas_steady"] for r in real if (r.scenario, r.method) == (scen, m)]
            jitter = np.linspace(-0.12, 0.12, len(vals)) if len(vals) > 1 else np.zeros(len(vals))
            ax.plot(k + jitter, vals, "o", color="k", ms=6, label="real runs (this lab)" if k == 0 else None)
        paper = PAPER_REAL.get(scen)
        if paper:
            ax.plot(
                pos,
                [paper.get(m, math.nan) for m in methods],
                "D",
                color="tab:blue",
                label="paper, real robots",
            )
        ax.set_xticks(pos, [label(m) for m in methods])
        ax.set(title=scen, ylim=(0, 1))
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel("steady " + NAS_AXIS)
    trials = {len(v) for v in sims.values()}
    caption(
        fig,
        f"Boxes: {QUARTILES} of the steady NAS of {'/'.join(map(str, sorted(trials)))} simulated runs of the "
        "same preset and duration (whiskers: min and max, line: median). Dots: the real runs. Diamonds: the "
        "paper's medians with real robots (N = 4; the paper gives no numbers for N = 6).",
    )
    save(fig, path)


def write(out: Path, real: Sequence[RealRun], sims: dict[tuple[str, str], list[Run]], results: dict[Run, Any],
          meta: dict[str, Any]) -> list[Path]:  # fmt: skip
    """REAL.md, fig14_real_runs.png and real.json (every number of the report) under ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    figure = out / f"{FIGURE}.png"
    draw(figure, real, sims, results)
    rows = evaluate(real, sims, results)
    (out / "REAL.md").write_text(render(real, rows, meta, figure.name) + "\n")
    doc = [
        {k: (v.__dict__ if isinstance(v, bootstrap.Interval) else v) for k, v in row.items()} for row in rows
    ]
    from hal.cliutil import strict_json

    (out / "real.json").write_text(
        strict_json({"meta": meta, "rows": doc, "runs": [str(r.path) for r in real]}, indent=2) + "\n"
    )
    return [out / "REAL.md", figure, out / "real.json"]
