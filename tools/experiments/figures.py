"""The paper's figures: median line, quartile band or bars, dashed line at the cue move.

PNG at 300 dpi, PDF or SVG (``--format``).  Each figure's caption (what its lines and shades
are, the scenario, the run length and the trials) goes into the report under the figure, not
into the picture; the paper's values are marked where the paper gives them.  Colours are the
colour-blind-safe Okabe-Ito palette (sim_hal/palette.py; deuteranopia checked in
tests/test_figures.py), with a line style per method as well.  matplotlib is an optional extra
(``plot``), imported only when a figure is drawn.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from sim_hal.palette import METHOD_COLOURS, OKABE_ITO, OTHER_COLOURS
from tools.experiments import grids
from tools.experiments.claims import PAPER_REAL
from tools.experiments.grids import Experiment
from tools.experiments.stats import Results, band, scalar, summary_field, trials

COLORS = dict(METHOD_COLOURS)
#: a line style per method too, so that no reading depends on colour alone
STYLES = {"beeclust": "-", "lba": "--", "rla-cyclical": "-.", "rla-vdbe": ":"}
LABELS = {"beeclust": "BEECLUST", "lba": "LBA", "rla-cyclical": "RLA cyclical", "rla-vdbe": "RLA VDBE"}
#: colours for methods beyond the paper's four (a plugin added to the grids), in turn
OTHER_COLORS = OTHER_COLOURS
#: figure file formats (--format); PNGs at DPI
FORMATS = ("png", "pdf", "svg")
DPI = 300
#: each drawn figure's caption, by path (save() files them; the report prints them)
CAPTIONS: dict[Path, str] = {}
#: Fig. 8: the arg-max action and the others
BEST, OTHER_ACTION = OKABE_ITO["vermillion"], "#AAAAAA"
#: Fig. 7: the paper's steady NAS before the move, per noise level (deg)
PAPER_BEFORE = {
    0.0: {"beeclust": 0.37, "lba": 0.70, "rla-cyclical": 0.70, "rla-vdbe": 0.70},
    15.0: {"beeclust": 0.37, "lba": 0.55, "rla-cyclical": 0.67},
}
QUARTILES = "quartiles (25-75 %)"
NAS_AXIS = "NAS (share of robots on the cue)"


def label(method: str) -> str:
    """A method label as figures and claims print it (a plugin's: its name)."""
    return LABELS.get(method, method)


def color(method: str) -> str:
    """A method's colour: the paper's four fixed, any other method one of OTHER_COLORS by its place."""
    if method in COLORS:
        return COLORS[method]
    others = [m for m in grids.METHODS if m not in COLORS]
    k = others.index(method) if method in others else len(others)
    return OTHER_COLORS[k % len(OTHER_COLORS)]


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 10, "legend.fontsize": 9, "axes.titlesize": 10.5})
    return plt


def _change_line(ax: Any, exp: Experiment, results: Results) -> None:
    for c in exp.conditions:
        for r in trials(exp, c, results):
            if r.get("change_time") is not None:
                ax.axvline(r["change_time"], color="k", ls="--", lw=1)
                return


def _series_plot(
    ax: Any, runs: list[dict[str, Any]], get: Callable, color: str, label: str, ls: str = "-"
) -> None:
    t, q1, med, q3 = band([get(r) for r in runs])
    if len(t):
        ax.plot(t, med, color=color, lw=1.4, ls=ls, label=label)
        ax.fill_between(t, q1, q3, color=color, alpha=0.2, lw=0)


def _nas(r: dict[str, Any]) -> tuple[list[float], list[float | None]]:
    return r["nas"]["t"], r["nas"]["v"]


def trials_text(exp: Experiment, results: Results) -> str:
    """ "5 trials (seeds 0..4)", or "3 to 5 of 5 trials" when a partial sweep lacks some."""
    counts = {len(trials(exp, c, results)) for c in exp.conditions} or {0}
    lo, hi = min(counts), max(counts)
    seeds = f"seeds {exp.seeds.start}..{exp.seeds.stop - 1}"
    if lo == hi == exp.trials:
        return f"{exp.trials} trials ({seeds})"
    return f"{lo}{'' if lo == hi else f' to {hi}'} of {exp.trials} trials ({seeds})"


def setup_text(exp: Experiment) -> str:
    """The scenarios and run lengths of an experiment: "paper-static, 50000 s"."""
    pairs = sorted({(c.scenario, c.duration) for c in exp.conditions})
    return "; ".join(f"{s}, {d:g} s" for s, d in pairs)


