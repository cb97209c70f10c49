"""ArUco landmarks: marker pixels to range, bearing and inward-normal yaw in the robot frame.

Frames: the camera's optical frame has x right, y down, z forward (OpenCV); the robot frame
has x forward, y left, z up (SPEC §1).  ``solvePnP`` with ``SOLVEPNP_IPPE_SQUARE`` gives each
marker's pose in the optical frame; the marker's own z axis points out of its printed face,
towards the camera: that is the inward normal (into the arena).  The mount then carries both
into the robot frame, and the floor plane keeps x and y only.

cv2 is imported inside the constructor: the simulator imports ``hal`` without OpenCV.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from hal.frames import LandmarkSighting

#: Optical frame (x right, y down, z forward) to robot frame (x forward, y left, z up).
OPTICAL_TO_ROBOT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class CameraMount:
    """Where the camera sits on the robot (from the config).

    ``x``, ``y``, ``z``: the optical centre in the robot frame (m).  ``yaw_deg``: the optical
    axis turned counter-clockwise from the robot's x axis.  ``pitch_deg``: the optical axis
    tilted down from horizontal (a rotation about the robot's y axis, as in REP 103).
    """

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0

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
    (SPEC §8 limits detection to 0.5 m on purpose); ``landmark_ids``, when given, are the only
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
        code = getattr(cv2.aruco, dictionary, None) if dictionary.startswith("DICT_") else None
        if not isinstance(code, int):
            raise ValueError(f"unknown ArUco dictionary {dictionary!r}")
        params = cv2.aruco.DetectorParameters()
        # sub-pixel corners: the yaw of a 25-pixel marker rests on fractions of a pixel
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(code), params)

    def detect(self, gray: np.ndarray) -> list[LandmarkSighting]:
        """Every landmark marker in ``gray`` (uint8, HxW; BGR is converted), nearest first."""
        cv2 = self._cv2
        if gray.ndim == 3:
            gray = cv2.cvtColor(gray, cv2.COLOR_BGR2GRAY)
        corners, ids, _ = self._detector.detectMarkers(gray)
        if ids is None or len(ids) == 0:  # None in OpenCV 4.x, empty in 5.x
            return []
        out = []
        for marker_id, quad in zip(np.asarray(ids).ravel().tolist(), corners, strict=True):
            if self.landmark_ids is not None and marker_id not in self.landmark_ids:
                continue
            sighting = self._measure(int(marker_id), np.asarray(quad, dtype=np.float64).reshape(4, 2))
            if sighting is not None:
                out.append(sighting)
        out.sort(key=lambda s: s.range_m)
        return out

    def _measure(self, marker_id: int, quad: np.ndarray) -> LandmarkSighting | None:
        """One marker's sighting from its four image corners, or None if out of range."""
        cv2 = self._cv2
        ok, rvec, tvec = cv2.solvePnP(
            self._object_points, quad, self.camera_matrix, self.dist_coeffs, flags=cv2.SOLVEPNP_IPPE_SQUARE
        )
        if not ok:
            return None
        centre = self._offset + self._rot @ tvec.ravel()
        range_m = math.hypot(centre[0], centre[1])
        if range_m > self.max_range_m:
            return None
        normal = self._rot @ cv2.Rodrigues(rvec)[0][:, 2]
        return LandmarkSighting(
            marker_id, range_m, math.atan2(centre[1], centre[0]), math.atan2(normal[1], normal[0])
        )
