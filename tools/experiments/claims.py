"""The paper's claims (docs/model.md §7; §5 of the paper), each checked against measured results.

A claim is qualitative ("LBA falls faster than RLA"); to check it, each gets a
stated numeric reading fixed before looking at the results: "near" and "flat"
mean within +-0.05 NAS (a range of at most 0.10), "above" compares medians of the
five trials.  ``holds`` is None where the results needed are missing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tools.experiments import grids
from tools.experiments.figures import world_vector
from tools.experiments.grids import Experiment
from tools.experiments.stats import Results, quartiles, scalar, summary_field, trials, window_mean

NEAR = 0.05
FLAT = 0.10
#: medians of NAS are often equal fractions (k / N); computed ones may differ by rounding only
TIE = 1e-9
PAPER_BEECLUST = 0.37


@dataclass
class Value:
    """One measured quantity next to the paper's value."""

    quantity: str
    paper: str
    q: tuple[float, float, float] | str


@dataclass
class Claim:
    text: str
    paper: str
    measured: str
    holds: bool | None
    why_not: str = ""


def _med(exp: Experiment, results: Results, field: str, **tags: Any) -> float:
    conds = exp.select(**tags)
    return scalar(exp, conds[0], results, summary_field(field))[1] if conds else math.nan


def _gt(a: float, b: float) -> bool:
    """a > b, with values equal up to rounding counted as a tie (not greater)."""
    return a > b + TIE


def _ok(*values: float) -> bool:
    return all(not math.isnan(v) for v in values)


def _claim(text: str, paper: str, measured: str, cond: bool, ok: bool, why_not: str) -> Claim:
    holds = bool(cond) if ok else None
    return Claim(text, paper, measured, holds, "" if holds or holds is None else why_not)


def environment(exp: Experiment, results: Results) -> tuple[list[Value], list[Claim]]:
    paper_before = {
        0.0: {"beeclust": "0.37", "lba": "0.70", "rla-cyclical": "0.70", "rla-vdbe": "0.70"},
        15.0: {"beeclust": "0.37", "lba": "0.55", "rla-cyclical": "0.67", "rla-vdbe": "-"},
    }
    values = []
    for z in grids.ENV_NOISE_DEG:
        for m in grids.METHODS:
            c = exp.select(method=m, noise=z)[0]
            for field, label, paper in (
                ("nas_steady_before_change", "before the move", paper_before[z][m]),
                ("nas_steady_after_change", "after the move", "-"),
            ):
                values.append(
                    Value(f"{m}, {z:g} deg, {label}", paper, scalar(exp, c, results, summary_field(field)))
                )
    before = {
        (m, z): _med(exp, results, "nas_steady_before_change", method=m, noise=z)
        for m in grids.METHODS
        for z in grids.ENV_NOISE_DEG
    }
    after = {m: _med(exp, results, "nas_steady_after_change", method=m, noise=0.0) for m in grids.METHODS}
    bee = before["beeclust", 0.0]
    learners = [before[m, 0.0] for m in grids.METHODS[1:]]
    out = [
        _claim(
            "No noise: every learning method aggregates better than BEECLUST before the move",
            "LBA ~ RLA ~ 0.7, BEECLUST 0.37",
            ", ".join(f"{m} {before[m, 0.0]:.2f}" for m in grids.METHODS),
            all(_gt(v, bee) for v in learners),
            _ok(bee, *learners),
            f"not every learning method's median is above BEECLUST's {bee:.2f}.",
        )
    ]
    # adaptation: mean NAS over the tenth of the run right after the move
    early = {}
    for m in ("lba", "rla-cyclical"):
        runs = trials(exp, exp.select(method=m, noise=0.0)[0], results)
        vals = []
        for r in runs:
            tc, dur = r["change_time"], r["summary"]["sim_seconds"]
            vals.append(window_mean(r["nas"]["t"], r["nas"]["v"], tc, tc + dur / 10) if tc else math.nan)
        early[m] = quartiles(vals)[1]
    out.append(
        _claim(
            "No noise: LBA adapts to the move faster than RLA (mean NAS over the tenth of the run after it)",
            "LBA faster",
            f"LBA {early['lba']:.2f}, RLA cyclical {early['rla-cyclical']:.2f}",
            _gt(early["lba"], early["rla-cyclical"]),
            _ok(*early.values()),
            "right after the move RLA's NAS is not below LBA's: LBA does not adapt faster here.",
        )
    )
    d_lba = before["lba", 0.0] - before["lba", 15.0]
    d_rla = before["rla-cyclical", 0.0] - before["rla-cyclical", 15.0]
    out.append(
        _claim(
            "15 deg noise costs LBA more than RLA (drop of the steady NAS before the move)",
            "LBA 0.70 -> 0.55, RLA 0.70 -> 0.67",
            f"LBA {before['lba', 0.0]:.2f} -> {before['lba', 15.0]:.2f}, "
            f"RLA {before['rla-cyclical', 0.0]:.2f} -> {before['rla-cyclical', 15.0]:.2f}",
            _gt(d_lba, d_rla),
            _ok(d_lba, d_rla),
            f"LBA changes by {-d_lba:+.2f}, RLA by {-d_rla:+.2f}.",
        )
    )
    out.append(
        _claim(
            f"BEECLUST is not affected by the move (within {NEAR})",
            "unaffected",
            f"{bee:.2f} before, {after['beeclust']:.2f} after",
            abs(bee - after["beeclust"]) <= NEAR,
            _ok(bee, after["beeclust"]),
            f"BEECLUST's steady NAS changes by {abs(bee - after['beeclust']):.2f} with the move.",
        )
    )
    return values, out