def caption(fig: Any, text: str) -> None:
    """The figure's caption: ``save`` files it (CAPTIONS) for the report, the picture stays clean."""
    fig._kobot_caption = text


def _paper_ticks(ax: Any, values: dict[str, float], x0: float, x1: float) -> None:
    """The paper's values as short dotted segments over [x0, x1] in each method's colour."""
    for m, v in values.items():
        ax.plot([x0, x1], [v, v], color=color(m), ls=":", lw=2.2)


def environment(exp: Experiment, results: Results, path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), sharey=True)
    for ax, noise, tag in zip(axes, grids.ENV_NOISE_DEG, "ab", strict=True):
        change = None
        for m in grids.METHODS:
            for c in exp.select(method=m, noise=noise):
                runs = trials(exp, c, results)
                _series_plot(ax, runs, _nas, color(m), label(m), STYLES.get(m, "-"))
                change = change or next((r["change_time"] for r in runs if r.get("change_time")), None)
        _change_line(ax, exp, results)
        if change:
            _paper_ticks(ax, PAPER_BEFORE[noise], 0.6 * change, change)
        ax.set(title=f"({tag}) odometry noise {noise:g} deg", xlabel="time (s)", ylim=(0, 1))
    axes[0].set_ylabel(NAS_AXIS + ", 500 s windows")
    axes[0].legend(loc="lower right", fontsize=8)
    caption(
        fig,
        f"{setup_text(exp)}, {trials_text(exp, results)}. Lines: median over the trials of NAS in 500 s "
        f"windows; shades: {QUARTILES}; dashed: the cue moves. Dotted segments before the move: the "
        "paper's steady NAS there (Fig. 7: no noise LBA, RLA 0.70, BEECLUST 0.37; 15 deg LBA 0.55, "
        "RLA cyclical 0.67).",
    )
    save(fig, path)


def _errorbars(ax: Any, x: Any, q: np.ndarray, color: str, label: str | None, **kw: Any) -> Any:
    if len(q):
        kw.setdefault("zorder", 3)
        return ax.errorbar(
            x, q[:, 1], yerr=[q[:, 1] - q[:, 0], q[:, 2] - q[:, 1]], color=color, label=label,
            marker="o", ms=4, capsize=3, lw=1.4, **kw,
        )  # fmt: skip
    return None


def noise(exp: Experiment, results: Results, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    x = np.arange(len(grids.NOISE_DEG))
    for k, m in enumerate(grids.METHODS):
        q = np.array([scalar(exp, c, results, summary_field("nas_steady")) for c in exp.select(method=m)])
        _errorbars(ax, x + (k - 1.5) * 0.06, q, color(m), label(m), ls=STYLES.get(m, "-"))
    ax.axhline(0.37, color=COLORS["beeclust"], ls=":", lw=1.5, label="paper: BEECLUST 0.37")
    ax.plot([0], [0.70], "D", color=COLORS["lba"], mfc="none", ms=8, label="paper: LBA ~0.7 at 0 deg")
    ax.set_xticks(x, [f"{z:g}" for z in grids.NOISE_DEG])
    ax.set(xlabel="odometry noise sigma_n (deg; categories, not to scale)", ylabel="steady " + NAS_AXIS)
    ax.set_ylim(0, 1)
    ax.legend(ncol=2)
    caption(
        fig,
        f"{setup_text(exp)}, {trials_text(exp, results)}. Points: median steady NAS (mean of the last "
        f"100 samples); bars: {QUARTILES}. Paper's values from Fig. 9.",
    )
    save(fig, path)


#: Fig. 10: the paper's approximate values, per sweep and half (None: the paper gives none)
PAPER_SENSITIVITY = {
    ("period", 0): (10.0, 0.65), ("period", 1): (10.0, 0.65),
    ("amp", 0): (0.37, 0.6), ("amp", 1): (0.37, 0.6),
}  # fmt: skip


def sensitivity(exp: Experiment, results: Results, path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.6), sharey=True)
    cols = [
        ("period", "rla-cyclical", grids.PERIODS, "period p in epochs (AMP = 1)", True, {"amp": 1.0}),
        ("amp", "rla-cyclical", grids.AMPS, "amplitude AMP (p = 100)", False, {"period": 100.0}),
        ("sigma", "rla-vdbe", grids.SIGMAS, "VDBE inverse sensitivity sigma", True, {}),
    ]
    for j, (tag, method, values, xlabel, log, fixed) in enumerate(cols):
        conds = [exp.select(method=method, **{tag: v}, **fixed)[0] for v in values]
        for i, fld in enumerate(("nas_steady_before_change", "nas_steady_after_change")):
            q = np.array([scalar(exp, c, results, summary_field(fld)) for c in conds])
            ax = axes[i, j]
            _errorbars(ax, values, q, color(method), None)
            if (tag, i) in PAPER_SENSITIVITY:
                x0, v = PAPER_SENSITIVITY[tag, i]
                ax.plot([x0, max(values)], [v, v], "k:", lw=1.5, label=f"paper ~{v:g}", zorder=1)
                ax.legend(fontsize=8, loc="lower right")
            if tag == "sigma":  # a short segment around sigma = 50, behind the data: it hides no point
                v = 0.7 if i == 0 else 0.3
                ax.plot(
                    [50.0 / 1.6, 50.0 * 1.6], [v, v], color=OKABE_ITO["vermillion"], ls=(0, (1, 1)), lw=2.5,
                    zorder=1, label=f"paper ~{v:g} at sigma 50",
                )  # fmt: skip
                ax.legend(fontsize=8, loc="lower right")
            if log:
                ax.set_xscale("log")
            ax.set(ylim=(0, 1), xlabel=xlabel if i else "")
        axes[0, j].set_title(xlabel)
    axes[0, 0].set_ylabel("steady NAS before the move")
    axes[1, 0].set_ylabel("steady NAS after the move")
    caption(
        fig,
        f"{setup_text(exp)}, {trials_text(exp, results)}. Points: median steady NAS (share of robots on "
        f"the cue, last 100 samples of each half); bars: {QUARTILES}. Dotted: the paper's approximate "
        "values (Fig. 10; at sigma = 50 a short segment behind the point, which it does not hide).",
    )
    save(fig, path)


