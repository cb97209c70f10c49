"""The paper's claims on static arenas: noise (Fig. 9), learned actions (Fig. 8), the real-robot
scenarios (Fig. 14), and the field-of-view sweep beyond the paper.  The framework: claims.py.
"""

from __future__ import annotations

import math

import numpy as np

from tools.experiments import grids
from tools.experiments.bootstrap import Interval, bootstrap, spread
from tools.experiments.bootstrap import mean as mean_reduce
from tools.experiments.claims import (
    FLAT,
    NEAR,
    PAPER_LEARNED,
    PAPER_LEARNERS,
    PAPER_REAL,
    Claim,
    Reading,
    Test,
    Value,
    fmt,
    judge,
    learners,
    med,
    min_gap,
    trial_values,
    values_of,
    with_beeclust,
)
from tools.experiments.figures import label, world_vector
from tools.experiments.grids import Experiment
from tools.experiments.stats import Results, scalar, summary_field, trials


def noise(exp: Experiment, results: Results, rd: Reading) -> tuple[list[Value], list[Claim]]:
    paper = {("beeclust", z): "0.37" for z in grids.NOISE_DEG} | {("lba", 0.0): "~0.7"}
    values = [
        Value(
            f"{m}, {z:g} deg",
            paper.get((m, z), "-"),
            scalar(exp, exp.select(method=m, noise=z)[0], results, summary_field(rd.static)),
        )
        for m in grids.METHODS
        for z in grids.NOISE_DEG
    ]
    v = {
        (m, z): trial_values(exp, results, rd.static, method=m, noise=z)
        for m in grids.METHODS
        for z in grids.NOISE_DEG
    }
    md = {k: med(x) for k, x in v.items()}
    zero = with_beeclust(v, 0.0)
    out = [
        Claim(
            "At 0 deg every learning method is above BEECLUST",
            "LBA ~0.7, BEECLUST ~0.37",
            ", ".join(f"{m} {fmt(md[m, 0.0])}" for m in ("beeclust", *learners())),
            [judge("min over learners of (learner - BEECLUST)", zero, min_gap, ">", 0.0)],
            "not every learning method is above BEECLUST.",
        ),
        Claim(
            "At 0 deg LBA is the best method",
            "LBA best (~0.7)",
            ", ".join(f"{m} {fmt(md[m, 0.0])}" for m in learners()),
            [
                judge(
                    "LBA - the best other method",
                    [v["lba", 0.0], *(v[m, 0.0] for m in grids.METHODS if m != "lba")],
                    lambda m: m[0] - np.max(np.stack(m[1:]), axis=0),
                    ">",
                    0.0,
                )
            ],
            "another method's median is at least LBA's.",
        ),
    ]
    levels = (15.0, 45.0)
    g = [v[m, z] for m in ("lba", "rla-cyclical") for z in (0.0, *levels)]
    drops = ", ".join(
        f"{m} {md[m, z] - md[m, 0.0]:+.2f} at {z:g} deg" for m in ("lba", "rla-cyclical") for z in levels
    )
    out.append(
        Claim(
            "LBA falls faster than RLA cyclical as noise grows (drop from 0 to 15 and to 45 deg)",
            "LBA falls steeply, RLA slowly",
            drops,
            [
                judge(
                    "min over 15, 45 deg of (LBA's drop - RLA's drop)",
                    g,
                    lambda m: np.minimum((m[0] - m[1]) - (m[3] - m[4]), (m[0] - m[2]) - (m[3] - m[5])),
                    ">",
                    0.0,
                )
            ],
            "LBA's drop is not larger than RLA's at both noise levels.",
        )
    )
    bee = [v["beeclust", z] for z in grids.NOISE_DEG]
    out.append(
        Claim(
            f"BEECLUST is flat over noise (range of medians <= {FLAT})",
            "flat ~0.37",
            f"{fmt(min(md['beeclust', z] for z in grids.NOISE_DEG))} .. "
            f"{fmt(max(md['beeclust', z] for z in grids.NOISE_DEG))}",
            [judge("range of BEECLUST's medians", bee, lambda m: spread(np.column_stack(m)), "<=", FLAT)],
            "BEECLUST's medians span more than the threshold.",
        )
    )
    far = with_beeclust(v, 180.0)
    out.append(
        Claim(
            f"At 180 deg every method is near BEECLUST (within {NEAR})",
            "all converge to BEECLUST",
            f"BEECLUST {fmt(md['beeclust', 180.0])}; "
            + ", ".join(f"{m} {fmt(md[m, 180.0])}" for m in learners()),
            [
                judge(
                    "max over learners of |learner - BEECLUST|",
                    far,
                    lambda m: np.max(np.abs(np.stack([x - m[0] for x in m[1:]])), axis=0),
                    "<=",
                    NEAR,
                )
            ],
            "at 180 deg some learning method is not within the threshold of BEECLUST.",
        )
    )
    return values, out


