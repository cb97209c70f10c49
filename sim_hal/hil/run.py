"""The HIL driver: a robot on the full kobot path, in lock-step with its world (robot 0 of a
private swarm, or with ``kobot-hil --world`` a slot of a world server: sim_hal/hil/world.py).

See the package docstring and ``docs/hil.md``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

from hal.frames import SensorFrame
from hal.kobot.backend import PI_CAMERA_V2_HFOV_DEG, KobotBackend, nominal_matrix, open_backend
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
    TICKS_PER_REV,
    SimCamera,
    SimRobot,
    kobot_settings,
)
from sim_hal.hil.world import LocalWorld
from sim_hal.scenario import Scenario
from sim_hal.swarm import Swarm

#: A lock-step wait ends without its condition only when what it waits for has stopped (the
#: microcontroller's thread or program, the camera thread) or after this long, a hang: how long a
#: tick takes is the machine's business (a loaded or an emulated CPU), not a fault, and the run
#: stays the same for a seed however slow it is.  Each such wait counts in ``sync_timeouts``.
SYNC_TIMEOUT_S = 60.0
#: the microcontrollers robot 0 can run on
MCUS = ("emulator", "firmware")
#: the smallest marker edge (pixels) at the landmark range that the detector still reads reliably
MIN_MARKER_PX = 12.0


def camera_fov(scenario: Scenario, size: tuple[int, int]) -> tuple[float, str | None]:
    """Robot 0's camera field of view (deg) and, when it cannot be the scenario's, one line why.

    The emulated camera is a pinhole: it matches the scenario's ``sensing.fov_deg`` (what the
    simulated peers see) when a marker at ``sensing.landmark_range`` stays at least
    ``MIN_MARKER_PX`` wide at that width, i.e. up to 2 atan(W / 2 / f_min).  A wider view (the
    paper presets' 180 deg, a fisheye's) is kept at the Pi camera's, the real robot's optics.
    """
    want = scenario.sensing.fov_deg
    f_min = MIN_MARKER_PX * scenario.sensing.landmark_range / MARKER_EDGE_M
    widest = math.degrees(2.0 * math.atan(0.5 * size[0] / f_min))
    if want <= widest:
        return want, None
    pi = PI_CAMERA_V2_HFOV_DEG
    w, h = size
    why = (
        f"robot 0's camera sees {pi:g} deg (the Pi camera's), not the scenario's {want:g} deg "
        f"(sensing.fov_deg): a {w}x{h} pinhole wider than {widest:.0f} deg shows a "
        f"{MARKER_EDGE_M * 100:g} cm marker at {scenario.sensing.landmark_range:g} m "
        f"under {MIN_MARKER_PX:g} px"
    )
    return pi, why


class HilRun:
    """A swarm whose robot 0 runs on the full kobot path; ``tick()``, ``run()``, ``close()``."""

    def __init__(
        self,
        scenario: Scenario | None,
        seed: int | None,
        camera_size: tuple[int, int] = (320, 240),
        report_period: float = 0.01,
        mcu: str = "emulator",
        firmware: str | Path | None = None,
        world: Any = None,
        progress: Any = None,
    ) -> None:
        """``mcu``: ``emulator`` (the Python one) or ``firmware`` (the compiled core; ``firmware``
        is its built ``kobot-mcu-sim`` or source folder, found by default next to the package or
        in it; ``progress(line)`` hears each step of a first build).  ``world``: a
        :class:`~sim_hal.hil.world.RemoteWorld` (a world server's slot; ``scenario`` and ``seed``
        are then the server's), by default robot 0 of a private swarm."""
        if mcu not in MCUS:
            raise ValueError(f"unknown mcu {mcu!r} (known: {', '.join(MCUS)})")
        if world is None:
            assert scenario is not None and seed is not None
            world = LocalWorld(scenario, seed)
        self.world = world
        self.swarm: Swarm | None = getattr(world, "swarm", None)
        scenario = world.scenario
        self.dt = scenario.dt
        #: robot 0's camera field of view (deg) and why it is not the scenario's (None: it is)
        self.camera_fov_deg, self.fov_note = camera_fov(scenario, camera_size)
        k = nominal_matrix(camera_size, self.camera_fov_deg)
        floor = FloorCalibration(FLOOR_RAW, BRIGHT_RAW)
        self.drive_model = DiffDrive(max_wheel_mm_s=scenario.robot.max_speed * 1000.0)
        self.robot = SimRobot(world, floor, Odometry(TICKS_PER_REV), self.drive_model.axle_m)
        markers = [
            Marker(lm.marker_id, lm.x, lm.y, MOUNT.z, math.atan2(lm.ny, lm.nx), MARKER_EDGE_M)
            for lm in world.landmarks
        ]
        # frames are stamped in simulated time, which stands still while a tick waits: a frame of
        # the current pose is fresh however long its detection took, one of the last tick's is not
        self.camera = SimCamera(PinholeRenderer(k, camera_size), markers, MOUNT, clock=lambda: self.world.t)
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
                binary=resolve(firmware, progress),
            ).start()
        else:
            self.emulator = McuEmulator(
                self.robot.sensors, self.robot.on_wheels, report_period=report_period
            ).start()
        try:
            settings = kobot_settings(scenario, self.emulator.path, camera_size, k)
            self.backend: KobotBackend = open_backend(
                settings,
                world.controller_params,
                self.dt,
                source=self.camera,
                clock=lambda: self.world.t,
                # simulated time stands still while a tick waits: however slow this machine (or
                # the microcontroller sharing its CPU), the data of the tick is current and its
                # wheel command fresh, as they are on a robot in real time
                link_clock=lambda: self.world.t,
            )
        except BaseException:
            self.emulator.close()
            raise
        self.controller = world.controller
        self.rng = world.rng
        self.camera.show(world.pose)
        self.ticks = 0
        self.sync_timeouts = 0
        self._advanced = -math.inf  # when the world last advanced (time.monotonic)
        self.busy_s = 0.0
        self.last_frame: SensorFrame | None = None
        self._matched = 0  # detections the sim also reports, and their summed errors
        self._range_err = self._bearing_err = 0.0

    def tick(self) -> SensorFrame | None:
        """One controller tick on the kobot path, and one world tick; the frame it acted on
        (None: the world had ended the run and did not take this tick's command)."""
        begin = time.perf_counter()
        self._wait(self._sensors_current)
        self._wait(self._camera_current)
        frame = self.backend.read()
        self._compare(frame)
        self.backend.drive(self.controller.step(frame, frame.t, self.rng))
        expected = self.backend.wheels
        applied = self._wait(lambda: self.robot.wheels == expected)
        # what the motors did when they took the command: the MCU's deadman (a wall-clock timer)
        # may zero them on a slow host before the next keepalive, but not in simulated time
        wheels = expected if applied else self.robot.wheels
        if not self.robot.advance(wheels, self.drive_model):
            return None
        self._advanced = time.monotonic()
        self.camera.show(self.world.pose)
        self.ticks += 1
        self.last_frame = frame
        self.busy_s += time.perf_counter() - begin
        return frame

    def run(self, duration: float | None, progress: Any = None) -> None:
        """Tick for ``duration`` simulated seconds (None: until the world ends the run);
        ``progress(t)`` about once a wall second."""
        world = self.world
        end = world.first_tick + math.ceil(duration / self.dt - 1e-9) if duration is not None else None
        last = time.monotonic()
        while end is None or world.tick < end:
            if self.tick() is None:
                break
            if progress is not None and (time.monotonic() - last >= 1.0 or world.tick == end):
                last = time.monotonic()
                progress(world.t)

    def summary(self) -> dict[str, Any]:
        """The world's summary (kobot-sim's; with a world server, this robot's own) plus the
        kobot path's counters."""
        out = self.world.summary()
        cam, link = self.backend.camera, self.backend.link.stats()
        out.update(
            mcu=self.mcu,
            camera_fov_deg=self.camera_fov_deg,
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
        """Stop the backend (motors, camera, link), then the emulator; leave the world."""
        try:
            self.backend.close()
        finally:
            try:
                self.emulator.close()
            finally:
                self.world.close()

    def __enter__(self) -> HilRun:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _sensors_current(self) -> bool:
        """The link holds a report of the current world state, received in this tick: one of the
        last tick (in simulated time a tick old) may pass as stale on a slow host (McuLink)."""
        link, want = self.backend.link, self.robot.values
        latest = link.latest()
        if latest is None or latest.rx_time <= self._advanced or link.fault is not None:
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

    def _wait(self, condition: Any) -> bool:
        """Until ``condition()``: True, or False (counted) when it did not come (see SYNC_TIMEOUT_S)."""
        deadline = time.monotonic() + SYNC_TIMEOUT_S
        while not condition():
            if not self._alive() or time.monotonic() > deadline:
                self.sync_timeouts += 1
                return False
            time.sleep(0.0005)
        return True
