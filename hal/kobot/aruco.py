"""ArUco landmarks: marker pixels to range, bearing and inward-normal yaw in the robot frame.

Frames: the camera's optical frame has x right, y down, z forward (OpenCV); the robot frame
has x forward, y left, z up (docs/model.md §1).  ``solvePnP`` with ``SOLVEPNP_IPPE_SQUARE`` gives each
marker's pose in the optical frame; the marker's own z axis points out of its printed face,
towards the camera: that is the inward normal (into the arena).  The mount then carries both
into the robot frame, and the floor plane keeps x and y only.

The inward-normal yaw of a 5 cm marker at 0.5 m (26 pixels across at 320x240) rests on corner
positions good to a few hundredths of a pixel, finer than ArUco's own corners (biased inward
by 0.2 to 0.7 px, cornerSubPix included).  So each edge of the marker is re-located to sub-pixel
precision from intensity profiles across it and the corners are taken where the edge lines
meet (:func:`refine_corners`), before ``solvePnP``.

cv2 is imported inside the constructor: the simulator imports ``hal`` without OpenCV.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from hal.config import ranged
from hal.frames import LandmarkSighting

#: Optical frame (x right, y down, z forward) to robot frame (x forward, y left, z up).
OPTICAL_TO_ROBOT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

_STEP_PX = 0.25  # spacing of the samples across an edge
_ALONG = np.linspace(0.15, 0.85, 10)  # where along each edge to sample, clear of the corners
_MIN_CONTRAST = 10.0  # grey levels between the black border and the white margin
_MAX_PASSES = 3  # ArUco searches per frame (see LandmarkDetector._find_markers)
_FLIP_YZ = np.array([1.0, -1.0, -1.0])  # right-multiplying by Rx(pi) negates columns y and z


@dataclass(frozen=True)
class CameraMount:
    """Where the camera sits on the robot (from the config).

    ``x``, ``y``, ``z``: the optical centre in the robot frame (m).  ``yaw_deg``: the optical
    axis turned counter-clockwise from the robot's x axis.  ``pitch_deg``: the optical axis
    tilted down from horizontal (a rotation about the robot's y axis, as in REP 103).
    """

    x: float = ranged(0.0, -1, 1, "m")
    y: float = ranged(0.0, -1, 1, "m")
    z: float = ranged(0.0, -1, 1, "m")
    yaw_deg: float = ranged(0.0, -180, 180, "deg")
    pitch_deg: float = ranged(0.0, -90, 90, "deg")

    def rotation(self) -> np.ndarray:
        """The 3x3 rotation taking optical-frame vectors to robot-frame vectors."""
        return robot_from_optical(math.radians(self.yaw_deg), math.radians(self.pitch_deg))

    def offset(self) -> np.ndarray:
        """The optical centre in the robot frame (m)."""
        return np.array([self.x, self.y, self.z])


def robot_from_optical(yaw: float, pitch: float) -> np.ndarray:
    """Rotation optical -> body for a camera turned by ``yaw`` and tilted down by ``pitch`` (rad)."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    return rz @ ry @ OPTICAL_TO_ROBOT


def marker_object_points(length: float) -> np.ndarray:
    """The marker's corners in its own frame, in the order ``SOLVEPNP_IPPE_SQUARE`` requires.

    Top-left, top-right, bottom-right, bottom-left: the order ArUco reports corners in.
    """
    h = 0.5 * length
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]], dtype=np.float64)