def policy(exp: Experiment, results: Results, rd: Reading) -> tuple[list[Value], list[Claim]]:
    runs = trials(exp, exp.conditions[0], results)
    text = "The arg-max action of every landmark (Q averaged over robots and trials) ends inside the cue"
    if not runs:
        return [], [Claim(text, "arrows point into the cue", "no results", [], reads_nas=False)]
    world, actions = runs[0]["world"], runs[0]["rla"]["actions"]
    cue = world["cue_now"]
    # inside[k, j]: action j of landmark k ends inside the cue disc
    ends = [[world_vector(lm, l, psi) for l, psi in actions] for lm in world["landmarks"]]
    inside = np.array(
        [
            [math.hypot(lm["x"] + wx - cue["x"], lm["y"] + wy - cue["y"]) <= cue["radius"] for wx, wy in row]
            for lm, row in zip(world["landmarks"], ends, strict=True)
        ]
    )
    qs = np.array([r["rla"]["q_mean"] for r in runs])  # (trials, landmarks, actions)
    qm = qs.mean(axis=0)
    n = len(world["landmarks"])
    rows = np.arange(n)

    def count(m: list[np.ndarray]) -> np.ndarray:  # m[0]: (resamples, landmarks, actions)
        return inside[rows, np.argmax(m[0], axis=-1)].sum(axis=-1).astype(float)

    values = []
    for k, lm in enumerate(world["landmarks"]):
        j = int(np.argmax(qm[k]))
        wx, wy = ends[k][j]
        d = math.hypot(lm["x"] + wx - cue["x"], lm["y"] + wy - cue["y"])
        l, psi = actions[j]
        values.append(
            Value(
                f"landmark {lm['marker_id']}: arg-max action",
                "into the cue",
                f"({l:g} m, {psi:g} deg), end {d:.2f} m from the cue centre",
                False,
            )
        )
    ci = bootstrap([qs], count, reduce=mean_reduce)
    out = [
        Claim(
            text,
            "arrows point into the cue",
            f"{int(ci.estimate)} of {n} end inside the cue (radius {cue['radius']:g} m)",
            [Test("landmarks whose arg-max ends inside", ci, ">=", float(n))],
            "some arg-max actions end outside the cue.",
            reads_nas=False,
        )
    ]
    return values, out


def real(exp: Experiment, results: Results, rd: Reading) -> tuple[list[Value], list[Claim]]:
    paper = {(s, m): f"{v:.2f} (real)" for s, values in PAPER_REAL.items() for m, v in values.items()}
    four = PAPER_REAL["real-4"]
    values, out = [], []
    for s in grids.REAL_SCENARIOS:
        g = {}
        for c in exp.select(scenario=s):
            g[c.tag("method")] = values_of(exp, c, results, rd.static)
            q = scalar(exp, c, results, summary_field(rd.static))
            values.append(
                Value(f"{s}, {c.tag('method')}", paper.get((s, c.tag("method")), "similar trend"), q)
            )
        b, lba, rla = (med(g[m]) for m in ("beeclust", "lba", "rla-cyclical"))
        out.append(
            Claim(
                f"{s}: BEECLUST < LBA < RLA (medians)",
                f"BEECLUST {four['beeclust']:.2f} < LBA {four['lba']:.2f} < RLA {four['rla-cyclical']:.2f} "
                "(N = 4, real robots)"
                if s == "real-4"
                else "the same ordering as N = 4",
                f"BEECLUST {b:.3f}, LBA {lba:.3f}, RLA {rla:.3f}",
                [
                    judge(
                        "min(LBA - BEECLUST, RLA - LBA)",
                        [g["beeclust"], g["lba"], g["rla-cyclical"]],
                        lambda m: np.minimum(m[1] - m[0], m[2] - m[1]),
                        ">",
                        0.0,
                    )
                ],
                f"the simulated ordering is BEECLUST {fmt(b)}, LBA {fmt(lba)}, RLA {fmt(rla)}.",
            )
        )
    return values, out


