"""A pinhole renderer of ArUco markers: the frames an emulated camera would capture.

For hardware-in-the-loop runs (the real detector reads frames of a simulated world) and for
the detector's tests.  Markers hang on vertical walls; each is drawn as its ArUco pattern with
a white quiet border, pasted by a homography onto a mid-grey background, area-sampled so that
edges fall where the geometry puts them.  No lens distortion, blur, noise or lighting: callers
that want a rougher camera add them to the frame.

World frame: x, y on the floor, z up, angles counter-clockwise.  The camera's optical frame is
OpenCV's: x right, y down, z forward.  cv2 is imported lazily; nothing of sim_hal is needed.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import NamedTuple

import numpy as np

#: Closest a marker corner may come to the optical centre along the optical axis (m).
_NEAR_M = 0.01


class Marker(NamedTuple):
    """A marker on a wall: id, centre (m; ``z`` its height), inward normal yaw (rad), edge (m).

    ``edge_m`` is the side of the black square, as ArUco's marker length is.  From a world
    landmark with unit normal (nx, ny): ``normal_rad = atan2(ny, nx)``.
    """

    marker_id: int
    x: float
    y: float
    z: float
    normal_rad: float
    edge_m: float


class CameraPose(NamedTuple):
    """The camera in the world: optical centre (x, y, height z), heading, downward pitch (rad)."""

    x: float
    y: float
    heading: float
    z: float
    pitch: float = 0.0


def world_from_optical(heading: float, pitch: float = 0.0) -> np.ndarray:
    """Rotation optical -> world for a camera facing ``heading``, tilted down by ``pitch``."""
    ch, sh = math.cos(heading), math.sin(heading)
    cp, sp = math.cos(pitch), math.sin(pitch)
    # columns: the optical x (right), y (down) and z (forward) axes in world coordinates
    forward = np.array([ch * cp, sh * cp, -sp])
    right = np.array([sh, -ch, 0.0])
    down = np.cross(forward, right)
    return np.column_stack([right, down, forward])


class PinholeRenderer:
    """Renders grayscale uint8 frames of markers seen by a pinhole camera.

    ``image_size`` is (width, height) in pixels; ``quiet_bits`` the white border around each
    marker, in marker bits (ArUco needs at least one to find the black square).
    """

    def __init__(
        self,
        camera_matrix: np.ndarray,
        image_size: tuple[int, int],
        dictionary: str = "DICT_4X4_50",
        background: int = 128,
        quiet_bits: int = 1,
        supersample: int = 4,
    ) -> None:
        import cv2

        from hal.kobot import cvcompat

        self._cv2 = cv2
        self._cvcompat = cvcompat
        self.camera_matrix = np.asarray(camera_matrix, dtype=np.float64).reshape(3, 3)
        self.width, self.height = int(image_size[0]), int(image_size[1])
        self.background = int(background)
        self.quiet_bits = int(quiet_bits)
        self.supersample = int(supersample)
        self._dictionary = cvcompat.dictionary(dictionary)
        self._bits = self._dictionary.markerSize + 2  # data bits plus the black border
        self._textures: dict[tuple[int, int], np.ndarray] = {}

    def render(self, pose: CameraPose, markers: Iterable[Marker]) -> np.ndarray:
        """The frame the camera at ``pose`` sees; markers behind it or turned away are skipped."""
        image = np.full((self.height, self.width), self.background, dtype=np.uint8)
        rot = world_from_optical(pose.heading, pose.pitch)
        centre = np.array([pose.x, pose.y, pose.z])
        jobs = []
        for m in markers:
            nx, ny = math.cos(m.normal_rad), math.sin(m.normal_rad)
            if (pose.x - m.x) * nx + (pose.y - m.y) * ny <= 0.0:
                continue  # the camera is behind the wall the marker hangs on
            corners = self._outer_corners_world(m, nx, ny)
            cam = (corners - centre) @ rot  # rows: corners in the optical frame
            if np.any(cam[:, 2] < _NEAR_M):
                continue
            uv = (cam @ self.camera_matrix.T)[:, :2] / cam[:, 2:3]
            jobs.append((float(np.mean(cam[:, 2])), m.marker_id, uv))
        for _, marker_id, uv in sorted(jobs, key=lambda j: j[0], reverse=True):  # far to near
            self.paste(image, marker_id, uv)
        return image

    def outer_half(self, edge_m: float) -> float:
        """Half the side of a marker's card: its black square ``edge_m`` plus the quiet border."""
        return 0.5 * edge_m * (1.0 + 2.0 * self.quiet_bits / self._bits)

    def paste(self, image: np.ndarray, marker_id: int, uv: np.ndarray) -> None:
        """Draw one marker whose outer (quiet border) corners project to ``uv``, in place.

        ``uv``: 4x2 image points of the card's corners in the printed pattern's order (top-left,
        top-right, bottom-right, bottom-left), for markers on walls and on the floor alike.

        Edges must land where the geometry puts them, to a small fraction of a pixel: the
        detector's yaw rests on that.  So the marker's bounding box is drawn ``supersample``
        times finer and averaged back down (area sampling), not point-sampled.
        """
        cv2 = self._cv2
        s = self.supersample
        x0, y0 = np.floor(uv.min(axis=0)).astype(int) - 1
        x1, y1 = np.ceil(uv.max(axis=0)).astype(int) + 2
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, self.width), min(y1, self.height)
        if x1 <= x0 or y1 <= y0:
            return
        fine_uv = s * (uv - (x0, y0)) + 0.5 * (s - 1)  # pixel centres are integers at both scales
        span = float(np.max(np.ptp(fine_uv, axis=0)))
        px = int(min(64, max(1, span // (self._bits + 2 * self.quiet_bits))))  # texels >= fine pixels
        texture = self._texture(marker_id, px)
        side = texture.shape[0]
        src = np.array([[-0.5, -0.5], [side - 0.5, -0.5], [side - 0.5, side - 0.5], [-0.5, side - 0.5]])
        h = cv2.getPerspectiveTransform(src.astype(np.float32), fine_uv.astype(np.float32))
        roi = image[y0:y1, x0:x1]
        fine = cv2.resize(roi, None, fx=s, fy=s, interpolation=cv2.INTER_NEAREST)
        cv2.warpPerspective(
            texture,
            h,
            (fine.shape[1], fine.shape[0]),
            dst=fine,
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_TRANSPARENT,
        )
        roi[:] = cv2.resize(fine, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)

    def _outer_corners_world(self, m: Marker, nx: float, ny: float) -> np.ndarray:
        """Corners of the marker plus its quiet border (TL, TR, BR, BL as seen from the front)."""
        half = self.outer_half(m.edge_m)
        right = np.array([-ny, nx, 0.0]) * half  # the viewer's right, facing the marker
        up = np.array([0.0, 0.0, half])
        c = np.array([m.x, m.y, m.z])
        return np.array([c - right + up, c + right + up, c + right - up, c - right - up])

    def _texture(self, marker_id: int, px: int) -> np.ndarray:
        """The marker's pattern at ``px`` pixels per bit, framed by the white quiet border."""
        tex = self._textures.get((marker_id, px))
        if tex is None:
            cv2 = self._cv2
            pattern = self._cvcompat.marker_image(self._dictionary, marker_id, self._bits * px)
            q = self.quiet_bits * px
            tex = cv2.copyMakeBorder(pattern, q, q, q, q, cv2.BORDER_CONSTANT, value=255)
            if len(self._textures) >= 256:
                self._textures.clear()
            self._textures[(marker_id, px)] = tex
        return tex
