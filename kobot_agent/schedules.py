"""Epsilon schedules for RLA's epsilon-greedy policy (docs/model.md §5; paper Eq. 3–5)."""

from __future__ import annotations

import math


def cyclical(amp: float, period: float, epoch: int) -> float:
    """Eq. 5: eps = AMP (1 + cos(2 pi lambda / p)) / 2."""
    return amp * (1.0 + math.cos(2.0 * math.pi * epoch / period)) / 2.0


def vdbe_f(delta_q: float, sigma: float) -> float:
    """Eq. 3: f = (1 - e^(-|dQ|/sigma)) / (1 + e^(-|dQ|/sigma))."""
    e = math.exp(-abs(delta_q) / sigma)
    return (1.0 - e) / (1.0 + e)


def vdbe_update(epsilon: float, delta_q: float, sigma: float, delta: float) -> float:
    """Eq. 4: eps(s) <- delta f + (1 - delta) eps(s)."""
    return delta * vdbe_f(delta_q, sigma) + (1.0 - delta) * epsilon
