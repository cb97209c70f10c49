"""The overhead-camera pose source on frames rendered from the simulator's world, and its marker sheets.

The frames: 10 robots of a real-6 swarm (2.8 x 2.8 m) at their true poses, 1280x960, seen by a
slightly tilted ceiling camera with a wide webcam's lens (barrel distortion, an off-centre
principal point, blur, vignetting, noise; sim_hal/overhead_render.py).  The tracker gets the
camera's intrinsics as kobot-calibrate would write them.  CI runs these again on Debian 12's
OpenCV 4.6 (marker ``robot``): the source must work on both APIs.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers import wait_until
from hypothesis import given, settings
from hypothesis import strategies as st

cv2 = pytest.importorskip("cv2")
pytestmark = pytest.mark.robot

from hal.config import ConfigError, build  # noqa: E402
from hal.geometry import wrap_angle  # noqa: E402
from hal.kobot import cvcompat  # noqa: E402
from sim_hal.overhead_render import CeilingCamera, OverheadRenderer, arena_for, robot_poses  # noqa: E402
from sim_hal.scenario import load_scenario  # noqa: E402
from sim_hal.swarm import Swarm  # noqa: E402
from tools import markers  # noqa: E402
from tools.arena.sources import PoseFrame, SourceError, open_source  # noqa: E402
from tools.arena.sources.overhead import (  # noqa: E402
    OverheadSettings,
    OverheadSource,
    OverheadTracker,
    _LatestFrame,
    open_overhead,
)

TICK_S = 0.512  # the frames are the swarm's ticks
IDS = tuple(range(1, 11))  # the robots' marker ids: their mocap_id, 1-based
SETTINGS = OverheadSettings()  # the defaults: real-6's 2.8 x 2.8 m arena, corners outside it


class Scene:
    """The renderer and a swarm moving under it; ``frames(n)`` renders the next n ticks."""

    def __init__(self, seed: int, ids: tuple[int, ...] = IDS) -> None:
        scenario = load_scenario("real-6", [("robots", len(ids))])
        s = SETTINGS
        corners = [(i, x, y) for i, (x, y) in zip(s.corner_ids, s.corner_points().tolist(), strict=True)]
        arena = arena_for(scenario, corners, s.corner_marker_m, s.robot_marker_m, s.marker_height_m)
        self.camera = CeilingCamera(x=1.4, y=1.4, height_m=2.8)
        self.renderer = OverheadRenderer(self.camera, arena, s.dictionary)
        self.swarm = Swarm(scenario, seed)
        self.swarm.run(120.0)  # off the start positions
        self.ids = ids
        self.rng = np.random.default_rng(seed)

    def frames(self, n: int) -> Iterator[tuple[float, list, np.ndarray]]:
        for _ in range(n):
            self.swarm.step()
            truth = robot_poses(self.swarm, self.ids)
            yield self.swarm.t, truth, self.renderer.render(truth, self.rng)


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene(seed=41)


def calibration_file(path: Path, scene: Scene) -> Path:
    """The camera's intrinsics in kobot-calibrate camera's YAML format."""
    doc = {
        "image_size": list(scene.camera.size),
        "camera_matrix": scene.renderer.camera_matrix.tolist(),
        "dist_coeffs": scene.renderer.dist_coeffs.tolist(),
    }
    path.write_text(yaml.safe_dump(doc))
    return path


def errors(frames: list[tuple[list, tuple]]) -> tuple[np.ndarray, np.ndarray, int]:
    """Position errors (m) and heading errors (deg) of every robot found, and how many were not."""
    pos, head, missed = [], [], 0
    for truth, bodies in frames:
        seen = {b.body: b for b in bodies}
        for robot in truth:
            b = seen.get(robot.marker_id)
            if b is None:
                missed += 1
                continue
            assert b.tracked
            pos.append(math.hypot(b.x - robot.x, b.y - robot.y))
            head.append(abs(math.degrees(wrap_angle(b.theta - robot.theta))))
    return np.array(pos), np.array(head), missed


# -- accuracy ---------------------------------------------------------------------------------------


def test_poses_within_a_centimetre_and_two_degrees_at_the_median(tmp_path: Path, scene: Scene) -> None:
    calibration = str(calibration_file(tmp_path / "cam.yaml", scene))
    s = build(OverheadSettings, {"calibration": calibration, "fps": 1 / TICK_S})  # a frame a tick
    folder = tmp_path / "frames"
    folder.mkdir()
    truths = []
    for k, (_, truth, image) in enumerate(scene.frames(24)):
        cv2.imwrite(str(folder / f"frame-{k:03d}.png"), image)
        truths.append(truth)
    source = open_overhead(str(folder), s)  # an image folder: the VIDEO path without a codec
    try:
        got = [source.read(1.0) for _ in truths]
        assert source.read(1.0) is None  # the end
        stats = source.stats()
    finally:
        source.close()
    assert all(isinstance(f, PoseFrame) for f in got)
    assert [f.t for f in got] == pytest.approx([k / s.fps for k in range(len(truths))])
    pos, head, missed = errors([(t, f.bodies) for t, f in zip(truths, got, strict=True)])
    assert np.median(pos) <= 0.01 and np.median(head) <= 2.0, (np.median(pos), np.median(head))
    assert np.percentile(pos, 95) <= 0.01  # every robot, not only the median one (about 1 mm here)
    assert missed <= 0.05 * 10 * len(truths), stats
    assert stats["frames"] == len(truths) and stats["no_homography"] == 0 and stats["unknown_bodies"] == 0


def test_the_camera_pose_comes_out_of_the_corner_markers(scene: Scene) -> None:
    tracker = OverheadTracker(SETTINGS, scene.renderer.camera_matrix, scene.renderer.dist_coeffs)
    t, _, image = next(scene.frames(1))
    tracker.process(image, t)
    assert tracker.maps is not None
    assert np.abs(tracker.maps.camera - [1.4, 1.4, 2.8]).max() < 0.01  # the optical centre, 1 cm


def test_without_the_plane_of_the_markers_robots_would_drift_outward(scene: Scene) -> None:
    """marker_height_m matters: at 0 (the floor's homography) each robot is placed too far out, by
    its distance from under the camera times h / (H - h), as the geometry says."""
    h, big_h = SETTINGS.marker_height_m, scene.camera.height_m
    flat = OverheadTracker(
        OverheadSettings(marker_height_m=0.0), scene.renderer.camera_matrix, scene.renderer.dist_coeffs
    )
    checked = 0
    for t, truth, image in scene.frames(3):
        placed = {b.body: b for b in flat.process(image, t)}
        for robot in truth:
            b = placed.get(robot.marker_id)
            if b is None:
                continue
            off = math.hypot(robot.x - scene.camera.x, robot.y - scene.camera.y)
            drift = math.hypot(b.x - robot.x, b.y - robot.y)
            assert abs(drift - off * h / (big_h - h)) < 0.004, (off, drift)  # tilt and noise: mm
            checked += 1
    assert checked >= 25


# -- a video, a live camera, lost markers -------------------------------------------------------------


def write_video(path: Path, images: list[np.ndarray], fps: float) -> bool:
    h, w = images[0].shape
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    if not writer.isOpened():
        return False
    for image in images:
        writer.write(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))
    writer.release()
    return path.stat().st_size > 0


def test_a_video_file_through_open_source(tmp_path: Path, scene: Scene) -> None:
    """overhead:VIDEO, the station's way in (open_source with the overhead settings as a mapping)."""
    frames = list(scene.frames(12))
    video = tmp_path / "run.avi"
    assert write_video(video, [img for _, _, img in frames], 1 / TICK_S)
    calibration = calibration_file(tmp_path / "cam.yaml", scene)
    source = open_source(f"overhead:{video}", overhead={"calibration": str(calibration)})
    try:
        got = []
        while (frame := source.read(1.0)) is not None:
            got.append(frame)
    finally:
        source.close()
    assert len(got) == len(frames)
    assert [f.t for f in got] == pytest.approx([k * TICK_S for k in range(len(frames))], abs=1e-3)
    pos, head, missed = errors([(truth, f.bodies) for (_, truth, _), f in zip(frames, got, strict=True)])
    # through MJPG's compression, still well within the bounds
    assert np.median(pos) <= 0.01 and np.median(head) <= 2.0 and missed <= 6, (pos, head, missed)


def test_a_live_camera_keeps_the_newest_frame_and_times_out(tmp_path: Path, scene: Scene) -> None:
    """The DEVICE path's reader thread, fed by a real frame source (a video paced at 25 fps)."""
    from hal.kobot.camera import ReplaySource

    frames = list(scene.frames(6))
    video = tmp_path / "live.avi"
    assert write_video(video, [img for _, _, img in frames], 25.0)
    camera = (scene.renderer.camera_matrix, scene.renderer.dist_coeffs)
    reader = _LatestFrame(ReplaySource(video, fps=25.0))
    source = OverheadSource("test", SETTINGS, camera, reader, True, 25.0)
    try:
        assert wait_until(lambda: reader.failures > 0, 10)  # the video ended: the camera "fails"
        frame = source.read(1.0)  # the newest frame, the older ones dropped
        assert frame is not None and len(frame.bodies) >= 7
        pos, _, _ = errors([(frames[-1][1], frame.bodies)])  # the last frame's robots, where they were
        assert pos.max() < 0.01
        assert source.read(0.2) is None  # nothing new: a timeout, not a block
        stats = source.stats()
        assert stats["frames_dropped"] >= 4 and stats["read_failures"] >= 1
    finally:
        source.close()


def test_a_lost_marker_is_left_out_and_hidden_corners_keep_the_last_homography(scene: Scene) -> None:
    renderer = scene.renderer
    tracker = OverheadTracker(SETTINGS, renderer.camera_matrix, renderer.dist_coeffs)
    t, truth, image = next(scene.frames(1))
    first = {b.body for b in tracker.process(image, t)}
    assert len(first) >= 8
    gone = truth[0].marker_id
    hidden = OverheadRenderer(scene.camera, dataclasses.replace(renderer.arena, corners=()))
    bodies = tracker.process(hidden.render(truth[1:], scene.rng), t + 5.0)  # no corners, robot gone
    assert gone not in {b.body for b in bodies} and len(bodies) >= 7
    pos, _, _ = errors([(truth[1:], bodies)])
    assert pos.max() < 0.01  # placed by the homography held from the first frame
    assert tracker.counts["corners_held"] == 1
    cold = OverheadTracker(SETTINGS, renderer.camera_matrix, renderer.dist_coeffs)
    assert cold.process(hidden.render(truth, scene.rng), t) == ()  # never a homography: no poses
    assert cold.counts["no_homography"] == 1


def test_duplicates_and_unknown_markers_are_dropped_and_counted(scene: Scene) -> None:
    tracker = OverheadTracker(SETTINGS, scene.renderer.camera_matrix, scene.renderer.dist_coeffs)
    for t, truth, _ in scene.frames(3):  # three poses: ArUco's rare miss is not a miss of the rule
        odd = [  # in open floor, well apart: two robots showing id 1, one showing id 80
            truth[0]._replace(x=0.6, y=0.6, theta=0.3),
            truth[1]._replace(marker_id=truth[0].marker_id, x=2.2, y=0.6, theta=-0.4),
            truth[2]._replace(marker_id=80, x=2.2, y=2.2, theta=1.0),
        ]
        before = tracker.counts["duplicates"]
        bodies = {b.body for b in tracker.process(scene.renderer.render(odd + truth[3:], scene.rng), t)}
        if tracker.counts["duplicates"] > before:  # both seen: which one is robot 1? neither
            assert truth[0].marker_id not in bodies
        assert 80 not in bodies and bodies - {truth[0].marker_id} <= {r.marker_id for r in truth[3:]}
    assert tracker.counts["duplicates"] >= 2 and tracker.counts["unknown_bodies"] >= 2, tracker.counts


def test_corner_markers_in_the_wrong_order_give_no_poses_and_one_warning(
    scene: Scene, caplog: pytest.LogCaptureFixture
) -> None:
    swapped = OverheadSettings(corner_ids=(97, 96, 99, 98))  # mirrored: x runs the other way
    tracker = OverheadTracker(swapped, scene.renderer.camera_matrix, scene.renderer.dist_coeffs)
    for t, _, image in scene.frames(2):
        assert tracker.process(image, t) == ()
    assert sum("no view from above" in r.message for r in caplog.records) == 1


# -- settings -----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        ({"robot_ids": [10, 5]}, "overhead.robot_ids"),
        ({"corner_ids": [1, 2, 3, 4]}, "overhead.corner_ids"),
        ({"corner_ids": [96, 96, 98, 99]}, "overhead.corner_ids"),
        ({"robot_ids": [101, 200]}, "overhead.robot_ids"),
        ({"dictionary": "DICT_9X9_1"}, "overhead.dictionary"),
        ({"distortion": [0.1, 0.2]}, "overhead.distortion"),
        ({"dictionary": "DICT_4X4_100"}, "landmark"),
        ({"dictionary": "DICT_4X4_250", "robot_ids": [3, 20], "corner_ids": [96, 97, 98, 99]}, "robot_ids"),
        ({"dictionary": "DICT_4X4_50", "robot_ids": [10, 20], "corner_ids": [0, 30, 31, 32]}, "corner_ids"),
        ({"robot_marker_m": 0}, "overhead.robot_marker_m"),
        ({"arena_m": [2.8]}, "overhead.arena_m"),
        ({"corner_points_m": [[0, 0], [1, 0], [2, 0], [0, 1]]}, "overhead.corner_points_m"),
        ({"corner_points_m": [[0, 0], [1, 1], [1, 0], [0, 1]]}, "overhead.corner_points_m"),
        ({"matrix": [[0, 0, 640], [0, 800, 480], [0, 0, 1]]}, "overhead.matrix"),
    ],
)
def test_bad_settings_are_one_line_naming_the_key(data: dict, needle: str) -> None:
    with pytest.raises(ConfigError) as exc:
        build(OverheadSettings, data, "overhead.")
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_a_robot_top_id_range_clear_of_the_landmarks_is_fine_in_their_dictionary() -> None:
    s = build(
        OverheadSettings,
        {"dictionary": "DICT_4X4_100", "robot_ids": [50, 80], "corner_ids": [90, 91, 92, 93]},
    )
    assert s.robot_ids == (50, 80)


