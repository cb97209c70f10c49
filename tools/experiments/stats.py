"""Medians and quartiles over trials, of scalars and of time series (shared by figures and report)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from tools.experiments.grids import Condition, Experiment, Run

Results = dict[Run, dict[str, Any]]


def trials(exp: Experiment, cond: Condition, results: Results) -> list[dict[str, Any]]:
    """The results of ``cond``'s trials that are present (a partial sweep may lack some)."""
    return [results[r] for r in exp.runs_of(cond) if r in results]


def quartiles(values: Sequence[float | None]) -> tuple[float, float, float]:
    """(q1, median, q3) of the finite values; NaNs when there are none."""
    v = [x for x in values if x is not None and not math.isnan(x)]
    if not v:
        return (math.nan, math.nan, math.nan)
    q1, med, q3 = np.percentile(v, [25, 50, 75])
    return float(q1), float(med), float(q3)


def scalar(
    exp: Experiment, cond: Condition, results: Results, get: Callable[[dict[str, Any]], float | None]
) -> tuple[float, float, float]:
    """Quartiles over trials of one number per run."""
    return quartiles([get(r) for r in trials(exp, cond, results)])


def summary_field(name: str) -> Callable[[dict[str, Any]], float | None]:
    return lambda r: r["summary"].get(name)


def band(series: list[tuple[list[float], list[float | None]]]) -> tuple[np.ndarray, ...]:
    """Per time point (q1, median, q3) over trials of series that share their time grid."""
    if not series:
        empty = np.array([])
        return empty, empty, empty, empty
    n = min(len(t) for t, _ in series)
    t = np.asarray(series[0][0][:n], dtype=float)
    v = np.array([[np.nan if x is None else x for x in s[:n]] for _, s in series], dtype=float)
    with warnings.catch_warnings():  # a window without any value is NaN, not a warning
        warnings.simplefilter("ignore", RuntimeWarning)
        q1, med, q3 = np.nanpercentile(v, [25, 50, 75], axis=0)
    return t, q1, med, q3


def window_mean(t: Sequence[float], v: Sequence[float | None], start: float, end: float) -> float:
    """Mean of the series over windows starting in [start, end)."""
    vals = [x for ti, x in zip(t, v, strict=True) if start <= ti < end and x is not None]
    return sum(vals) / len(vals) if vals else math.nan
