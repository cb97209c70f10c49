"""What a ceiling camera over a simulated arena would capture: frames for the overhead pose source.

For the station's overhead tracker (tools/arena/sources/overhead.py), its tests and its
benchmark.  The scene is ground truth: the floor with the cue's bright spot, the arena's walls,
four corner markers flat on the floor, and each robot as a dark cylinder with its robot-top
marker on its lid, at the robot's true pose.  The camera is a slightly tilted pinhole with a real
lens's flaws, each a field of :class:`CeilingCamera`: radial and tangential distortion (OpenCV's
model), an off-centre principal point, blur, vignetting and sensor noise.  Markers are drawn by
:class:`sim_hal.camera_render.PinholeRenderer` (area-sampled ArUco patterns) into an ideal
image, which is then distorted, blurred and noised like a lens and sensor would.

Frames: the arena's x, y on the floor, z up; the camera's optical frame is OpenCV's.  cv2 is
imported lazily; nothing here is needed by a robot or by the station.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from sim_hal.camera_render import CameraPose, PinholeRenderer, world_from_optical


class TopMarker(NamedTuple):
    """A marker lying face up at height ``z``, the top edge of its print toward ``yaw`` (rad)."""

    marker_id: int
    x: float
    y: float
    z: float
    yaw: float
    edge_m: float


class RobotPose(NamedTuple):
    """One robot seen from above: its robot-top marker id and true pose (m, rad)."""

    marker_id: int
    x: float
    y: float
    theta: float


@dataclass(frozen=True)
class CeilingCamera:
    """A camera on the ceiling looking down, with a real lens's flaws (defaults: a wide webcam)."""

    size: tuple[int, int] = (1280, 960)
    #: horizontal field of view of the ideal pinhole (deg)
    hfov_deg: float = 80.0
    #: the optical centre above the floor (m)
    x: float = 1.4
    y: float = 1.4
    height_m: float = 2.6
    #: where the image's top points on the floor (rad, CCW from +x); pi/2: a map view, +y up
    heading: float = math.pi / 2
    #: the optical axis off the vertical, tilted toward ``heading`` (deg): a camera never hangs plumb
    tilt_deg: float = 3.0
    #: the principal point's offset from the image centre (px): lenses are never centred
    centre_offset_px: tuple[float, float] = (7.0, -5.0)
    #: OpenCV distortion (k1, k2, p1, p2, k3): a wide webcam's barrel distortion
    distortion: tuple[float, float, float, float, float] = (-0.16, 0.05, 4e-4, -3e-4, -0.006)
    #: Gaussian blur of the optics (sigma, px), relative brightness lost at the image corners,
    #: sensor noise (sigma, grey levels)
    blur_px: float = 0.7
    vignetting: float = 0.25
    noise: float = 2.0

    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix (square pixels)."""
        w, h = self.size
        f = 0.5 * w / math.tan(math.radians(self.hfov_deg) / 2)
        cx, cy = (w - 1) / 2 + self.centre_offset_px[0], (h - 1) / 2 + self.centre_offset_px[1]
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])

    def pose(self) -> CameraPose:
        """The camera as :class:`CameraPose`: facing ``heading``, pitched down 90 deg less the tilt."""
        return CameraPose(self.x, self.y, self.heading, self.height_m, math.radians(90.0 - self.tilt_deg))


@dataclass(frozen=True)
class Arena:
    """The static scene: the floor, the cue, the walls and the corner markers."""

    width: float = 2.8
    height: float = 2.8
    cue: tuple[float, float, float] = (1.4, 1.4, 0.45)  # x, y, radius (m)
    #: corner markers (id, x, y, edge m), lying face up, their top toward +y
    corners: tuple[tuple[int, float, float, float], ...] = ()
    wall_m: float = 0.03  # the walls' thickness seen from above
    #: robot cylinders: radius and the height of the lid the marker lies on (m)
    robot_radius_m: float = 0.06
    robot_height_m: float = 0.1
    robot_marker_m: float = 0.065


class OverheadRenderer:
    """Renders grayscale uint8 frames of an :class:`Arena` with robots, as ``camera`` sees it."""

    def __init__(self, camera: CeilingCamera, arena: Arena, dictionary: str = "DICT_5X5_100") -> None:
        import cv2

        from hal.kobot import cvcompat

        self._cv2 = cv2
        self.camera, self.arena = camera, arena
        self.width, self.height = camera.size
        k = camera.matrix()
        self.camera_matrix, self.dist_coeffs = k, np.array(camera.distortion, dtype=np.float64)
        # the ideal image the distorted one is resampled from: a margin wide enough for its corners
        corners = np.array(
            [[0, 0], [self.width - 1, 0], [0, self.height - 1], [self.width - 1, self.height - 1]]
        )
        ideal = cvcompat.undistort_points(corners, k, self.dist_coeffs)
        self._margin = int(
            math.ceil(
                max(0.0, -ideal.min(), (ideal[:, 0] - self.width).max(), (ideal[:, 1] - self.height).max())
            )
            + 4
        )
        m = self._margin
        self._ideal_k = k.copy()
        self._ideal_k[0, 2] += m
        self._ideal_k[1, 2] += m
        self._ideal_size = (self.width + 2 * m, self.height + 2 * m)
        self._markers = PinholeRenderer(self._ideal_k, self._ideal_size, dictionary)
        pose = camera.pose()
        self._rot = world_from_optical(pose.heading, pose.pitch)
        self._centre = np.array([pose.x, pose.y, pose.z])
        self._maps = self._distortion_maps()
        self._gain = self._vignetting()
        self._background = self._static_scene()

    # -- projection ---------------------------------------------------------------------------

    def project_ideal(self, points: np.ndarray) -> np.ndarray:
        """World points (N x 3) to pixel coordinates of the ideal (undistorted, margined) image."""
        cam = (np.asarray(points, dtype=np.float64) - self._centre) @ self._rot
        return (cam @ self._ideal_k.T)[:, :2] / cam[:, 2:3]

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points (N x 3) to pixel coordinates of the rendered (distorted) frame."""
        cv2 = self._cv2
        cam = (np.asarray(points, dtype=np.float64) - self._centre) @ self._rot
        rvec = tvec = np.zeros(3)
        uv, _ = cv2.projectPoints(cam.reshape(-1, 1, 3), rvec, tvec, self.camera_matrix, self.dist_coeffs)
        return uv.reshape(-1, 2)

    # -- one frame ----------------------------------------------------------------------------

    def render(self, robots: Sequence[RobotPose], rng: np.random.Generator | None = None) -> np.ndarray:
        """The frame with ``robots`` in it (``rng``: the sensor noise; None: no noise)."""
        cv2 = self._cv2
        image = self._background.copy()
        a = self.arena
        for robot in sorted(robots, key=lambda r: math.hypot(r.x - self.camera.x, r.y - self.camera.y)):
            self._cylinder(image, robot.x, robot.y, a.robot_radius_m, a.robot_height_m)
            marker = TopMarker(
                robot.marker_id, robot.x, robot.y, a.robot_height_m, robot.theta, a.robot_marker_m
            )
            self._paste_flat(image, marker)
        frame = cv2.remap(image, self._maps[0], self._maps[1], cv2.INTER_LINEAR, borderValue=0)
        frame = frame.astype(np.float32)
        if self.camera.blur_px > 0:
            frame = cv2.GaussianBlur(frame, (0, 0), self.camera.blur_px)
        frame *= self._gain
        if rng is not None and self.camera.noise > 0:
            frame += rng.normal(0.0, self.camera.noise, frame.shape).astype(np.float32)
        return np.clip(np.rint(frame), 0, 255).astype(np.uint8)

    # -- the parts ------------------------------------------------------------------------------

    def _paste_flat(self, image: np.ndarray, m: TopMarker) -> None:
        half = self._markers.outer_half(m.edge_m)
        f = np.array([math.cos(m.yaw), math.sin(m.yaw), 0.0]) * half
        left = np.array([-math.sin(m.yaw), math.cos(m.yaw), 0.0]) * half
        c = np.array([m.x, m.y, m.z])
        world = np.array([c + f + left, c + f - left, c - f - left, c - f + left])  # TL, TR, BR, BL
        self._markers.paste(image, m.marker_id, self.project_ideal(world))

    def _cylinder(self, image: np.ndarray, x: float, y: float, radius: float, height: float) -> None:
        """A robot's body: its side in dark grey, its lid a little lighter (anti-aliased, sub-pixel)."""
        cv2 = self._cv2
        ring = np.linspace(0.0, 2 * math.pi, 48, endpoint=False)
        circle = np.stack([x + radius * np.cos(ring), y + radius * np.sin(ring)], axis=1)
        bottom = self.project_ideal(np.column_stack([circle, np.zeros(len(ring))]))
        top = self.project_ideal(np.column_stack([circle, np.full(len(ring), height)]))
        side = cv2.convexHull(np.vstack([bottom, top]).astype(np.float32))
        for poly, grey in ((side, 38), (top, 62)):
            pts = np.round(np.asarray(poly).reshape(-1, 2) * 16).astype(np.int32)
            cv2.fillPoly(image, [pts], grey, cv2.LINE_AA, shift=4)

    def _static_scene(self) -> np.ndarray:
        """The floor (with the cue and the walls) and the corner markers, in the ideal image."""
        cv2 = self._cv2
        a = self.arena
        res = 0.004  # m per texel of the top-down floor texture
        pad = 0.6  # floor beyond the walls (m)
        tw, th = int((a.width + 2 * pad) / res), int((a.height + 2 * pad) / res)
        xs = (np.arange(tw) + 0.5) * res - pad
        ys = (np.arange(th) + 0.5) * res - pad
        gx, gy = np.meshgrid(xs, ys)
        floor = np.full((th, tw), 112.0, dtype=np.float32)
        inside = (gx >= 0) & (gx <= a.width) & (gy >= 0) & (gy <= a.height)
        floor[inside] = 128.0
        cx, cy, radius = a.cue
        floor += inside * 70.0 * np.exp(-0.5 * ((gx - cx) ** 2 + (gy - cy) ** 2) / (radius / 2) ** 2)
        w = a.wall_m
        walls = inside & ((gx < w) | (gx > a.width - w) | (gy < w) | (gy > a.height - w))
        floor[walls] = 45.0
        texture = np.random.default_rng(12345).normal(0.0, 3.0, (th // 4 + 1, tw // 4 + 1)).astype(np.float32)
        floor += cv2.resize(texture, (tw, th), interpolation=cv2.INTER_CUBIC)
        floor = np.clip(floor, 0, 255).astype(np.uint8)
        # texel (i, j) centre is at floor point ((j + 0.5) res - pad, (i + 0.5) res - pad)
        to_floor = np.array([[res, 0.0, 0.5 * res - pad], [0.0, res, 0.5 * res - pad], [0.0, 0.0, 1.0]])
        h = self._plane_homography(0.0) @ to_floor
        image = cv2.warpPerspective(floor, h, self._ideal_size, flags=cv2.INTER_LINEAR, borderValue=90)
        for marker_id, x, y, edge in a.corners:
            self._paste_flat(image, TopMarker(marker_id, x, y, 0.0, math.pi / 2, edge))
        return image

    def _plane_homography(self, z: float) -> np.ndarray:
        """Floor-plane points (x, y, 1) at height ``z`` to ideal-image pixels."""
        r = self._rot.T  # world -> optical
        t = -r @ self._centre
        m = self._ideal_k @ np.column_stack([r[:, 0], r[:, 1], r[:, 2] * z + t])
        return m / m[2, 2]

    def _distortion_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """For each pixel of the distorted frame, where it lies in the ideal (margined) image."""
        from hal.kobot import cvcompat

        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        ideal = cvcompat.undistort_points(pts.reshape(-1, 2), self.camera_matrix, self.dist_coeffs)
        ideal += self._margin
        return (
            ideal[:, 0].reshape(self.height, self.width).astype(np.float32),
            ideal[:, 1].reshape(self.height, self.width).astype(np.float32),
        )

    def _vignetting(self) -> np.ndarray:
        """The fraction of the light each pixel gets: 1 at the centre, less toward the corners."""
        w, h = self.width, self.height
        u, v = np.meshgrid(np.arange(w) - (w - 1) / 2, np.arange(h) - (h - 1) / 2)
        r2 = (u**2 + v**2) / ((w / 2) ** 2 + (h / 2) ** 2)
        return (1.0 - self.camera.vignetting * r2).astype(np.float32)


def arena_for(
    scenario: Any,
    corners: Sequence[tuple[int, float, float]],
    corner_marker_m: float,
    robot_marker_m: float,
    marker_height_m: float,
) -> Arena:
    """The :class:`Arena` of a scenario (its size and cue), with corner markers at ``corners``
    ((id, x, y) in the arena frame) and robot-top markers of ``robot_marker_m`` at ``marker_height_m``."""
    a, cue = scenario.arena, scenario.cue
    return Arena(
        a.width,
        a.height,
        (cue.x, cue.y, cue.radius),
        tuple((int(i), float(x), float(y), corner_marker_m) for i, x, y in corners),
        robot_radius_m=scenario.robot.radius,
        robot_height_m=marker_height_m,
        robot_marker_m=robot_marker_m,
    )


def robot_poses(swarm: Any, marker_ids: Sequence[int]) -> list[RobotPose]:
    """Each robot of a :class:`sim_hal.swarm.Swarm` at its true pose, with its robot-top marker id."""
    return [RobotPose(int(m), *swarm.world.pose(i)) for i, m in enumerate(marker_ids)]