FAMILIES = [
    "DICT_4X4_50",
    "DICT_4X4_100",
    "DICT_4X4_250",
    "DICT_5X5_50",
    "DICT_5X5_100",
    "DICT_APRILTAG_16h5",
]


def marker_pixels(dictionary: str, marker_id: int) -> list[np.ndarray]:
    """The marker's drawn bits (one pixel a module), in all four rotations: an independent check."""
    d = cvcompat.dictionary(dictionary)
    bits = int(d.markerSize) + 2
    image = cvcompat.marker_image(d, marker_id, bits)
    return [np.rot90(image, k) for k in range(4)]


@settings(max_examples=30, deadline=None)
@given(
    ours=st.sampled_from(FAMILIES),
    theirs=st.sampled_from(FAMILIES[:3]),
    first=st.integers(0, 40),
    span=st.integers(0, 8),
    landmarks=st.lists(st.integers(0, 29), min_size=1, max_size=6, unique=True),
)
def test_accepted_settings_never_share_a_pattern_with_a_landmark(
    ours: str, theirs: str, first: int, span: int, landmarks: list[int]
) -> None:
    """Whatever the settings accept, no robot-top or corner marker looks like a landmark to a robot."""
    corners = [first + span + 1 + k for k in range(4)]  # just past the robots' range
    data = {
        "dictionary": ours,
        "robot_ids": [first, first + span],
        "corner_ids": corners,
        "landmark_dictionary": theirs,
        "landmark_ids": landmarks,
    }
    try:
        build(OverheadSettings, data, "overhead.")
    except ConfigError as exc:
        if "ids 0.." in str(exc):  # not in the (small) dictionary
            return
        accepted = False
    else:
        accepted = True
    landmark_images = [p for i in landmarks for p in marker_pixels(theirs, i)]
    ours_images = [marker_pixels(ours, i)[0] for i in [*range(first, first + span + 1), *corners]]
    shared = any(a.shape == b.shape and np.array_equal(a, b) for a in ours_images for b in landmark_images)
    assert accepted == (not shared)