def noise(exp: Experiment, results: Results) -> tuple[list[Value], list[Claim]]:
    paper = {("beeclust", z): "0.37" for z in grids.NOISE_DEG} | {("lba", 0.0): "~0.7"}
    values = [
        Value(
            f"{m}, {z:g} deg",
            paper.get((m, z), "-"),
            scalar(exp, exp.select(method=m, noise=z)[0], results, summary_field("nas_steady")),
        )
        for m in grids.METHODS
        for z in grids.NOISE_DEG
    ]
    med = {
        (m, z): _med(exp, results, "nas_steady", method=m, noise=z)
        for m in grids.METHODS
        for z in grids.NOISE_DEG
    }
    bee0 = med["beeclust", 0.0]
    learn0 = {m: med[m, 0.0] for m in grids.METHODS[1:]}
    out = [
        _claim(
            "At 0 deg every learning method is above BEECLUST",
            "LBA ~0.7, BEECLUST ~0.37",
            ", ".join(f"{m} {med[m, 0.0]:.2f}" for m in grids.METHODS),
            all(_gt(v, bee0) for v in learn0.values()),
            _ok(bee0, *learn0.values()),
            f"not every learning method's median is above BEECLUST's {bee0:.2f}.",
        ),
        _claim(
            "At 0 deg LBA is the best method",
            "LBA best (~0.7)",
            ", ".join(f"{m} {v:.2f}" for m, v in learn0.items()),
            learn0["lba"] >= max(learn0.values()) and _gt(learn0["lba"], bee0),
            _ok(*learn0.values()),
            f"LBA's {learn0['lba']:.2f} is below {max(learn0, key=learn0.get)}'s {max(learn0.values()):.2f}.",
        ),
    ]
    drops = {(m, z): med[m, 0.0] - med[m, z] for m in ("lba", "rla-cyclical") for z in (15.0, 45.0)}
    out.append(
        _claim(
            "LBA falls faster than RLA cyclical as noise grows (drop from 0 to 15 and to 45 deg)",
            "LBA falls steeply, RLA slowly",
            ", ".join(f"{m} {-drops[m, z]:+.2f} at {z:g} deg" for m, z in drops),
            all(_gt(drops["lba", z], drops["rla-cyclical", z]) for z in (15.0, 45.0)),
            _ok(*drops.values()),
            "LBA's drop is not larger than RLA's at both noise levels.",
        )
    )
    bee = [med["beeclust", z] for z in grids.NOISE_DEG]
    spread = max(bee) - min(bee) if _ok(*bee) else math.nan
    out.append(
        _claim(
            f"BEECLUST is flat over noise (range of medians <= {FLAT})",
            "flat ~0.37",
            f"{min(bee):.2f} .. {max(bee):.2f}",
            spread <= FLAT,
            _ok(spread),
            f"BEECLUST's medians span {spread:.2f}.",
        )
    )
    b180 = med["beeclust", 180.0]
    gaps = {m: med[m, 180.0] - b180 for m in grids.METHODS[1:]}
    out.append(
        _claim(
            f"At 180 deg every method is near BEECLUST (within {NEAR})",
            "all converge to BEECLUST",
            f"BEECLUST {b180:.2f}; " + ", ".join(f"{m} {med[m, 180.0]:.2f}" for m in gaps),
            all(abs(g) <= NEAR for g in gaps.values()),
            _ok(b180, *gaps.values()),
            "at 180 deg "
            + ", ".join(f"{m} differs by {g:+.2f}" for m, g in gaps.items() if abs(g) > NEAR)
            + " from BEECLUST.",
        )
    )
    return values, out