def period(exp: Experiment, results: Results, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4.4))
    cmap = plt.get_cmap("viridis")
    for k, p in enumerate(grids.PERIOD_SERIES):
        for c in exp.select(period=p):
            color = cmap(k / max(1, len(grids.PERIOD_SERIES) - 1))
            _series_plot(ax, trials(exp, c, results), _nas, color, f"p = {p:g} epochs")
    _change_line(ax, exp, results)
    ax.set(xlabel="time (s)", ylabel=NAS_AXIS + ", 500 s windows", ylim=(0, 1))
    ax.set_title("RLA cyclical, AMP = 1", fontsize=10)
    ax.legend()
    caption(
        fig,
        f"{setup_text(exp)}, {trials_text(exp, results)}. Lines: median over the trials of NAS in 500 s "
        f"windows; shades: {QUARTILES}; dashed: the cue moves.",
    )
    save(fig, path)


def _trace_conditions(exp: Experiment) -> tuple[Any, Any]:
    return exp.select(method="rla-cyclical")[0], exp.select(method="rla-vdbe")[0]


def epsilon(exp: Experiment, results: Results, path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, cond, name in zip(
        axes, _trace_conditions(exp), ("cyclical p = 100", "VDBE sigma = 50"), strict=True
    ):
        runs = trials(exp, cond, results)
        if runs:
            tr = runs[0]["rla"]["robot0_eps"]
            t, row, eps = (np.asarray(tr[k]) for k in ("t", "row", "eps"))
            ids = runs[0]["rla"].get("landmark_ids") or []
            rows = sorted(set(row.tolist())) if cond.tag("method") == "rla-vdbe" else [None]
            for r in rows:
                sel = np.ones(len(t), bool) if r is None else row == r
                label = None if r is None else f"landmark {ids[r] if r < len(ids) else r}"
                ax.plot(t[sel], eps[sel], lw=0.8, label=label)
            if rows != [None]:
                ax.legend(fontsize=8)
        _change_line(ax, exp, results)
        ax.set(title=f"epsilon of robot 0, {name}", xlabel="time (s)", ylim=(0, 1.05))
    axes[0].set_ylabel("epsilon (exploration probability)")
    caption(
        fig,
        f"{setup_text(exp)}. One robot (robot 0) of the first trial (seed {exp.seeds.start}): epsilon at "
        "each action it took; VDBE keeps one epsilon per landmark (one line each); dashed: the cue moves.",
    )
    save(fig, path)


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
    fig, ax = plt.subplots(figsize=(9, 4.4))
    for cond, m in zip(_trace_conditions(exp), ("rla-cyclical", "rla-vdbe"), strict=True):
        name = "cyclical p = 100" if m == "rla-cyclical" else "VDBE sigma = 50"
        _series_plot(ax, trials(exp, cond, results), _rebinned_reward, color(m), name, STYLES[m])
    _change_line(ax, exp, results)
    ax.set(xlabel="time (s)", ylabel="mean reward per action, 2000 s windows")
    ax.legend(fontsize=8)
    caption(
        fig,
        f"{setup_text(exp)}, {trials_text(exp, results)}. Lines: median over the trials of the mean "
        f"reward per finished action (cue intensity 0-255 at the end point, -1 at a wall); shades: "
        f"{QUARTILES}; dashed: the cue moves.",
    )
    save(fig, path)


def policy(exp: Experiment, results: Results, path: Path) -> None:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Rectangle

    plt = _plt()
    runs = trials(exp, exp.conditions[0], results)
    fig, ax = plt.subplots(figsize=(5.2, 8.4))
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
                color, lw, z = (BEST, 2.2, 3) if j == best else (OTHER_ACTION, 0.7, 1)
                ax.annotate(
                    "",
                    (lm["x"] + wx, lm["y"] + wy),
                    (lm["x"], lm["y"]),
                    zorder=z,
                    arrowprops={"arrowstyle": "->", "color": color, "lw": lw},
                )
            ax.plot(lm["x"], lm["y"], "ks", ms=6, zorder=4)
            outward = "right" if lm["nx"] > 0 else "left"  # the label sits outside the wall
            ax.annotate(
                f"id {lm['marker_id']}", (lm["x"], lm["y"]), xytext=(-6 * lm["nx"], 6),
                textcoords="offset points", fontsize=8, ha=outward, zorder=5,
            )  # fmt: skip
        ax.set(xlim=(-0.5, w + 0.5), ylim=(-0.3, h + 0.3), aspect="equal", xlabel="x (m)", ylabel="y (m)")
        handles = [
            Line2D([], [], color=BEST, lw=2, label="arg-max action of the landmark"),
            Line2D([], [], color=OTHER_ACTION, lw=1, label="the other actions (length l, angle psi)"),
            Line2D([], [], color="k", marker="s", ls="", label="landmark (ArUco id)"),
            Circle((0, 0), 1, color="0.2", alpha=0.3, label="cue"),
        ]
        ax.legend(handles=handles, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.07), ncol=2)
    ax.set_title("Learned actions per landmark", fontsize=10)
    caption(
        fig,
        f"{setup_text(exp)}, {trials_text(exp, results)}. Arrows start at a landmark and end at "
        "each action's target T = R + (l, psi), in the landmark's frame (docs/model.md §5); thick "
        "vermillion: the action with the highest Q, averaged over all robots and trials, at the end "
        "of the run.",
    )
    save(fig, path)