@settings(max_examples=60, deadline=None)
@given(
    arena=st.tuples(st.floats(0.5, 10.0), st.floats(0.5, 10.0)),
    offset=st.floats(0.0, 1.0),
    height=st.floats(0.0, 0.5),
    above=st.floats(0.5, 8.0),
    where=st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1.0)),
    heading=st.floats(-math.pi, math.pi),
    tilt_deg=st.floats(0.0, 10.0),
    focal=st.floats(300.0, 3000.0),
)
def test_any_accepted_geometry_is_measured_exactly(
    arena, offset, height, above, where, heading, tilt_deg, focal
) -> None:
    """Whatever arena, corner points, marker height and camera pose: the corner markers' centres
    give the camera's pose and the markers' plane exactly (no rendering: a pinhole's projection)."""
    from sim_hal.camera_render import world_from_optical
    from tools.arena.sources.overhead import plane_maps, to_plane

    try:
        s = build(
            OverheadSettings, {"arena_m": list(arena), "corner_offset_m": offset, "marker_height_m": height}
        )
    except ConfigError:
        return
    k = np.array([[focal, 0.0, 640.0], [0.0, focal, 480.0], [0.0, 0.0, 1.0]])
    centre = np.array([where[0] * arena[0], where[1] * arena[1], height + above])
    rot = world_from_optical(heading, math.radians(90.0 - tilt_deg))

    def project(points: np.ndarray) -> np.ndarray:
        cam = (points - centre) @ rot
        return (cam @ k.T)[:, :2] / cam[:, 2:3]

    floor = np.column_stack([s.corner_points(), np.zeros(4)])
    if ((floor - centre) @ rot)[:, 2].min() <= 0.01:
        return  # a corner at or beyond the camera's horizon: no camera sees it
    maps = plane_maps(project(floor), s.corner_points(), k, height)
    assert maps is not None
    scale = max(arena) + above
    assert np.abs(maps.camera - centre).max() < 1e-9 * scale  # exact, to rounding
    rng = np.random.default_rng(0)
    targets = np.column_stack([rng.uniform(0, arena[0], 5), rng.uniform(0, arena[1], 5), np.full(5, height)])
    assert np.abs(to_plane(maps.markers, project(targets)) - targets[:, :2]).max() < 1e-9 * scale


