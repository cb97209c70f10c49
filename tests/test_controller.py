"""BEECLUST's state machine (docs/model.md §4), driven with hand-made frames."""

import math
import subprocess
import sys

import numpy as np
import pytest

from hal.frames import CLEAR, DARK_FLOOR, Kind, Pose, ProximityReading, SensorFrame
from hal.robot import RobotSpec
from kobot_agent.controller import Controller, State
from kobot_agent.params import BeeclustParams, ControllerParams

DT = 0.512


def frame(t=0.0, intensity=0.0, robot_at=None, wall_at=None, theta=0.0, gap=0.03):
    readings = list(CLEAR)
    if robot_at is not None:
        readings[robot_at] = ProximityReading(Kind.ROBOT, gap)
    if wall_at is not None:
        readings[wall_at] = ProximityReading(Kind.OBSTACLE, gap)
    prox = CLEAR if robot_at is None and wall_at is None else tuple(readings)
    floor = DARK_FLOOR if intensity == 0 else (intensity,) * 4
    return SensorFrame(t, floor, float(intensity), prox, (), Pose(0.0, 0.0, theta))


def make(**bee):
    return Controller(ControllerParams(beeclust=BeeclustParams(**bee)), RobotSpec(), DT)


@pytest.mark.parametrize(
    ("intensity", "wait"), [(0, 0.0), (100, 80.0), (255, 120 * 65025 / 70025), (50, 40.0)]
)
def test_wait_formula_eq1(intensity, wait):
    assert math.isclose(BeeclustParams().wait_s(intensity), wait)


def test_walks_forward_at_full_speed():
    c = make()
    cmd = c.step(frame(), 0.0, np.random.default_rng(0))
    assert (cmd.v, cmd.omega) == (0.14, 0.0)


def test_encounter_on_the_cue_waits_then_turns_then_escapes():
    c = make()
    rng = np.random.default_rng(1)
    cmd = c.step(frame(t=10.0, intensity=100, robot_at=0), 10.0, rng)
    assert c.state is State.WAIT and (cmd.v, cmd.omega) == (0.0, 0.0)
    assert math.isclose(cmd.hold_until, 10.0 + 80.0)
    assert c.step(frame(t=89.0, intensity=100, robot_at=0), 89.0, rng).hold_until == cmd.hold_until
    turn = c.step(frame(t=90.0, intensity=100, robot_at=0), 90.0, rng)
    assert c.state is State.TURN and turn.v == 0.0 and turn.omega != 0.0
    # the turn is done by odometry; a robot ahead during the 5 s escape is avoided, not waited for
    heading = turn.omega * DT
    walk = c.step(frame(t=90.5, intensity=100, theta=heading), 90.5, rng)
    assert c.state is State.WALK and walk.v == 0.14
    avoid = c.step(frame(t=91.0, intensity=100, robot_at=0, theta=heading), 91.0, rng)
    assert c.state is State.TURN and avoid.v == 0.0
    assert c.state is not State.WAIT
    # once the escape is over (5 s after the wait ended) a robot ahead is an encounter again
    c.step(frame(t=95.1, intensity=100, theta=avoid.omega * DT + heading), 95.1, rng)
    c.step(frame(t=95.6, intensity=100, robot_at=0, theta=avoid.omega * DT + heading), 95.6, rng)
    assert c.state is State.WAIT


def test_encounter_off_the_cue_only_turns_and_starts_no_escape():
    c = make()
    rng = np.random.default_rng(0)
    cmd = c.step(frame(robot_at=1), 0.0, rng)
    assert c.state is State.TURN and cmd.v == 0.0 and cmd.hold_until == 0.0
    # the escape follows a wait only: on the cue, the next robot ahead is an encounter at once
    c.step(frame(t=0.5, theta=cmd.omega * DT), 0.5, rng)
    c.step(frame(t=1.0, intensity=100, robot_at=0, theta=cmd.omega * DT), 1.0, rng)
    assert c.state is State.WAIT


