"""Hardware-in-the-loop without hardware: the real ``kobot`` backend driving a simulated robot.

Robot 0 of a :class:`~sim_hal.swarm.Swarm` is wired to an emulated microcontroller
(:class:`~hal.kobot.mcu_emulator.McuEmulator` on a pty, speaking protocol v1) and an emulated
camera (a :class:`~hal.kobot.camera.FrameSource` rendering the ArUco markers it faces with
:class:`~sim_hal.camera_render.PinholeRenderer`).  The unchanged kobot backend opens the pty
as its serial port and reads the frames, so its serial code, detector, calibration, odometry
and kinematics all run; robot 0's controller sees only what they make of it.  The other robots
are plain simulated peers.

What the emulated hardware reports:

- floor IR: the sim's calibrated values turned back into raw counts that the backend's
  calibration (per-sensor floor and bright values below) maps onto them again;
- encoders: cumulative ticks of the wheel motion that the world's odometry registered, so the
  backend's dead reckoning reproduces the sim's, odometry noise included (with noise 0 it is
  the true motion); counts start near the int32 limit so the wrap happens early in a run;
- range-and-bearing: the sim's proximity readings in whole millimetres;
- motors: the wheel speeds the emulator applies become robot 0's MotionCommand for the tick.

Lock-step: the simulated world advances one tick per controller tick.  Before each read the
driver waits until the link holds a report of the current world state and the camera thread
has detected a frame rendered from the current pose; after each drive it waits until the
emulator applies the new wheel speeds.  Meanwhile the emulator keeps streaming the current
state every ``report_period`` and the link keeps its 100 ms keepalive, so nothing goes stale
however long a tick takes; wall time per tick is a few tens of milliseconds.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import threading
import time
from typing import Any

import numpy as np

from hal.cliutil import Parser, fail
from hal.config import ConfigError, parse_override
from hal.frames import Kind, Pose, SensorFrame
from hal.kobot.aruco import CameraMount
from hal.kobot.backend import KobotBackend, nominal_matrix, open_backend
from hal.kobot.calibration import FloorCalibration
from hal.kobot.drive import DiffDrive
from hal.kobot.mcu_emulator import McuEmulator, SensorValues
from hal.kobot.odometry import Odometry, wrap_int32
from hal.kobot.protocol import NO_RAB, RabReading
from sim_hal.camera_render import CameraPose, Marker, PinholeRenderer
from sim_hal.scenario import PRESETS, Scenario, load_scenario
from sim_hal.swarm import Swarm

ROBOT = 0
TICKS_PER_REV = 1440
ENCODER_START = (1 << 31) - 30_000  # the counts wrap after about 2.5 m forward
FLOOR_RAW = (61.0, 74.0, 52.0, 68.0)  # raw ADC counts, deliberately different per sensor
BRIGHT_RAW = (931.0, 902.0, 957.0, 944.0)
MOUNT = CameraMount(x=0.04, z=0.08)  # at the front edge, 8 cm up, looking straight ahead
MARKER_EDGE_M = 0.05
SYNC_TIMEOUT_S = 2.0
#: Turn and drive completion tolerances a real drive can meet.  The controller's own (1e-6 rad
#: and 1e-6 m) assume the sim's exact actuation: with whole mm/s wheel speeds a turn's last
#: tick leaves up to 0.5 / 55 * 0.512 = 0.0047 rad, which rounds to 0 mm/s, so the robot would
#: stay in TURN for ever.  Applied for the run's duration unless ``exact_tolerances``.
HARDWARE_TOLERANCES = {"TURN_TOLERANCE": 0.01, "DRIVE_TOLERANCE": 0.002}


class SimRobot:
    """Robot 0's hardware as the emulators see it: a sensor snapshot and the motors."""

    def __init__(self, swarm: Swarm, floor: FloorCalibration, odometry: Odometry, axle_m: float) -> None:
        self.swarm, self.floor, self.odometry, self.axle_m = swarm, floor, odometry, axle_m
        self.wheels = (0, 0)  # the emulator's applied speeds (mm/s), replaced whole
        self.sim_sightings = 0  # landmarks the sim's own sensing reports, for comparison
        self.frame: SensorFrame = swarm.senses.frame(ROBOT, swarm.t)
        self._ticks = [float(ENCODER_START), float(ENCODER_START)]
        self._odo = swarm.world.odometry[ROBOT]
        self.values = self._values()

    def sensors(self) -> SensorValues:
        """The emulator's sensor callback: the current snapshot."""
        return self.values

    def on_wheels(self, left: int, right: int) -> None:
        """The emulator's motor callback."""
        self.wheels = (left, right)

    def advance(self, wheels: tuple[int, int], drive: DiffDrive) -> None:
        """Step the swarm with robot 0 moving as its wheels do; publish the new snapshot."""
        self.swarm.step({ROBOT: drive.motion(*wheels)})
        o0, o1 = self._odo, self.swarm.world.odometry[ROBOT]
        self._odo = o1
        ds = (o1.x - o0.x) * math.cos(o0.theta) + (o1.y - o0.y) * math.sin(o0.theta)
        half = 0.5 * (o1.theta - o0.theta) * self.axle_m
        self._ticks[0] += self.odometry.ticks(ds - half)
        self._ticks[1] += self.odometry.ticks(ds + half)
        self.frame = self.swarm.senses.frame(ROBOT, self.swarm.t)
        self.sim_sightings += len(self.frame.landmarks)
        self.values = self._values()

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

    def __init__(self, renderer: PinholeRenderer, markers: list[Marker], mount: CameraMount) -> None:
        self.renderer, self.markers, self.mount = renderer, markers, mount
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
        t = time.monotonic()
        self.rendered = (gen, t)
        return t, image

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()