def test_undistort_points_inverts_the_lens_to_the_corners_on_either_api() -> None:
    """cvcompat.undistort_points: iterated to convergence (undistortPointsIter on 4.x, criteria on 5.x)."""
    cam = CeilingCamera()
    k, dist = cam.matrix(), np.array(cam.distortion)
    rng = np.random.default_rng(3)
    normalised = np.column_stack([rng.uniform(-0.85, 0.85, 200), rng.uniform(-0.62, 0.62, 200), np.ones(200)])
    distorted, _ = cv2.projectPoints(normalised.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k, dist)
    ideal = cvcompat.undistort_points(distorted.reshape(-1, 2), k, dist)
    expected = (normalised @ k.T)[:, :2]
    assert np.abs(ideal - expected).max() < 1e-3  # pixels, out to the image's corners


# -- opening, bad input ------------------------------------------------------------------------------


def test_sources_that_are_not_there_are_one_line(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("x")
    (tmp_path / "fake.avi").write_text("not a video")
    image = tmp_path / "one.png"
    cv2.imwrite(str(image), np.zeros((10, 10), np.uint8))
    cases = {
        str(tmp_path / "nothing.avi"): "no such",
        str(tmp_path / "notes.txt"): "not a camera",
        str(tmp_path / "fake.avi"): "fake.avi",
        str(image): "one image",
        str(tmp_path / "empty-dir"): "no such",
    }
    for spec, needle in cases.items():
        with pytest.raises(SourceError) as exc:
            open_overhead(spec, SETTINGS)
        assert needle in str(exc.value) and "\n" not in str(exc.value), (spec, exc.value)
    with pytest.raises(SourceError, match=r"overhead\.calibration"):
        open_overhead(str(tmp_path), OverheadSettings(calibration=str(tmp_path / "missing.yaml")))


# -- kobot-markers' robot-top and corner sheets ---------------------------------------------------------


def detect_pages(out: Path, dictionary: str) -> dict[int, float]:
    """marker id -> mean edge (px) over every page of a sheet."""
    found = {}
    detector = cvcompat.MarkerDetector(cvcompat.dictionary(dictionary))
    for page in sorted(out.parent.glob(f"{out.name}*.png")):
        ids, quads = detector.detect(cv2.imread(str(page), cv2.IMREAD_GRAYSCALE))
        for i, q in zip(ids, quads, strict=True):
            found[i] = float(np.linalg.norm(q - np.roll(q, -1, axis=0), axis=1).mean())
    return found


def test_the_robot_top_sheet_prints_ten_markers_at_their_size(tmp_path: Path) -> None:
    out = tmp_path / "robots"
    assert markers.main(["--sheet", "robots", "--dpi", "150", "--out", str(out)]) == 0
    found = detect_pages(out, SETTINGS.dictionary)
    assert sorted(found) == list(IDS)
    edge_px = SETTINGS.robot_marker_m * 1000 / 25.4 * 150
    assert all(abs(e - edge_px) < 2.0 for e in found.values())
    assert out.with_suffix(".pdf").read_bytes().count(b"/Type /Page ") == 3  # four cards a page


def test_the_corner_sheet_follows_the_arena_config(tmp_path: Path) -> None:
    config = tmp_path / "arena.yaml"
    config.write_text(
        yaml.safe_dump(
            {"overhead": {"robot_ids": [1, 19], "corner_ids": [20, 21, 22, 23], "corner_marker_m": 0.08}}
        )
    )
    out = tmp_path / "corners"
    assert (
        markers.main(["--sheet", "corners", "--arena-config", str(config), "--dpi", "150", "--out", str(out)])
        == 0
    )
    found = detect_pages(out, SETTINGS.dictionary)
    assert sorted(found) == [20, 21, 22, 23]
    assert all(abs(e - 80 / 25.4 * 150) < 2.0 for e in found.values())
    assert len(list(tmp_path.glob("corners*.png"))) == 4  # one a page


def test_a_bad_arena_config_is_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "arena.yaml"
    config.write_text(yaml.safe_dump({"overhead": {"robot_ids": [5, 1]}}))
    with pytest.raises(SystemExit) as exc:
        markers.main(["--sheet", "robots", "--arena-config", str(config), "--out", str(tmp_path / "x")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "overhead.robot_ids" in err[0]


def test_the_documented_keys_are_the_settings() -> None:
    """docs/arena.md's overhead key table lists every OverheadSettings key with its default."""
    import dataclasses as dc

    from hal.config import to_dict

    doc = (Path(__file__).resolve().parents[1] / "docs" / "arena.md").read_text()
    section = doc.split("#### Config keys (`overhead`", 1)[1].split("\n#", 1)[0]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[0].startswith("`") and cells[1].startswith("`"):
            rows[cells[0].strip("`")] = yaml.safe_load(cells[1].strip("`"))
    defaults = {f.name: to_dict(getattr(SETTINGS, f.name)) for f in dc.fields(SETTINGS)}
    assert rows == defaults
