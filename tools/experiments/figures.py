"""The paper's figures as PNGs: median line, quartile band or bars, dashed line at the cue move.

matplotlib is an optional extra (``plot``), imported only when a figure is drawn.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tools.experiments import grids
from tools.experiments.grids import Experiment
from tools.experiments.stats import Results, band, scalar, summary_field, trials

COLORS = {"beeclust": "0.3", "lba": "tab:blue", "rla-cyclical": "tab:red", "rla-vdbe": "tab:green"}
LABELS = {"beeclust": "BEECLUST", "lba": "LBA", "rla-cyclical": "RLA cyclical", "rla-vdbe": "RLA VDBE"}
#: Fig. 14: the paper's real-robot medians (N = 4; §5.2 gives no numbers for N = 6)
REAL_ROBOTS = {"real-4": {"beeclust": 0.45, "lba": 0.58, "rla-cyclical": 0.62}}


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _change_line(ax: Any, exp: Experiment, results: Results) -> None:
    for c in exp.conditions:
        for r in trials(exp, c, results):
            if r.get("change_time") is not None:
                ax.axvline(r["change_time"], color="k", ls="--", lw=1)
                return


def _series_plot(ax: Any, runs: list[dict[str, Any]], get: Callable, color: str, label: str) -> None:
    t, q1, med, q3 = band([get(r) for r in runs])
    if len(t):
        ax.plot(t, med, color=color, lw=1.2, label=label)
        ax.fill_between(t, q1, q3, color=color, alpha=0.25, lw=0)


def _nas(r: dict[str, Any]) -> tuple[list[float], list[float | None]]:
    return r["nas"]["t"], r["nas"]["v"]


def environment(exp: Experiment, results: Results, path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, noise, tag in zip(axes, grids.ENV_NOISE_DEG, "ab", strict=True):
        for m in grids.METHODS:
            for c in exp.select(method=m, noise=noise):
                _series_plot(ax, trials(exp, c, results), _nas, COLORS[m], LABELS[m])
        _change_line(ax, exp, results)
        ax.set(title=f"({tag}) noise {noise:g} deg", xlabel="time (s)", ylim=(0, 1))
    axes[0].set_ylabel("NAS (500 s windows)")
    axes[0].legend(loc="lower right", fontsize=8)
    _save(fig, path)


def noise(exp: Experiment, results: Results, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    x = np.arange(len(grids.NOISE_DEG))
    for k, m in enumerate(grids.METHODS):
        q = np.array([scalar(exp, c, results, summary_field("nas_steady")) for c in exp.select(method=m)])
        if len(q) == 0:
            continue
        dx = (k - 1.5) * 0.06
        ax.errorbar(
            x + dx,
            q[:, 1],
            yerr=[q[:, 1] - q[:, 0], q[:, 2] - q[:, 1]],
            color=COLORS[m],
            label=LABELS[m],
            marker="o",
            ms=3,
            capsize=3,
            lw=1.2,
        )
    ax.set_xticks(x, [f"{z:g}" for z in grids.NOISE_DEG])
    ax.set(xlabel="odometry noise sigma_n (deg, not to scale)", ylabel="steady-state NAS", ylim=(0, 1))
    ax.legend(fontsize=8)
    _save(fig, path)


def sensitivity(exp: Experiment, results: Results, path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(12, 6), sharey=True)
    cols = [
        ("period", "rla-cyclical", grids.PERIODS, "period p (AMP = 1)", True, {"amp": 1.0}),
        ("amp", "rla-cyclical", grids.AMPS, "amplitude AMP (p = 100)", False, {"period": 100.0}),
        ("sigma", "rla-vdbe", grids.SIGMAS, "VDBE sigma", True, {}),
    ]
    for j, (tag, method, values, xlabel, log, fixed) in enumerate(cols):
        conds = [exp.select(method=method, **{tag: v}, **fixed)[0] for v in values]
        for i, field in enumerate(("nas_steady_before_change", "nas_steady_after_change")):
            q = np.array([scalar(exp, c, results, summary_field(field)) for c in conds])
            ax = axes[i, j]
            color = COLORS[method]
            ax.errorbar(
                values,
                q[:, 1],
                yerr=[q[:, 1] - q[:, 0], q[:, 2] - q[:, 1]],
                color=color,
                marker="o",
                ms=3,
                capsize=3,
            )
            if log:
                ax.set_xscale("log")
            ax.set(ylim=(0, 1), xlabel=xlabel if i else "")
        axes[0, j].set_title(xlabel)
    axes[0, 0].set_ylabel("steady NAS before the move")
    axes[1, 0].set_ylabel("steady NAS after the move")
    _save(fig, path)


def period(exp: Experiment, results: Results, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4))
    cmap = plt.get_cmap("viridis")
    for k, p in enumerate(grids.PERIOD_SERIES):
        for c in exp.select(period=p):
            color = cmap(k / max(1, len(grids.PERIOD_SERIES) - 1))
            _series_plot(ax, trials(exp, c, results), _nas, color, f"p = {p:g}")
    _change_line(ax, exp, results)
    ax.set(xlabel="time (s)", ylabel="NAS (500 s windows)", ylim=(0, 1), title="RLA cyclical, AMP = 1")
    ax.legend(fontsize=8)
    _save(fig, path)


def _trace_conditions(exp: Experiment) -> tuple[Any, Any]:
    return exp.select(method="rla-cyclical")[0], exp.select(method="rla-vdbe")[0]


def epsilon(exp: Experiment, results: Results, path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
    for ax, cond, name in zip(
        axes, _trace_conditions(exp), ("cyclical p = 100", "VDBE sigma = 50"), strict=True
    ):
        runs = trials(exp, cond, results)
        if runs:
            tr = runs[0]["rla"]["robot0_eps"]
            t, row, eps = (np.asarray(tr[k]) for k in ("t", "row", "eps"))
            rows = sorted(set(row.tolist())) if cond.tag("method") == "rla-vdbe" else [None]
            for r in rows:
                sel = np.ones(len(t), bool) if r is None else row == r
                ax.plot(t[sel], eps[sel], lw=0.8, label=None if r is None else f"landmark {r}")
            if rows != [None]:
                ax.legend(fontsize=7)
        _change_line(ax, exp, results)
        ax.set(title=f"epsilon of robot 0, {name}", xlabel="time (s)", ylim=(0, 1.05))
    axes[0].set_ylabel("epsilon")
    _save(fig, path)


def _rebinned_reward(r: dict[str, Any], factor: int = 4) -> tuple[list[float], list[float | None]]:
    rw = r["rla"]["reward"]
    t, v, n = rw["t"], rw["v"], rw["n"]
    out_t, out_v = [], []
    for i in range(0, len(t), factor):
        num = sum((v[j] or 0.0) * n[j] for j in range(i, min(i + factor, len(t))))
        den = sum(n[i : i + factor])
        out_t.append(t[i])
        out_v.append(num / den if den else None)
    return out_t, out_v


def reward(exp: Experiment, results: Results, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4))
    for cond, m in zip(_trace_conditions(exp), ("rla-cyclical", "rla-vdbe"), strict=True):
        label = "cyclical p = 100" if m == "rla-cyclical" else "VDBE sigma = 50"
        _series_plot(ax, trials(exp, cond, results), _rebinned_reward, COLORS[m], label)
    _change_line(ax, exp, results)
    ax.set(xlabel="time (s)", ylabel="mean reward per action (2000 s windows)")
    ax.legend(fontsize=8)
    _save(fig, path)


def policy(exp: Experiment, results: Results, path: Path) -> None:
    from matplotlib.patches import Circle, Rectangle

    plt = _plt()
    runs = trials(exp, exp.conditions[0], results)
    fig, ax = plt.subplots(figsize=(4.5, 8))
    if runs:
        world = runs[0]["world"]
        q = np.mean([r["rla"]["q_mean"] for r in runs], axis=0)
        actions = runs[0]["rla"]["actions"]
        w, h = world["arena"]["width"], world["arena"]["height"]
        ax.add_patch(Rectangle((0, 0), w, h, fill=False, lw=1.5))
        cue = world["cue_now"]
        ax.add_patch(Circle((cue["x"], cue["y"]), cue["radius"], color="0.2", alpha=0.3))
        for k, lm in enumerate(world["landmarks"]):
            best = int(np.argmax(q[k]))
            for j, (l, psi) in enumerate(actions):
                wx, wy = world_vector(lm, l, psi)
                color, lw, z = ("red", 2.0, 3) if j == best else ("pink", 0.6, 1)
                ax.annotate(
                    "",
                    (lm["x"] + wx, lm["y"] + wy),
                    (lm["x"], lm["y"]),
                    zorder=z,
                    arrowprops={"arrowstyle": "->", "color": color, "lw": lw},
                )
            ax.plot(lm["x"], lm["y"], "ks", ms=5)
        ax.set(xlim=(-0.3, w + 0.3), ylim=(-0.3, h + 0.3), aspect="equal", xlabel="x (m)", ylabel="y (m)")
        ax.set_title("arg-max action per landmark (red)", fontsize=9)
    _save(fig, path)


def world_vector(lm: dict[str, float], l: float, psi_deg: float) -> tuple[float, float]:
    """Action (l, psi) of landmark ``lm`` in world coordinates: x = n rotated clockwise, y = n."""
    ax_, ay_ = l * math.cos(math.radians(psi_deg)), l * math.sin(math.radians(psi_deg))
    nx, ny = lm["nx"], lm["ny"]
    return ax_ * ny + ay_ * nx, -ax_ * nx + ay_ * ny


def real(exp: Experiment, results: Results, path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, scen, tag in zip(axes, grids.REAL_SCENARIOS, "ab", strict=True):
        data = [
            [r["summary"]["nas_steady"] for r in trials(exp, c, results)] for c in exp.select(scenario=scen)
        ]
        methods = [c.tag("method") for c in exp.select(scenario=scen)]
        pos = np.arange(len(methods))
        ax.boxplot(
            data,
            positions=pos,
            whis=(0, 100),
            widths=0.5,
            patch_artist=True,
            boxprops={"facecolor": "pink"},
            medianprops={"color": "k"},
        )
        paper = REAL_ROBOTS.get(scen)
        if paper:
            ax.plot(pos, [paper[m] for m in methods], "D", color="tab:blue", label="paper, real robots")
            ax.legend(fontsize=8)
        ax.set_xticks(pos, [LABELS[m] for m in methods])
        ax.set(title=f"({tag}) {scen} (simulated, pink)", ylim=(0, 1))
    axes[0].set_ylabel("steady-state NAS")
    _save(fig, path)


def _save(fig: Any, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)


DRAW = {
    "environment": [("fig07_environment", environment)],
    "noise": [("fig09_noise", noise)],
    "sensitivity": [("fig10_sensitivity", sensitivity)],
    "period": [("fig11_period", period)],
    "traces": [("fig12_epsilon", epsilon), ("fig13_reward", reward)],
    "policy": [("fig08_policy", policy)],
    "real": [("fig14_real", real)],
}


def draw_all(out: Path, experiments: list[Experiment], results: Results) -> list[Path]:
    """Draw every figure of these experiments into ``out``; the paths written."""
    written = []
    for exp in experiments:
        for name, draw in DRAW[exp.name]:
            path = Path(out) / f"{name}.png"
            draw(exp, results, path)
            written.append(path)
    return written
