"""Steady state of a NAS series: the station's online rule and the offline reading it is checked against.

**Online rule** (:class:`SteadyDetector`, docs/arena.md "Steady state"): let M(t) be the mean of
the last ``window`` NAS samples (the paper's steady-state window: 100 samples at 10 s, 1000 s).
The swarm is steady at the first sample time t at which M(t) differs from M one ``lag`` earlier
(by default one window earlier: two consecutive, non-overlapping windows) by at most ``tol``:
|M(t) - M(t - lag)| <= tol.  The earliest possible t_steady is therefore at sample
``window + lag`` (2000 s with the defaults).  Samples without a NAS (no robot tracked) are
skipped.  In a dynamic scenario the rule starts again at the cue's move and marks
``t_steady_after_change``.

**Offline reading** (:func:`offline_t_steady`), with the whole series in hand: MSER-5 (White,
1997), the standard truncation rule for a simulation's warm-up: cut the series into batches of 5
samples and drop the first d samples that minimise the standard error of the remaining batch means
(d at most half the series); the transient ends at sample d, and the first window lying entirely
after it ends at sample d + window - 1: that sample's time is the offline t_steady.

The rule and its defaults (``lag`` = ``window``, ``tol`` 0.05) were chosen on simulated runs of
seeds 0..19 (both halves, 0..9 and 10..19, give the same choice) for never stopping early rather
than for stopping soon, and validated on seeds 100..119 (docs/arena.md has the numbers and the
command, ``kobot-arena validate-steady``); :data:`TOLERANCE_WINDOWS` is the documented agreement.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from hal.config import ranged

#: the documented agreement: online t_steady - offline t_steady within these many windows (from half
#: a window early to two windows late: -500 s .. +2000 s at the paper's 1000 s window)
TOLERANCE_WINDOWS = (-0.5, 2.0)
#: ... in at least this share of runs (every method and scenario; docs/arena.md)
AGREEMENT = 0.8
MSER_BATCH = 5


@dataclass(frozen=True)
class SteadyRule:
    """The steady-state rule's parameters (config ``steady.*``)."""

    #: samples in the moving mean; null: the scenario's nas.steady_samples (the paper's 100)
    window: int | None = ranged(None, 1, 1_000_000)
    #: compare the moving mean with itself this many samples earlier; null: one window
    lag: int | None = ranged(None, 1, 1_000_000)
    #: the largest change of the moving mean over the lag that counts as steady (NAS)
    tol: float = ranged(0.05, 0, 1, lo_open=True)


class SteadyDetector:
    """The online rule, fed one sample at a time (module docstring)."""

    def __init__(self, window: int, lag: int | None, tol: float) -> None:
        self.window, self.lag, self.tol = window, lag if lag is not None else window, tol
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
        if self.t_steady is not None or len(self._means) <= self.lag:
            return False
        if abs(self._means[-1] - self._means[0]) <= self.tol:
            self.t_steady, self.level = t, self._means[-1]
            return True
        return False


def online_t_steady(
    samples: Sequence[tuple[float, float]], window: int, lag: int | None, tol: float
) -> float | None:
    """The online rule run over a whole series: the t_steady it marks (None: never)."""
    detector = SteadyDetector(window, lag, tol)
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
    """The series' stationary level: its mean after the MSER-5 truncation."""
    values = [v for _, v in samples]
    tail = values[mser_truncation(values) :]
    return math.fsum(tail) / len(tail) if tail else math.nan
