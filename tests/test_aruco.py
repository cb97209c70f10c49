"""ArUco landmark detection on rendered frames, the camera sources and the camera thread."""

from __future__ import annotations

import logging
import math
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from helpers import wait_until

cv2 = pytest.importorskip("cv2")
pytestmark = pytest.mark.robot

from hal.frames import LandmarkSighting  # noqa: E402
from hal.geometry import wrap_angle  # noqa: E402
from hal.kobot import cvcompat  # noqa: E402
from hal.kobot.aruco import CameraMount, LandmarkDetector, bilinear, marker_object_points  # noqa: E402
from hal.kobot.camera import LandmarkCamera, ReplaySource, VideoCaptureSource, _to_gray, open_source  # noqa: E402
from sim_hal.camera_render import CameraPose, Marker, PinholeRenderer  # noqa: E402

EDGE = 0.05  # 5 cm markers (docs/model.md §8)
CAM_Z, MARKER_Z = 0.08, 0.07
ROBOT = (1.2, 0.7, 2.0)  # an arbitrary world pose, so world and robot frames differ


def pi_camera_v2(width: int, height: int) -> np.ndarray:
    """Pi camera v2 intrinsics at this resolution: 62.2 deg horizontal field of view."""
    f = 0.5 * width / math.tan(math.radians(62.2 / 2))
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def marker_seen_at(range_m: float, bearing: float, yaw_off: float, marker_id: int = 3) -> Marker:
    """A marker at (range, bearing) from the robot, its normal ``yaw_off`` from facing the robot."""
    x, y, th = ROBOT
    mx, my = x + range_m * math.cos(th + bearing), y + range_m * math.sin(th + bearing)
    return Marker(marker_id, mx, my, MARKER_Z, math.atan2(y - my, x - mx) + yaw_off, EDGE)


def expected(marker: Marker) -> tuple[float, float, float]:
    """Ground truth (range, bearing, yaw) of ``marker`` in the robot frame."""
    x, y, th = ROBOT
    dx, dy = marker.x - x, marker.y - y
    return math.hypot(dx, dy), wrap_angle(math.atan2(dy, dx) - th), wrap_angle(marker.normal_rad - th)


def camera_pose(mount: CameraMount | None = None) -> CameraPose:
    x, y, th = ROBOT
    if mount is None:
        return CameraPose(x, y, th, CAM_Z)
    ox, oy = mount.x * math.cos(th) - mount.y * math.sin(th), mount.x * math.sin(th) + mount.y * math.cos(th)
    return CameraPose(
        x + ox, y + oy, th + math.radians(mount.yaw_deg), mount.z, math.radians(mount.pitch_deg)
    )


def rig(size: tuple[int, int], **kwargs) -> tuple[PinholeRenderer, LandmarkDetector]:
    k = pi_camera_v2(*size)
    return PinholeRenderer(k, size), LandmarkDetector(k, None, EDGE, **kwargs)


def errors(s: LandmarkSighting, marker: Marker) -> tuple[float, float, float]:
    """Relative range error, bearing error (deg), yaw error (deg)."""
    r, b, y = expected(marker)
    return (
        abs(s.range_m - r) / r,
        abs(math.degrees(wrap_angle(s.bearing_rad - b))),
        abs(math.degrees(wrap_angle(s.yaw_rad - y))),
    )


@pytest.mark.parametrize("size", [(320, 240), (640, 480)])
def test_range_bearing_yaw_within_tolerance(size):
    """0.2-0.5 m, bearings across the field of view, marker yaw up to 50 deg off head-on."""
    renderer, detector = rig(size, max_range_m=0.6)  # a true 0.5 m may measure 0.5001
    failures = []
    for range_m in (0.2, 0.3, 0.4, 0.5):
        for bearing_deg in (-22, -11, 0, 11, 22):  # +-22: a 0.2 m marker, margin and all, still in view
            for yaw_deg in (-50, -25, 0, 25, 50):
                m = marker_seen_at(range_m, math.radians(bearing_deg), math.radians(yaw_deg))
                found = detector.detect(renderer.render(camera_pose(), [m]))
                case = (range_m, bearing_deg, yaw_deg)
                if len(found) != 1 or found[0].marker_id != m.marker_id:
                    failures.append((case, found))
                    continue
                er, eb, ey = errors(found[0], m)
                if er > 0.02 or eb > 1.0 or ey > 5.0:
                    failures.append((case, round(er, 4), round(eb, 2), round(ey, 2)))
    assert not failures


