"""What a simulated robot perceives: the world turned into a :class:`SensorFrame`.

Only sensor-shaped information crosses this boundary: floor intensities,
proximity kind and gap per sensor, landmark range/bearing/yaw, odometry.
Nothing here reveals a true pose.  :meth:`Senses.silent` answers, exactly and
cheaply, whether a robot's promised sensors (``MotionCommand.while_silent``)
report nothing, so the swarm runner can skip its frame and its controller.
"""

from __future__ import annotations

import math

from hal.commands import SILENT_CAMERA, SILENT_FLOOR, SILENT_PROXIMITY
from hal.frames import (
    CLEAR,
    DARK_FLOOR,
    NO_LANDMARKS,
    NOTHING,
    PROXIMITY_BEARINGS_DEG,
    Kind,
    LandmarkSighting,
    ProximityReading,
    SensorFrame,
)
from sim_hal.world import Landmark, World

_SECTOR = 2.0 * math.pi / len(PROXIMITY_BEARINGS_DEG)
_HALF_PI = 0.5 * math.pi
_OBSTACLE = Kind.OBSTACLE
_ROBOT = Kind.ROBOT
_SENSOR_ANGLES = [math.radians(b) for b in PROXIMITY_BEARINGS_DEG]
TAU = 2.0 * math.pi


