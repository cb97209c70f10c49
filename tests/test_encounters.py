"""The encounter model in the simulated world: no robot pushes on against a body it touches.

A robot's physics (moves cut short at contact) and its controller (what counts as ahead)
agree: whoever is blocked reacts within one tick, and ``blocked_s`` measures any freeze.
"""

import math

import numpy as np
import pytest

from hal.commands import MotionCommand
from sim_hal.scenario import load_scenario
from sim_hal.swarm import Swarm

DT = 0.512


def _two_robot_swarm(bearing_deg: float, gap: float) -> Swarm:
    swarm = Swarm(load_scenario("paper-static", [("robots", 2)]), seed=3)
    w = swarm.world
    w.put(0, 1.41, 1.41, 0.0)  # on the cue, heading +x
    d = 2 * w.radius + gap
    b = math.radians(bearing_deg)
    w.put(1, 1.41 + d * math.cos(b), 1.41 + d * math.sin(b), math.pi / 2)
    return swarm


@pytest.mark.parametrize("bearing", [0.0, 30.0, 60.0, 70.0, 80.0, 88.0, -75.0, -85.0])
def test_a_touched_robot_reacts_within_one_tick(bearing):
    """A body at any bearing that blocks the way stops the robot's forward command at once."""
    swarm = _two_robot_swarm(bearing, gap=0.0005)
    start = swarm.world.xs[0], swarm.world.ys[0]
    swarm.step()
    cmd = swarm.commands[0]
    assert cmd.v == 0.0, f"robot 0 pushes on against a robot at {bearing} deg"
    assert (swarm.world.xs[0], swarm.world.ys[0]) == start


def test_blocked_s_counts_a_robot_held_against_a_wall():
    """An external robot commanded at full speed into a wall is blocked for the whole stretch."""
    swarm = Swarm(load_scenario("paper-static", [("robots", 2)]), seed=1, external=(0,))
    swarm.world.put(0, swarm.world.radius, 3.0, math.pi)  # touching the x = 0 wall, facing it
    swarm.world.put(1, 2.0, 5.0, 0.0)
    push = MotionCommand(0.14, 0.0)
    for _ in range(40):  # 20.48 s
        swarm.step({0: push})
    for _ in range(5):  # then it turns away: the stretch is closed
        swarm.step({0: MotionCommand(0.0, 1.0)})
    assert math.isclose(swarm.summary()["blocked_s"], 40 * DT)
    # a stretch of 5 s or less is a reaction, not a freeze
    swarm = Swarm(load_scenario("paper-static", [("robots", 2)]), seed=1, external=(0,))
    swarm.world.put(0, swarm.world.radius, 3.0, math.pi)
    swarm.world.put(1, 2.0, 5.0, 0.0)
    for _ in range(9):  # 4.6 s
        swarm.step({0: push})
    swarm.step({0: MotionCommand(0.0, 1.0)})
    assert swarm.summary()["blocked_s"] == 0.0


@pytest.mark.parametrize("method", ["beeclust", "rla"])
def test_no_robot_freezes_in_a_paper_run(method):
    """Over 20000 s of the paper's swarm no robot spends more than 5 s pushing against anything."""
    sc = load_scenario("paper-static", [("controller.method", method), ("duration", 20000)])
    swarm = Swarm(sc, seed=11)
    swarm.run(sc.duration)
    assert swarm.summary()["blocked_s"] == 0.0
    assert np.isfinite(swarm.summary()["nas_steady"])


