"""The paper's claims about the moving cue: environment (Fig. 7), sensitivity (Fig. 10), period (Fig. 11),
epsilon and reward traces (Fig. 12, 13).  The framework and the reading of each claim: claims.py.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tools.experiments import grids
from tools.experiments.bootstrap import spread
from tools.experiments.claims import (
    FLAT,
    NEAR,
    PAPER_BEECLUST,
    Claim,
    Reading,
    Value,
    distinct,
    fmt,
    judge,
    learners,
    med,
    min_gap,
    pair_medians,
    pairs,
    trial_values,
    values_of,
    with_beeclust,
)
from tools.experiments.grids import Experiment
from tools.experiments.stats import Results, quartiles, scalar, summary_field, window_mean


def environment(exp: Experiment, results: Results, rd: Reading) -> tuple[list[Value], list[Claim]]:
    paper_before = {
        0.0: {"beeclust": "0.37", "lba": "0.70", "rla-cyclical": "0.70", "rla-vdbe": "0.70"},
        15.0: {"beeclust": "0.37", "lba": "0.55", "rla-cyclical": "0.67", "rla-vdbe": "-"},
    }
    values = []
    for z in grids.ENV_NOISE_DEG:
        for m in grids.METHODS:
            c = exp.select(method=m, noise=z)[0]
            paper = paper_before[z].get(m, "-")
            for key, label, given in ((rd.before, "before", paper), (rd.after, "after", "-")):
                values.append(
                    Value(
                        f"{m}, {z:g} deg, {label} the move",
                        given,
                        scalar(exp, c, results, summary_field(key)),
                    )
                )
    before = {
        (m, z): trial_values(exp, results, rd.before, method=m, noise=z)
        for m in grids.METHODS
        for z in grids.ENV_NOISE_DEG
    }
    md = {k: med(v) for k, v in before.items()}
    no_noise = with_beeclust(before, 0.0)
    out = [
        Claim(
            "No noise: every learning method aggregates better than BEECLUST before the move",
            "LBA ~ RLA ~ 0.7, BEECLUST 0.37",
            ", ".join(f"{m} {fmt(md[m, 0.0])}" for m in ("beeclust", *learners())),
            [judge("min over learners of (learner - BEECLUST)", no_noise, min_gap, ">", 0.0)],
            "not every learning method is above BEECLUST.",
        )
    ]

    def early(r: dict[str, Any]) -> float:  # mean NAS over the tenth of the run right after the move
        tc, dur = r["change_time"], r["summary"]["sim_seconds"]
        return window_mean(r["nas"]["t"], r["nas"]["v"], tc, tc + dur / 10) if tc else math.nan

    e_lba, e_rla = (trial_values(exp, results, early, method=m, noise=0.0) for m in ("lba", "rla-cyclical"))
    out.append(
        Claim(
            "No noise: LBA adapts to the move faster than RLA (mean NAS over the tenth of the run after it)",
            "LBA faster",
            f"LBA {fmt(med(e_lba))}, RLA cyclical {fmt(med(e_rla))}",
            [judge("LBA - RLA cyclical", [e_lba, e_rla], lambda m: m[0] - m[1], ">", 0.0)],
            "right after the move RLA's NAS is not below LBA's: LBA does not adapt faster here.",
            reads_nas=False,
        )
    )
    g = [before["lba", 0.0], before["lba", 15.0], before["rla-cyclical", 0.0], before["rla-cyclical", 15.0]]
    out.append(
        Claim(
            "15 deg noise costs LBA more than RLA (drop before the move)",
            "LBA 0.70 -> 0.55, RLA 0.70 -> 0.67",
            f"LBA {fmt(md['lba', 0.0])} -> {fmt(md['lba', 15.0])}, "
            f"RLA {fmt(md['rla-cyclical', 0.0])} -> {fmt(md['rla-cyclical', 15.0])}",
            [judge("LBA's drop - RLA's drop", g, lambda m: (m[0] - m[1]) - (m[2] - m[3]), ">", 0.0)],
            "LBA's drop is not larger than RLA's.",
        )
    )
    bee = pairs(exp, exp.select(method="beeclust", noise=0.0)[0], results, rd)
    b_med = pair_medians(bee)
    out.append(
        Claim(
            f"BEECLUST is not affected by the move (within {NEAR})",
            "unaffected",
            f"{fmt(b_med[0])} before, {fmt(b_med[1])} after",
            [judge("|after - before|", [bee], lambda m: np.abs(m[0][:, 1] - m[0][:, 0]), "<=", NEAR)],
            "BEECLUST's NAS changes with the move.",
        )
    )
    return values, out


def sensitivity(
    exp: Experiment, results: Results, rd: Reading, beeclust_after: np.ndarray | None = None
) -> tuple[list[Value], list[Claim]]:
    cyc = exp.select(method="rla-cyclical")
    # the AMP = 1 point of the AMP sweep is the p = 100 point of the period sweep: count it once
    p_conds = distinct(c for c in cyc if c.tag("amp") == 1.0)
    a_conds = distinct(c for c in cyc if c.tag("period") == 100.0)
    v_conds = exp.select(method="rla-vdbe")
    values = []
    for name, conds, key in (
        ("p", p_conds, "period"),
        ("AMP", a_conds, "amp"),
        ("VDBE sigma", v_conds, "sigma"),
    ):
        for c in conds:
            for fld, label in ((rd.before, "before"), (rd.after, "after")):
                paper = {"period": "~0.65 (p >= 10)", "amp": "~0.6 (AMP >= 0.37)"}.get(key, "-")
                if key == "sigma" and c.tag("sigma") == 50.0:
                    paper = "~0.7" if label == "before" else "~0.3"
                if key == "period" and c.tag("period") < 10:
                    paper = "lower"
                values.append(
                    Value(
                        f"{name} = {c.tag(key):g}, {label}",
                        paper,
                        scalar(exp, c, results, summary_field(fld)),
                    )
                )
            values += learned_by_the_move(exp, results, c, f"{name} = {c.tag(key):g}")
    out = []
    big_p = [c for c in p_conds if c.tag("period") >= 10]
    big_a = [c for c in a_conds if c.tag("amp") >= 0.37]

    def both_ranges(m: list[np.ndarray]) -> np.ndarray:
        meds = np.stack(m, axis=1)  # (resamples, conditions, 2)
        return np.maximum(spread(meds[:, :, 0]), spread(meds[:, :, 1]))

    for label, conds, paper in (("p >= 10", big_p, "flat ~0.65"), ("AMP >= 0.37", big_a, "flat ~0.6")):
        g = [pairs(exp, c, results, rd) for c in conds]
        meds = np.array([pair_medians(x) for x in g])
        out.append(
            Claim(
                f"Cyclical, {label}: flat before and after the move (range of medians <= {FLAT})",
                paper,
                f"before {fmt(meds[:, 0].min())} .. {fmt(meds[:, 0].max())}, "
                f"after {fmt(meds[:, 1].min())} .. {fmt(meds[:, 1].max())}",
                [judge("larger of the ranges of medians before and after", g, both_ranges, "<=", FLAT)],
                "the medians span more than the threshold.",
            )
        )
    small = [values_of(exp, c, results, rd.before) for c in p_conds if c.tag("period") <= 1]
    large = [values_of(exp, c, results, rd.before) for c in big_p]
    k = len(small)
    out.append(
        Claim(
            f"Cyclical: p <= 1 (epsilon stays 1) aggregates clearly worse than p >= 10 (by > {NEAR})",
            "increases considerably at p >= 10",
            f"mean of medians {fmt(np.mean([med(x) for x in small]))} (p <= 1) vs "
            f"{fmt(np.mean([med(x) for x in large]))} (p >= 10)",
            [
                judge(
                    "mean of medians p >= 10 - mean of medians p <= 1",
                    small + large,
                    lambda m: np.mean(np.stack(m[k:]), axis=0) - np.mean(np.stack(m[:k]), axis=0),
                    ">",
                    NEAR,
                )
            ],
            "the gain from p <= 1 to p >= 10 is not above the threshold.",
        )
    )
    g = [pairs(exp, c, results, rd) for c in distinct(big_p + big_a)]
    diffs = [abs(float(np.subtract(*pair_medians(x)))) for x in g]
    diffs = [d for d in diffs if not math.isnan(d)]
    out.append(
        Claim(
            "Cyclical (p >= 10, AMP >= 0.37): the same before and after the move "
            f"(mean absolute difference of medians <= {NEAR})",
            "same before and after",
            f"mean absolute difference {fmt(np.mean(diffs) if diffs else math.nan)}, "
            f"largest {fmt(max(diffs) if diffs else math.nan)}",
            [
                judge(
                    "mean over conditions of |before - after|",
                    g,
                    lambda m: np.mean(np.abs(np.stack([x[:, 0] - x[:, 1] for x in m])), axis=0),
                    "<=",
                    NEAR,
                )
            ],
            "the halves differ by more than the threshold on average.",
        )
    )
    s50 = pairs(exp, exp.select(method="rla-vdbe", sigma=50.0)[0], results, rd)
    b50, a50 = pair_medians(s50)
    measured_ref = beeclust_after is not None and not math.isnan(med(beeclust_after))
    if measured_ref:
        ref_name, ref = "measured BEECLUST after the move", med(beeclust_after)
        below = judge(
            "VDBE after - BEECLUST after", [s50, beeclust_after], lambda m: m[0][:, 1] - m[1], "<=", 0.0
        )
    else:
        ref_name, ref = "the paper's BEECLUST", PAPER_BEECLUST
        below = judge("VDBE after", [s50], lambda m: m[0][:, 1], "<=", PAPER_BEECLUST)
    out.append(
        Claim(
            f"VDBE sigma = 50 fails after the move: falls by > 0.1 and to {ref_name} or below",
            "~0.7 before, ~0.3 after",
            f"{b50:.3f} before, {a50:.3f} after (BEECLUST {ref:.3f})",
            [judge("before - after", [s50], lambda m: m[0][:, 0] - m[0][:, 1], ">", 0.1), below],
            f"VDBE sigma = 50 goes from {fmt(b50)} to {fmt(a50)}: it recovers after the move.",
        )
    )
    s001 = trial_values(exp, results, rd.before, method="rla-vdbe", sigma=0.01)
    s50b = s50[:, 0]
    out.append(
        Claim(
            "VDBE before the move: a large sigma does better than a small one (50 vs 0.01)",
            "higher sigma better before the move",
            f"sigma 0.01: {fmt(med(s001))}, sigma 50: {fmt(b50)}",
            [judge("sigma 50 - sigma 0.01", [s50b, s001], lambda m: m[0] - m[1], ">", 0.0)],
            "sigma = 50 is not above sigma = 0.01.",
        )
    )
    return values, out


def oscillation(r: dict[str, Any]) -> float:
    """Std of the 500 s NAS windows from 20 % of the first half to its end (steady, before any move)."""
    t, v = r["nas"]["t"], r["nas"]["v"]
    end = r["change_time"] or r["summary"]["sim_seconds"]
    sel = [x for ti, x in zip(t, v, strict=True) if 0.2 * end <= ti < end and x is not None]
    return float(np.std(sel)) if len(sel) > 1 else math.nan


def period(exp: Experiment, results: Results, rd: Reading) -> tuple[list[Value], list[Claim]]:
    values, osc = [], {}
    for c in exp.conditions:
        osc[c.tag("period")] = values_of(exp, c, results, oscillation)
        values.append(
            Value(
                f"p = {c.tag('period'):g}: std of 500 s NAS windows",
                "grows with p",
                quartiles(osc[c.tag("period")]),
                False,
            )
        )
    hi = max(osc)
    small = 10.0 if 10.0 in osc else min(osc)
    out = [
        Claim(
            f"Large periods oscillate: the NAS series swings more at p = {hi:g} than at p = {small:g}",
            "large p oscillates",
            f"std {med(osc[small]):.3f} (p = {small:g}) vs {med(osc[hi]):.3f} (p = {hi:g})",
            [
                judge(
                    f"std at p = {hi:g} - std at p = {small:g}",
                    [osc[hi], osc[small]],
                    lambda m: m[0] - m[1],
                    ">",
                    0.0,
                )
            ],
            "the NAS series does not swing more with the large period.",
            reads_nas=False,
        )
    ]
    return values, out


def learned_by_the_move(exp: Experiment, results: Results, c: Any, label: str) -> list[Value]:
    """How much a schedule has learned when the cue moves: updates per (robot, state), epsilon."""

    def at_move(key: str) -> Any:
        return lambda r: r.get("rla", {}).get("at_move", {}).get(key)

    return [
        Value(
            f"{label}: updates per (robot, state) before the move (median)",
            "-",
            scalar(exp, c, results, at_move("updates_median")),
            False,
        ),
        Value(
            f"{label}: epsilon at the move (mean over robots and states)",
            "-",
            scalar(exp, c, results, at_move("eps_mean")),
            False,
        ),
    ]


def traces(exp: Experiment, results: Results, rd: Reading) -> tuple[list[Value], list[Claim]]:
    cyc, vd = exp.select(method="rla-cyclical")[0], exp.select(method="rla-vdbe")[0]
    g: dict[str, np.ndarray] = {}
    values = []
    for name, c in (("cyclical", cyc), ("vdbe", vd)):
        for key in ("eps_before", "eps_after", "reward_before", "reward_after"):
            g[f"{name}.{key}"] = values_of(exp, c, results, lambda r, k=key: r.get("rla", {}).get(k))
            values.append(
                Value(
                    f"{name}: mean {key.replace('_', ' ')} the move",
                    "-",
                    quartiles(g[f"{name}.{key}"]),
                    False,
                )
            )
        values += learned_by_the_move(exp, results, c, name)
    m = {k: med(v) for k, v in g.items()}
    diff = lambda x: x[0] - x[1]  # noqa: E731
    out = [
        Claim(
            "VDBE sigma = 50 keeps epsilon low after the move (mean epsilon < 0.25)",
            "VDBE keeps epsilon low",
            f"VDBE {m['vdbe.eps_after']:.3f}, cyclical {m['cyclical.eps_after']:.3f}",
            [judge("VDBE's mean epsilon after the move", [g["vdbe.eps_after"]], lambda x: x[0], "<", 0.25)],
            "VDBE keeps exploring after the move.",
            reads_nas=False,
        ),
        Claim(
            "Before the move VDBE sigma = 50 earns more reward per action than cyclical",
            "VDBE higher before",
            f"VDBE {m['vdbe.reward_before']:.1f}, cyclical {m['cyclical.reward_before']:.1f}",
            [
                judge(
                    "VDBE - cyclical", [g["vdbe.reward_before"], g["cyclical.reward_before"]], diff, ">", 0.0
                )
            ],
            "VDBE's mean reward before the move is not above the cyclical schedule's.",
            reads_nas=False,
        ),
        Claim(
            "After the move VDBE sigma = 50 earns less reward per action than cyclical (fails to adapt)",
            "VDBE fails to adapt",
            f"VDBE {m['vdbe.reward_after']:.1f}, cyclical {m['cyclical.reward_after']:.1f}",
            [judge("cyclical - VDBE", [g["cyclical.reward_after"], g["vdbe.reward_after"]], diff, ">", 0.0)],
            "VDBE's mean reward after the move is not below the cyclical schedule's.",
            reads_nas=False,
        ),
    ]
    return values, out


def late_move(exp: Experiment, results: Results, rd: Reading) -> tuple[list[Value], list[Claim]]:
    """Beyond the paper: Fig. 10's moved-cue claims with twice the learning time before the move.

    At the paper's t_change our robots have taken too few actions for VDBE's epsilon to have
    decayed (docs/model.md §7.2); moved later, each schedule has learned about twice as much.
    """

    def label(c: Any) -> str:
        extra = ", ".join(f"{k} = {c.tag(k):g}" for k in ("period", "sigma") if k in dict(c.tags))
        return c.tag("method") + (f" ({extra})" if extra else "")

    values = []
    for c in exp.conditions:
        for fld, when in ((rd.before, "before"), (rd.after, "after")):
            values.append(
                Value(f"{label(c)}, {when} the move", "-", scalar(exp, c, results, summary_field(fld)))
            )
        if c.tag("method") != "beeclust":
            values += learned_by_the_move(exp, results, c, label(c))
            eps_after = values_of(exp, c, results, lambda r: r.get("rla", {}).get("eps_after"))
            values.append(Value(f"{label(c)}: mean epsilon after the move", "-", quartiles(eps_after), False))
    bee = pairs(exp, exp.select(method="beeclust")[0], results, rd)
    s50 = pairs(exp, exp.select(method="rla-vdbe", sigma=50.0)[0], results, rd)
    cyc = pairs(exp, exp.select(method="rla-cyclical")[0], results, rd)
    (b50, a50), (bc, ac), (_, abee) = pair_medians(s50), pair_medians(cyc), pair_medians(bee)
    out = [
        Claim(
            "Moved at twice t_change, VDBE sigma = 50 fails after the move: falls by > 0.1 and to "
            "BEECLUST's NAS after the move or below",
            "(Fig. 10: ~0.7 before, ~0.3 after)",
            f"{fmt(b50)} before, {fmt(a50)} after (BEECLUST after {fmt(abee)})",
            [
                judge("before - after", [s50], lambda m: m[0][:, 0] - m[0][:, 1], ">", 0.1),
                judge(
                    "VDBE after - BEECLUST after", [s50, bee], lambda m: m[0][:, 1] - m[1][:, 1], "<=", 0.0
                ),
            ],
            f"VDBE sigma = 50 goes from {fmt(b50)} to {fmt(a50)}: it recovers even with the late move.",
        ),
        Claim(
            "Moved at twice t_change, cyclical p = 100 recovers: after the move within 0.1 of before",
            "(Fig. 10: the same before and after)",
            f"{fmt(bc)} before, {fmt(ac)} after",
            [judge("before - after", [cyc], lambda m: m[0][:, 0] - m[0][:, 1], "<=", 0.1)],
            "cyclical loses more than 0.1 after the late move.",
        ),
    ]
    return values, out