def test_every_marker_found_when_several_are_in_view():
    """A single ArUco pass loses marker 28 here (OpenCV 4.10 and 5.1); the detector must not."""
    renderer, detector = rig((320, 240))
    cases = [(16, 0.23, -20, -45), (28, 0.22, 0, 15), (37, 0.29, 20, -10)]
    markers = {i: marker_seen_at(r, math.radians(b), math.radians(y), marker_id=i) for i, r, b, y in cases}
    found = detector.detect(renderer.render(camera_pose(), markers.values()))
    assert sorted(s.marker_id for s in found) == [16, 28, 37]
    for s in found:
        er, eb, ey = errors(s, markers[s.marker_id])
        assert er < 0.02 and eb < 1.0 and ey < 5.0, (s, er, eb, ey)


def test_blur_and_sensor_noise_keep_the_tolerances():
    """A real lens blurs and a real sensor is noisy; the edge refinement must not need clean frames."""
    renderer, detector = rig((320, 240), max_range_m=0.6)
    rng = np.random.default_rng(7)
    for range_m in (0.25, 0.5):
        for bearing_deg in (-15, 15):
            for yaw_deg in (-50, 0, 50):
                m = marker_seen_at(range_m, math.radians(bearing_deg), math.radians(yaw_deg))
                frame = cv2.GaussianBlur(renderer.render(camera_pose(), [m]), (0, 0), 0.6)
                frame = np.clip(frame + rng.normal(0.0, 3.0, frame.shape), 0, 255).astype(np.uint8)
                (s,) = detector.detect(frame)
                er, eb, ey = errors(s, m)
                assert er < 0.02 and eb < 1.0 and ey < 5.0, (range_m, bearing_deg, yaw_deg, er, eb, ey)


def test_mount_offset_and_tilt_are_undone():
    """Sightings are relative to the robot centre and axis, wherever the camera sits."""
    mount = CameraMount(x=0.04, y=-0.01, z=0.09, yaw_deg=15.0, pitch_deg=8.0)
    renderer, detector = rig((640, 480), mount=mount)
    for range_m, bearing_deg, yaw_deg in [(0.25, 30.0, 0.0), (0.4, 5.0, -40.0), (0.35, 20.0, 45.0)]:
        m = marker_seen_at(range_m, math.radians(bearing_deg), math.radians(yaw_deg))
        (s,) = detector.detect(renderer.render(camera_pose(mount), [m]))
        er, eb, ey = errors(s, m)
        assert er < 0.02 and eb < 1.0 and ey < 5.0, (range_m, bearing_deg, yaw_deg, er, eb, ey)


def test_nothing_reported_beyond_max_range():
    """The limit applies to the distance from the robot centre, not from the camera."""
    mount = CameraMount(x=0.05, z=CAM_Z)
    renderer, detector = rig((640, 480), mount=mount, max_range_m=0.5)
    _, far_sighted = rig((640, 480), mount=mount, max_range_m=2.0)
    for range_m in (0.53, 0.6, 0.8):
        frame = renderer.render(camera_pose(mount), [marker_seen_at(range_m, 0.0, 0.0)])
        assert far_sighted.detect(frame), "the marker is visible"
        assert detector.detect(frame) == []
    frame = renderer.render(camera_pose(mount), [marker_seen_at(0.48, 0.0, 0.0)])
    assert [s.marker_id for s in detector.detect(frame)] == [3]


