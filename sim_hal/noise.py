"""Odometry noise (docs/model.md §3): how a robot's true motion differs from what its odometry measures.

The controller never adds noise.  Odometry always measures the commanded turn
and the distance actually driven; the noise model decides how far the robot's
*true* heading strays from that:

- ``paper``: each turn is off by e ~ U[-sigma_n, sigma_n]; the errors accumulate
  in odometry's heading (dead reckoning).
- ``independent``: a fresh error replaces the last at every turn, so odometry's
  heading error is only the latest turn's (the literal reading of Eq. 7).
- ``drift``: per-tick Gaussian wheel slip while driving, sigma_n deg per sqrt(m).
"""

from __future__ import annotations

import math

import numpy as np


class OdometryNoise:
    """Per-robot odometry error, drawn from the world's generator."""

    def __init__(self, model: str, sigma_deg: float, robots: int, rng: np.random.Generator) -> None:
        if model not in ("paper", "independent", "drift"):
            raise ValueError(f"unknown noise model {model!r}")
        self.model = model
        self.sigma = math.radians(sigma_deg)
        self.rng = rng
        #: odometry heading minus true heading (less the start offset), per robot
        self.heading_error = [0.0] * robots
        self.turns_active = self.sigma > 0 and model != "drift"
        self.drift_active = self.sigma > 0 and model == "drift"

    def turn_error(self, i: int) -> float:
        """The error to add to robot i's true turn for a turn it starts now."""
        e = float(self.rng.uniform(-self.sigma, self.sigma))
        if self.model == "paper":
            self.heading_error[i] -= e
            return e
        previous = -self.heading_error[i]
        self.heading_error[i] = -e
        return e - previous

    def slip(self, i: int, distance: float) -> float:
        """The heading slip of robot i over ``distance`` driven this tick (drift model)."""
        e = float(self.rng.normal(0.0, self.sigma * math.sqrt(abs(distance))))
        self.heading_error[i] -= e
        return e