def fov_loss(exp: Experiment, results: Results, rd: Reading, fov: float) -> Interval:
    """Largest |median - 0.70| of LBA, RLA cyclical, RLA VDBE at this fov, no noise (docs/model.md §7.3)."""
    g = [trial_values(exp, results, rd.static, method=m, noise=0.0, fov=fov) for m in PAPER_LEARNERS]
    return bootstrap(g, lambda m: np.max(np.abs(np.stack(m) - PAPER_LEARNED), axis=0))


def fov(exp: Experiment, results: Results, rd: Reading) -> tuple[list[Value], list[Claim]]:
    """The field-of-view sweep (beyond the paper): values per method, fov and noise; two model checks."""
    values = [
        Value(
            f"{m}, fov {f:g} deg, noise {z:g} deg",
            "0.70" if (z == 0.0 and m in PAPER_LEARNERS) else ("0.37" if m == "beeclust" else "-"),
            scalar(exp, exp.select(method=m, noise=z, fov=f)[0], results, summary_field(rd.static)),
        )
        for z in grids.FOV_NOISE_DEG
        for m in grids.METHODS
        for f in grids.FOV_DEG
    ]
    for f in grids.FOV_DEG:
        ci = fov_loss(exp, results, rd, f)
        q = f"{ci.estimate:.3f} [{ci.lo:.3f}, {ci.hi:.3f}] (95 % CI)" if ci.ok else "-"
        values.append(Value(f"fov {f:g} deg: largest |median - 0.70| of LBA, RLA cyclical, RLA VDBE", "0", q))
    bee = [
        trial_values(exp, results, rd.static, method="beeclust", noise=z, fov=f)
        for z in grids.FOV_NOISE_DEG
        for f in grids.FOV_DEG
    ]
    k = len(grids.FOV_DEG)
    bee_meds = {z: [med(x) for x in bee[i * k : (i + 1) * k]] for i, z in enumerate(grids.FOV_NOISE_DEG)}
    lo, hi = grids.FOV_DEG[0], grids.FOV_DEG[-1]
    landmark_methods = learners()
    wide = [
        trial_values(exp, results, rd.static, method=m, noise=0.0, fov=f)
        for m in landmark_methods
        for f in (lo, hi)
    ]
    meds = [med(x) for x in wide]
    out = [
        Claim(
            "BEECLUST uses no landmarks: flat over the field of view at 0 and 15 deg noise "
            f"(range of medians <= {FLAT})",
            "(beyond the paper)",
            ", ".join(f"{z:g} deg: {fmt(min(m))} .. {fmt(max(m))}" for z, m in bee_meds.items()),
            [
                judge(
                    "larger range of BEECLUST's medians",
                    bee,
                    lambda m: np.maximum(spread(np.column_stack(m[:k])), spread(np.column_stack(m[k:]))),
                    "<=",
                    FLAT,
                )
            ],
            "BEECLUST's NAS depends on the field of view although it does not use landmarks.",
        ),
        Claim(
            f"No noise: every landmark method aggregates better with a {hi:g} deg view than with {lo:g} deg",
            "(beyond the paper)",
            ", ".join(
                f"{m} {fmt(meds[2 * i])} -> {fmt(meds[2 * i + 1])}" for i, m in enumerate(landmark_methods)
            ),
            [
                judge(
                    f"min over {', '.join(map(label, landmark_methods))} of (fov {hi:g} - fov {lo:g})",
                    wide,
                    lambda m: np.min(
                        np.stack([m[2 * i + 1] - m[2 * i] for i in range(len(landmark_methods))]), axis=0
                    ),
                    ">",
                    0.0,
                )
            ],
            "some landmark method does not gain from the wider view.",
        ),
    ]
    return values, out