class LandmarkDetector:
    """Finds ArUco markers in a grayscale image and measures them as landmark sightings.

    ``max_range_m`` bounds the planar distance from the robot centre to the marker centre
    (docs/model.md §8 limits detection to 0.5 m on purpose); ``landmark_ids``, when given, are the only
    ids reported (other markers in view are not landmarks).  ``mount`` defaults to a camera at
    the robot origin looking along the robot's x axis.
    """

    def __init__(
        self,
        camera_matrix: np.ndarray,
        dist_coeffs: np.ndarray | None,
        marker_length_m: float,
        dictionary: str = "DICT_4X4_50",
        max_range_m: float = 0.5,
        landmark_ids: Iterable[int] | None = None,
        mount: CameraMount | None = None,
    ) -> None:
        import cv2

        from hal.kobot import cvcompat

        self._cv2 = cv2
        self.camera_matrix = np.asarray(camera_matrix, dtype=np.float64).reshape(3, 3)
        self.dist_coeffs = (
            np.zeros(5) if dist_coeffs is None else np.asarray(dist_coeffs, dtype=np.float64).ravel()
        )
        if marker_length_m <= 0:
            raise ValueError(f"marker_length_m must be > 0, got {marker_length_m}")
        self.marker_length_m = float(marker_length_m)
        self.max_range_m = float(max_range_m)
        self.landmark_ids = None if landmark_ids is None else frozenset(int(i) for i in landmark_ids)
        self.mount = mount or CameraMount()
        self._rot = self.mount.rotation()
        self._offset = self.mount.offset()
        self._object_points = marker_object_points(self.marker_length_m)
        #: sightings dropped because the pose came out NaN or infinite (read by the backend's status)
        self.non_finite = 0
        aruco_dict = cvcompat.dictionary(dictionary)
        params = cvcompat.detector_parameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE  # refine_corners does it better
        # At the default 0.125 (4.10 and 5.x), OpenCV 5.1 often takes the outline of a marker's
        # one-module white margin for the marker and then loses both; the older 0.05 (4.6's
        # default) does not.
        params.minMarkerDistanceRate = 0.05
        self._modules = int(aruco_dict.markerSize) + 2  # cells across, the black border included
        self._markers = cvcompat.MarkerDetector(aruco_dict, params)

    def detect(self, gray: np.ndarray) -> list[LandmarkSighting]:
        """Every landmark marker in ``gray`` (uint8, HxW; BGR is converted), nearest first."""
        cv2 = self._cv2
        if gray.ndim == 3:
            gray = cv2.cvtColor(gray, cv2.COLOR_BGR2GRAY)
        out = []
        for marker_id, quad in self._find_markers(gray):
            if self.landmark_ids is not None and marker_id not in self.landmark_ids:
                continue
            sighting = self._measure(marker_id, refine_corners(gray, quad, self._modules))
            if sighting is not None:
                out.append(sighting)
        out.sort(key=lambda s: s.range_m)
        return out

    def _find_markers(self, gray: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """ArUco's markers as (id, 4x2 corners), in as many passes as it takes.

        OpenCV's candidate identification (seen in 4.10 and 5.1) sometimes gives up on a marker
        it finds on its own when other markers are in view.  So the markers found are painted
        over, margin included, and the image searched again until a pass finds nothing new.
        """
        cv2 = self._cv2
        found: list[tuple[int, np.ndarray]] = []
        work, fill = gray, 0
        grow = 1.0 + 3.0 / self._modules  # out to 1.5 modules beyond the black border
        for _ in range(_MAX_PASSES):
            ids, quads = self._markers.detect(work)
            if not ids:
                break
            if work is gray:
                work, fill = gray.copy(), int(gray.mean())
            for marker_id, quad in zip(ids, quads, strict=True):
                found.append((marker_id, quad))
                centre = quad.mean(axis=0)
                cv2.fillConvexPoly(work, np.round(centre + grow * (quad - centre)).astype(np.int32), fill)
        return found

    def _measure(self, marker_id: int, quad: np.ndarray) -> LandmarkSighting | None:
        """One marker's sighting from its four image corners, or None.

        None when solvePnP fails, when the marker is beyond ``max_range_m``, and when any of
        range, bearing or yaw is not finite: solvePnP has been seen (OpenCV 5.1) to report
        success with a NaN position, and ``NaN > max_range_m`` is False.  Those are counted in
        ``non_finite``.
        """
        pose = self.pose(quad)
        if pose is None:
            return None
        rot, tvec = pose
        if not (np.isfinite(rot).all() and np.isfinite(tvec).all()):
            self.non_finite += 1
            return None
        centre = self._offset + self._rot @ tvec
        normal = self._rot @ rot[:, 2]
        range_m = math.hypot(centre[0], centre[1])
        bearing = math.atan2(centre[1], centre[0])
        yaw = math.atan2(normal[1], normal[0])
        if not (math.isfinite(range_m) and math.isfinite(bearing) and math.isfinite(yaw)):
            self.non_finite += 1  # finite pose, overflowing arithmetic (a pose of 1e308 m)
            return None
        if range_m > self.max_range_m:
            return None
        return LandmarkSighting(marker_id, range_m, bearing, yaw)

    def pose(self, quad: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The marker's rotation (3x3) and position (3,) in the optical frame, or None.

        ``SOLVEPNP_IPPE_SQUARE``, steered clear of two singular points of OpenCV's IPPE:

        - A marker facing the camera is turned by 180 degrees from the optical frame, whatever
          its roll, and IPPE's rotation-to-vector step divides by sin(pi) there: OpenCV 4.6
          returns a normal up to tens of degrees off for a nearly head-on marker (in half of
          them by more than 0.5 degree), or NaN.  So the corners go in reversed, the marker as
          if seen from behind: the solved rotation R' = R Rx(pi) is then near the identity,
          where that step is exact, and R = R' Rx(pi).  Its singularity moves to a marker hung
          upside down.
        - An exactly head-on marker (an exactly symmetric quad, as on rendered frames) makes
          IPPE take the square root of a rounding-negative number: ok, with a NaN pose, on
          every OpenCV.  ``SOLVEPNP_ITERATIVE`` has no such step and is exact there; it has
          the planar two-fold ambiguity elsewhere, so it is only the fallback.
        """
        cv2 = self._cv2
        points, k, dist = self._object_points, self.camera_matrix, self.dist_coeffs
        reversed_quad = np.ascontiguousarray(quad[::-1], dtype=np.float64)
        ok, rvec, tvec = cv2.solvePnP(points, reversed_quad, k, dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if ok and np.isfinite(rvec).all() and np.isfinite(tvec).all():
            return cv2.Rodrigues(rvec)[0] * _FLIP_YZ, np.asarray(tvec, dtype=np.float64).ravel()
        quad = np.ascontiguousarray(quad, dtype=np.float64)
        ok, rvec, tvec = cv2.solvePnP(points, quad, k, dist, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            return None
        rvec, tvec = np.asarray(rvec, dtype=np.float64), np.asarray(tvec, dtype=np.float64).ravel()
        if not np.isfinite(rvec).all():
            return np.full((3, 3), np.nan), tvec
        return cv2.Rodrigues(rvec)[0], tvec


def refine_corners(gray: np.ndarray, quad: np.ndarray, modules: int = 6, passes: int = 2) -> np.ndarray:
    """Corners where the four re-fitted edge lines of a marker meet (``quad``: 4x2, ArUco order).

    Each pass samples intensity profiles across every edge, half a module either side, and puts
    the edge where a step from the black border to the white margin would enclose the same area
    under the profile: unbiased for any symmetric blur and any sub-pixel phase, unlike a
    threshold crossing.  The second pass re-centres the profiles on the first pass's edges.
    A pass that fails or moves a corner implausibly far keeps the corners it was given.
    ``modules``: cells across the marker, black border included (6 for the 4x4 dictionaries).
    Edges are fitted as straight lines in the raw image: lens distortion bends a 5 cm marker's
    edges by far less than it displaces the marker, and solvePnP undoes the displacement.
    """
    for _ in range(passes):
        quad = _refit_edges(gray, quad, modules)
    return quad


def bilinear(gray: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``gray`` sampled at (x, y) by exact bilinear interpolation, edges replicated (float64).

    Not ``cv2.remap``: OpenCV 4.x rounds the sample positions to 1/32 pixel, which moves the
    fitted edges by up to a hundredth of a pixel and a head-on marker's yaw by a degree.
    """
    h, w = gray.shape
    x = np.clip(x, 0.0, w - 1.0)
    y = np.clip(y, 0.0, h - 1.0)
    x0 = np.minimum(x.astype(np.intp), max(w - 2, 0))
    y0 = np.minimum(y.astype(np.intp), max(h - 2, 0))
    fx, fy = x - x0, y - y0
    dx, dy = (1 if w > 1 else 0), (w if h > 1 else 0)
    flat = np.ascontiguousarray(gray).ravel()
    i = y0 * w + x0
    a, b = flat[i].astype(np.float64), flat[i + dx].astype(np.float64)
    c, d = flat[i + dy].astype(np.float64), flat[i + dy + dx].astype(np.float64)
    return (a + (b - a) * fx) * (1.0 - fy) + (c + (d - c) * fx) * fy


def _refit_edges(gray: np.ndarray, quad: np.ndarray, modules: int) -> np.ndarray:
    start, vec = quad, np.roll(quad, -1, axis=0) - quad
    length = np.hypot(vec[:, 0], vec[:, 1])
    if length.min() < 4.0:
        return quad
    module = float(length.mean()) / modules
    half = max(1.5, 0.5 * module)
    across = np.arange(-half, half + 1e-9, _STEP_PX)
    d = vec / length[:, None]
    normal = np.stack([d[:, 1], -d[:, 0]], axis=1)  # outward for clockwise (image) corners
    if vec[0, 0] * vec[1, 1] - vec[0, 1] * vec[1, 0] < 0:  # counter-clockwise after all
        normal = -normal
    base = start[:, None, :] + _ALONG[None, :, None] * vec[:, None, :]  # (4, M, 2)
    pts = base[:, :, None, :] + across[None, None, :, None] * normal[:, None, None, :]
    prof = bilinear(gray, pts[..., 0], pts[..., 1])
    k = max(1, len(across) // 6)
    lo, hi = prof[..., :k].mean(axis=-1), prof[..., -k:].mean(axis=-1)
    ok = hi - lo > _MIN_CONTRAST
    frac = (prof - lo[..., None]) / np.where(ok, hi - lo, 1.0)[..., None]
    offset = across[-1] - 0.5 * _STEP_PX * (frac[..., :-1] + frac[..., 1:]).sum(axis=-1)
    ok &= np.abs(offset) < half - _STEP_PX
    edges = base + offset[..., None] * normal[:, None, :]
    lines = []
    for i in range(4):
        pts_i = edges[i][ok[i]]
        if len(pts_i) < 3:
            return quad
        centre = pts_i.mean(axis=0)
        direction = np.linalg.svd(pts_i - centre, full_matrices=False)[2][0]
        lines.append((centre, direction))
    out = np.empty_like(quad)
    for i in range(4):  # corner i joins edge i-1 (ending at it) and edge i (starting from it)
        (c1, d1), (c2, d2) = lines[i - 1], lines[i]
        a = np.array([d1, -d2]).T
        if abs(np.linalg.det(a)) < 1e-6:
            return quad
        out[i] = c1 + np.linalg.solve(a, c2 - c1)[0] * d1
    if np.abs(out - quad).max() > max(1.5, 0.5 * module):
        return quad
    return out
