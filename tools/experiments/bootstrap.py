"""Bootstrap confidence intervals and three-valued verdicts for the report's claims.

A claim tests one quantity computed from per-condition medians (a difference of
medians, a drop, a range of medians, ...).  Its 95 % interval comes from the
bootstrap: the trials are resampled with replacement ``N_BOOT`` times, each
resample gives every condition's median, and the quantity is recomputed from those.

- Trial t of every condition of an experiment uses the same seed, so a resample
  draws the same trial indices in every condition (the seed is the unit resampled).
  Where the conditions are independent this is the ordinary bootstrap; where they
  share randomness (BEECLUST does not read the camera, so its runs at two fields of
  view are the same simulation) it keeps that, and the range of identical medians
  stays 0 in every resample.  Conditions with different trial counts are resampled
  independently.  A missing trial is NaN and ignored by the medians.
- A trial's paired values (before and after the move of one run) are one row.
- The interval is the bias-corrected percentile interval (Efron's BC, without
  acceleration): for a quantity whose bootstrap distribution is shifted against the
  estimate, such as a range or an absolute difference of medians, it moves the
  percentiles so that the interval is centred on the estimate's position in that
  distribution; for an unbiased quantity it is the plain percentile interval.
- The generator is seeded with ``SEED`` for every interval: a report is
  reproducible, and one interval does not depend on which were computed before it.

A test compares the quantity with a threshold fixed in advance: it *holds* when the
whole interval satisfies the comparison, *does not hold* when the whole interval
violates it, and is *inconclusive* when the interval straddles the threshold.  Below
``MIN_TRIALS`` trials (the paper's five) a bootstrap of a median says little, so no verdict
is given: *too few trials*.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

N_BOOT = 4000
SEED = 20240
LEVEL = 0.95
#: medians of NAS are often equal fractions (k / N); computed ones may differ by rounding only
TIE = 1e-9

HOLDS, FAILS, INCONCLUSIVE, NA = "holds", "does not hold", "inconclusive", "n/a"
TOO_FEW = "too few trials"
#: fewer trials than this in any group of a quantity: no verdict (TOO_FEW)
MIN_TRIALS = 5

#: each comparison with the rounding tolerance on the side that keeps a tie from counting as an ordering
_OPS: dict[str, Callable[[float, float], bool]] = {
    ">": lambda x, t: x > t + TIE,
    ">=": lambda x, t: x >= t - TIE,
    "<": lambda x, t: x < t - TIE,
    "<=": lambda x, t: x <= t + TIE,
}

Reduce = Callable[[np.ndarray], np.ndarray]


def median(a: np.ndarray) -> np.ndarray:
    """Median over the trial axis (axis 1 of a (resamples, trials, ...) array), ignoring NaN."""
    if not np.isnan(a).any():
        return np.median(a, axis=1)
    with warnings.catch_warnings():  # a resample of missing trials only is NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(a, axis=1)


def mean(a: np.ndarray) -> np.ndarray:
    """Mean over the trial axis, ignoring NaN."""
    if not np.isnan(a).any():
        return a.mean(axis=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(a, axis=1)


@dataclass(frozen=True)
class Interval:
    """A point estimate and its bootstrap interval (NaN where the data are missing)."""

    estimate: float
    lo: float
    hi: float
    #: finite trials in the smallest group the quantity was computed from
    trials: int = 0

    @property
    def ok(self) -> bool:
        return not any(math.isnan(x) for x in (self.estimate, self.lo, self.hi))


MISSING = Interval(math.nan, math.nan, math.nan)


def bootstrap(
    groups: Sequence[np.ndarray],
    statistic: Callable[[list[np.ndarray]], np.ndarray],
    reduce: Reduce = median,
    n_boot: int = N_BOOT,
    seed: int = SEED,
    level: float = LEVEL,
) -> Interval:
    """Bias-corrected percentile interval of ``statistic`` over the per-group reductions.

    ``groups``: one array per condition with one row per trial, row t = trial t
    (shape (n,) or (n, ...); NaN for a missing trial).  Groups of equal length are
    resampled with the same indices (see the module's docstring).  ``reduce`` maps a
    (resamples, n, ...) array to (resamples, ...), by default the median.  ``statistic``
    gets the list of reductions and returns one value per resample.  A group without
    any finite trial gives ``MISSING``.
    """
    arrays = [np.asarray(g, dtype=float) for g in groups]
    if not arrays or any(len(a) == 0 or np.isnan(a).all() for a in arrays):
        return MISSING
    point = float(statistic([reduce(a[None]) for a in arrays])[0])
    if math.isnan(point):
        return MISSING
    rng = np.random.default_rng(seed)
    lengths = {len(a) for a in arrays}
    shared = rng.integers(0, lengths.pop(), size=(n_boot, len(arrays[0]))) if len(lengths) == 1 else None
    draws = [
        a[shared if shared is not None else rng.integers(0, len(a), size=(n_boot, len(a)))] for a in arrays
    ]
    boot = np.asarray(statistic([reduce(d) for d in draws]), dtype=float)
    boot = boot[~np.isnan(boot)]
    if len(boot) < n_boot / 2:
        return MISSING
    lo, hi = _bc_percentiles(boot, point, level)
    n = min(int(np.count_nonzero(~np.isnan(a.reshape(len(a), -1)).any(axis=1))) for a in arrays)
    return Interval(point, float(np.percentile(boot, lo)), float(np.percentile(boot, hi)), n)


def _bc_percentiles(boot: np.ndarray, point: float, level: float) -> tuple[float, float]:
    """The percentiles (0-100) of Efron's bias-corrected interval; ties with the estimate count half."""
    n = len(boot)
    below = np.count_nonzero(boot < point - TIE) + 0.5 * np.count_nonzero(np.abs(boot - point) <= TIE)
    frac = min(max(below / n, 0.5 / n), 1 - 0.5 / n)
    z0, norm = NormalDist().inv_cdf(frac), NormalDist()
    z = norm.inv_cdf(0.5 + level / 2)
    return 100 * norm.cdf(2 * z0 - z), 100 * norm.cdf(2 * z0 + z)


def verdict(ci: Interval, op: str, threshold: float) -> str:
    """holds / does not hold / inconclusive for ``quantity op threshold`` read on the interval;
    too few trials below ``MIN_TRIALS``."""
    if not ci.ok:
        return NA
    if ci.trials < MIN_TRIALS:
        return TOO_FEW
    cmp = _OPS[op]
    lo_ok, hi_ok = cmp(ci.lo, threshold), cmp(ci.hi, threshold)
    if lo_ok and hi_ok:
        return HOLDS
    if not lo_ok and not hi_ok:
        return FAILS
    return INCONCLUSIVE


def combine(verdicts: Sequence[str]) -> str:
    """The verdict of several tests that must all hold: any failure fails, any gap is n/a."""
    if TOO_FEW in verdicts:
        return TOO_FEW
    if FAILS in verdicts:
        return FAILS
    if NA in verdicts or not verdicts:
        return NA
    if INCONCLUSIVE in verdicts:
        return INCONCLUSIVE
    return HOLDS


def clean(values: Sequence[object]) -> np.ndarray:
    """Per-trial values as a float array, row t = trial t: shape (n,) for numbers, (n, k) for tuples.

    A missing value (None or NaN) makes its whole row NaN, so paired values stay paired
    and the trials stay aligned with their seeds.
    """
    rows = [None if v is None else np.asarray(v, dtype=object).ravel() for v in values]
    width = max((len(r) for r in rows if r is not None), default=1)
    out = np.full((len(rows), width), math.nan)
    for i, r in enumerate(rows):
        if r is not None and len(r) == width and all(x is not None for x in r):
            row = np.asarray(r, dtype=float)
            out[i] = row if not np.isnan(row).any() else math.nan
    scalar = all(v is None or np.ndim(v) == 0 for v in values)
    return out[:, 0] if scalar else out


def spread(meds: np.ndarray) -> np.ndarray:
    """Range (max - min) across conditions of per-resample medians stacked as (resamples, conditions)."""
    return meds.max(axis=1) - meds.min(axis=1)
