"""The paper's claims (docs/model.md §7; §5 of the paper), each tested on the measured results.

A claim is qualitative ("LBA falls faster than RLA"); to test it, each gets one
quantity and a threshold fixed before looking at the results: "above" is a
difference of medians > 0, "near" within +-``NEAR`` NAS, "flat" a range of medians
of at most ``FLAT``.  The quantity's 95 % bootstrap interval (bootstrap.py) gives the
verdict: holds, does not hold, or inconclusive when the interval straddles the
threshold.  Every claim about NAS is read twice, on the paper's steady NAS (mean of
the last 100 samples) and on the lower-variance tail mean (mean over the second
half), docs/model.md §7.1.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tools.experiments import grids
from tools.experiments.bootstrap import (
    Interval,
    bootstrap,
    clean,
    combine,
    verdict,
)
from tools.experiments.grids import Condition, Experiment
from tools.experiments.stats import Results, summary_field

NEAR = 0.05
FLAT = 0.10
PAPER_BEECLUST = 0.37
#: the paper's no-noise steady NAS of LBA and RLA (Fig. 7a, 9): what the fov sweep is compared with
PAPER_LEARNED = 0.70
#: Fig. 14: the paper's real-robot medians (N = 4; §5.2 gives no numbers for N = 6); the one place
#: they live (the report's claims, the figures and ``kobot-experiments real RUN_DIR...`` read them)
PAPER_REAL = {"real-4": {"beeclust": 0.45, "lba": 0.58, "rla-cyclical": 0.62}}
#: the paper's learning methods, the ones its 0.70 is about (the field-of-view calibration reads them)
PAPER_LEARNERS = ("lba", "rla-cyclical", "rla-vdbe")


def learners() -> tuple[str, ...]:
    """The grids' learning methods: each whose method keeps a learning state (as the registry says).

    BEECLUST, and any method added to the grids that learns nothing, is not one.
    """
    return tuple(m for m in grids.METHODS if grids.learns(m))


def with_beeclust(groups: dict[Any, np.ndarray], *key: Any) -> list[np.ndarray]:
    """``[groups[beeclust, *key], groups[learner, *key] ...]``: what ``min_gap`` compares."""
    return [groups[("beeclust", *key)], *(groups[(m, *key)] for m in learners())]


@dataclass(frozen=True)
class Reading:
    """Which summary keys a claim about NAS reads: the whole (static) run, before and after the move."""

    name: str
    static: str
    before: str
    after: str


STEADY = Reading("steady NAS", "nas_steady", "nas_steady_before_change", "nas_steady_after_change")
TAIL = Reading("tail mean", "nas_tail_mean", "nas_tail_mean_before_change", "nas_tail_mean_after_change")
READINGS = (STEADY, TAIL)


@dataclass
class Value:
    """One measured quantity next to the paper's value."""

    quantity: str
    paper: str
    q: tuple[float, float, float] | str
    reads_nas: bool = True


@dataclass
class Test:
    """``quantity op threshold``, read on the quantity's bootstrap interval."""

    quantity: str
    ci: Interval
    op: str
    threshold: float

    @property
    def verdict(self) -> str:
        return verdict(self.ci, self.op, self.threshold)

    def text(self) -> str:
        if not self.ci.ok:
            return f"{self.quantity}: no data"
        c, need = self.ci, f"needs {self.op} {self.threshold:g}"
        return f"{self.quantity} = {c.estimate:+.3f} [{c.lo:+.3f}, {c.hi:+.3f}], {need}"


@dataclass
class Claim:
    """One claim of the paper: its reading in words, the medians, and the tests that must all hold."""

    text: str
    paper: str
    measured: str
    tests: list[Test] = field(default_factory=list)
    why_not: str = ""
    #: False: the claim reads no steady NAS (series, epsilon, reward, Q): both readings are the same
    reads_nas: bool = True

    @property
    def verdict(self) -> str:
        return combine([t.verdict for t in self.tests])


Check = Callable[[Experiment, Results, Reading], tuple[list[Value], list[Claim]]]


def fmt(x: float) -> str:
    """Two decimals, or "-" for a missing value."""
    return "-" if math.isnan(x) else f"{x:.2f}"


def med(a: np.ndarray) -> float:
    """Median over trials, ignoring missing ones (NaN for none)."""
    a = np.asarray(a, dtype=float)
    return float(np.nanmedian(a)) if len(a) and not np.isnan(a).all() else math.nan


def pair_medians(a: np.ndarray) -> np.ndarray:
    """Per-column medians of paired trials (n, k), ignoring missing rows (NaNs for none)."""
    a = np.asarray(a, dtype=float)
    ok = a[~np.isnan(a).any(axis=1)] if a.ndim == 2 else a[:0]
    return np.median(ok, axis=0) if len(ok) else np.full(a.shape[1] if a.ndim == 2 else 2, math.nan)


def trial_values(exp: Experiment, results: Results, get: str | Callable, **tags: Any) -> np.ndarray:
    """Per-trial values of the condition with these tags (a summary key or a function of a result)."""
    conds = exp.select(**tags)
    return values_of(exp, conds[0], results, get) if conds else np.array([])


def values_of(exp: Experiment, cond: Condition, results: Results, get: str | Callable) -> np.ndarray:
    """Per-trial values of ``cond``, row t = trial t (seed ``exp.seeds[t]``); NaN where missing."""
    fn = summary_field(get) if isinstance(get, str) else get
    return clean([None if (r := results.get(run)) is None else fn(r) for run in exp.runs_of(cond)])


def pairs(exp: Experiment, cond: Condition, results: Results, rd: Reading) -> np.ndarray:
    """(before, after) of each trial: both halves of one run stay together when resampled."""
    return values_of(exp, cond, results, lambda r: (r["summary"].get(rd.before), r["summary"].get(rd.after)))


def min_gap(m: list[np.ndarray]) -> np.ndarray:
    """The smallest of m[i] - m[0] over i >= 1 (every later group above the first)."""
    return np.min(np.stack([x - m[0] for x in m[1:]]), axis=0)


def judge(
    quantity: str, groups: Sequence[np.ndarray], stat: Callable, op: str, thr: float, **kw: Any
) -> Test:
    """The test ``quantity op thr`` with the quantity ``stat`` of the groups' medians bootstrapped."""
    return Test(quantity, bootstrap(groups, stat, **kw), op, thr)


def distinct(conds: Any) -> list:
    """Conditions with distinct runs, in order."""
    return list({(c.scenario, c.overrides, c.duration): c for c in conds}.values())