def test_only_landmark_ids_reported_nearest_first():
    renderer, everything = rig((640, 480))
    _, landmarks_only = rig((640, 480), landmark_ids=[7, 9])
    markers = [
        marker_seen_at(0.45, math.radians(12), 0.0, marker_id=3),
        marker_seen_at(0.3, math.radians(-12), 0.0, marker_id=7),
    ]
    frame = renderer.render(camera_pose(), markers)
    assert [s.marker_id for s in everything.detect(frame)] == [7, 3]
    assert [s.marker_id for s in landmarks_only.detect(frame)] == [7]


def test_head_on_markers_are_measured_on_every_opencv():
    """A marker squarely facing the camera is where OpenCV's IPPE is singular (docs in pose()).

    OpenCV 4.6 returned a NaN pose for the 0.48 m case here, and NaN > max_range_m is False,
    so the old detector passed NaN on.  (Head-on, the yaw rests on the quad's aspect ratio:
    0.05 px of corner error in 36 px is 3 degrees, hence the usual 5-degree tolerance.)
    """
    mount = CameraMount(x=0.05, z=CAM_Z)
    for size in ((320, 240), (640, 480)):
        renderer, detector = rig(size, mount=mount, max_range_m=0.6)
        for range_m in np.arange(0.20, 0.501, 0.02):
            m = marker_seen_at(float(range_m), 0.0, 0.0)
            (s,) = detector.detect(renderer.render(camera_pose(mount), [m]))
            er, eb, ey = errors(s, m)
            assert er < 0.02 and eb < 1.0 and ey < 5.0, (size, range_m, er, eb, ey)
        assert detector.non_finite == 0


