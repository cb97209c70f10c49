"""Steady state of a NAS series: the station's online rule and the readings it is judged by.

**Online rule** (:class:`SteadyDetector`, docs/arena.md "Steady state"): let M(t) be the mean of
the last ``window`` NAS samples (the paper's steady-state window: 100 samples at 10 s, 1000 s).
The swarm is steady at the first sample time t at which

1. at least ``min_fraction`` of the phase's planned length has passed (the run's planned duration:
   ``--until SECONDS`` or the scenario's ``duration``; after a cue's move, the time from the move
   to that end), and
2. M(t) differs from M one ``lag`` earlier (by default one window: two consecutive,
   non-overlapping windows) by at most ``tol``: |M(t) - M(t - lag)| <= tol.

Samples without a NAS (no robot tracked) are skipped.  In a dynamic scenario the rule starts again
at the cue's move and marks ``t_steady_after_change``.

Why the minimum: a learner's NAS can sit still for thousands of seconds before it rises (RLA with
VDBE explores at BEECLUST's level for the first 5000 s of paper-static, then gains 0.25 over the
next 25000 s), and no test on the NAS series alone tells that plateau, or a rise slower than the
series' noise, from a steady state: every such test that was tried (lags growing with the run,
span means, trends, running maxima) stopped early on the slow learners.  The paper chose its
durations to be long enough for every method to settle (§4.1); the rule trusts the planned
duration that far and no further, and the NAS test then only lets a swarm that is still changing
run on.  ``min_fraction`` 0.7 was chosen on simulated seeds 1000..1019 and 1100..1119 (the same
on both) and validated on 3000..3099 (``kobot-arena validate-steady``, tools/arena/validate.py).

**What it is judged by** (docs/arena.md): the NAS that stopping costs, S - M(t_stop), S being the
run's own steady NAS after the full duration (the mean of its last window), against ``2 s``, s the
spread of one window's reading within a settled run (:func:`window_spread`).  The offline reading
MSER-5 (:func:`offline_t_steady`; White, 1997: cut the series into batches of 5 samples and drop
the first d that minimise the standard error of the remaining batch means, d at most half; the
offline t_steady is the end of the first window after it) is kept as the time reference of the
lateness column; it reads these series early (docs/arena.md).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from hal.config import require

#: the documented acceptance: a run is within when its shortfall is at most this many spreads ...
WITHIN_SPREADS = 2.0
#: ... in at least this share of the runs of every scenario and method (docs/arena.md)
AGREEMENT = 0.8
MSER_BATCH = 5


@dataclass(frozen=True)
class SteadyRule:
    """The steady-state rule's parameters (config ``steady.*``)."""

    #: samples in the moving mean; null: the scenario's nas.steady_samples (the paper's 100)
    window: int | None = None
    #: compare the moving mean with itself this many samples earlier; null: one window
    lag: int | None = None
    #: the largest change of the moving mean over the lag that counts as steady (NAS)
    tol: float = 0.05
    #: never steady before this fraction of the phase's planned length (0: from the first lag)
    min_fraction: float = 0.7

    def __post_init__(self) -> None:
        require(self.window is None or self.window >= 1, "window", self.window, ">= 1")
        require(self.lag is None or self.lag >= 1, "lag", self.lag, ">= 1")
        require(0 < self.tol <= 1, "tol", self.tol, "0 < tol <= 1")
        require(0 <= self.min_fraction <= 1, "min_fraction", self.min_fraction, "0..1")

    def not_before(self, start: float, length: float | None) -> float:
        """The earliest t_steady of a phase from ``start`` planned ``length`` s long (None: unknown)."""
        if length is None or not math.isfinite(length) or length <= 0:
            return start
        return start + self.min_fraction * length

    def detector(self, window: int, start: float = 0.0, length: float | None = None) -> SteadyDetector:
        """The online rule for one phase (``window``: the scenario's when :attr:`window` is null)."""
        return SteadyDetector(self.window or window, self.lag, self.tol, self.not_before(start, length))