def _set_tolerances(values: dict[str, float]) -> dict[str, float]:
    """Set the controller module's completion tolerances; the previous values."""
    from kobot_agent import controller

    previous = {name: getattr(controller, name) for name in values}
    for name, value in values.items():
        setattr(controller, name, value)
    return previous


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


class HilRun:
    """A swarm whose robot 0 runs on the full kobot path; ``tick()``, ``run()``, ``close()``."""

    def __init__(
        self,
        scenario: Scenario,
        seed: int,
        camera_size: tuple[int, int] = (320, 240),
        report_period: float = 0.01,
        exact_tolerances: bool = False,
    ) -> None:
        self._saved_tolerances = {} if exact_tolerances else _set_tolerances(HARDWARE_TOLERANCES)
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
        self.camera = SimCamera(PinholeRenderer(k, camera_size), markers, MOUNT)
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
            _set_tolerances(self._saved_tolerances)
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
            landmark_range_err_m=round(self._range_err / self._matched, 5) if self._matched else None,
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
            _set_tolerances(self._saved_tolerances)
            self._saved_tolerances = {}

    def __enter__(self) -> HilRun:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _sensors_current(self) -> bool:
        latest, want = self.backend.link.latest(), self.robot.values
        if latest is None:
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

    def _wait(self, condition: Any) -> None:
        deadline = time.monotonic() + SYNC_TIMEOUT_S
        while not condition():
            if time.monotonic() > deadline:
                self.sync_timeouts += 1
                return
            time.sleep(0.0005)


def build_parser() -> Parser:
    p = Parser(prog="kobot-hil", description="Run a swarm whose robot 0 goes through the real kobot backend.")
    p.add_argument("--scenario", default="paper-static", help=f"preset ({', '.join(PRESETS)}) or a YAML file")
    p.add_argument("--robots", type=int, help="swarm size N (robot 0 on the kobot path)")
    p.add_argument("--duration", type=float, default=300.0, help="simulated seconds (default 300)")
    p.add_argument("--seed", type=int, default=1, help="random seed")
    p.add_argument("--method", choices=("beeclust", "lba", "rla"), help="aggregation method")
    p.add_argument("--noise-deg", dest="noise_deg", type=float, help="odometry noise sigma_n (deg)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--camera-size", default="320x240", help="emulated camera resolution WxH")
    p.add_argument(
        "--exact-tolerances",
        action="store_true",
        help="keep the controller's 1e-6 turn/drive tolerances (robot 0 then stalls after a turn)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON on the last line")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    flags = {"robots": args.robots, "duration": args.duration, "controller.method": args.method}
    flags["noise.sigma_deg"] = args.noise_deg
    overrides = [(k, v) for k, v in flags.items() if v is not None]
    try:
        overrides += [parse_override(text) for text in args.overrides]
        scenario = load_scenario(args.scenario, overrides)
        w, _, h = args.camera_size.partition("x")
        size = (int(w), int(h))
    except (ConfigError, ValueError) as exc:
        fail(str(exc), "kobot-hil")
    start = time.perf_counter()
    try:
        run = HilRun(scenario, args.seed, size, exact_tolerances=args.exact_tolerances)
    except Exception as exc:
        fail(f"cannot start the kobot path: {exc}", "kobot-hil", code=1)

    def progress(t: float) -> None:
        if not args.quiet:
            print(
                f"kobot-hil: t {t:7.0f} / {scenario.duration:.0f} s  NAS {run.swarm.world.nas():.2f}",
                file=sys.stderr,
            )

    try:
        with run:
            run.run(scenario.duration, progress)
            summary = run.summary()
    except KeyboardInterrupt:
        fail("interrupted", "kobot-hil", code=130)
    except Exception as exc:  # a BackendFault mid-run: the kobot path failed
        fail(f"tick {run.ticks}: {exc}", "kobot-hil", code=1)
    summary["wall_seconds"] = round(time.perf_counter() - start, 3)
    if args.json:
        print(json.dumps(summary))
    else:
        for key, value in summary.items():
            print(f"{key:>26}: {value}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