def rot(axis: int, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def test_pose_of_nearly_head_on_markers_is_exact():
    """Exact corner projections within 1e-12 to 0.1 rad of head-on, and exactly head-on.

    On OpenCV 4.6, plain SOLVEPNP_IPPE_SQUARE got half of these wrong by over 0.5 degree (up
    to 28) and 0.3 % NaN; 5.1 about one in 20000 NaN (exactly symmetric quads).
    """
    k = pi_camera_v2(320, 240)
    detector = LandmarkDetector(k, None, EDGE)
    obj = marker_object_points(EDGE)
    rng = np.random.default_rng(3)
    worst = 0.0
    for trial in range(3000):
        tilt = 0.0 if trial % 3 == 0 else 10.0 ** rng.uniform(-12, -1)
        roll = 0.0 if trial % 2 else rng.normal(0.0, 0.05)
        r = rot(2, roll) @ rot(0, math.pi) @ rot(0, rng.normal(0, tilt)) @ rot(1, rng.normal(0, tilt))
        t = np.array([0.0 if trial % 5 == 0 else rng.uniform(-0.05, 0.05), 0.0, rng.uniform(0.2, 0.5)])
        p = (obj @ r.T + t) @ k.T
        rotation, position = detector.pose(p[:, :2] / p[:, 2:])
        assert np.isfinite(rotation).all() and np.isfinite(position).all(), trial
        worst = max(worst, math.degrees(math.acos(min(1.0, float(rotation[:, 2] @ r[:, 2])))))
        assert np.abs(position - t).max() < 1e-6, trial
    assert worst < 0.01


def test_a_nan_pose_is_dropped_and_counted(monkeypatch):
    """OpenCV 5.1 once returned ok with a NaN position; NaN > max_range_m let it through."""
    renderer, detector = rig((320, 240))
    frame = renderer.render(camera_pose(), [marker_seen_at(0.3, 0.1, 0.2)])
    assert len(detector.detect(frame)) == 1
    nan = np.full((3, 1), np.nan)
    monkeypatch.setattr(cv2, "solvePnP", lambda *a, **k: (True, nan, nan))
    assert detector.detect(frame) == []
    assert detector.non_finite == 1
    far = np.full((3, 1), 1.5e308)  # finite, but the range overflows to inf
    monkeypatch.setattr(cv2, "solvePnP", lambda *a, **k: (True, np.zeros((3, 1)), far))
    assert detector.detect(frame) == [] and detector.non_finite == 2


def test_edge_profiles_are_sampled_exactly():
    """Bilinear samples of a ramp are the ramp, to 1e-9 (cv2.remap on 4.x rounds to 1/32 px)."""
    yy, xx = np.mgrid[0:60, 0:80]
    ramp = (2 * xx + 1 * yy).astype(np.uint8)  # 0..217: no overflow
    rng = np.random.default_rng(5)
    x, y = rng.uniform(0, 79, 500), rng.uniform(0, 59, 500)
    assert np.abs(bilinear(ramp, x, y) - (2 * x + y)).max() < 1e-9
    # outside the image the border is replicated
    assert bilinear(ramp, np.array([-3.0, 90.0]), np.array([-1.0, 70.0])).tolist() == [0.0, 2 * 79 + 59]


def test_empty_images_give_no_sightings():
    _, detector = rig((320, 240))
    assert detector.detect(np.full((240, 320), 128, np.uint8)) == []
    assert detector.detect(np.zeros((240, 320, 3), np.uint8)) == []
    noise = np.random.default_rng(1).integers(0, 256, (240, 320), dtype=np.uint8)
    assert detector.detect(noise) == []


@pytest.mark.parametrize("no_ids", [None, np.empty((0, 1), np.int32)], ids=["opencv4", "opencv5"])
def test_no_markers_either_opencv_convention(no_ids):
    """OpenCV 4.x says ``ids is None``, 5.x an empty array: both are no markers."""
    assert cvcompat.unpack_markers((), no_ids) == ([], [])
    ids, quads = cvcompat.unpack_markers((np.zeros((1, 4, 2), np.float32),), np.array([[7]], np.int32))
    assert ids == [7] and quads[0].shape == (4, 2) and quads[0].dtype == np.float64


def test_object_points_follow_aruco_corner_order():
    """SOLVEPNP_IPPE_SQUARE's order: top-left, top-right, bottom-right, bottom-left; y up."""
    pts = marker_object_points(0.05)
    assert pts.tolist() == [[-0.025, 0.025, 0], [0.025, 0.025, 0], [0.025, -0.025, 0], [-0.025, -0.025, 0]]


def test_renderer_skips_markers_behind_or_turned_away():
    renderer, _ = rig((320, 240))
    blank = np.full((240, 320), 128, np.uint8)
    behind = marker_seen_at(0.3, math.pi, 0.0)
    x, y, th = ROBOT
    facing_away = Marker(3, x + 0.3 * math.cos(th), y + 0.3 * math.sin(th), MARKER_Z, th, EDGE)
    assert np.array_equal(renderer.render(camera_pose(), [behind, facing_away]), blank)
    assert not np.array_equal(renderer.render(camera_pose(), [marker_seen_at(0.3, 0.0, 0.0)]), blank)


def test_hal_modules_do_not_import_cv2():
    code = (
        "import sys, hal.kobot.aruco, hal.kobot.camera, sim_hal.camera_render\n"
        "assert 'cv2' not in sys.modules, 'cv2 imported at module level'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def write_frames(folder, ids: list[int]) -> None:
    """One PNG per id, a single marker in each, written out of name order."""
    renderer, _ = rig((320, 240))
    for i in reversed(range(len(ids))):
        frame = renderer.render(camera_pose(), [marker_seen_at(0.3, 0.0, 0.0, marker_id=ids[i])])
        cv2.imwrite(str(folder / f"frame_{i:03d}.png"), frame)
    (folder / "notes.txt").write_text("not an image")


def test_replay_source_reads_a_folder_in_name_order(tmp_path):
    write_frames(tmp_path, [4, 1, 8])
    _, detector = rig((320, 240))
    source = ReplaySource(tmp_path)
    seen, times = [], []
    while (got := source.read()) is not None:
        t, gray = got
        assert gray.dtype == np.uint8 and gray.shape == (240, 320)
        times.append(t)
        seen += [s.marker_id for s in detector.detect(gray)]
    assert seen == [4, 1, 8]
    assert times == sorted(times)
    looping = ReplaySource(tmp_path, loop=True)
    frames = [looping.read()[1] for _ in range(4)]
    assert [s.marker_id for f in frames for s in detector.detect(f)] == [4, 1, 8, 4]
    source.close()
    looping.close()
    assert isinstance(open_source(str(tmp_path)), ReplaySource)


def test_replay_source_reads_a_video_file(tmp_path):
    renderer, detector = rig((320, 240))
    path = tmp_path / "run.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (320, 240), isColor=False)
    if not writer.isOpened():
        pytest.skip("no MJPG writer in this OpenCV build")
    for marker_id in (2, 6):
        writer.write(renderer.render(camera_pose(), [marker_seen_at(0.3, 0.0, 0.0, marker_id=marker_id)]))
    writer.release()
    once, looping = ReplaySource(path), ReplaySource(path, loop=True)
    frames = [once.read(), once.read()]
    assert once.read() is None
    assert all(f[1].ndim == 2 for f in frames)
    assert [s.marker_id for f in frames for s in detector.detect(f[1])] == [2, 6]
    assert [s.marker_id for _ in range(3) for s in detector.detect(looping.read()[1])] == [2, 6, 2]
    once.close()
    looping.close()


def test_video_capture_source_gives_gray_frames_and_ends_with_none(tmp_path):
    """The live-camera path (VideoCapture: a USB camera, /dev/videoN) on a real colour video."""
    renderer, detector = rig((320, 240))
    path = tmp_path / "usb.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (320, 240))
    if not writer.isOpened():
        pytest.skip("no MJPG writer in this OpenCV build")
    for marker_id in (5, 9):
        gray = renderer.render(camera_pose(), [marker_seen_at(0.3, 0.0, 0.0, marker_id=marker_id)])
        writer.write(cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR))  # a camera delivers BGR
    writer.release()
    source = VideoCaptureSource(str(path))
    before = time.monotonic()
    frames = [source.read(), source.read()]
    assert source.read() is None  # a failed grab is no frame, not an exception
    source.close()
    assert all(before <= t <= time.monotonic() for t, _ in frames)
    assert all(gray.dtype == np.uint8 and gray.shape == (240, 320) for _, gray in frames)
    assert [s.marker_id for _, gray in frames for s in detector.detect(gray)] == [5, 9]


def test_to_gray_takes_gray_bgr_and_bgra():
    gray = np.arange(12, dtype=np.uint8).reshape(3, 4)
    bgr = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    assert _to_gray(cv2, gray) is gray
    assert np.array_equal(_to_gray(cv2, bgr), gray)
    assert np.array_equal(_to_gray(cv2, cv2.cvtColor(bgr, cv2.COLOR_BGR2BGRA)), gray)


def test_a_camera_that_is_not_there_is_a_clear_error(tmp_path):
    """open_source names the source it could not open instead of handing out a dead camera."""
    missing = tmp_path / "video7"
    with pytest.raises(OSError, match="cannot open video source"):
        open_source(str(missing))
    with pytest.raises(FileNotFoundError):
        ReplaySource(missing)
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no images in"):
        open_source(str(tmp_path / "empty"))
    (tmp_path / "broken.avi").write_bytes(b"not a video")
    with pytest.raises(OSError, match="cannot open video"):
        open_source(str(tmp_path / "broken.avi"))


def test_a_replay_that_runs_out_says_so_once(tmp_path, caplog):
    """Without loop the end is one warning and a visible state; with loop, one info line."""
    write_frames(tmp_path, [4, 1])
    source, looping = ReplaySource(tmp_path), ReplaySource(tmp_path, loop=True)
    with caplog.at_level(logging.INFO, logger="hal.kobot.camera"):
        assert source.read() is not None and source.read() is not None
        assert not source.ended
        assert all(source.read() is None for _ in range(5))
        assert all(looping.read() is not None for _ in range(7))
    assert source.ended and source.frames == 2
    assert looping.loops == 3 and looping.frames == 7 and not looping.ended
    lines = [(r.levelno, r.getMessage()) for r in caplog.records]
    assert lines == [
        (
            logging.WARNING,
            f"replay camera: end of {tmp_path} after 2 frames (loop off): no more frames, no landmarks",
        ),
        (logging.INFO, f"replay camera: end of {tmp_path} after 2 frames, looping"),
    ]
    source.close()
    looping.close()


def test_the_camera_thread_shows_that_its_replay_ended(tmp_path):
    write_frames(tmp_path, [5, 5, 5])
    _, detector = rig((320, 240))
    camera = LandmarkCamera(ReplaySource(tmp_path, fps=200), detector, idle_s=0.001).start()
    try:
        assert wait_until(lambda: camera.source_ended, 5.0)
        assert camera.frames == 3 and camera.detections == 3 and camera.running
    finally:
        camera.stop()
    looping = LandmarkCamera(ReplaySource(tmp_path, loop=True, fps=200), detector).start()
    try:
        assert wait_until(lambda: looping.frames >= 7, 5.0)
        assert not looping.source_ended
    finally:
        looping.stop()


class OneFrame:
    """A source that yields one frame stamped ``t`` and then nothing."""

    def __init__(self, t: float, frame: np.ndarray) -> None:
        self.items = [(t, frame)]
        self.closed = threading.Event()

    def read(self):
        return self.items.pop() if self.items else None

    def close(self) -> None:
        self.closed.set()


def test_landmark_camera_drops_stale_sightings():
    renderer, detector = rig((320, 240))
    m = marker_seen_at(0.3, 0.0, 0.0)
    source = OneFrame(100.0, renderer.render(camera_pose(), [m]))
    now = [100.0]
    camera = LandmarkCamera(source, detector, max_age_s=0.5, clock=lambda: now[0])
    assert camera.latest() is None
    with camera:
        assert wait_until(lambda: camera.frames == 1, 5.0)
        now[0] = 100.4
        got = camera.latest()
        assert got is not None and got.capture_time == 100.0
        assert [s.marker_id for s in got.sightings] == [3]
        assert camera.sightings() == got.sightings and camera.detections == 1
        now[0] = 100.51
        assert camera.latest() is None and camera.sightings() == ()
    assert not camera.running and source.closed.is_set()


def test_landmark_camera_thread_on_a_live_replay(tmp_path):
    """Real clock, paced replay: fresh sightings keep coming; after stop they go stale.

    A sighting is as old as a read and a detection (and the thread's wait for the GIL): 5 ms here,
    0.3 s and more on an emulated CPU under load. So the age limit is 0.3 s plus four times the
    longest of three cycles measured here first, not a guess at this machine's speed.
    """
    write_frames(tmp_path, [5, 5])
    _, detector = rig((320, 240))
    probe = ReplaySource(tmp_path, loop=True)
    cycles = []
    for _ in range(3):
        start = time.monotonic()
        detector.detect(probe.read()[1])
        cycles.append(time.monotonic() - start)
    probe.close()
    max_age = 0.3 + 4 * max(cycles)
    camera = LandmarkCamera(ReplaySource(tmp_path, loop=True, fps=100), detector, max_age_s=max_age).start()
    try:
        assert wait_until(lambda: camera.frames >= 10, 5.0 + 10 * max_age)
        got = camera.latest()
        assert got is not None and [s.marker_id for s in got.sightings] == [5], cycles
        assert 0.0 <= time.monotonic() - got.capture_time <= max_age + 0.05  # on the monotonic clock
    finally:
        camera.stop()
    assert not camera.running
    frames = camera.frames
    time.sleep(max_age + 0.05)
    assert camera.latest() is None and camera.frames == frames


def test_landmark_camera_survives_a_failing_read():
    renderer, detector = rig((320, 240))
    frame = renderer.render(camera_pose(), [marker_seen_at(0.3, 0.0, 0.0)])

    class Flaky(OneFrame):
        def read(self):
            if not hasattr(self, "failed"):
                self.failed = True
                raise OSError("camera hiccup")
            return super().read()

    source = Flaky(time.monotonic(), frame)
    with LandmarkCamera(source, detector, max_age_s=10.0, idle_s=0.001) as camera:
        assert wait_until(lambda: camera.frames == 1, 5.0)
        assert camera.errors == 1 and len(camera.sightings()) == 1
    assert source.closed.is_set()
