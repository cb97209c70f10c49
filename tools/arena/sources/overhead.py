"""``overhead:DEVICE|VIDEO``: a ceiling camera tracking ArUco markers on the robots' tops.

For a lab without motion capture (docs/arena.md ("The overhead camera")).  Each robot carries a marker on its
top, centred, the top edge of its print toward the robot's front; four corner markers lie flat
on the floor at known arena points, outside the arena by default.  Per frame:

1. ArUco finds the markers (the project's OpenCV layer, hal/kobot/cvcompat.py: OpenCV 4.6 to
   5.x), its corners refined by fitting lines to each marker's contour.  A robot seen in the
   last second but missing now gets a second look: the patch around where it was, magnified
   twice (a 6.5 cm marker is 3 pixels a module from 2.8 m up; magnified, ArUco reads the few
   it missed).  The corners are undistorted with the camera's intrinsics.
2. The corner markers' centres give the homography from the floor plane (arena metres) to the
   image.  With the intrinsics it is split into the camera's pose, which gives the homography of
   the plane the robot-top markers lie in (``marker_height_m`` above the floor): without that, a
   marker 10 cm up, 1.4 m off the camera's axis, would be placed 5 cm too far out.  While a
   corner marker is not seen the last homography is kept.
3. Each robot-top marker's corners go through the inverse of that homography into the arena
   frame: its centre is the robot's position, its printed up direction the robot's heading.

A robot whose marker is not found is not in the frame (the station holds, then excludes it).
Markers that are neither robot-top nor corner markers, duplicates, and markers whose size in the
arena is off by more than a quarter (a false detection, or a wrong ``marker_height_m``) are
dropped and counted (:meth:`OverheadSource.stats`).  ``DEVICE`` is a camera index or
``/dev/videoN`` (read on a thread: the newest frame wins, older ones are counted as dropped);
``VIDEO`` a video file or an image folder, read frame by frame as fast as asked (its ``t`` is the
video's own time).  cv2 is imported when a source is opened; the settings need none.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hal.config import ConfigError, require
from hal.geometry import wrap_angle
from hal.kobot.settings import DIST_LENGTHS, LandmarkSettings
from kobot_agent.params import ControllerParams
from tools.arena.sources import PoseFrame, SourceError, TrackedPose

log = logging.getLogger(__name__)

Point = tuple[float, float]
Row3 = tuple[float, float, float]
#: a marker whose size in the arena is off by more than this fraction is dropped
SIZE_TOLERANCE = 0.25
#: a robot missed in a frame is looked for again around where it was, if seen this recently (s)
SECOND_LOOK_S = 1.0
#: how far a robot may have gone since (m/s): a Kobot's top speed, with room
MAX_SPEED_M_S = 0.2
#: what :meth:`OverheadSource.stats` counts
COUNTS = (
    "frames",
    "no_homography",
    "corners_held",
    "unknown_bodies",
    "duplicates",
    "bad_size",
    "non_finite",
    "second_looks",
)
_LANDMARKS = LandmarkSettings()


@dataclass(frozen=True)
class OverheadSettings:
    """The overhead camera's markers, arena and camera model (config section ``overhead``)."""

    #: ArUco dictionary of the robot-top and corner markers; its markers must differ from the
    #: landmarks' (a 5x5 dictionary never shares a pattern with the landmarks' 4x4 ones)
    dictionary: str = "DICT_5X5_100"
    #: robot-top marker ids [first, last]: a robot's is its inventory mocap_id
    robot_ids: tuple[int, int] = (1, 63)
    #: the corner markers' ids, lying at corner_points_m in that order
    corner_ids: tuple[int, int, int, int] = (96, 97, 98, 99)
    #: edge of the robot-top markers' black square (m): 6.5 cm with a one-module white border
    #: fits a Kobot's 12 cm top
    robot_marker_m: float = 0.065
    #: edge of the corner markers' black square (m)
    corner_marker_m: float = 0.10
    #: height of the robot-top markers above the floor the corner markers lie on (m): measure it
    marker_height_m: float = 0.10
    #: the arena's width (x) and height (y) (m)
    arena_m: tuple[float, float] = (2.8, 2.8)
    #: the corner markers' centres in the arena frame (m), in corner_ids' order; null: each
    #: corner_offset_m outside its corner, diagonally, starting at (0, 0) and going round
    #: counter-clockwise: (-d, -d), (W + d, -d), (W + d, H + d), (-d, H + d)
    corner_points_m: tuple[Point, Point, Point, Point] | None = None
    #: how far outside the arena's corners the corner markers lie, along x and along y (m);
    #: outside, so that no robot ever covers one
    corner_offset_m: float = 0.15
    #: the robot's heading from its marker's printed up direction (deg, counter-clockwise)
    heading_offset_deg: float = 0.0
    #: frame size asked of a camera device [width, height] (pixels)
    size: tuple[int, int] = (1280, 960)
    #: frame rate asked of a camera device, and an image folder's (a video has its own)
    fps: float = 30.0
    #: intrinsics YAML of this camera, written by kobot-calibrate camera (rescaled to the frames)
    calibration: str | None = None
    #: 3x3 camera matrix at `size`, instead of a calibration file
    matrix: tuple[Row3, Row3, Row3] | None = None
    #: OpenCV distortion coefficients with matrix (none, 4, 5, 8, 12 or 14)
    distortion: tuple[float, ...] = ()
    #: with neither calibration nor matrix: a distortion-free pinhole of this horizontal field of
    #: view (deg), with a warning; a wide lens then misplaces robots by centimetres
    hfov_deg: float = 80.0
    #: the landmarks' dictionary (hal.kobot.landmarks.dictionary), whose markers the ones above
    #: must not repeat
    landmark_dictionary: str = _LANDMARKS.dictionary
    #: the landmarks' ids (controller.landmark_ids)
    landmark_ids: tuple[int, ...] = ControllerParams().landmark_ids

    def __post_init__(self) -> None:
        first, last = self.robot_ids
        require(0 <= first <= last, "robot_ids", self.robot_ids, "[first, last] with 0 <= first <= last")
        corners = self.corner_ids
        require(len(set(corners)) == 4 and min(corners) >= 0, "corner_ids", corners, "4 distinct ids >= 0")
        inside = [c for c in corners if first <= c <= last]
        require(not inside, "corner_ids", corners, f"ids outside robot_ids {list(self.robot_ids)}")
        for key in ("robot_marker_m", "corner_marker_m"):
            require(0.005 <= getattr(self, key) <= 2.0, key, getattr(self, key), "0.005..2 m")
        require(0 <= self.marker_height_m < 2.0, "marker_height_m", self.marker_height_m, "0..2 m")
        w, h = self.arena_m
        require(0.1 <= w <= 100 and 0.1 <= h <= 100, "arena_m", self.arena_m, "0.1..100 m each")
        require(0 <= self.corner_offset_m <= 10, "corner_offset_m", self.corner_offset_m, "0..10 m")
        ok = _convex(self.corner_points())
        require(
            ok, "corner_points_m", self.corner_points_m, "the corners of a convex quadrilateral, in order"
        )
        require(min(self.size) > 0 and max(self.size) <= 8192, "size", self.size, "1..8192 pixels each")
        require(0 < self.fps <= 1000, "fps", self.fps, "in (0, 1000]")
        require(self.matrix is None or self.calibration is None, "calibration", self.calibration, "not both")
        k = self.matrix
        ok = k is None or (k[0][0] > 0 and k[1][1] > 0 and k[1][0] == 0 and tuple(k[2]) == (0, 0, 1))
        require(ok, "matrix", k, "a camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
        n = len(self.distortion)
        require(n in DIST_LENGTHS, "distortion", self.distortion, "4, 5, 8, 12 or 14 coefficients")
        require(0 < self.hfov_deg < 180, "hfov_deg", self.hfov_deg, "in (0, 180)")
        if _have_cv2():
            check_markers(self)

    def corner_points(self) -> np.ndarray:
        """The corner markers' centres (4 x 2, m), in ``corner_ids``' order."""
        if self.corner_points_m is not None:
            return np.array(self.corner_points_m, dtype=np.float64)
        w, h = self.arena_m
        d = self.corner_offset_m
        return np.array([[-d, -d], [w + d, -d], [w + d, h + d], [-d, h + d]], dtype=np.float64)


def _convex(points: np.ndarray) -> bool:
    """True for four points that go round a convex quadrilateral of at least 1 dm^2, either way."""
    edges = np.roll(points, -1, axis=0) - points
    turns = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
    area = 0.5 * abs(
        float(np.sum(points[:, 0] * np.roll(points[:, 1], -1) - np.roll(points[:, 0], -1) * points[:, 1]))
    )
    return bool(area >= 0.01 and (np.all(turns > 0) or np.all(turns < 0)))


def _have_cv2() -> bool:
    try:
        import cv2  # noqa: F401
    except ImportError:
        return False
    return True


def check_markers(settings: OverheadSettings) -> None:
    """Every robot-top and corner id is in the dictionary, and none has a landmark's pattern.

    Patterns are compared, not names: DICT_4X4_100's first 50 markers are DICT_4X4_50's, so
    robot-top marker 3 of DICT_4X4_100 would be landmark 3 to a robot.  A marker rotated is the
    same marker.  ConfigError naming the key.
    """
    from hal.kobot import cvcompat

    try:
        ours = cvcompat.dictionary(settings.dictionary)
    except ValueError:
        raise ConfigError(
            f"dictionary: got {settings.dictionary!r}, expected an ArUco dictionary name"
        ) from None
    try:
        theirs = cvcompat.dictionary(settings.landmark_dictionary)
    except ValueError:
        raise ConfigError(
            f"landmark_dictionary: got {settings.landmark_dictionary!r}, expected an ArUco dictionary name"
        ) from None
    count = int(ours.bytesList.shape[0])
    first, last = settings.robot_ids
    if last >= count or max(settings.corner_ids) >= count:
        bad = "robot_ids" if last >= count else "corner_ids"
        raise ConfigError(f"{bad}: {settings.dictionary} has ids 0..{count - 1} only")
    if int(ours.markerSize) != int(theirs.markerSize):
        return  # patterns of different sizes never match
    landmarks = {}
    for marker_id in settings.landmark_ids:
        if 0 <= marker_id < theirs.bytesList.shape[0]:
            for rotation in range(4):
                landmarks[theirs.bytesList[marker_id, :, rotation].tobytes()] = marker_id
    for key, ids in (("robot_ids", range(first, last + 1)), ("corner_ids", settings.corner_ids)):
        clash = [
            (i, landmarks[ours.bytesList[i, :, 0].tobytes()])
            for i in ids
            if ours.bytesList[i, :, 0].tobytes() in landmarks
        ]
        if clash:
            pairs = ", ".join(f"{i} (landmark {j})" for i, j in clash[:5])
            raise ConfigError(
                f"{key}: markers {pairs} of {settings.dictionary} have the patterns of landmarks of "
                f"{settings.landmark_dictionary}; choose other ids or another dictionary"
            )


# -- geometry ----------------------------------------------------------------------------------


def quad_centre(quad: np.ndarray) -> np.ndarray:
    """The centre of a square seen in perspective: where its diagonals cross (exact for a pinhole)."""
    p0, p1, p2, p3 = quad
    d1, d2 = p2 - p0, p3 - p1
    a = np.array([d1, -d2]).T
    s = np.linalg.solve(a, p1 - p0)[0]
    return p0 + s * d1


@dataclass(frozen=True)
class PlaneMaps:
    """Homographies (ideal image pixels -> arena metres) of the floor and of the markers' plane."""

    floor: np.ndarray
    markers: np.ndarray
    #: the camera's optical centre in the arena frame (m): a sanity check, and for the docs
    camera: np.ndarray


def plane_maps(
    image_points: np.ndarray, arena_points: np.ndarray, camera_matrix: np.ndarray, height_m: float
) -> PlaneMaps | None:
    """From four (or more) floor points seen in the ideal image: the two planes' maps, or None.

    The floor's homography ``H = K [r1 r2 t]`` (arena plane z = 0 to pixels) is split with the
    camera matrix into the camera's rotation and position; the plane z = ``height_m`` then has
    ``K [r1 r2 (t + height r3)]``.  None when the points give no proper view from above
    (degenerate, mirrored, or the camera below the floor).
    """
    try:
        h_img = homography(arena_points, image_points)
        m = np.linalg.solve(camera_matrix, h_img)
    except np.linalg.LinAlgError:
        return None
    if not np.isfinite(m).all():
        return None
    scale = 2.0 / (np.linalg.norm(m[:, 0]) + np.linalg.norm(m[:, 1]))
    if m[2, 2] * scale < 0:  # the floor must lie in front of the camera (positive depth)
        scale = -scale
    r1, r2, t = m[:, 0] * scale, m[:, 1] * scale, m[:, 2] * scale
    u, _, vt = np.linalg.svd(np.column_stack([r1, r2, np.cross(r1, r2)]))
    rot = u @ vt  # the nearest rotation
    if np.linalg.det(rot) < 0:
        return None
    camera = -rot.T @ t
    if not (np.isfinite(camera).all() and camera[2] > height_m):
        return None  # mirrored corner points put the camera below the floor
    markers = camera_matrix @ np.column_stack([rot[:, 0], rot[:, 1], t + height_m * rot[:, 2]])
    try:
        return PlaneMaps(np.linalg.inv(h_img), np.linalg.inv(markers), camera)
    except np.linalg.LinAlgError:
        return None


def homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The homography taking ``src`` (N >= 4 points, N x 2) to ``dst``, least squares for N > 4.

    The normalised direct linear transform, in float64 (OpenCV's getPerspectiveTransform takes
    float32 points on 4.6): both point sets are centred and scaled to a mean distance of sqrt(2)
    first, so a small image of a far arena is solved as well as a large one.
    """

    def normaliser(p: np.ndarray) -> np.ndarray:
        c = p.mean(axis=0)
        d = np.sqrt(((p - c) ** 2).sum(axis=1)).mean()
        f = math.sqrt(2.0) / d if d > 0 else 1.0
        return np.array([[f, 0.0, -f * c[0]], [0.0, f, -f * c[1]], [0.0, 0.0, 1.0]])

    src, dst = np.asarray(src, dtype=np.float64), np.asarray(dst, dtype=np.float64)
    ts, td = normaliser(src), normaliser(dst)
    a, b = to_plane(ts, src), to_plane(td, dst)
    rows = []
    for (x, y), (u, v) in zip(a, b, strict=True):
        rows.append([-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u])
        rows.append([0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v])
    h = np.linalg.svd(np.array(rows))[2][-1].reshape(3, 3)
    h = np.linalg.inv(td) @ h @ ts
    return h / h[2, 2]


def to_plane(homography: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Pixels (N x 2) through a homography to plane coordinates (N x 2)."""
    p = np.column_stack([points, np.ones(len(points))]) @ homography.T
    return p[:, :2] / p[:, 2:3]


def marker_pose(corners: np.ndarray) -> tuple[float, float, float, float]:
    """A flat marker's centre, printed up direction (rad) and mean edge, from its plane corners.

    ``corners``: TL, TR, BR, BL of the print (ArUco's order), in plane coordinates (y up).
    """
    tl, tr, br, bl = corners
    up = (tl - bl) + (tr - br)
    right = (tr - tl) + (br - bl)
    up = up + np.array([-right[1], right[0]])  # the right edge turned a quarter left is up too
    centre = corners.mean(axis=0)
    edges = np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1)
    return float(centre[0]), float(centre[1]), math.atan2(up[1], up[0]), float(edges.mean())