def _distinct(conds: Any) -> list:
    """Conditions with distinct runs, in order."""
    return list({(c.scenario, c.overrides, c.duration): c for c in conds}.values())


def _flat(exp: Experiment, results: Results, field: str, conds: list) -> tuple[float, list[float]]:
    meds = [scalar(exp, c, results, summary_field(field))[1] for c in conds]
    return (max(meds) - min(meds) if _ok(*meds) else math.nan), meds


def sensitivity(
    exp: Experiment, results: Results, beeclust_after: float | None = None
) -> tuple[list[Value], list[Claim]]:
    cyc = exp.select(method="rla-cyclical")
    # the AMP = 1 point of the AMP sweep is the p = 100 point of the period sweep: count it once
    p_conds = _distinct(c for c in cyc if c.tag("amp") == 1.0)
    a_conds = _distinct(c for c in cyc if c.tag("period") == 100.0)
    v_conds = exp.select(method="rla-vdbe")
    values = []
    for name, conds, key in (
        ("p", p_conds, "period"),
        ("AMP", a_conds, "amp"),
        ("VDBE sigma", v_conds, "sigma"),
    ):
        for c in conds:
            for field, label in (
                ("nas_steady_before_change", "before"),
                ("nas_steady_after_change", "after"),
            ):
                paper = {"period": "~0.65 (p >= 10)", "amp": "~0.6 (AMP >= 0.37)"}.get(key, "-")
                if key == "sigma" and c.tag("sigma") == 50.0:
                    paper = "~0.7" if label == "before" else "~0.3"
                if key == "period" and c.tag("period") < 10:
                    paper = "lower"
                values.append(
                    Value(
                        f"{name} = {c.tag(key):g}, {label}",
                        paper,
                        scalar(exp, c, results, summary_field(field)),
                    )
                )
    out = []
    big_p = [c for c in p_conds if c.tag("period") >= 10]
    big_a = [c for c in a_conds if c.tag("amp") >= 0.37]
    for label, conds, paper in (("p >= 10", big_p, "flat ~0.65"), ("AMP >= 0.37", big_a, "flat ~0.6")):
        rb, mb = _flat(exp, results, "nas_steady_before_change", conds)
        ra, ma = _flat(exp, results, "nas_steady_after_change", conds)
        out.append(
            _claim(
                f"Cyclical, {label}: flat before and after the move (range of medians <= {FLAT})",
                paper,
                f"before {min(mb):.2f} .. {max(mb):.2f}, after {min(ma):.2f} .. {max(ma):.2f}",
                rb <= FLAT and ra <= FLAT,
                _ok(rb, ra),
                f"the medians span {rb:.2f} before and {ra:.2f} after the move.",
            )
        )
    small = [
        scalar(exp, c, results, summary_field("nas_steady_before_change"))[1]
        for c in p_conds
        if c.tag("period") <= 1
    ]
    _, large = _flat(exp, results, "nas_steady_before_change", big_p)
    ms, ml = float(np.mean(small)), float(np.mean(large))
    out.append(
        _claim(
            "Cyclical: p <= 1 (epsilon stays 1) aggregates clearly worse than p >= 10 (by > 0.05)",
            "increases considerably at p >= 10",
            f"mean of medians {ms:.3f} (p <= 1) vs {ml:.3f} (p >= 10)",
            ml - ms > NEAR,
            _ok(ms, ml),
            f"the gain from p <= 1 to p >= 10 is only {ml - ms:.2f}.",
        )
    )
    diffs = []
    for c in _distinct(big_p + big_a):
        b = scalar(exp, c, results, summary_field("nas_steady_before_change"))[1]
        a = scalar(exp, c, results, summary_field("nas_steady_after_change"))[1]
        diffs.append(abs(b - a))
    md = float(np.mean(diffs)) if diffs else math.nan
    out.append(
        _claim(
            "Cyclical (p >= 10, AMP >= 0.37): the same before and after the move "
            f"(mean absolute difference <= {NEAR})",
            "same before and after",
            f"mean absolute difference {md:.2f}, largest {max(diffs):.2f}",
            md <= NEAR,
            _ok(md),
            f"the steady NAS differs by {md:.2f} on average between the halves.",
        )
    )
    s50 = exp.select(method="rla-vdbe", sigma=50.0)[0]
    b50 = scalar(exp, s50, results, summary_field("nas_steady_before_change"))[1]
    a50 = scalar(exp, s50, results, summary_field("nas_steady_after_change"))[1]
    ref = beeclust_after if beeclust_after is not None and not math.isnan(beeclust_after) else PAPER_BEECLUST
    ref_name = "measured BEECLUST" if ref is beeclust_after else "the paper's BEECLUST"
    out.append(
        _claim(
            f"VDBE sigma = 50 fails after the move: falls by > 0.1 and to {ref_name} ({ref:.2f}) or below",
            "~0.7 before, ~0.3 after",
            f"{b50:.3f} before, {a50:.3f} after (BEECLUST {ref:.3f})",
            (b50 - a50 > 0.1) and a50 <= ref,
            _ok(b50, a50),
            f"VDBE sigma = 50 goes from {b50:.2f} to {a50:.2f}: it recovers after the move.",
        )
    )
    s001 = exp.select(method="rla-vdbe", sigma=0.01)[0]
    b001 = scalar(exp, s001, results, summary_field("nas_steady_before_change"))[1]
    out.append(
        _claim(
            "VDBE before the move: a large sigma does better than a small one (50 vs 0.01)",
            "higher sigma better before the move",
            f"sigma 0.01: {b001:.2f}, sigma 50: {b50:.2f}",
            _gt(b50, b001),
            _ok(b001, b50),
            f"sigma = 50 reaches {b50:.2f}, sigma = 0.01 {b001:.2f}.",
        )
    )
    return values, out


