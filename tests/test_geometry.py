"""The geometry module and the landmark-frame transform of docs/model.md §1."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.frames import LandmarkSighting, Pose
from hal.geometry import frame_to_robot, landmark_to_robot, robot_to_frame, rotate, wrap_angle
from sim_hal.scenario import load_scenario
from sim_hal.sensing import Senses
from sim_hal.world import World


def test_wrap_angle_folds_into_half_open_interval():
    assert wrap_angle(0.0) == 0.0
    assert math.isclose(wrap_angle(3 * math.pi / 2), -math.pi / 2)
    assert math.isclose(wrap_angle(-3 * math.pi / 2), math.pi / 2)
    assert wrap_angle(math.pi) == -math.pi
    for a in (-20.0, -7.5, 0.3, 9.9, 100.0):
        w = wrap_angle(a)
        assert -math.pi <= w < math.pi
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)


def test_psi_90_points_along_the_inward_normal():
    # marker 1 m straight ahead, its normal pointing back at the robot (yaw = pi)
    s = LandmarkSighting(0, 1.0, 0.0, math.pi)
    x, y = landmark_to_robot(s, 0.0, 0.5)  # psi = 90 deg, l = 0.5
    assert math.isclose(x, 0.5, abs_tol=1e-12) and math.isclose(y, 0.0, abs_tol=1e-12)


def test_frame_round_trip():
    pose = Pose(1.0, -2.0, 0.7)
    x, y = robot_to_frame(pose, 0.3, 0.4)
    bx, by = frame_to_robot(pose, x, y)
    assert math.isclose(bx, 0.3) and math.isclose(by, 0.4)
    rx, ry = rotate(1.0, 0.0, math.pi / 2)
    assert math.isclose(rx, 0.0, abs_tol=1e-12) and math.isclose(ry, 1.0)


_SCENARIO = load_scenario("paper-static", [("robots", 1)])


@settings(max_examples=200, deadline=None)
@given(
    marker=st.integers(0, 5),
    dist=st.floats(0.15, 0.49),
    spread=st.floats(-0.9, 0.9),
    look=st.floats(-0.5, 0.5),
    length=st.floats(0.1, 5.0),
    psi=st.floats(0.0, math.pi),
)
def test_landmark_vector_lands_on_one_world_point_from_any_pose(marker, dist, spread, look, length, psi):
    """Sightings from many poses turn the same landmark-frame vector into one world point."""
    world = World(_SCENARIO, np.random.default_rng(0))
    lm = world.landmarks[marker]
    # a robot in front of the marker, at angle `spread` off its normal, facing it (+- look)
    normal = math.atan2(lm.ny, lm.nx)
    px = lm.x + dist * math.cos(normal + spread)
    py = lm.y + dist * math.sin(normal + spread)
    heading = math.atan2(lm.y - py, lm.x - px) + look
    world.put(0, px, py, heading)
    sightings = [s for s in Senses(world).frame(0, 0.0).landmarks if s.marker_id == lm.marker_id]
    assert len(sightings) == 1
    ax, ay = length * math.cos(psi), length * math.sin(psi)
    tx, ty = landmark_to_robot(sightings[0], ax, ay)
    wx, wy = robot_to_frame(Pose(px, py, heading), tx, ty)
    # landmark frame: y is the inward normal, x the normal turned clockwise
    ex = lm.x + ax * lm.ny + ay * lm.nx
    ey = lm.y - ax * lm.nx + ay * lm.ny
    assert math.isclose(wx, ex, abs_tol=1e-9) and math.isclose(wy, ey, abs_tol=1e-9)
