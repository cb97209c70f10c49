"""The ``hal.kobot`` settings: what the real robot's backend reads from the agent's config.

A light module (no cv2, no serial, no camera): ``hal.registry`` imports it to build the
config tree, so ``kobot-agent --print-default-config`` lists every key and a typo fails at
load time whichever backend is selected.  Defaults come from where the thing they describe
is defined: the robot's physics from :data:`hal.robot.KOBOT`, the serial link's from
:class:`hal.kobot.mcu.McuLinkConfig`.  Keys with no safe default (encoder resolution, floor
calibration) are :func:`hal.config.required`: :meth:`KobotSettings.check` names the missing
ones when the kobot backend is selected.  docs/kobot-backend.md has the table (generated).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from hal.config import ConfigError, Range, build, missing, ranged, require, required
from hal.kobot.aruco import CameraMount
from hal.kobot.mcu import McuLinkConfig
from hal.robot import KOBOT, MARKER_IDS

PREFIX = "hal.kobot."
DIST_LENGTHS = (0, 4, 5, 8, 12, 14)  # the lengths OpenCV accepts for distortion coefficients

Row3 = tuple[float, float, float]
#: a raw floor IR reading (the MCU reports 16-bit values)
IR_RAW = Range(0, 65535)
_MCU = McuLinkConfig()


@dataclass(frozen=True)
class SerialSettings:
    """The microcontroller's port (use a stable /dev/serial/by-id path) and data freshness."""

    #: the microcontroller's device (the Pi's UART: /dev/serial0; prefer a /dev/serial/by-id/... path)
    port: str = _MCU.port
    #: bits per second (ignored by USB CDC devices)
    baud: int = ranged(_MCU.baud, 1, 4_000_000)
    #: sensor data older than this (s) is a fault
    max_age_s: float = ranged(_MCU.max_age, 0, 5, "s", lo_open=True)
    #: how long opening the backend waits for the handshake and a first report (s)
    start_timeout_s: float = ranged(3.0, 0, 600, "s", lo_open=True)
    #: an MCU reset, silence or foreign protocol version shorter than this (s) is ridden out with
    #: the motors stopped (0: any such fault ends the agent at once)
    reconnect_window_s: float = ranged(30.0, 0, 3600, "s")

    def __post_init__(self) -> None:
        require(bool(self.port.strip()), "port", self.port, "a device path")


@dataclass(frozen=True)
class CameraSettings:
    """Where frames come from and the camera model (intrinsics and mount)."""

    #: false: no camera, no landmarks (bring-up, BEECLUST only)
    enabled: bool = True
    #: auto (picamera2 if importable, else device 0), picamera2, a device index, /dev/videoN,
    #: a GStreamer pipeline, an image folder or a video file (replayed)
    source: str | int = ranged("auto", 0, 63)
    #: a replayed folder or video starts over at its end (false: at its end one warning, no more
    #: frames, and cam_ended=True in the status line)
    loop: bool = False
    #: frame size [width, height] (pixels)
    size: tuple[int, int] = ranged((320, 240), 1, 8192, "pixels")
    #: frame rate asked of the camera (replays are paced at it)
    fps: float = ranged(30.0, 0, 1000, lo_open=True)
    #: 3x3 camera matrix at camera.size (or calibration; neither: a nominal pinhole of hfov_deg)
    matrix: tuple[Row3, Row3, Row3] | None = ranged(None, -1e6, 1e6, "pixels")
    #: OpenCV distortion coefficients (none, 4, 5, 8, 12 or 14)
    distortion: tuple[float, ...] = ranged((), -1e6, 1e6, items=(0, 14))
    #: intrinsics YAML written by kobot-calibrate camera (rescaled to camera.size); not with matrix
    calibration: str | None = None
    #: with neither matrix nor calibration: a nominal distortion-free pinhole of this horizontal
    #: field of view (deg), with a warning
    hfov_deg: float = ranged(KOBOT.camera_hfov_deg, 0, 180, "deg", lo_open=True, hi_open=True)
    #: where the camera sits: x, y, z the optical centre in the robot frame (m); yaw_deg the optical
    #: axis turned counter-clockwise from the robot's x axis; pitch_deg tilted down from horizontal
    mount: CameraMount = field(default_factory=CameraMount)
    #: sightings from frames older than this (s) are not used
    max_age_s: float = ranged(0.5, 0, 60, "s", lo_open=True)

    def __post_init__(self) -> None:
        require(self.matrix is None or self.calibration is None, "calibration", self.calibration, "not both")
        n = len(self.distortion)
        require(n in DIST_LENGTHS, "distortion", self.distortion, "4, 5, 8, 12 or 14 coefficients")