class Senses:
    """Builds robot i's frame from the world; precomputes what does not change."""

    def __init__(self, world: World) -> None:
        self.world = world
        sensing = world.scenario.sensing
        r = world.radius
        self.r_col = sensing.r_col
        self.robot_reach2 = (2.0 * r + sensing.r_col) ** 2
        self.wall_reach = r + sensing.r_col
        self.floor_offset = sensing.floor_offset
        self.half_fov = math.radians(sensing.fov_deg) / 2.0
        self.lm_range = sensing.landmark_range
        self.lm_range2 = sensing.landmark_range**2
        self._lm_cell = max(sensing.landmark_range, 0.05)
        self._lm_ny = int(world.height / self._lm_cell) + 2
        nx = int(world.width / self._lm_cell) + 2
        self._lm_cells = [self._candidates(cx, cy) for cx in range(nx) for cy in range(self._lm_ny)]

    def _candidates(self, cx: int, cy: int) -> tuple[Landmark, ...]:
        """Landmarks that can be within range of some point of grid cell (cx, cy)."""
        h = self._lm_cell
        x0, y0 = cx * h, cy * h
        out = []
        for lm in self.world.landmarks:
            dx = max(x0 - lm.x, 0.0, lm.x - (x0 + h))
            dy = max(y0 - lm.y, 0.0, lm.y - (y0 + h))
            if dx * dx + dy * dy <= self.lm_range2:
                out.append(lm)
        return tuple(out)

    def silent(self, i: int, sensors: int) -> bool:
        """True when robot i's ``sensors`` (``while_silent`` bits) surely report nothing now.

        Exact for proximity sensors and the camera (the same arithmetic as :meth:`frame`);
        the floor counts as silent only when the robot is clear of the cue's rim.
        """
        w = self.world
        x = w.xs[i]
        y = w.ys[i]
        mask = sensors & SILENT_PROXIMITY
        if mask:
            c = w.cell_of[i]
            if w.crowd[c] > 1 and self._robot_in(i, x, y, mask):
                return False
            wr = self.wall_reach
            near = x < wr or y < wr or x > w.width - wr or y > w.height - wr
            if near and self._walls(x, y, w.ths[i], mask) is not None:
                return False
        if sensors & SILENT_CAMERA:
            cand = self._lm_cells[int(x / self._lm_cell) * self._lm_ny + int(y / self._lm_cell)]
            if cand and self._landmarks(x, y, w.ths[i], cand, True):
                return False
        if sensors & SILENT_FLOOR:
            cue = w.cue
            dx = x - cue.x
            dy = y - cue.y
            reach = cue.radius + self.floor_offset
            if dx * dx + dy * dy <= reach * reach:
                return False
        return True

    def _robot_in(self, i: int, x: float, y: float, mask: int) -> bool:
        """Whether a robot is in range of one of the proximity sensors in ``mask``."""
        w = self.world
        xs = w.xs
        ys = w.ys
        reach2 = self.robot_reach2
        th = w.ths[i]
        for cell in w.blocks[w.cell_of[i]]:
            for j in cell:
                if j == i:
                    continue
                ddx = xs[j] - x
                ddy = ys[j] - y
                if ddx * ddx + ddy * ddy > reach2:
                    continue
                if mask == SILENT_PROXIMITY:
                    return True
                k = int(((math.atan2(ddy, ddx) - th) % TAU + 0.5 * _SECTOR) // _SECTOR) % 8
                if mask >> k & 1:
                    return True
        return False

    def frame(self, i: int, t: float) -> SensorFrame:
        """Robot i's sensor frame at time t."""
        w = self.world
        x = w.xs[i]
        y = w.ys[i]
        th = w.ths[i]
        # floor IR: four sensors around the centre
        cue = w.cue
        dx = x - cue.x
        dy = y - cue.y
        reach = cue.radius + self.floor_offset
        if dx * dx + dy * dy > reach * reach:
            floor = DARK_FLOOR
            intensity = 0.0
        else:
            o = self.floor_offset
            c = o * w.ux[i]
            s = o * w.uy[i]
            f = cue.intensity
            floor = (f(x + c, y + s), f(x - c, y - s), f(x - s, y + c), f(x + s, y - c))
            intensity = (floor[0] + floor[1] + floor[2] + floor[3]) * 0.25
        # proximity: walls by ray per sensor, robots by the sector they lie in
        prox = CLEAR
        wr = self.wall_reach
        readings = None
        if x < wr or y < wr or x > w.width - wr or y > w.height - wr:
            readings = self._walls(x, y, th)
        if w.crowd[w.cell_of[i]] > 1:
            xs = w.xs
            ys = w.ys
            reach2 = self.robot_reach2
            for cell in w.blocks[w.cell_of[i]]:
                for j in cell:
                    if j == i:
                        continue
                    ddx = xs[j] - x
                    ddy = ys[j] - y
                    d2 = ddx * ddx + ddy * ddy
                    if d2 > reach2:
                        continue
                    if readings is None:
                        readings = list(CLEAR)
                    k = int(((math.atan2(ddy, ddx) - th) % TAU + 0.5 * _SECTOR) // _SECTOR) % 8
                    gap = math.sqrt(d2) - 2.0 * w.radius
                    if gap < 0.0:
                        gap = 0.0
                    if gap < readings[k].range_m:
                        readings[k] = ProximityReading(_ROBOT, gap)
        if readings is not None:
            prox = tuple(readings)
        # camera: landmarks in range, in the field of view, robot in front of the marker
        landmarks = NO_LANDMARKS
        cand = self._lm_cells[int(x / self._lm_cell) * self._lm_ny + int(y / self._lm_cell)]
        if cand:
            seen = self._landmarks(x, y, th, cand, False)
            if seen:
                landmarks = tuple(seen)
        return SensorFrame(t, floor, intensity, prox, landmarks, w.odometry[i])

    def _landmarks(
        self, x: float, y: float, th: float, cand: tuple[Landmark, ...], first: bool
    ) -> list[LandmarkSighting]:
        """The sightings of ``cand`` from pose (x, y, th); with ``first``, stop at the first."""
        seen = []
        for lm in cand:
            lx = lm.x - x
            ly = lm.y - y
            d2 = lx * lx + ly * ly
            if d2 > self.lm_range2 or lx * lm.nx + ly * lm.ny >= 0.0:
                continue
            bearing = (math.atan2(ly, lx) - th + math.pi) % TAU - math.pi
            if abs(bearing) > self.half_fov:
                continue
            yaw = (math.atan2(lm.ny, lm.nx) - th + math.pi) % TAU - math.pi
            seen.append(LandmarkSighting(lm.marker_id, math.sqrt(d2), bearing, yaw))
            if first:
                break
        return seen

    def _walls(
        self, x: float, y: float, th: float, mask: int = SILENT_PROXIMITY
    ) -> list[ProximityReading] | None:
        """Per sensor in ``mask``, the wall its ray meets within r_col of the robot's surface.

        Only the rays that point at a near enough wall are worked out (a wall farther than the
        reach from the centre can neither be met nor be the nearest wall of a ray that meets one).
        """
        w = self.world
        r = w.radius
        limit = r + self.r_col
        width = w.width
        height = w.height
        # rays within acos(distance / reach) of a wall's outward normal may meet it
        rays = 0
        near_x = near_y = False
        if x <= limit:
            rays |= _facing(th, math.pi, x / limit)
            near_x = True
        if width - x <= limit:
            rays |= _facing(th, 0.0, (width - x) / limit)
            near_x = True
        if y <= limit:
            rays |= _facing(th, -_HALF_PI, y / limit)
            near_y = True
        if height - y <= limit:
            rays |= _facing(th, _HALF_PI, (height - y) / limit)
            near_y = True
        rays &= mask
        if not rays:
            return None
        readings = None
        for k, a in enumerate(_SENSOR_ANGLES):
            if not rays >> k & 1:
                continue
            best = math.inf
            if near_x:
                ux = math.cos(th + a)
                if ux < -1e-12:
                    best = x / -ux
                elif ux > 1e-12:
                    best = (width - x) / ux
            if near_y:
                uy = math.sin(th + a)
                if uy < -1e-12:
                    best = min(best, y / -uy)
                elif uy > 1e-12:
                    best = min(best, (height - y) / uy)
            if best <= limit:
                if readings is None:
                    readings = [NOTHING] * len(_SENSOR_ANGLES)
                readings[k] = ProximityReading(_OBSTACLE, max(best - r, 0.0))
        return readings


def _facing(th: float, normal: float, ratio: float) -> int:
    """Bits of the rays of a robot heading ``th`` within acos(ratio) (and a margin) of ``normal``."""
    half = math.acos(ratio) + 1e-7
    lo = math.ceil((normal - th - half) / _SECTOR)
    hi = math.floor((normal - th + half) / _SECTOR)
    bits = 0
    for k in range(lo, hi + 1):
        bits |= 1 << (k % 8)
    return bits
