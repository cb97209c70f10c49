"""Odometry noise models (docs/model.md §3): statistics, accumulation, and that only the HAL adds it."""

import math

import numpy as np
import pytest

from hal.commands import MotionCommand
from sim_hal.noise import OdometryNoise
from sim_hal.scenario import load_scenario
from sim_hal.world import World

SIGMA = 15.0


def _world(model: str, sigma: float = SIGMA, robots: int = 1) -> World:
    sc = load_scenario(
        "paper-static", [("robots", robots), ("noise.model", model), ("noise.sigma_deg", sigma)]
    )
    return World(sc, np.random.default_rng(11))


def _residual(world: World, i: int, th0: float) -> float:
    """(true heading change) - (odometry's heading), wrapped: odometry's error, sign flipped."""
    r = (world.ths[i] - th0) - world.odometry[i].theta
    return (r + math.pi) % (2 * math.pi) - math.pi


def test_each_turn_error_is_uniform_within_sigma():
    noise = OdometryNoise("paper", SIGMA, 1, np.random.default_rng(0))
    errors = np.array([noise.turn_error(0) for _ in range(20000)])
    s = math.radians(SIGMA)
    assert errors.min() >= -s and errors.max() <= s
    assert errors.min() < -0.99 * s and errors.max() > 0.99 * s
    assert abs(errors.mean()) < 0.02 * s
    assert errors.var() == pytest.approx(s * s / 3, rel=0.05)
    hist, _ = np.histogram(errors, bins=10, range=(-s, s))
    assert hist.min() > 0.9 * 2000 and hist.max() < 1.1 * 2000


@pytest.mark.parametrize("model", ["paper", "independent"])
def test_heading_error_after_n_turns(model):
    world = _world(model)
    th0 = world.ths[0]
    drawn = []
    original = world.noise.turn_error

    def spy(i):
        e = original(i)
        drawn.append(e)
        return e

    world.noise.turn_error = spy
    rng = np.random.default_rng(5)
    residuals = []
    for _ in range(300):
        world.apply(0, MotionCommand(0.0, float(rng.uniform(-6, 6))))  # a turn
        world.apply(0, MotionCommand(0.14, 0.0))  # then a straight bit: the turn is over
        residuals.append(_residual(world, 0, th0))
    assert len(drawn) == 300
    total = (sum(drawn) + math.pi) % (2 * math.pi) - math.pi
    assert residuals[-1] == pytest.approx(total, abs=1e-9)
    s = math.radians(SIGMA)
    if model == "paper":
        # the errors add up: a random walk that leaves +-sigma far behind
        assert max(abs(r) for r in residuals) > 3 * s
    else:
        # only the latest turn's error is left, whatever came before
        assert max(abs(r) for r in residuals) <= s + 1e-12


def test_a_multi_tick_turn_draws_one_error():
    world = _world("paper")
    calls = []
    original = world.noise.turn_error
    world.noise.turn_error = lambda i: calls.append(i) or original(i)
    for _ in range(3):
        world.apply(0, MotionCommand(0.0, 1.0))
    world.apply(0, MotionCommand(0.14, 0.0))
    world.apply(0, MotionCommand(0.0, -1.0))
    assert calls == [0, 0]


def test_no_noise_leaves_odometry_exact():
    world = _world("paper", sigma=0.0)
    th0, x0, y0 = world.ths[0], world.xs[0], world.ys[0]
    rng = np.random.default_rng(2)
    for _ in range(200):
        world.apply(0, MotionCommand(0.0, float(rng.uniform(-6, 6))))
        world.apply(0, MotionCommand(0.14, 0.0))
    assert abs(_residual(world, 0, th0)) < 1e-9
    # odometry's position is the true displacement turned into the start frame
    dx, dy = world.xs[0] - x0, world.ys[0] - y0
    ox = math.cos(-th0) * dx - math.sin(-th0) * dy
    oy = math.sin(-th0) * dx + math.cos(-th0) * dy
    assert world.odometry[0].x == pytest.approx(ox, abs=1e-9) and world.odometry[0].y == pytest.approx(
        oy, abs=1e-9
    )


def test_drift_slips_while_driving_not_while_standing():
    world = _world("drift", sigma=5.0)
    th0 = world.ths[0]
    for _ in range(20):
        world.apply(0, MotionCommand(0.0, 0.0))
    assert abs(_residual(world, 0, th0)) < 1e-12
    for _ in range(5):
        world.apply(0, MotionCommand(0.0, 0.5))  # turning only: no slip
    assert abs(_residual(world, 0, th0)) < 1e-9
    world.put(0, 1.4, 2.8, 0.3)  # room to drive
    th0 = 0.3 - world.odometry[0].theta
    for _ in range(10):
        world.apply(0, MotionCommand(0.14, 0.0))
    assert abs(_residual(world, 0, th0)) > 1e-6
