"""Robot 0's emulated hardware for a HIL run: the MCU's sensors and motors, and the camera.

:class:`SimRobot` is what the emulated microcontroller reports and drives; :class:`SimCamera`
is a :class:`~hal.kobot.camera.FrameSource` rendering what robot 0's camera sees;
:func:`kobot_settings` is the ``hal.kobot`` config of that robot.  See ``docs/hil.md``.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from hal.frames import Kind, Pose, SensorFrame
from hal.kobot.aruco import CameraMount
from hal.kobot.calibration import FloorCalibration
from hal.kobot.drive import DiffDrive
from hal.kobot.mcu_emulator import SensorValues
from hal.kobot.odometry import Odometry, wrap_int32
from hal.kobot.protocol import NO_RAB, RabReading
from sim_hal.camera_render import CameraPose, Marker, PinholeRenderer
from sim_hal.scenario import Scenario

ROBOT = 0
TICKS_PER_REV = 1440
ENCODER_START = (1 << 31) - 30_000  # the counts wrap after about 2.5 m forward
FLOOR_RAW = (61.0, 74.0, 52.0, 68.0)  # raw ADC counts, deliberately different per sensor
BRIGHT_RAW = (931.0, 902.0, 957.0, 944.0)
MOUNT = CameraMount(x=0.04, z=0.08)  # at the front edge, 8 cm up, looking straight ahead
MARKER_EDGE_M = 0.05


class SimRobot:
    """Robot 0's hardware as the emulators see it: a sensor snapshot and the motors.

    ``world`` is a :mod:`sim_hal.hil.world` world: its ``frame`` (the sim's sensing of this robot)
    and ``step(command)``.
    """

    def __init__(self, world: Any, floor: FloorCalibration, odometry: Odometry, axle_m: float) -> None:
        self.world, self.floor, self.odometry, self.axle_m = world, floor, odometry, axle_m
        self.wheels = (0, 0)  # the emulator's applied speeds (mm/s), replaced whole
        self.sim_sightings = 0  # landmarks the sim's own sensing reports, for comparison
        self.frame: SensorFrame = world.frame
        self._ticks = [float(ENCODER_START), float(ENCODER_START)]
        self._odo = self.frame.odometry
        self.values = self._values()

    def sensors(self) -> SensorValues:
        """The emulator's sensor callback: the current snapshot."""
        return self.values

    def on_wheels(self, left: int, right: int) -> None:
        """The emulator's motor callback."""
        self.wheels = (left, right)

    def advance(self, wheels: tuple[int, int], drive: DiffDrive) -> bool:
        """Step the world with robot 0 moving as its wheels do; publish the new snapshot.

        False (nothing changed) when the world has ended the run."""
        if not self.world.step(drive.motion(*wheels)):
            return False
        o0, o1 = self._odo, self.world.frame.odometry
        self._odo = o1
        ds = (o1.x - o0.x) * math.cos(o0.theta) + (o1.y - o0.y) * math.sin(o0.theta)
        half = 0.5 * (o1.theta - o0.theta) * self.axle_m
        self._ticks[0] += self.odometry.ticks(ds - half)
        self._ticks[1] += self.odometry.ticks(ds + half)
        self.frame = self.world.frame
        self.sim_sightings += len(self.frame.landmarks)
        self.values = self._values()
        return True

    def _values(self) -> SensorValues:
        f = self.frame
        rab = tuple(
            NO_RAB if r.kind is Kind.NONE else RabReading(r.kind, round(r.range_m * 1000.0))
            for r in f.proximity
        )
        enc = [wrap_int32(round(t)) for t in self._ticks]
        return SensorValues(self.floor.raw_for(f.floor_raw), enc[0], enc[1], rab)


class SimCamera:
    """A FrameSource rendering what robot 0's camera sees, one frame per published pose."""

    def __init__(
        self,
        renderer: PinholeRenderer,
        markers: list[Marker],
        mount: CameraMount,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """``clock`` stamps the frames; a LandmarkCamera reading them judges their age by it."""
        self.renderer, self.markers, self.mount = renderer, markers, mount
        self.clock = clock
        self.rendered: tuple[int, float] = (-1, -math.inf)  # (generation, capture time) of the last frame
        self._cond = threading.Condition()
        self._pose: Pose | None = None
        self._gen = 0
        self._closed = False

    @property
    def generation(self) -> int:
        """How many poses have been published."""
        return self._gen

    def show(self, pose: Pose) -> int:
        """Publish robot 0's true pose; the next read renders it.  Returns its generation."""
        with self._cond:
            self._pose, self._gen = pose, self._gen + 1
            self._cond.notify_all()
            return self._gen

    def read(self) -> tuple[float, np.ndarray] | None:
        with self._cond:
            fresh = self._cond.wait_for(lambda: self._closed or self._gen != self.rendered[0], 0.05)
            if self._closed or not fresh or self._pose is None:
                return None
            gen, (x, y, th) = self._gen, self._pose
        m = self.mount
        c, s = math.cos(th), math.sin(th)
        pose = CameraPose(
            x + c * m.x - s * m.y,
            y + s * m.x + c * m.y,
            th + math.radians(m.yaw_deg),
            m.z,
            math.radians(m.pitch_deg),
        )
        near = [k for k in self.markers if (k.x - x) ** 2 + (k.y - y) ** 2 < 2.0]
        image = self.renderer.render(pose, near)
        t = self.clock()
        self.rendered = (gen, t)
        return t, image

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()


def kobot_settings(scenario: Scenario, port: str, size: tuple[int, int], k: np.ndarray) -> dict[str, Any]:
    """The ``hal.kobot`` settings of the emulated robot: the sim's geometry and sensing limits."""
    return {
        "serial": {"port": port},
        "camera": {"size": list(size), "matrix": k.tolist(), "mount": dataclasses.asdict(MOUNT)},
        "landmarks": {"marker_length_m": MARKER_EDGE_M, "max_range_m": scenario.sensing.landmark_range},
        "odometry": {"ticks_per_rev": TICKS_PER_REV},
        "floor": {"floor": list(FLOOR_RAW), "bright": list(BRIGHT_RAW)},
        "rab": {"max_range_m": scenario.sensing.r_col},
        "drive": {"max_wheel_mm_s": scenario.robot.max_speed * 1000.0},
    }