# -- the tracker --------------------------------------------------------------------------------


class OverheadTracker:
    """Grayscale frames in, the robots' poses in the arena frame out (no I/O).

    ``camera_matrix`` and ``dist_coeffs`` are the camera's at the frames' size.
    """

    def __init__(
        self, settings: OverheadSettings, camera_matrix: np.ndarray, dist_coeffs: np.ndarray
    ) -> None:
        import cv2

        from hal.kobot import cvcompat

        self._cv2, self._cvcompat = cv2, cvcompat
        self.settings = settings
        self.camera_matrix = np.asarray(camera_matrix, dtype=np.float64).reshape(3, 3)
        self.dist_coeffs = np.asarray(dist_coeffs, dtype=np.float64).ravel()
        dictionary = cvcompat.dictionary(settings.dictionary)
        self._detector = cvcompat.MarkerDetector(dictionary, _parameters(cv2, cvcompat, fast=True))
        self._second_look = cvcompat.MarkerDetector(dictionary, _parameters(cv2, cvcompat, fast=False))
        first, last = settings.robot_ids
        self._robots = range(first, last + 1)
        self._corners = {marker_id: k for k, marker_id in enumerate(settings.corner_ids)}
        self._corner_points = settings.corner_points()
        self._heading_offset = math.radians(settings.heading_offset_deg)
        self.maps: PlaneMaps | None = None
        #: robot id -> (time, raw corners) where it was last seen, for the second look
        self._last_seen: dict[int, tuple[float, np.ndarray]] = {}
        self.counts: dict[str, int] = dict.fromkeys(COUNTS, 0)
        self._warned: set[str] = set()

    def process(self, gray: np.ndarray, t: float) -> tuple[TrackedPose, ...]:
        """The robots found in one frame (uint8 HxW; BGR is converted) taken at ``t`` (s)."""
        cv2 = self._cv2
        if gray.ndim == 3:
            gray = cv2.cvtColor(gray, cv2.COLOR_BGR2GRAY)
        self.counts["frames"] += 1
        ids, quads = self._detector.detect(gray)
        found: dict[int, np.ndarray] = {}
        repeated: set[int] = set()
        for marker_id, quad in zip(ids, quads, strict=True):
            if marker_id not in self._corners and marker_id not in self._robots:
                self.counts["unknown_bodies"] += 1
            elif marker_id in found or marker_id in repeated:
                repeated.add(marker_id)
            else:
                found[marker_id] = quad
        for marker_id in repeated:  # two markers with one id: which is the robot is unknown
            self.counts["duplicates"] += 1
            found.pop(marker_id, None)
        self._look_again(gray, t, found, repeated)
        corners, robots = {}, []
        for marker_id, quad in found.items():
            ideal = self._cvcompat.undistort_points(quad, self.camera_matrix, self.dist_coeffs)
            if not np.isfinite(ideal).all():
                self.counts["non_finite"] += 1
            elif marker_id in self._corners:
                corners[self._corners[marker_id]] = ideal
            else:
                self._last_seen[marker_id] = (t, quad)
                robots.append((marker_id, ideal))
        self._update_maps(corners)
        if self.maps is None:
            self.counts["no_homography"] += 1
            return ()
        return tuple(self._poses(robots))

    def _look_again(self, gray: np.ndarray, t: float, found: dict[int, np.ndarray], skip: set[int]) -> None:
        """Search the patch around each robot seen within SECOND_LOOK_S but missed now, magnified."""
        cv2 = self._cv2
        h, w = gray.shape
        for marker_id, (when, quad) in list(self._last_seen.items()):
            if marker_id in found or marker_id in skip:
                continue
            if t - when > SECOND_LOOK_S or t < when:
                del self._last_seen[marker_id]
                continue
            side = float(np.linalg.norm(quad[1] - quad[0]))
            reach = side * (1.5 + MAX_SPEED_M_S * (t - when) / self.settings.robot_marker_m)
            (cx, cy), half = quad.mean(axis=0), math.ceil(reach)
            x0, y0 = max(0, int(cx) - half), max(0, int(cy) - half)
            x1, y1 = min(w, int(cx) + half + 1), min(h, int(cy) + half + 1)
            if x1 - x0 < 8 or y1 - y0 < 8:
                continue
            patch = cv2.resize(gray[y0:y1, x0:x1], None, fx=2.0, fy=2.0, interpolation=cv2.INTER_CUBIC)
            ids, quads = self._second_look.detect(patch)
            hits = [q for i, q in zip(ids, quads, strict=True) if i == marker_id]
            if len(hits) == 1:
                # magnified pixel centres: (p + 0.5) / 2 - 0.5 in the patch, then the patch's offset
                found[marker_id] = (hits[0] + 0.5) / 2.0 - 0.5 + (x0, y0)
                self.counts["second_looks"] += 1

    def _update_maps(self, corners: dict[int, np.ndarray]) -> None:
        if len(corners) < 4:
            if self.maps is not None:
                self.counts["corners_held"] += 1
            return
        try:
            centres = np.array([quad_centre(corners[k]) for k in range(4)])
        except np.linalg.LinAlgError:
            return
        maps = plane_maps(centres, self._corner_points, self.camera_matrix, 0.0)
        if maps is None:
            self._warn(
                "mirrored", "overhead: the corner markers give no view from above: check corner_ids' order"
            )
            return
        expected = self.settings.corner_marker_m
        for quad in corners.values():  # every corner marker must come out at its printed size
            if abs(marker_pose(to_plane(maps.floor, quad))[3] / expected - 1.0) > SIZE_TOLERANCE:
                self.counts["bad_size"] += 1
                self._warn("corner size", "overhead: a corner marker's size is off: check corner_points_m")
                return
        maps = plane_maps(centres, self._corner_points, self.camera_matrix, self.settings.marker_height_m)
        if maps is not None:
            self.maps = maps

    def _poses(self, robots: list[tuple[int, np.ndarray]]) -> list[TrackedPose]:
        assert self.maps is not None
        out = []
        expected = self.settings.robot_marker_m
        for marker_id, quad in robots:
            x, y, up, edge = marker_pose(to_plane(self.maps.markers, quad))
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(up)):
                self.counts["non_finite"] += 1
                continue
            if abs(edge / expected - 1.0) > SIZE_TOLERANCE:
                self.counts["bad_size"] += 1
                continue
            out.append(TrackedPose(marker_id, x, y, wrap_angle(up + self._heading_offset), True))
        out.sort(key=lambda p: p.body)
        return out

    def _warn(self, key: str, message: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            log.warning("%s", message)


def _parameters(cv2: Any, cvcompat: Any, fast: bool) -> Any:
    """Detector parameters: the whole frame's (``fast``) and the magnified patches'."""
    params = cvcompat.detector_parameters()
    # lines fitted to the contour: 0.3 mm and 0.35 deg at the median on rendered frames, where the
    # edge re-fit hal/kobot/aruco.py uses for landmarks gives up on a third of these small markers
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_CONTOUR
    params.minMarkerDistanceRate = 0.05  # see hal/kobot/aruco.py: 5.x loses markers at 0.125
    if fast:  # two threshold windows instead of three (3, 13, 23): as many markers, half the time
        params.adaptiveThreshWinSizeMin = 5
        params.adaptiveThreshWinSizeMax = 15
        params.adaptiveThreshWinSizeStep = 10
    return params


# -- the source ---------------------------------------------------------------------------------


class _LatestFrame:
    """A camera read on a daemon thread; :meth:`take` gives the newest frame (older ones dropped)."""

    def __init__(self, camera: Any) -> None:
        self._camera = camera
        self._cond = threading.Condition()
        self._frame: tuple[float, np.ndarray] | None = None
        self._stop = False
        self.dropped = 0
        self.failures = 0
        self._thread = threading.Thread(target=self._run, name="overhead-camera", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            try:
                got = self._camera.read()
            except Exception:  # a camera that fails is counted, never raised into the station
                got = None
            if got is None:
                self.failures += 1
                time.sleep(0.05)
                continue
            with self._cond:
                if self._frame is not None:
                    self.dropped += 1
                self._frame = got
                self._cond.notify_all()

    def take(self, timeout: float) -> tuple[float, np.ndarray] | None:
        with self._cond:
            if self._frame is None:
                self._cond.wait(max(0.0, timeout))
            got, self._frame = self._frame, None
        return got

    def close(self) -> None:
        self._stop = True
        self._thread.join(2.0)
        self._camera.close()


class OverheadSource:
    """A :class:`~tools.arena.sources.PoseSource` over a camera device or a recorded video.

    ``camera``: the camera matrix and distortion at ``settings.size``; rescaled at the first
    frame if the frames come at another size of the same aspect ratio.
    """

    def __init__(
        self,
        spec: str,
        settings: OverheadSettings,
        camera: tuple[np.ndarray, np.ndarray],
        frames: Any,
        live: bool,
        fps: float,
    ) -> None:
        self.spec = spec
        self.settings = settings
        self._camera = camera
        self._frames = frames
        self._live = live
        self._period = 1.0 / fps
        self._index = 0
        self._tracker: OverheadTracker | None = None
        self._size: tuple[int, int] | None = None
        self._bad_size = 0

    def read(self, timeout: float) -> PoseFrame | None:
        """The next frame's poses: None on timeout (a camera) or at the end (a video)."""
        if self._live:
            got = self._frames.take(timeout)
            if got is None:
                return None
            t, gray = got
        else:
            got = self._frames.read()
            if got is None:
                return None
            gray = got[1]
            t = self._index * self._period
        self._index += 1
        tracker = self._tracker_for(gray)
        bodies = tracker.process(gray, t) if tracker is not None else ()
        return PoseFrame(t, time.monotonic(), bodies)

    def stats(self) -> dict[str, int]:
        counts = dict(self._tracker.counts) if self._tracker else {"frames": 0}
        counts["bad_frame_size"] = self._bad_size
        if self._live:
            counts.update(frames_dropped=self._frames.dropped, read_failures=self._frames.failures)
        return counts

    def close(self) -> None:
        self._frames.close()

    def _tracker_for(self, gray: np.ndarray) -> OverheadTracker | None:
        """The tracker for frames of this size (built at the first; None for frames of another)."""
        h, w = gray.shape[:2]
        if self._size is None:
            from hal.kobot.backend import scale_matrix

            self._size = (w, h)
            k, dist = self._camera
            try:
                k = scale_matrix(k, self.settings.size, (w, h))
            except ValueError as exc:
                log.error("overhead:%s: frames of %dx%d: %s; no poses", self.spec, w, h, exc)
            else:
                self._tracker = OverheadTracker(self.settings, k, dist)
        if (w, h) != self._size or self._tracker is None:
            self._bad_size += 1
            return None
        return self._tracker


def camera_model(settings: OverheadSettings) -> tuple[np.ndarray, np.ndarray]:
    """The camera matrix and distortion at ``settings.size``: calibration file, matrix, or nominal."""
    from hal.kobot.backend import load_intrinsics, nominal_matrix

    if settings.calibration is not None:
        return load_intrinsics(settings.calibration, settings.size, key="calibration")
    dist = np.array(settings.distortion, dtype=np.float64)
    if settings.matrix is not None:
        return np.array(settings.matrix, dtype=np.float64), dist
    log.warning(
        "overhead: no camera calibration configured: a nominal %.1f deg pinhole without distortion",
        settings.hfov_deg,
    )
    return nominal_matrix(settings.size, settings.hfov_deg), dist


def open_overhead(spec: str, settings: OverheadSettings | None = None) -> OverheadSource:
    """The source ``overhead:spec`` names: a camera index or /dev/videoN, a video file or an image
    folder.  SourceError (one line) when it cannot be opened."""
    from hal.kobot.camera import IMAGE_SUFFIXES, VIDEO_SUFFIXES, ReplaySource, VideoCaptureSource

    settings = OverheadSettings() if settings is None else settings
    spec = spec.removeprefix("overhead:")
    name = f"overhead:{spec}"
    path = Path(spec)
    try:
        check_markers(settings)
        camera = camera_model(settings)
        if spec.isdigit() or spec.startswith("/dev/"):
            device = VideoCaptureSource(int(spec) if spec.isdigit() else spec, settings.size, settings.fps)
            return OverheadSource(spec, settings, camera, _LatestFrame(device), True, settings.fps)
        if path.is_dir() or (path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES):
            frames = ReplaySource(path, loop=False, fps=None)
            return OverheadSource(spec, settings, camera, frames, False, _fps(path, settings.fps))
    except ConfigError as exc:
        raise SourceError(f"overhead.{exc}") from None
    except (OSError, ValueError) as exc:
        raise SourceError(f"{name}: {' '.join(str(exc).split())[:200]}") from None
    if path.is_file() and path.suffix.lower() in IMAGE_SUFFIXES:
        raise SourceError(f"{name}: one image is not a video: give the folder of the frames")
    if path.exists():
        raise SourceError(f"{name}: not a camera, a video ({', '.join(sorted(VIDEO_SUFFIXES))}) or a folder")
    raise SourceError(f"{name}: no such camera index, /dev/video device, video file or folder")


def _fps(path: Path, default: float) -> float:
    """A video's own frame rate (an image folder, or a video that does not say: ``default``)."""
    if path.is_dir():
        return default
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS))
    finally:
        cap.release()
    return fps if math.isfinite(fps) and 0 < fps <= 1000 else default
