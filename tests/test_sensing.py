"""What a simulated robot perceives: walls vs robots, ranges, field of view, floor."""

import math

import numpy as np

from hal.frames import CLEAR, DARK_FLOOR, Kind
from sim_hal.scenario import load_scenario
from sim_hal.sensing import Senses
from sim_hal.world import World


def _world(n: int, *poses, **over) -> tuple[World, Senses]:
    sc = load_scenario("paper-static", [("robots", n), *over.items()])
    world = World(sc, np.random.default_rng(0))
    for i, (x, y, th) in enumerate(poses):
        world.put(i, x, y, th)
    return world, Senses(world)


def test_open_floor_sees_nothing():
    _, senses = _world(1, (1.4, 4.5, 0.3))
    f = senses.frame(0, 0.0)
    assert f.proximity is CLEAR and f.floor_raw is DARK_FLOOR and f.landmarks == () and f.intensity == 0.0


def test_robot_ahead_is_a_robot_with_its_surface_gap():
    _, senses = _world(2, (1.0, 4.0, 0.0), (1.0 + 0.12 + 0.05, 4.0, 2.0))
    f = senses.frame(0, 0.0)
    assert f.proximity[0].kind is Kind.ROBOT
    assert math.isclose(f.proximity[0].range_m, 0.05, abs_tol=1e-9)
    assert [r.kind for r in f.proximity[1:]] == [Kind.NONE] * 7
    # the other one sees it behind-left: bearing pi - 2 rad ~ 65 deg -> the 45 deg sensor
    g = senses.frame(1, 0.0)
    k = [r.kind for r in g.proximity].index(Kind.ROBOT)
    assert k == round(math.degrees(math.pi - 2.0) / 45) % 8


def test_robot_beyond_r_col_is_not_seen():
    _, senses = _world(2, (1.0, 4.0, 0.0), (1.0 + 0.12 + 0.061, 4.0, 0.0))
    assert senses.frame(0, 0.0).proximity is CLEAR


def test_wall_is_an_obstacle_on_the_sensors_facing_it():
    _, senses = _world(1, (0.10, 4.0, math.pi))  # 4 cm from the wall x = 0, facing it
    f = senses.frame(0, 0.0)
    kinds = [r.kind for r in f.proximity]
    assert kinds[0] is Kind.OBSTACLE and math.isclose(f.proximity[0].range_m, 0.04)
    assert kinds[4] is Kind.NONE  # the sensor facing into the arena
    assert Kind.ROBOT not in kinds


def test_landmark_needs_range_field_of_view_and_the_marker_face():
    # landmark 1 sits at (0, h/2) facing +x; the real camera's 62.2 deg (the paper preset's is wider)
    h2 = 5.65 / 2
    pi_cam = {"sensing.fov_deg": 62.2}
    _, senses = _world(1, (0.4, h2, math.pi), **pi_cam)
    (s,) = senses.frame(0, 0.0).landmarks
    assert (
        s.marker_id == 1 and math.isclose(s.range_m, 0.4) and math.isclose(s.bearing_rad, 0.0, abs_tol=1e-12)
    )
    assert math.isclose(abs(s.yaw_rad), math.pi)  # its normal points back at the robot
    _, senses = _world(1, (0.51, h2, math.pi))  # out of range
    assert senses.frame(0, 0.0).landmarks == ()
    _, senses = _world(1, (0.4, h2, math.pi + math.radians(32)), **pi_cam)  # just outside the view
    assert senses.frame(0, 0.0).landmarks == ()
    _, senses = _world(1, (0.4, h2, math.pi + math.radians(30)), **pi_cam)  # just inside
    assert len(senses.frame(0, 0.0).landmarks) == 1
    _, senses = _world(1, (0.4, h2, 0.0), **pi_cam)  # looking away
    assert senses.frame(0, 0.0).landmarks == ()
    # a 360 deg view sees it whatever the heading, but only from the marker's face
    _, senses = _world(1, (0.4, h2, 0.0), **{"sensing.fov_deg": 360.0})
    (s,) = senses.frame(0, 0.0).landmarks
    assert math.isclose(abs(s.bearing_rad), math.pi) and math.isclose(s.range_m, 0.4)


def test_floor_sensors_average_to_the_intensity():
    world, senses = _world(1, (1.41 + 0.2, 1.41, 0.0))
    f = senses.frame(0, 0.0)
    cue = world.cue
    expect = [
        cue.intensity(1.64, 1.41),
        cue.intensity(1.58, 1.41),
        cue.intensity(1.61, 1.44),
        cue.intensity(1.61, 1.38),
    ]
    assert all(math.isclose(a, b) for a, b in zip(f.floor_raw, expect, strict=True))
    assert math.isclose(f.intensity, sum(expect) / 4)
    assert f.floor_raw[0] < f.floor_raw[1]  # the front sensor is further from the centre: darker


def test_odometry_starts_at_its_own_origin_not_the_true_pose():
    _, senses = _world(1, (2.0, 3.0, 1.0))
    odo = senses.frame(0, 0.0).odometry
    assert (odo.x, odo.y, odo.theta) == (0.0, 0.0, 0.0)
