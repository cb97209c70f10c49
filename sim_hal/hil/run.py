"""The HIL driver: a swarm whose robot 0 runs on the full kobot path, in lock-step.

See the package docstring and ``docs/hil.md``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

from hal.frames import SensorFrame
from hal.kobot.backend import KobotBackend, nominal_matrix, open_backend
from hal.kobot.calibration import FloorCalibration
from hal.kobot.drive import DiffDrive
from hal.kobot.mcu_emulator import McuEmulator
from hal.kobot.odometry import Odometry
from sim_hal.camera_render import Marker, PinholeRenderer
from sim_hal.hil.devices import (
    BRIGHT_RAW,
    FLOOR_RAW,
    MARKER_EDGE_M,
    MOUNT,
    ROBOT,
    TICKS_PER_REV,
    SimCamera,
    SimRobot,
    kobot_settings,
)
from sim_hal.scenario import Scenario
from sim_hal.swarm import Swarm

#: A lock-step wait ends without its condition only when what it waits for has stopped (the
#: microcontroller's thread or program, the camera thread) or after this long, a hang: how long a
#: tick takes is the machine's business (a loaded or an emulated CPU), not a fault, and the run
#: stays the same for a seed however slow it is.  Each such wait counts in ``sync_timeouts``.
SYNC_TIMEOUT_S = 60.0
#: the microcontrollers robot 0 can run on
MCUS = ("emulator", "firmware")


class HilRun:
    """A swarm whose robot 0 runs on the full kobot path; ``tick()``, ``run()``, ``close()``."""

    def __init__(
        self,
        scenario: Scenario,
        seed: int,
        camera_size: tuple[int, int] = (320, 240),
        report_period: float = 0.01,
        mcu: str = "emulator",
        firmware: str | Path | None = None,
    ) -> None:
        """``mcu``: ``emulator`` (the Python one) or ``firmware`` (the compiled core; ``firmware``
        is its built ``kobot-mcu-sim`` or source folder, found by default next to the package)."""
        if mcu not in MCUS:
            raise ValueError(f"unknown mcu {mcu!r} (known: {', '.join(MCUS)})")
        self.swarm = Swarm(scenario, seed, external=(ROBOT,))
        self.dt = scenario.dt
        k = nominal_matrix(camera_size)
        floor = FloorCalibration(FLOOR_RAW, BRIGHT_RAW)
        self.drive_model = DiffDrive(max_wheel_mm_s=scenario.robot.max_speed * 1000.0)
        self.robot = SimRobot(self.swarm, floor, Odometry(TICKS_PER_REV), self.drive_model.axle_m)
        markers = [
            Marker(lm.marker_id, lm.x, lm.y, MOUNT.z, math.atan2(lm.ny, lm.nx), MARKER_EDGE_M)
            for lm in self.swarm.world.landmarks
        ]
        # frames are stamped in simulated time, which stands still while a tick waits: a frame of
        # the current pose is fresh however long its detection took, one of the last tick's is not
        self.camera = SimCamera(PinholeRenderer(k, camera_size), markers, MOUNT, clock=lambda: self.swarm.t)
        self.mcu = mcu
        if mcu == "firmware":
            from sim_hal.hil.firmware import FirmwareMcu, resolve

            # the board drives the world's robot: its limit is the simulated robot's top speed
            limit = round(scenario.robot.max_speed * 1000.0)
            self.emulator: Any = FirmwareMcu(
                self.robot.sensors,
                self.robot.on_wheels,
                report_period=report_period,
                max_wheel_mm_s=limit,
                binary=resolve(firmware),
            ).start()
        else:
            self.emulator = McuEmulator(
                self.robot.sensors, self.robot.on_wheels, report_period=report_period
            ).start()
        try:
            settings = kobot_settings(scenario, self.emulator.path, camera_size, k)
            self.backend: KobotBackend = open_backend(
                settings,
                self.swarm.controller_params,
                self.dt,
                source=self.camera,
                clock=lambda: self.swarm.t,
            )
        except BaseException:
            self.emulator.close()
            raise
        self.controller = self.swarm.controllers[ROBOT]
        self.rng = self.swarm.rngs[ROBOT]
        self.camera.show(self.swarm.world.pose(ROBOT))
        self.ticks = 0
        self.sync_timeouts = 0
        self.busy_s = 0.0
        self.last_frame: SensorFrame | None = None
        self._matched = 0  # detections the sim also reports, and their summed errors
        self._range_err = self._bearing_err = 0.0

    def tick(self) -> SensorFrame:
        """One controller tick on the kobot path, and one world tick; the frame it acted on."""
        begin = time.perf_counter()
        self._wait(self._sensors_current)
        self._wait(self._camera_current)
        frame = self.backend.read()
        self._compare(frame)
        self.backend.drive(self.controller.step(frame, frame.t, self.rng))
        expected = self.backend.wheels
        self._wait(lambda: self.robot.wheels == expected)
        self.robot.advance(self.robot.wheels, self.drive_model)  # what the motors do, not what was asked
        self.camera.show(self.swarm.world.pose(ROBOT))
        self.ticks += 1
        self.last_frame = frame
        self.busy_s += time.perf_counter() - begin
        return frame

    def run(self, duration: float, progress: Any = None) -> None:
        """Tick until ``duration`` simulated seconds; ``progress(t)`` about once a wall second."""
        end = math.ceil(duration / self.dt - 1e-9)
        last = time.monotonic()
        while self.swarm.ticks < end:
            self.tick()
            if progress is not None and (time.monotonic() - last >= 1.0 or self.swarm.ticks >= end):
                last = time.monotonic()
                progress(self.swarm.t)

    def summary(self) -> dict[str, Any]:
        """kobot-sim's summary plus the kobot path's counters."""
        out = self.swarm.summary()
        cam, link = self.backend.camera, self.backend.link.stats()
        out.update(
            mcu=self.mcu,
            camera_frames=cam.frames if cam else 0,
            landmark_detections=cam.detections if cam else 0,
            sim_landmark_sightings=self.robot.sim_sightings,
            serial_frames_rx=link.frames_rx,
            serial_crc_errors=link.crc_errors,
            serial_frames_lost=link.frames_lost,
            serial_malformed=link.malformed,
            hil_ticks=self.ticks,
            hil_tick_ms=round(1000.0 * self.busy_s / self.ticks, 3) if self.ticks else 0.0,
            sync_timeouts=self.sync_timeouts,
            landmark_matched=self._matched,
            landmark_range_err_m=round(self._range_err / self._matched, 6) if self._matched else None,
            landmark_bearing_err_deg=round(math.degrees(self._bearing_err / self._matched), 3)
            if self._matched
            else None,
        )
        return out

    def _compare(self, frame: SensorFrame) -> None:
        """Detections against the sim's own sightings of the same state (by marker id)."""
        truth = {s.marker_id: s for s in self.robot.frame.landmarks}
        for s in frame.landmarks:
            t = truth.get(s.marker_id)
            if t is not None:
                self._matched += 1
                self._range_err += abs(s.range_m - t.range_m)
                self._bearing_err += abs(math.remainder(s.bearing_rad - t.bearing_rad, math.tau))

    def close(self) -> None:
        """Stop the backend (motors, camera, link), then the emulator."""
        try:
            self.backend.close()
        finally:
            self.emulator.close()

    def __enter__(self) -> HilRun:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _sensors_current(self) -> bool:
        """The link holds a fresh report (as ``read`` requires) of the current world state."""
        link, want = self.backend.link, self.robot.values
        latest = link.latest()
        if latest is None or link.fault is not None:
            return False
        r = latest.report
        return (r.encoder_left, r.encoder_right, r.floor, r.rab) == (
            want.encoder_left,
            want.encoder_right,
            want.floor,
            want.rab,
        )

    def _camera_current(self) -> bool:
        gen, t = self.camera.rendered
        latest = self.backend.camera.latest() if self.backend.camera else None
        return latest is not None and gen == self.camera.generation and latest.capture_time == t

    def _alive(self) -> bool:
        camera = self.backend.camera
        return self.emulator.alive() and (camera is None or camera.running)

    def _wait(self, condition: Any) -> None:
        deadline = time.monotonic() + SYNC_TIMEOUT_S
        while not condition():
            if not self._alive() or time.monotonic() > deadline:
                self.sync_timeouts += 1
                return
            time.sleep(0.0005)