def test_side_and_rear_robots_that_do_not_touch_are_not_encounters():
    for k in (2, 3, 4, 5, 6):
        c = make()
        cmd = c.step(frame(intensity=200, robot_at=k, gap=0.03), 0.0, np.random.default_rng(0))
        assert c.state is State.WALK and cmd.v == 0.14, k


@pytest.mark.parametrize("k", [2, 6])
def test_a_robot_touching_the_side_is_an_encounter(k):
    """At a side sensor a body within touch_m may block the way: the robot never pushes on."""
    c = make()
    cmd = c.step(frame(intensity=200, robot_at=k, gap=0.004), 0.0, np.random.default_rng(0))
    assert c.state is State.WAIT and cmd.v == 0.0
    c = make()
    cmd = c.step(frame(robot_at=k, gap=0.004), 0.0, np.random.default_rng(0))
    assert c.state is State.TURN and cmd.v == 0.0  # off the cue: a random turn


@pytest.mark.parametrize("k", [3, 4, 5])
def test_a_robot_touching_the_back_is_ignored(k):
    c = make()
    cmd = c.step(frame(intensity=200, robot_at=k, gap=0.0), 0.0, np.random.default_rng(0))
    assert c.state is State.WALK and cmd.v == 0.14


def test_obstacle_turns_into_the_half_plane_away_from_it():
    rng = np.random.default_rng(3)
    turns = []
    for _ in range(400):
        c = make()
        cmd = c.step(frame(wall_at=1), 0.0, rng)  # wall at 45 deg left
        turns.append(cmd.omega * DT)
    away = math.radians(45) + math.pi
    offsets = [(t - away + math.pi) % (2 * math.pi) - math.pi for t in turns]
    assert max(offsets) <= math.pi / 2 and min(offsets) >= -math.pi / 2
    assert max(offsets) > 1.3 and min(offsets) < -1.3  # the whole half plane is used


def test_a_turn_that_ends_within_the_tolerance_is_done():
    """A real drive leaves a few mrad of every turn (whole mm/s wheel speeds): that is done."""
    c = make()
    rng = np.random.default_rng(0)
    cmd = c.step(frame(wall_at=0), 0.0, rng)
    goal = cmd.omega * DT
    short = goal - math.radians(0.3) * (1 if goal > 0 else -1)
    walk = c.step(frame(theta=short), 0.5, rng)
    assert c.state is State.WALK and walk.v == 0.14


def test_turn_takes_more_ticks_when_the_rate_limit_needs_it():
    c = Controller(ControllerParams(), RobotSpec(max_turn_rate=1.0), DT)
    cmd = c.step(frame(wall_at=0), 0.0, np.random.default_rng(0))
    assert abs(cmd.omega) <= 1.0
    again = c.step(frame(theta=cmd.omega * DT), 0.5, np.random.default_rng(0))
    assert c.state is State.TURN and again.v == 0.0


PURE = [
    "controller.py",
    "params.py",
    "learning.py",
    "schedules.py",
    "events.py",
    "methods/base.py",
    "methods/beeclust.py",
    "methods/rla.py",
    "methods/lba.py",
]
FORBIDDEN = {
    "time",
    "random",
    "socket",
    "os",
    "cv2",
    "serial",
    "sim_hal",
    "hal.kobot",
    "matplotlib",
    "threading",
}


@pytest.mark.parametrize("name", PURE)
def test_controller_modules_do_no_io_and_read_no_clock(name):
    import ast
    from pathlib import Path

    import kobot_agent

    tree = ast.parse((Path(kobot_agent.__file__).parent / name).read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            mods = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mods = [node.module or ""]
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            assert node.func.id not in ("open", "print", "input"), f"{name} calls {node.func.id}()"
            continue
        else:
            continue
        for m in mods:
            assert not any(m == f or m.startswith(f + ".") for f in FORBIDDEN), f"{name} imports {m}"


def test_importing_the_controller_loads_no_backend():
    code = (
        "import sys, kobot_agent.controller, kobot_agent.methods.rla, kobot_agent.methods.lba;"
        "print(','.join(m for m in ('cv2', 'serial', 'sim_hal', 'hal.kobot') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == ""
