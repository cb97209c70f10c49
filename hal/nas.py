"""NAS, the normalized aggregation size (docs/model.md §7.1): its one definition and its figures.

The simulator's ground truth (``sim_hal.world.World.nas``) and the experiment station's live NAS
from tracked poses (``tools.arena``) both call :func:`nas`; the run summaries of both
(``kobot-sim --out``, ``kobot-arena run --out``) take their NAS figures from
:func:`steady_figures` and :func:`change_figures`.  The compiled kernel (simkernel/) has its own
C copy of :func:`nas`, held bit-identical by tests/test_kernel.py.
"""

from __future__ import annotations

from collections.abc import Sequence


def nas(xs: Sequence[float], ys: Sequence[float], cx: float, cy: float, radius2: float) -> float:
    """The share of robots whose centre is on the cue: ``(x - cx)^2 + (y - cy)^2 <= radius2``.

    ``xs``, ``ys``: the robots' centres (m); (cx, cy) the cue's centre and ``radius2`` its
    radius squared.  The edge counts as on the cue.  No robot at all is an error (ZeroDivisionError):
    a caller that may have none (the station, when tracking is lost) decides what that means.
    """
    on = 0
    for x, y in zip(xs, ys, strict=True):
        if (x - cx) ** 2 + (y - cy) ** 2 <= radius2:
            on += 1
    return on / len(xs)


def mean(values: Sequence[float]) -> float:
    """The mean of ``values``; 0.0 for none (as the summaries have always written it)."""
    return float(sum(values) / len(values)) if values else 0.0


def tail_mean(samples: Sequence[tuple[float, float]], start: float, end: float) -> float:
    """Mean NAS over the second half of [start, end): samples at (start + end) / 2 <= t < end."""
    mid = (start + end) / 2
    return mean([v for t, v in samples if mid <= t < end])


def steady_figures(
    samples: Sequence[tuple[float, float]], steady_samples: int, end: float
) -> dict[str, float]:
    """The NAS figures of a run's summary from its (t, nas) samples, a run of ``end`` seconds.

    ``nas_steady``: the paper's steady NAS, the mean of the last ``steady_samples`` samples;
    ``nas_tail_mean``: the mean over the second half of the run; ``nas_mean``: over all of it;
    ``nas_samples``: how many samples there are.
    """
    values = [v for _, v in samples]
    return {
        "nas_steady": mean(values[-steady_samples:]),
        # docs/model.md §7.1: a lower-variance companion, the mean over the run's second half
        "nas_tail_mean": tail_mean(samples, 0.0, end),
        "nas_mean": mean(values),
        "nas_samples": len(values),
    }


def change_figures(
    samples: Sequence[tuple[float, float]], steady_samples: int, end: float, change_time: float
) -> dict[str, float]:
    """A dynamic run's figures around the cue's move at ``change_time`` (before, after)."""
    values = [v for _, v in samples]
    before = [v for t, v in samples if t < change_time]
    return {
        "nas_steady_before_change": mean(before[-steady_samples:]),
        "nas_steady_after_change": mean(values[-steady_samples:]),
        "nas_tail_mean_before_change": tail_mean(samples, 0.0, change_time),
        "nas_tail_mean_after_change": tail_mean(samples, change_time, end),
    }