def world_vector(lm: dict[str, float], l: float, psi_deg: float) -> tuple[float, float]:
    """Action (l, psi) of landmark ``lm`` in world coordinates: x = n rotated clockwise, y = n."""
    ax_, ay_ = l * math.cos(math.radians(psi_deg)), l * math.sin(math.radians(psi_deg))
    nx, ny = lm["nx"], lm["ny"]
    return ax_ * ny + ay_ * nx, -ax_ * nx + ay_ * ny


def real(exp: Experiment, results: Results, path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.4), sharey=True)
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
            boxprops={"facecolor": "#DDDDDD"},
            medianprops={"color": "k"},
        )
        paper = PAPER_REAL.get(scen)
        if paper:
            ax.plot(
                pos + 0.32, [paper[m] for m in methods], "D", color=OKABE_ITO["vermillion"], ms=7,
                label="paper, real robots (beside the box)",
            )  # fmt: skip
            ax.legend()
        ax.set_xticks(pos, [label(m) for m in methods])
        ax.set(title=f"({tag}) {scen} (simulated)", ylim=(0, 1))
    axes[0].set_ylabel("steady " + NAS_AXIS)
    caption(
        fig,
        f"{setup_text(exp)}, {trials_text(exp, results)}. Boxes: {QUARTILES} of the steady NAS over the "
        "trials, black line: median, whiskers: min and max. Diamonds: the paper's medians with real "
        "robots (N = 4 robots; the paper gives no numbers for N = 6).",
    )
    save(fig, path)