def oscillation(r: dict[str, Any]) -> float:
    """Std of the 500 s NAS windows from 20 % of the first half to its end (steady, before any move)."""
    t, v = r["nas"]["t"], r["nas"]["v"]
    end = r["change_time"] or r["summary"]["sim_seconds"]
    sel = [x for ti, x in zip(t, v, strict=True) if 0.2 * end <= ti < end and x is not None]
    return float(np.std(sel)) if len(sel) > 1 else math.nan


def period(exp: Experiment, results: Results) -> tuple[list[Value], list[Claim]]:
    values, osc = [], {}
    for c in exp.conditions:
        q = quartiles([oscillation(r) for r in trials(exp, c, results)])
        osc[c.tag("period")] = q[1]
        values.append(Value(f"p = {c.tag('period'):g}: std of 500 s NAS windows", "grows with p", q))
    lo, hi = min(osc), max(osc)
    small = 10.0 if 10.0 in osc else lo
    out = [
        _claim(
            f"Large periods oscillate: the NAS series swings more at p = {hi:g} than at p = {small:g}",
            "large p oscillates",
            f"std {osc[small]:.3f} (p = {small:g}) vs {osc[hi]:.3f} (p = {hi:g})",
            _gt(osc[hi], osc[small]),
            _ok(osc[hi], osc[small]),
            "the NAS series does not swing more with the large period.",
        )
    ]
    return values, out


