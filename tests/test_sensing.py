"""What a simulated robot perceives: walls vs robots, ranges, field of view, floor."""

import math

import numpy as np

from hal.commands import SILENT_CAMERA, SILENT_FLOOR, SILENT_PROXIMITY, silent_sensor
from hal.frames import CLEAR, DARK_FLOOR, NOTHING, PROXIMITY_BEARINGS_DEG, Kind, ProximityReading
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


def test_wall_rays_are_exactly_the_eight_ray_formula():
    """The near-wall shortcut (only rays that can point at a near wall) gives the same floats."""
    world, senses = _world(1, (1.0, 1.0, 0.0))
    limit = world.radius + senses.r_col
    rng = np.random.default_rng(5)

    def every_ray(x, y, th):
        readings = None
        for k, b in enumerate(PROXIMITY_BEARINGS_DEG):
            ux, uy = math.cos(th + math.radians(b)), math.sin(th + math.radians(b))
            best = math.inf
            if ux < -1e-12:
                best = min(best, x / -ux)
            elif ux > 1e-12:
                best = min(best, (world.width - x) / ux)
            if uy < -1e-12:
                best = min(best, y / -uy)
            elif uy > 1e-12:
                best = min(best, (world.height - y) / uy)
            if best <= limit:
                readings = readings or [NOTHING] * 8
                readings[k] = ProximityReading(Kind.OBSTACLE, max(best - world.radius, 0.0))
        return readings

    hits = 0
    for _ in range(20000):
        x = float(rng.choice([rng.uniform(0.06, 0.13), rng.uniform(world.width - 0.13, world.width - 0.06)]))
        y = float(rng.choice([rng.uniform(0.06, 0.13), rng.uniform(0.2, 5.0)]))
        # headings at and around the diagonals, where a ray grazes the edge of the reach
        th = float(rng.integers(-8, 9)) * math.pi / 4 + float(
            rng.choice([0.0, 1e-12, -1e-12, rng.uniform(-1, 1)])
        )
        expected = every_ray(x, y, th)
        assert senses._walls(x, y, th) == expected, (x, y, th)
        hits += expected is not None
    assert hits > 10000


def test_silent_is_exactly_the_frame_reporting_nothing():
    """Senses.silent answers for exactly the sensors asked about, as the frame would report them."""
    sc = load_scenario("paper-static", [("robots", 40), ("arena.width", 1.6), ("arena.height", 2.4)])
    rng = np.random.default_rng(2)
    masks = [SILENT_PROXIMITY, SILENT_CAMERA, silent_sensor(0) | silent_sensor(1) | silent_sensor(7)]
    masks += [silent_sensor(k) for k in range(8)]
    checked = silent_seen = 0
    for trial in range(60):
        world = World(sc, np.random.default_rng(trial))
        senses = Senses(world)
        for i in range(world.n):
            world.put(i, world.xs[i], world.ys[i], float(rng.uniform(-math.pi, math.pi)))
        for i in range(world.n):
            frame = senses.frame(i, 0.0)
            for bits in masks:
                quiet = all(frame.proximity[k].kind is Kind.NONE for k in range(8) if bits >> k & 1)
                quiet = quiet and not (bits & SILENT_CAMERA and frame.landmarks)
                assert senses.silent(i, bits) == quiet, (trial, i, bits)
                checked += 1
                silent_seen += quiet
            # the floor: silent only where it surely reads 0
            if senses.silent(i, SILENT_FLOOR):
                assert frame.intensity == 0.0 and frame.floor_raw == DARK_FLOOR
    assert checked > 20000 and 0 < silent_seen < checked