@pytest.mark.parametrize("seed", [0, 1])
def test_no_jam_at_a_landmark_when_exploration_has_died_out(seed):
    """Robots that no longer explore do not retake a cut-short action into a jam for ever.

    With VDBE sigma = 50, a 360 deg view and the cue moved at 100000 s, epsilon falls below
    0.01 and every robot takes its greedy action.  Without the rest after an action a robot cut
    short (``controller.action_rest_s``), robots jammed beside a landmark (seen all round, within
    0.5 m) chose the same action into the jam every few ticks, were cut short again and never
    left: on these seeds 5 and 6 of the 10 robots stood still for the last 20000 s, and the
    swarm's actions per 20000 s rose from about 4500 to about 45000 (docs/model.md §5).
    """
    overrides = [
        ("controller.method", "rla"),
        ("controller.rla.schedule", "vdbe"),
        ("controller.rla.sigma", 50.0),
        ("duration", 200000.0),
        ("sensing.fov_deg", 360.0),  # where it was found: a landmark beside the robot is always in view
    ]
    sc = load_scenario("paper-dynamic", overrides)
    swarm = Swarm(sc, seed=seed, trace=True)

    def actions() -> int:
        return sum(len(rec.rows) for rec in swarm.recorders)

    swarm.run(80000.0)
    before = actions()
    swarm.run(100000.0)
    rate_before = actions() - before  # in the 20000 s before the move
    swarm.run(180000.0)
    w = swarm.world
    then = list(zip(w.xs, w.ys, strict=True))
    late = actions()
    swarm.run(sc.duration)
    still = [i for i, (x, y) in enumerate(then) if math.hypot(w.xs[i] - x, w.ys[i] - y) < 0.01]
    assert still == [], f"robots {still} did not move in the last 20000 s"
    assert actions() - late < 2 * rate_before, "the action rate ran away: robots retake cut-short actions"


def test_stuck_s_sees_robots_that_turn_in_place_and_kobot_sim_warns(capsys):
    """``ahead_half_angle_deg: 180`` makes every robot react to the wall behind it: it turns in place
    for ever.  ``blocked_s`` sees nothing (no robot pushes); ``stuck_s`` sees most of the run."""
    from sim_hal.cli import main

    over = [("controller.beeclust.ahead_half_angle_deg", 180.0), ("duration", 3000.0)]
    swarm = Swarm(load_scenario("paper-static", over), seed=1)
    swarm.run(3000.0)
    s = swarm.summary()
    assert s["blocked_s"] == 0.0
    assert s["stuck_s"] > 0.5 * 10 * swarm.t
    main(["--seed", "1", "--duration", "3000", "--set", "controller.beeclust.ahead_half_angle_deg=180",
          "--json", "--quiet"])  # fmt: skip
    out, err = capsys.readouterr()
    assert err.count("warning") == 1 and "stuck_s" in err and "degenerate" in err
    assert '"stuck_s": ' in out
    main(["--seed", "1", "--duration", "3000", "--json", "--quiet"])
    out, err = capsys.readouterr()
    assert "warning" not in err and '"stuck_s": 0.0' in out


def test_a_robot_in_a_wait_is_not_stuck_and_one_held_still_is():
    """Two robots meeting on the cue wait (w_max 1000 s) without counting; an outside-driven robot
    is not counted; a stepped robot that only turns counts from its first minute on."""
    sc = load_scenario("paper-static", [("robots", 2), ("controller.beeclust.w_max", 1000.0)])
    swarm = Swarm(sc, seed=3)
    w = swarm.world
    w.put(0, 1.41, 1.41, 0.0)
    w.put(1, 1.41 + 2 * w.radius + 0.001, 1.41, math.pi)  # face to face at the cue's centre
    swarm.run(600.0)
    assert all(c.state.name == "WAIT" for c in swarm.controllers)
    assert swarm.summary()["stuck_s"] == 0.0
    # robot 0 driven from outside, robot 1 stepped but told to spin: only robot 1 counts
    swarm = Swarm(load_scenario("paper-static", [("robots", 2)]), seed=3, external=(0,))
    swarm.world.put(0, 1.0, 3.0, 0.0)
    swarm.world.put(1, 2.0, 1.0, 0.0)
    swarm.controllers[1].step = lambda frame, now, rng: MotionCommand(0.0, 1.0)
    for _ in range(400):  # 204.8 s
        swarm.step({0: MotionCommand(0.0, 0.0)})
    stuck = swarm.summary()["stuck_s"]
    assert 190.0 <= stuck <= 205.0  # sampled every 10 s: from the first sample to the last
    assert swarm.stuck.counted == [False, True]