def traces(exp: Experiment, results: Results) -> tuple[list[Value], list[Claim]]:
    cyc, vd = exp.select(method="rla-cyclical")[0], exp.select(method="rla-vdbe")[0]
    q: dict[str, tuple[float, float, float]] = {}
    values = []
    for name, c in (("cyclical", cyc), ("vdbe", vd)):
        for key in ("eps_before", "eps_after", "reward_before", "reward_after"):
            q[f"{name}.{key}"] = scalar(exp, c, results, lambda r, k=key: r.get("rla", {}).get(k))
            values.append(Value(f"{name}: mean {key.replace('_', ' ')} the move", "-", q[f"{name}.{key}"]))
    m = {k: v[1] for k, v in q.items()}
    out = [
        _claim(
            "VDBE sigma = 50 keeps epsilon low after the move (mean < 0.25, half the cyclical mean)",
            "VDBE keeps epsilon low",
            f"VDBE {m['vdbe.eps_after']:.3f}, cyclical {m['cyclical.eps_after']:.3f}",
            m["vdbe.eps_after"] < 0.25,
            _ok(m["vdbe.eps_after"]),
            f"VDBE's epsilon after the move averages {m['vdbe.eps_after']:.2f}: it keeps exploring.",
        ),
        _claim(
            "Before the move VDBE sigma = 50 earns more reward per action than cyclical",
            "VDBE higher before",
            f"VDBE {m['vdbe.reward_before']:.1f}, cyclical {m['cyclical.reward_before']:.1f}",
            _gt(m["vdbe.reward_before"], m["cyclical.reward_before"]),
            _ok(m["vdbe.reward_before"], m["cyclical.reward_before"]),
            "VDBE's mean reward before the move is not above the cyclical schedule's.",
        ),
        _claim(
            "After the move VDBE sigma = 50 earns less reward per action than cyclical (fails to adapt)",
            "VDBE fails to adapt",
            f"VDBE {m['vdbe.reward_after']:.1f}, cyclical {m['cyclical.reward_after']:.1f}",
            _gt(m["cyclical.reward_after"], m["vdbe.reward_after"]),
            _ok(m["vdbe.reward_after"], m["cyclical.reward_after"]),
            "VDBE's mean reward after the move is not below the cyclical schedule's.",
        ),
    ]
    return values, out


def policy(exp: Experiment, results: Results) -> tuple[list[Value], list[Claim]]:
    runs = trials(exp, exp.conditions[0], results)
    if not runs:
        return [], [Claim("The arg-max actions point into the cue", "into the cue", "no results", None)]
    world = runs[0]["world"]
    qm = np.mean([r["rla"]["q_mean"] for r in runs], axis=0)
    cue = world["cue_now"]
    inside, notes = 0, []
    for k, lm in enumerate(world["landmarks"]):
        l, psi = runs[0]["rla"]["actions"][int(np.argmax(qm[k]))]
        wx, wy = world_vector(lm, l, psi)
        d = math.hypot(lm["x"] + wx - cue["x"], lm["y"] + wy - cue["y"])
        inside += d <= cue["radius"]
        notes.append(
            (
                f"landmark {lm['marker_id']}: arg-max action",
                f"({l:g} m, {psi:g} deg), end {d:.2f} m from the cue centre",
            )
        )
    n = len(world["landmarks"])
    values = [Value(q, "into the cue", s) for q, s in notes]
    out = [
        _claim(
            "The arg-max action of every landmark (Q averaged over robots and trials) ends inside the cue",
            "arrows point into the cue",
            f"{inside} of {n} end inside the cue (radius {cue['radius']:g} m)",
            inside == n,
            True,
            f"{n - inside} of {n} arg-max actions end outside the cue.",
        )
    ]
    return values, out


def real(exp: Experiment, results: Results) -> tuple[list[Value], list[Claim]]:
    paper = {
        ("real-4", "beeclust"): "0.45 (real)",
        ("real-4", "lba"): "0.58 (real)",
        ("real-4", "rla-cyclical"): "0.62 (real)",
    }
    values, out = [], []
    for s in grids.REAL_SCENARIOS:
        meds = {}
        for c in exp.select(scenario=s):
            q = scalar(exp, c, results, summary_field("nas_steady"))
            meds[c.tag("method")] = q[1]
            values.append(
                Value(f"{s}, {c.tag('method')}", paper.get((s, c.tag("method")), "similar trend"), q)
            )
        b, lba, rla = meds["beeclust"], meds["lba"], meds["rla-cyclical"]
        out.append(
            _claim(
                f"{s}: BEECLUST < LBA < RLA (medians)",
                "BEECLUST 0.45 < LBA 0.58 < RLA 0.62 (N = 4, real robots)"
                if s == "real-4"
                else "the same ordering as N = 4",
                f"BEECLUST {b:.3f}, LBA {lba:.3f}, RLA {rla:.3f}",
                _gt(lba, b) and _gt(rla, lba),
                _ok(b, lba, rla),
                f"the simulated ordering is BEECLUST {b:.2f}, LBA {lba:.2f}, RLA {rla:.2f}.",
            )
        )
    return values, out


CHECKS = {
    "environment": environment,
    "noise": noise,
    "sensitivity": sensitivity,
    "period": period,
    "traces": traces,
    "policy": policy,
    "real": real,
}