class SteadyDetector:
    """The online rule, fed one sample at a time (module docstring); ``not_before``: condition 1."""

    def __init__(self, window: int, lag: int | None, tol: float, not_before: float = -math.inf) -> None:
        self.window, self.lag, self.tol = window, lag if lag is not None else window, tol
        self.not_before = not_before
        self._values: deque[float] = deque(maxlen=window)
        self._means: deque[float] = deque(maxlen=self.lag + 1)
        #: the sample time the rule first held at, and M then
        self.t_steady: float | None = None
        self.level: float | None = None

    @property
    def moving_mean(self) -> float | None:
        """M now: the mean of the last ``window`` samples (None until there are that many)."""
        return self._means[-1] if len(self._values) == self.window else None

    def add(self, t: float, value: float) -> bool:
        """Take the sample (t, value); True exactly when this sample makes the swarm steady."""
        self._values.append(value)
        if len(self._values) < self.window:
            return False
        self._means.append(math.fsum(self._values) / self.window)
        if self.t_steady is not None or len(self._means) <= self.lag or t < self.not_before:
            return False
        if abs(self._means[-1] - self._means[0]) <= self.tol:
            self.t_steady, self.level = t, self._means[-1]
            return True
        return False


def online_t_steady(
    samples: Sequence[tuple[float, float]],
    window: int,
    lag: int | None,
    tol: float,
    not_before: float = -math.inf,
) -> float | None:
    """The online rule run over a whole series: the t_steady it marks (None: never)."""
    detector = SteadyDetector(window, lag, tol, not_before)
    for t, v in samples:
        if detector.add(t, v):
            return t
    return None


def mser_truncation(values: Sequence[float], batch: int = MSER_BATCH) -> int:
    """MSER-``batch``: how many leading samples to drop (a multiple of ``batch``, at most half)."""
    n = len(values) // batch
    if n < 2:
        return 0
    means = [math.fsum(values[k * batch : (k + 1) * batch]) / batch for k in range(n)]
    best, best_k = math.inf, 0
    for k in range(n // 2 + 1):
        tail = means[k:]
        m = math.fsum(tail) / len(tail)
        score = math.fsum((x - m) ** 2 for x in tail) / len(tail) ** 2
        if score < best:
            best, best_k = score, k
    return best_k * batch


def offline_t_steady(samples: Sequence[tuple[float, float]], window: int) -> float | None:
    """The offline reading (module docstring): the time of sample d + window - 1 after MSER-5."""
    d = mser_truncation([v for _, v in samples])
    k = d + window - 1
    return samples[k][0] if k < len(samples) else None


def steady_level(samples: Sequence[tuple[float, float]]) -> float:
    """The series' stationary level by MSER-5: its mean after the truncation."""
    values = [v for _, v in samples]
    tail = values[mser_truncation(values) :]
    return math.fsum(tail) / len(tail) if tail else math.nan


def window_means(values: Sequence[float], window: int) -> list[float]:
    """The means of the non-overlapping windows of the series' second half, the last one first
    (ending at the last sample, one window before it, ...)."""
    out = []
    end = len(values)
    while end - window >= len(values) // 2:
        out.append(math.fsum(values[end - window : end]) / window)
        end -= window
    return out


def window_spread(series: Sequence[Sequence[float]], window: int) -> float:
    """s: the pooled standard deviation, over the runs, of :func:`window_means` about each run's own
    mean (how much one window's reading moves within a settled run); NaN without two windows."""
    return pooled_spread([window_means(values, window) for values in series])


def pooled_spread(runs_means: Sequence[Sequence[float]]) -> float:
    """:func:`window_spread` from each run's :func:`window_means`."""
    ss, dof = 0.0, 0
    for means in runs_means:
        if len(means) >= 2:
            m = math.fsum(means) / len(means)
            ss += math.fsum((x - m) ** 2 for x in means)
            dof += len(means) - 1
    return math.sqrt(ss / dof) if dof else math.nan
