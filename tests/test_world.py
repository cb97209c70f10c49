"""The simulated world: contact, grid, cue, landmarks, determinism."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.commands import MotionCommand
from hal.config import ConfigError
from sim_hal.scenario import load_scenario
from sim_hal.swarm import Swarm
from sim_hal.world import Cue, World, place_landmarks


def _assert_no_overlap(world: World, tol: float = 1e-9) -> None:
    r = world.radius
    for i in range(world.n):
        x, y = world.xs[i], world.ys[i]
        assert r - tol <= x <= world.width - r + tol
        assert r - tol <= y <= world.height - r + tol
        for j in range(i):
            d = math.hypot(world.xs[j] - x, world.ys[j] - y)
            assert d >= 2 * r - tol, f"robots {i} and {j} overlap by {2 * r - d}"


def test_no_overlap_after_ten_thousand_random_ticks():
    # a crowded small arena: 30 robots in 1.5 x 1.5 m, random speeds and turns
    sc = load_scenario("paper-static", [("robots", 30), ("arena.width", 1.5), ("arena.height", 1.5)])
    world = World(sc, np.random.default_rng(7))
    rng = np.random.default_rng(8)
    for _ in range(10_000):
        for i in range(world.n):
            world.apply(i, MotionCommand(float(rng.uniform(-0.2, 0.2)), float(rng.uniform(-7, 7))))
    _assert_no_overlap(world)
    # the grid still knows where everyone is, and how crowded each block is
    for i in range(world.n):
        assert i in world.cells[world.cell_index(world.xs[i], world.ys[i])]
    cells = world.cells
    for c in range(len(cells)):
        assert world.crowd[c] == sum(len(cells[c + d]) for d in world.block if 0 <= c + d < len(cells))


def test_move_is_cut_short_at_contact():
    sc = load_scenario("paper-static", [("robots", 2)])
    world = World(sc, np.random.default_rng(0))
    world.put(0, 1.0, 1.0, 0.0)
    world.put(1, 1.2, 1.0, 0.0)
    world.apply(0, MotionCommand(0.14, 0.0))  # 8 cm of room: the full 7.2 cm
    assert math.isclose(world.xs[0], 1.0 + 0.14 * 0.512)
    world.apply(0, MotionCommand(0.14, 0.0))  # now only 0.8 cm of room is left
    assert math.isclose(world.xs[1] - world.xs[0], 0.12, abs_tol=1e-9)
    assert math.isclose(
        world.odometry[0].x, world.xs[0] - 1.0, abs_tol=1e-9
    )  # odometry counts what was driven


def test_walls_stop_robots():
    sc = load_scenario("paper-static", [("robots", 1)])
    world = World(sc, np.random.default_rng(0))
    world.put(0, 0.1, 1.0, math.pi)
    world.apply(0, MotionCommand(0.14, 0.0))
    assert math.isclose(world.xs[0], world.radius)


def test_turn_rate_is_limited():
    sc = load_scenario("paper-static", [("robots", 1)])
    world = World(sc, np.random.default_rng(0))
    world.ths[0] = 0.0
    world.apply(0, MotionCommand(0.0, 100.0))
    assert math.isclose(world.odometry[0].theta, 2 * math.pi * 0.512)


def test_cue_profile_is_the_gaussian_of_spec_2():
    cue = Cue(1.0, 1.0, 1.0, 1.0 / 3.0, 255.0)
    assert cue.intensity(1.0, 1.0) == 255.0
    d = 0.5
    assert math.isclose(cue.intensity(1.0 + d, 1.0), 255.0 * math.exp(-(d**2) / (2 * (1 / 3) ** 2)))
    assert cue.intensity(2.0 + 1e-9, 1.0) == 0.0
    assert 0.0 < cue.intensity(1.0, 1.999) < 0.012 * 255  # all but vanished at the perimeter


def test_the_cue_width_is_metres_by_default_and_a_fraction_of_the_radius_on_request():
    """docs/model.md §2: s = 1/3 m on every cue unless cue.sigma_fraction asks for s = f R."""
    for name in ("paper-static", "paper-dynamic", "real-4", "real-6"):
        assert load_scenario(name).cue.sigma == 1.0 / 3.0
    small = load_scenario("real-4")  # R = 0.3 m: the fixed width reads about 170 at the rim
    world = World(small, np.random.default_rng(0))
    rim = world.cue.intensity(small.cue.x + 0.299, small.cue.y)
    assert math.isclose(rim, 255.0 * math.exp(-(0.299**2) / (2 * (1 / 3) ** 2)))
    assert 160 < rim < 180
    scaled = load_scenario("real-4", [("cue.sigma_fraction", 1.0 / 3.0)])
    assert math.isclose(scaled.cue.sigma, 0.1)
    world = World(scaled, np.random.default_rng(0))
    assert 0.0 < world.cue.intensity(scaled.cue.x + 0.299, scaled.cue.y) < 0.012 * 255
    # on the paper's R = 1 m the two readings are one and the same number
    assert load_scenario("paper-static", [("cue.sigma_fraction", 1.0 / 3.0)]).cue.sigma == 1.0 / 3.0
    assert load_scenario("real-6", [("cue.sigma_m", 0.2)]).cue.sigma == 0.2


@pytest.mark.parametrize(
    "overrides, needle",
    [
        ([("cue.sigma_m", 0.3), ("cue.sigma_fraction", 0.5)], "not both"),
        ([("cue.sigma_m", 0.0)], "cue.sigma_m"),
        ([("cue.sigma_fraction", -1.0)], "cue.sigma_fraction"),
    ],
)
def test_a_cue_width_given_twice_or_not_positive_is_refused_naming_it(overrides, needle):
    with pytest.raises(ConfigError, match=needle):
        load_scenario("real-4", overrides)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(
    width=st.floats(min_value=1e-3, max_value=10.0),
    as_fraction=st.booleans(),
    d=st.floats(min_value=0.0, max_value=1.0),
)
def test_every_accepted_cue_width_is_the_one_the_world_uses(width, as_fraction, d):
    key = "cue.sigma_fraction" if as_fraction else "cue.sigma_m"
    sc = load_scenario("real-6", [(key, width), ("robots", 1)])
    s = width * sc.cue.radius if as_fraction else width
    world = World(sc, np.random.default_rng(0))
    r = d * sc.cue.radius
    got = world.cue.intensity(sc.cue.x + r, sc.cue.y)
    assert got == pytest.approx(255.0 * math.exp(-(r * r) / (2 * s * s)), rel=1e-9, abs=1e-300)


def test_landmarks_sit_on_the_long_walls_facing_in():
    marks = place_landmarks(2.82, 5.65, 3)
    assert [m.marker_id for m in marks] == [0, 1, 2, 3, 4, 5]
    assert {(m.x, m.nx) for m in marks} == {(0.0, 1.0), (2.82, -1.0)}
    assert sorted({round(m.y, 4) for m in marks}) == [round(5.65 * k / 4, 4) for k in (1, 2, 3)]
    wide = place_landmarks(2.8, 1.4, 3)
    assert {(m.y, m.ny) for m in wide} == {(0.0, 1.0), (1.4, -1.0)}


def test_same_seed_same_run_other_seed_other_run():
    sc = load_scenario("paper-static", [("duration", 3000), ("controller.method", "rla")])
    runs = []
    for seed in (5, 5, 6):
        swarm = Swarm(sc, seed)
        swarm.run(sc.duration)
        runs.append((swarm.samples, swarm.world.xs[:], swarm.world.ths[:]))
    assert runs[0] == runs[1]
    assert runs[0] != runs[2]


def test_dynamic_scenario_moves_the_cue_at_half_time():
    sc = load_scenario("paper-dynamic", [("duration", 200)])
    swarm = Swarm(sc, 1)
    swarm.run(99)
    assert (swarm.world.cue.x, swarm.world.cue.y) == (1.41, 1.41)
    swarm.run(101)
    assert (swarm.world.cue.x, swarm.world.cue.y) == (1.41, 4.23)


def test_overcrowded_arena_is_refused():
    crowded = [("robots", 500), ("arena.width", 1.0), ("arena.height", 1.0), ("cue.x", 0.5), ("cue.y", 0.5)]
    sc = load_scenario("paper-static", crowded)
    with pytest.raises(ValueError, match="do not fit"):
        World(sc, np.random.default_rng(0))


@pytest.mark.parametrize("noise", ["paper", "drift"])
def test_integrate_is_apply_robot_by_robot(noise):
    """World.integrate (with its inlined free move) gives the very floats of apply() in order."""
    sc = load_scenario(
        "paper-static",
        [
            ("robots", 25),
            ("arena.width", 1.5),
            ("arena.height", 2.0),
            ("noise.model", noise),
            ("noise.sigma_deg", 10),
        ],
    )
    a = World(sc, np.random.default_rng(3))
    b = World(sc, np.random.default_rng(3))
    rng = np.random.default_rng(4)
    for tick in range(3000):
        commands = []
        for _ in range(a.n):
            kind = rng.integers(4)
            v = (0.14, float(rng.uniform(0.0, 0.2)), 0.0, float(rng.uniform(-0.2, 0.2)))[kind]
            commands.append(MotionCommand(v, 0.0 if kind < 2 else float(rng.uniform(-7, 7))))
        a.tick = b.tick = tick
        a.integrate(range(a.n), commands)
        for i, cmd in enumerate(commands):
            if cmd.v or cmd.omega:
                b.apply(i, cmd)
    assert (a.xs, a.ys, a.ths, a.odometry) == (b.xs, b.ys, b.ths, b.odometry)
    assert (a.cell_of, a.crowd, a.blocked.blocked_s) == (b.cell_of, b.crowd, b.blocked.blocked_s)