def fov(exp: Experiment, results: Results, path: Path) -> None:
    """Steady NAS and tail mean against the camera's field of view, per method; 0 and 15 deg noise."""
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.4), sharex=True, sharey=True)
    x = np.asarray(grids.FOV_DEG)
    for i, (fld, name) in enumerate((("nas_steady", "steady NAS"), ("nas_tail_mean", "tail mean"))):
        for j, z in enumerate(grids.FOV_NOISE_DEG):
            ax = axes[i, j]
            for k, m in enumerate(grids.METHODS):
                conds = [exp.select(method=m, noise=z, fov=f)[0] for f in grids.FOV_DEG]
                q = np.array([scalar(exp, c, results, summary_field(fld)) for c in conds])
                _errorbars(ax, x + (k - 1.5) * 2.5, q, color(m), label(m) if i == j == 0 else None)
            paper = PAPER_BEFORE[z]
            if z == 0.0:
                ax.axhline(0.70, color="k", ls=":", lw=1.5, label="paper, no noise: LBA, RLA 0.70")
            else:
                for m in ("lba", "rla-cyclical"):
                    ax.axhline(
                        paper[m], color=color(m), ls=":", lw=1.5, label=f"paper: {label(m)} {paper[m]:g}"
                    )
            ax.axhline(
                0.37,
                color=COLORS["beeclust"],
                ls=":",
                lw=1.0,
                label="paper: BEECLUST 0.37" if i == 0 else None,
            )
            ax.set(ylim=(0, 1), title=f"{name}, odometry noise {z:g} deg")
            if i == 1:
                ax.set_xlabel("camera field of view sensing.fov_deg (deg)")
            if j == 0:
                ax.set_ylabel(f"{name} {NAS_AXIS.removeprefix('NAS ')}")
            if i == 0:
                ax.legend(fontsize=8, loc="lower right")
    axes[0, 0].set_xticks(x, [f"{f:g}" for f in grids.FOV_DEG])
    caption(
        fig,
        f"{setup_text(exp)}, {trials_text(exp, results)}. Points: medians over the trials; bars: "
        f"{QUARTILES}; methods offset slightly in x. Top: steady NAS (mean of the last 100 samples); "
        "bottom: tail mean (mean over the second half). Dotted: the paper's values (Fig. 7a, 9: 0.70 "
        "without noise; Fig. 7b: LBA 0.55, RLA 0.67 at 15 deg; BEECLUST 0.37). 62.2 deg is the Pi camera's.",
    )
    save(fig, path)


def late_move(exp: Experiment, results: Results, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.4))
    styles = {1.0: "-", 50.0: "--"}
    for c in exp.conditions:
        m = c.tag("method")
        tags = dict(c.tags)
        name = label(m) + (f" sigma = {tags['sigma']:g}" if "sigma" in tags else "")
        name += f" p = {tags['period']:g}" if "period" in tags else ""
        runs = trials(exp, c, results)
        t, q1, q2, q3 = band([_nas(r) for r in runs])
        if len(t):
            ls = styles.get(tags.get("sigma", 1.0), STYLES.get(m, "-"))
            ax.plot(t, q2, color=color(m), ls=ls, lw=1.2, label=name)
            ax.fill_between(t, q1, q3, color=color(m), alpha=0.15, lw=0)
    _change_line(ax, exp, results)
    ax.set(xlabel="time (s)", ylabel=NAS_AXIS + ", 500 s windows", ylim=(0, 1))
    ax.legend(loc="lower left", fontsize=8)
    caption(
        fig,
        f"{setup_text(exp)}, {trials_text(exp, results)}; the cue moves at half time (twice the "
        "paper's t_change in the full grid). Lines: median over the trials of NAS in 500 s windows; shades: "
        f"{QUARTILES}; dashed vertical: the cue moves. Paper (Fig. 10, moved at 50000 s): VDBE sigma = 50 "
        "about 0.7 before and 0.3 after.",
    )
    save(fig, path)


def save(fig: Any, path: Path) -> None:
    """Lay out, write the figure (its format from ``path``'s suffix; PNG at DPI), file its caption
    in CAPTIONS and close it."""
    path = Path(path)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI, metadata={"Title": path.stem} if path.suffix != ".svg" else None)
    CAPTIONS[path] = getattr(fig, "_kobot_caption", "")
    _plt().close(fig)


DRAW = {
    "environment": [("fig07_environment", environment)],
    "noise": [("fig09_noise", noise)],
    "sensitivity": [("fig10_sensitivity", sensitivity)],
    "period": [("fig11_period", period)],
    "traces": [("fig12_epsilon", epsilon), ("fig13_reward", reward)],
    "policy": [("fig08_policy", policy)],
    "real": [("fig14_real", real)],
    "late-move": [("late_move", late_move)],
    "fov": [("fov_sweep", fov)],
}


def draw_all(out: Path, experiments: list[Experiment], results: Results, fmt: str = "png") -> dict[Path, str]:
    """Draw every figure of these experiments into ``out`` as ``fmt``; each path with its caption."""
    written = {}
    for exp in experiments:
        for name, draw in DRAW[exp.name]:
            path = Path(out) / f"{name}.{fmt}"
            draw(exp, results, path)
            written[path] = CAPTIONS.pop(path, "")
    return written