@dataclass(frozen=True)
class LandmarkSettings:
    """The ArUco markers that are landmarks."""

    #: edge of the markers' black square (m)
    marker_length_m: float = ranged(0.05, 0, 1, "m", lo_open=True)
    #: ArUco dictionary
    dictionary: str = "DICT_4X4_50"
    #: marker ids that are landmarks (null: the controller's controller.landmark_ids)
    ids: tuple[int, ...] | None = dataclasses.field(default=None, metadata={"range": MARKER_IDS})
    #: markers farther than this (m) from the robot centre are ignored (docs/model.md §8)
    max_range_m: float = ranged(KOBOT.landmark_range_m, 0, 20, "m", lo_open=True)

    def __post_init__(self) -> None:
        ok = self.dictionary.startswith("DICT_")
        require(ok, "dictionary", self.dictionary, "an ArUco dictionary name like DICT_4X4_50")


@dataclass(frozen=True)
class OdometrySettings:
    """Wheel geometry and the encoders' resolution."""

    #: encoder ticks per wheel revolution (required: encoder resolution times gear ratio)
    ticks_per_rev: float | None = required(Range(0, 1e7, lo_open=True))
    #: wheel separation (m)
    axle_m: float = ranged(KOBOT.axle_m, 0, 1, "m", lo_open=True)
    #: wheel radius (m)
    wheel_radius_m: float = ranged(KOBOT.wheel_radius_m, 0, 0.5, "m", lo_open=True)


@dataclass(frozen=True)
class FloorSettings:
    """Floor IR calibration (kobot-calibrate ir): raw values per sensor, front, back, left, right."""

    #: raw readings on the plain floor, front, back, left, right (-> 0; required: kobot-calibrate ir)
    floor: tuple[float, float, float, float] | None = required(IR_RAW)
    #: raw readings at the brightest spot of the cue, same order (-> 255; required: kobot-calibrate ir)
    bright: tuple[float, float, float, float] | None = required(IR_RAW)

    def __post_init__(self) -> None:
        if self.floor is not None and self.bright is not None:
            differ = all(f != b for f, b in zip(self.floor, self.bright, strict=True))
            require(differ, "bright", self.bright, "a value different from floor for every sensor")


@dataclass(frozen=True)
class RabSettings:
    """The range-and-bearing ring."""

    #: readings beyond this (m) count as nothing (the model's r_col)
    max_range_m: float = ranged(KOBOT.proximity_range_m, 0, 2, "m", lo_open=True)


@dataclass(frozen=True)
class DriveSettings:
    """Wheel speed limit; commands are scaled down to it, curvature kept."""

    #: wheel speed limit (mm/s; the Kobot's top speed), at most 500 (the link's limit)
    max_wheel_mm_s: float = ranged(KOBOT.max_wheel_mm_s, 0, 500, "mm/s", lo_open=True)


@dataclass(frozen=True)
class KobotSettings:
    """The real robot (hal.backend: kobot): serial link, camera, landmarks, calibration."""

    serial: SerialSettings = field(default_factory=SerialSettings)
    camera: CameraSettings = field(default_factory=CameraSettings)
    landmarks: LandmarkSettings = field(default_factory=LandmarkSettings)
    odometry: OdometrySettings = field(default_factory=OdometrySettings)
    floor: FloorSettings = field(default_factory=FloorSettings)
    rab: RabSettings = field(default_factory=RabSettings)
    drive: DriveSettings = field(default_factory=DriveSettings)

    def check(self) -> None:
        """What must hold when this backend runs: every required (calibration) key is set."""
        unset = missing(self, PREFIX)
        if unset:
            also = f" (also missing: {', '.join(unset[1:])})" if unset[1:] else ""
            raise ConfigError(
                f"{unset[0]}: missing: required with hal.backend kobot, there is no safe default{also};"
                " measure it (kobot-calibrate ir prints hal.kobot.floor; docs/kobot-backend.md)"
            )


def parse_settings(settings: KobotSettings | Mapping[str, Any] | None) -> KobotSettings:
    """Validated, complete settings; any problem is a ConfigError naming ``hal.kobot.<key>``."""
    if not isinstance(settings, KobotSettings):
        settings = build(KobotSettings, settings, PREFIX)
    settings.check()
    return settings
