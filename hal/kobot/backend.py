"""Backend ``kobot``: the real robot behind the HAL (docs/kobot-backend.md).

One microcontroller over a serial port (:class:`~hal.kobot.mcu.McuLink`: floor IR, encoders,
range-and-bearing ring, wheels) and the Pi camera with ArUco landmarks
(:class:`~hal.kobot.camera.LandmarkCamera`).  ``read`` turns the newest sensor report and the
newest fresh sightings into a :class:`~hal.frames.SensorFrame`.  Stale or missing sensor data
(an MCU that reset, went silent, was unplugged or speaks another protocol version) stops the
motors at once and is ridden out for up to ``serial.reconnect_window_s`` while the link
reconnects: ``read`` then returns the last good frame again, unchanged (its time included, so
for the controller the world holds still; no landmark is repeated) and ``drive`` keeps the
motors stopped.  Only a fault that outlasts the window is a :class:`~hal.backend.BackendFault`,
so the runtime exits non-zero.  ``status()`` reports the MCU's state and the fault count.
cv2, pyserial and picamera2 are imported only when the backend is opened.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hal.backend import BackendFault
from hal.cliutil import missing_module, not_installed
from hal.commands import MotionCommand
from hal.config import ConfigError, read_yaml_file
from hal.frames import NO_LANDMARKS, SensorFrame
from hal.kobot.calibration import FloorCalibration, intensity, rab_to_proximity
from hal.kobot.drive import DiffDrive
from hal.kobot.mcu import McuLink, McuLinkConfig
from hal.kobot.odometry import Odometry
from hal.kobot.settings import DIST_LENGTHS as _DIST_LENGTHS
from hal.kobot.settings import PREFIX, CameraSettings, KobotSettings, parse_settings
from hal.robot import KOBOT

if TYPE_CHECKING:
    from hal.kobot.camera import FrameSource, LandmarkCamera

log = logging.getLogger(__name__)

PI_CAMERA_V2_HFOV_DEG = KOBOT.camera_hfov_deg


def nominal_matrix(size: tuple[int, int], hfov_deg: float = PI_CAMERA_V2_HFOV_DEG) -> np.ndarray:
    """A distortion-free pinhole with square pixels and horizontal field of view ``hfov_deg``."""
    w, h = size
    f = 0.5 * w / math.tan(math.radians(hfov_deg) / 2)
    return np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])


def load_intrinsics(
    path: str | Path, size: tuple[int, int], key: str = f"{PREFIX}camera.calibration"
) -> tuple[np.ndarray, np.ndarray]:
    """Camera matrix and distortion from a kobot-calibrate YAML, scaled to ``size``.

    Scaling is right when the calibration images came from the same sensor mode (same field of
    view) at another resolution; a different aspect ratio is refused.  ``key`` names the setting
    in errors (the overhead camera of the station has its own).
    """
    data = read_yaml_file(path, f"{key}:")
    try:
        k = np.asarray(data["camera_matrix"], dtype=np.float64).reshape(3, 3)
        dist = np.asarray(data.get("dist_coeffs") or [], dtype=np.float64).ravel()
        cw, ch = (int(v) for v in data["image_size"])
    except (TypeError, KeyError, ValueError) as exc:
        raise ConfigError(f"{key}: {str(path)!r} is not an intrinsics file ({exc!r})") from None
    if len(dist) not in _DIST_LENGTHS or cw <= 0 or ch <= 0:
        raise ConfigError(f"{key}: {str(path)!r}: bad dist_coeffs or image_size")
    try:
        return scale_matrix(k, (cw, ch), size), dist
    except ValueError as exc:
        raise ConfigError(f"{key}: {exc}") from None


def scale_matrix(k: np.ndarray, calibrated: tuple[int, int], size: tuple[int, int]) -> np.ndarray:
    """Camera matrix ``k`` of a ``calibrated`` (width, height) image, for the same view at ``size``.

    ValueError when the aspect ratios differ (another sensor mode, not a rescale).
    """
    (cw, ch), (w, h) = calibrated, size
    sx, sy = w / cw, h / ch
    if abs(sx / sy - 1.0) > 0.01:
        raise ValueError(f"calibrated at {cw}x{ch}, which does not scale to {w}x{h}")
    k = np.array(k, dtype=np.float64).reshape(3, 3)
    k[0, :] *= sx
    k[1, :] *= sy
    # pixel centres: (c + 0.5) * s - 0.5 keeps the optical centre on the same scene point
    k[0, 2] += 0.5 * (sx - 1.0)
    k[1, 2] += 0.5 * (sy - 1.0)
    return k


def intrinsics(cam: CameraSettings) -> tuple[np.ndarray, np.ndarray]:
    """The camera model the settings describe (matrix, calibration file or nominal)."""
    if cam.calibration is not None:
        return load_intrinsics(cam.calibration, cam.size)
    if cam.matrix is not None:
        return np.array(cam.matrix, dtype=np.float64), np.array(cam.distortion, dtype=np.float64)
    log.warning("no camera calibration configured: nominal %.1f deg pinhole", cam.hfov_deg)
    return nominal_matrix(cam.size, cam.hfov_deg), np.array(cam.distortion, dtype=np.float64)


class KobotBackend:
    """The robot: ``read`` sensors, ``drive`` wheels, ``stop``, ``close``.

    ``clock`` stamps the frames (``time.monotonic`` on the robot; a HIL run passes simulated
    time); the camera judges a frame's age on its source's clock, the link on the wall clock and
    its own robot clock (``open_backend``'s ``link_clock``).
    """

    def __init__(
        self,
        settings: KobotSettings,
        link: McuLink,
        camera: LandmarkCamera | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.settings = settings
        self.link = link
        self.camera = camera
        self.clock = clock
        f, o = settings.floor, settings.odometry
        self.floor = FloorCalibration(f.floor, f.bright)  # type: ignore[arg-type]
        self.odometry = Odometry(o.ticks_per_rev, o.axle_m, o.wheel_radius_m)  # type: ignore[arg-type]
        self.kinematics = DiffDrive(o.axle_m, settings.drive.max_wheel_mm_s)
        self.rab_range_m = settings.rab.max_range_m
        #: the wheel speeds (mm/s) last commanded
        self.wheels = (0, 0)
        self.window_s = settings.serial.reconnect_window_s
        self._holding = False  # read() returned the last good frame: the motors stay stopped
        self._last_frame: SensorFrame | None = None
        self._reconnects = link.stats().reconnects
        self._closed = False

    def read(self) -> SensorFrame:
        """The newest sensors as a frame; the last one again (motors stopped) while the MCU is
        away, for up to ``reconnect_window_s``; after that BackendFault."""
        try:
            timed = self.link.fresh_report()
        except BackendFault as exc:
            return self._ride_out(str(exc))
        self._resumed()
        t = self.clock()
        report = timed.report
        reconnects = self.link.stats().reconnects
        if reconnects != self._reconnects:  # a new session: the MCU may have reset its counts
            self._reconnects = reconnects
            self.odometry.rebase()
        pose = self.odometry.update(report.encoder_left, report.encoder_right)
        floor = self.floor.calibrate(report.floor)
        proximity = rab_to_proximity(report.rab, self.rab_range_m)
        landmarks = self.camera.sightings() if self.camera is not None else NO_LANDMARKS
        frame = SensorFrame(t, floor, intensity(floor), proximity, landmarks or NO_LANDMARKS, pose)
        self._last_frame = frame
        return frame

    @property
    def mcu_faults(self) -> int:
        """Microcontroller outages since the backend opened (resets, silences, unplugs)."""
        return self.link.outages

    def _ride_out(self, reason: str) -> SensorFrame:
        """Motors stopped; the last good frame while the outage is younger than the window."""
        self.stop()
        since = self.link.outage_since
        held = 0.0 if since is None else time.monotonic() - since
        last = self._last_frame
        if last is None or self.window_s == 0 or held > self.window_s:
            raise BackendFault(
                f"{reason} (for {held:.1f} s; {PREFIX}serial.reconnect_window_s is {self.window_s:g} s)"
            )
        if not self._holding:
            self._holding = True
            log.warning(
                "kobot backend: %s; motors stopped, waiting up to %g s for the microcontroller",
                reason,
                self.window_s,
            )
        return last._replace(landmarks=NO_LANDMARKS)

    def _resumed(self) -> None:
        if self._holding:
            self._holding = False
            n = self.mcu_faults
            plural = "" if n == 1 else "s"
            log.warning("kobot backend: microcontroller back (%d outage%s since start)", n, plural)

    def drive(self, command: MotionCommand) -> None:
        """Command the wheel speeds for ``command`` (the link repeats them every 50 ms).

        While the microcontroller is away (``read`` held the last frame) the motors stay stopped.
        """
        if self._holding:
            self.stop()
            return
        self.wheels = self.kinematics.wheel_speeds(command)
        self.link.set_wheels(*self.wheels)

    def stop(self) -> None:
        """Zero wheel speeds, sent at once."""
        self.wheels = (0, 0)
        self.link.stop_motors()

    def close(self) -> None:
        """Stop the motors, then release camera and serial port; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self.stop()
        finally:
            if self.camera is not None:
                self.camera.stop()
            self.link.close()

    def diagnostics(self) -> dict[str, Any]:
        """Link and camera counters for the runtime's status lines."""
        s = self.link.stats()
        out: dict[str, Any] = {"mcu_rx": s.frames_rx, "mcu_crc": s.crc_errors, "mcu_lost": s.frames_lost}
        out["mcu_faults"] = self.mcu_faults
        if self.camera is not None:
            camera = self.camera
            out.update(cam_frames=camera.frames, cam_detections=camera.detections)
            out["cam_non_finite"] = getattr(camera.detector, "non_finite", 0)  # dropped NaN poses
            out["cam_ended"] = camera.source_ended  # a replay source ran out (camera.loop off)
        return out

    def status(self) -> dict[str, Any]:
        """The backend's health as JSON-safe values (the agent's STATUS reply shows it).

        ``mcu_state`` is ``ok``, ``fault`` (motors stopped, waiting for the microcontroller) or
        ``closed``; ``mcu_faults`` counts outages since the backend opened (also those shorter than
        a tick), ``last_fault`` says why the last one began or went on, ``fault_s`` how long the
        current one has lasted.
        """
        link = self.link
        mcu, error, since = link.mcu, link.last_error, link.outage_since
        state = "ok" if link.fault is None else "fault"
        out: dict[str, Any] = {
            "backend": "kobot",
            "mcu_state": "closed" if self._closed else state,
            "mcu_port": link.config.port,
            "mcu_firmware": ".".join(map(str, mcu.firmware_version)) if mcu else None,
            "mcu_faults": self.mcu_faults,
            "last_fault": _clip(link.outage_reason),
            "fault_s": 0.0 if since is None else round(time.monotonic() - since, 3),
            "reconnect_window_s": self.window_s,
            "last_mcu_error": _clip(f"0x{error.code:02x} {error.text}") if error else None,
            "serial": dataclasses.asdict(self.link.stats()),
            "wheels_mm_s": list(self.wheels),
        }
        if self.camera is not None:
            out["camera"] = {"frames": self.camera.frames, "detections": self.camera.detections}
        return out


def _clip(text: str | None, limit: int = 120) -> str | None:
    """A message cut to ``limit`` characters for STATUS, which must fit in one datagram."""
    return text if text is None or len(text) <= limit else text[: limit - 3] + "..."


def open_backend(
    settings: KobotSettings | Mapping[str, Any] | None,
    controller: Any = None,
    tick_s: float | None = None,
    robot: Any = None,
    *,
    source: FrameSource | None = None,
    clock: Callable[[], float] | None = None,
    link_clock: Callable[[], float] | None = None,
) -> KobotBackend:
    """Open the robot from the ``hal.kobot`` settings (a KobotSettings or the plain mapping).

    ``controller`` (ControllerParams) supplies the landmark ids when the settings give none;
    ``tick_s`` and ``robot`` (the agent's ``robot`` section) are accepted for the registry's
    interface.  ``source`` replaces the configured camera (tests, hardware-in-the-loop),
    ``clock`` the frames' clock, ``link_clock`` the robot's time the link judges ages by as well
    as the wall clock's (a HIL run: simulated time, see :class:`~hal.kobot.mcu.McuLink`).  Bad settings raise
    ConfigError; an unreachable microcontroller or camera raises BackendFault.
    """
    del tick_s, robot
    cfg = parse_settings(settings)
    # the optional modules first, before anything is logged or opened (the link imports pyserial
    # on its own thread, where failing would be silent)
    for module, key in (("serial", "serial"), ("cv2", "camera")):
        problem = (
            missing_module(module, "the kobot backend") if key == "serial" or cfg.camera.enabled else None
        )
        if problem is not None:
            raise ConfigError(f"{PREFIX}{key}: {problem}")
    ids = cfg.landmarks.ids
    if ids is None and controller is not None:
        ids = tuple(controller.landmark_ids)
    detector = None
    if cfg.camera.enabled:
        detector = _detector(cfg, ids)
    s = cfg.serial
    link = McuLink(
        McuLinkConfig(port=s.port, baud=s.baud, max_age=s.max_age_s), clock=link_clock or time.monotonic
    )
    # an MCU of another protocol version may be waiting for its firmware update: give it the window
    reply = link.start(timeout=s.start_timeout_s, mismatch_timeout=s.reconnect_window_s or None)
    log.info("kobot backend: MCU firmware %s on %s", ".".join(map(str, reply.firmware_version)), s.port)
    camera = None
    if detector is not None:
        try:
            camera = _camera(cfg.camera, detector, source)
        except BaseException:
            link.close()
            raise
    return KobotBackend(cfg, link, camera, clock or time.monotonic)


def _detector(cfg: KobotSettings, ids: tuple[int, ...] | None) -> Any:
    try:
        from hal.kobot.aruco import LandmarkDetector

        k, dist = intrinsics(cfg.camera)
        lm = cfg.landmarks
        return LandmarkDetector(
            k, dist, lm.marker_length_m, lm.dictionary, lm.max_range_m, ids, cfg.camera.mount
        )
    except ImportError:
        raise ConfigError(f"{PREFIX}camera: {not_installed('cv2', 'the kobot backend')}") from None
    except ValueError as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{PREFIX}landmarks.dictionary: {exc}") from None


def _camera(cam: CameraSettings, detector: Any, source: FrameSource | None) -> LandmarkCamera:
    from hal.kobot.camera import LandmarkCamera, open_source

    if source is None:
        try:
            source = open_source(cam.source, cam.size, cam.fps, loop=cam.loop)
        except (OSError, ImportError, RuntimeError) as exc:
            raise BackendFault(f"camera {cam.source!r}: {exc}") from None
    clock = getattr(source, "clock", time.monotonic)  # the clock of the source's capture times
    return LandmarkCamera(source, detector, max_age_s=cam.max_age_s, clock=clock).start()
