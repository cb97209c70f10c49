"""The kobot backend: odometry, calibration, kinematics, settings, and the backend over a pty.

The pty tests run the real McuLink against the emulated microcontroller and a stub camera
source; every wait is bounded.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import wait_until
from mcu_rig import make_mcu, mcu_kind_fixture  # noqa: F401

from hal.backend import BackendFault
from hal.commands import MotionCommand
from hal.config import ConfigError
from hal.frames import CLEAR, NOTHING, Kind, ProximityReading
from hal.kobot.calibration import FloorCalibration, intensity, rab_to_proximity
from hal.kobot.drive import DiffDrive
from hal.kobot.odometry import Odometry, count_delta, wrap_int32
from hal.kobot.protocol import NO_RAB, RabReading

pytestmark = pytest.mark.robot

INT32_MAX = (1 << 31) - 1
M_PER_REV = 2 * math.pi * 0.019


# -- odometry -------------------------------------------------------------------------------


def test_count_delta_takes_the_short_way_across_the_int32_wrap() -> None:
    assert count_delta(-(1 << 31), INT32_MAX) == 1
    assert count_delta(INT32_MAX, -(1 << 31)) == -1
    assert count_delta(500, -500) == 1000
    assert wrap_int32(INT32_MAX + 5) == -(1 << 31) + 4


def test_straight_drive_over_the_counter_wrap() -> None:
    odo = Odometry(ticks_per_rev=1000)
    odo.update(INT32_MAX - 499, INT32_MAX - 499)
    pose = odo.update(wrap_int32(INT32_MAX + 501), wrap_int32(INT32_MAX + 501))  # 1000 ticks on
    assert pose.x == pytest.approx(M_PER_REV) and pose.y == pytest.approx(0.0, abs=1e-12)
    assert pose.theta == pytest.approx(0.0)


def test_turning_in_place_changes_heading_only() -> None:
    odo = Odometry(ticks_per_rev=1000)
    odo.update(0, 0)
    n = 0.5 * math.pi * 0.5 * 0.110 / odo.m_per_tick  # ticks per wheel for a quarter turn
    pose = odo.update(-round(n), round(n))
    assert pose.theta == pytest.approx(0.5 * math.pi, abs=2 * odo.m_per_tick / 0.110)
    assert math.hypot(pose.x, pose.y) < 1e-12
    pose = odo.update(0, 0)  # and back
    assert abs(pose.theta) < 1e-12


def test_arc_integration_does_not_depend_on_the_report_rate() -> None:
    coarse, fine = Odometry(ticks_per_rev=4096), Odometry(ticks_per_rev=4096)
    coarse.update(0, 0)
    fine.update(0, 0)
    left, right = 3000, 6000  # a left-hand arc
    for k in range(1, 101):
        fine.update(left * k // 100, right * k // 100)
    end = coarse.update(left, right)
    assert end.theta == pytest.approx(fine.pose.theta)
    assert end.x == pytest.approx(fine.pose.x, abs=1e-6) and end.y == pytest.approx(fine.pose.y, abs=1e-6)
    radius = 0.5 * 0.110 * (right + left) / (right - left)  # the arc's geometry, checked directly
    assert end.x == pytest.approx(radius * math.sin(end.theta))
    assert end.y == pytest.approx(radius * (1 - math.cos(end.theta)))


def test_an_implausible_step_rebases_instead_of_moving() -> None:
    odo = Odometry(ticks_per_rev=1000)
    odo.update(123_456, 123_400)
    assert odo.update(0, 0) == (0.0, 0.0, 0.0)  # the MCU restarted its counts
    assert odo.rebases == 1
    assert odo.update(1000, 1000).x == pytest.approx(M_PER_REV)


# -- calibration and kinematics -------------------------------------------------------------


def test_floor_calibration_per_sensor_clipped_and_inverted() -> None:
    cal = FloorCalibration(floor=(100, 100, 100, 900), bright=(900, 500, 300, 100))
    values = cal.calibrate((500, 700, 50, 500))
    assert values == pytest.approx((127.5, 255.0, 0.0, 127.5))
    assert intensity(values) == pytest.approx(127.5)
    assert cal.calibrate(cal.floor) == (0.0, 0.0, 0.0, 0.0)
    assert cal.calibrate(cal.bright) == (255.0,) * 4
    assert cal.calibrate(cal.raw_for((10.0, 99.0, 200.0, 254.0))) == pytest.approx(
        (10.0, 99.0, 200.0, 254.0), abs=255 / 200
    )
    with pytest.raises(ValueError):
        FloorCalibration((1, 2, 3, 4), (5, 2, 7, 8))


def test_range_and_bearing_to_metres_with_a_range_limit() -> None:
    rab = [NO_RAB] * 8
    rab[0] = RabReading(Kind.ROBOT, 40)
    rab[2] = RabReading(Kind.OBSTACLE, 150)  # the sensor sees it, the controller must not
    rab[4] = RabReading(Kind.OBSTACLE, 60)
    prox = rab_to_proximity(rab, 0.06)
    assert prox[0] == ProximityReading(Kind.ROBOT, 0.04)
    assert prox[2] == NOTHING and prox[1] == NOTHING
    assert prox[4] == ProximityReading(Kind.OBSTACLE, 0.06)
    assert rab_to_proximity([NO_RAB] * 8, 0.06) is CLEAR
    assert rab_to_proximity([RabReading(Kind.ROBOT, 61)] + [NO_RAB] * 7, 0.06) is CLEAR


def test_commands_to_wheel_speeds_keep_curvature_under_the_limit() -> None:
    drive = DiffDrive(axle_m=0.110, max_wheel_mm_s=140)
    assert drive.wheel_speeds(MotionCommand(0.1, 0.0)) == (100, 100)
    assert drive.wheel_speeds(MotionCommand(-0.05, 0.0)) == (-50, -50)
    assert drive.wheel_speeds(MotionCommand(0.0, 1.0)) == (-55, 55)
    assert drive.wheel_speeds(MotionCommand(0.0, -2 * math.pi)) == (140, -140)  # 345 mm/s asked
    left, right = drive.wheel_speeds(MotionCommand(0.14, 2.0))  # 30 and 250 mm/s asked
    assert right == 140 and left == round(30 * 140 / 250)
    back = drive.motion(100, 100)
    assert back.v == pytest.approx(0.1) and back.omega == 0.0
    assert drive.motion(-55, 55).omega == pytest.approx(1.0)


# -- settings -------------------------------------------------------------------------------

GOOD = {
    "odometry": {"ticks_per_rev": 1000},
    "floor": {"floor": [100, 100, 100, 900], "bright": [900, 500, 300, 100]},
}


@pytest.mark.parametrize(
    ("change", "key"),
    [
        ({"odometry": {}}, "hal.kobot.odometry.ticks_per_rev"),
        ({"floor": {"floor": [1, 2, 3, 4]}}, "hal.kobot.floor.bright"),
        ({"serial": {"port": 7}}, "hal.kobot.serial.port"),
        ({"serial": {"baud": 0}}, "hal.kobot.serial.baud"),
        ({"serial": {"speed": 1}}, "hal.kobot.serial.speed"),
        ({"camera": {"size": [320]}}, "hal.kobot.camera.size"),
        ({"camera": {"mount": {"pitch_deg": "down"}}}, "hal.kobot.camera.mount.pitch_deg"),
        ({"camera": {"distortion": [0.1, 0.2]}}, "hal.kobot.camera.distortion"),
        ({"camera": {"calibration": "/nonexistent/intrinsics.yaml"}}, "hal.kobot.camera.calibration"),
        ({"landmarks": {"dictionary": "DICT_9X9_7"}}, "hal.kobot.landmarks.dictionary"),
        ({"landmarks": {"max_range_m": -1}}, "hal.kobot.landmarks.max_range_m"),
        ({"rab": {"max_range_m": 0}}, "hal.kobot.rab.max_range_m"),
        ({"drive": {"max_wheel_mm_s": 900}}, "hal.kobot.drive.max_wheel_mm_s"),
        ({"wheels": {}}, "hal.kobot.wheels"),
    ],
)
def test_bad_settings_name_their_key(change: dict, key: str) -> None:
    pytest.importorskip("cv2")
    from hal.kobot.backend import open_backend

    settings = {**GOOD, **change}
    if "floor" in change:
        settings["floor"] = {**GOOD["floor"], **change["floor"], "bright": [1, 2, 3, 4]}
    with pytest.raises(ConfigError) as err:
        open_backend(settings)
    assert str(err.value).startswith(f"{key}:"), err.value


def test_intrinsics_file_is_rescaled_to_the_configured_size(tmp_path: Path) -> None:
    from hal.kobot.backend import load_intrinsics

    path = tmp_path / "intrinsics.yaml"
    path.write_text(
        "image_size: [640, 480]\ncamera_matrix: [[500, 0, 319.5], [0, 502, 239.5], [0, 0, 1]]\n"
        "dist_coeffs: [0.1, -0.2, 0, 0, 0]\n"
    )
    k, dist = load_intrinsics(path, (320, 240))
    assert k[0, 0] == pytest.approx(250) and k[1, 1] == pytest.approx(251)
    assert (k[0, 2], k[1, 2]) == pytest.approx((159.5, 119.5))
    assert dist.tolist() == [0.1, -0.2, 0, 0, 0]
    with pytest.raises(ConfigError, match=r"^hal\.kobot\.camera\.calibration: .*does not scale"):
        load_intrinsics(path, (320, 320))


# -- the backend over a pty -----------------------------------------------------------------


class Robot:
    """The emulator's callbacks: sensor values the test sets, and the motors it records."""

    def __init__(self) -> None:
        from hal.kobot.mcu_emulator import SensorValues

        rab = [NO_RAB] * 8
        rab[0], rab[4] = RabReading(Kind.ROBOT, 40), RabReading(Kind.OBSTACLE, 150)
        self.values = SensorValues((500, 700, 50, 500), INT32_MAX - 499, INT32_MAX - 499, tuple(rab))
        self.motors: list[tuple[int, int]] = []
        self._lock = threading.Lock()

    def sensors(self):
        return self.values

    def on_wheels(self, left: int, right: int) -> None:
        with self._lock:
            self.motors.append((left, right))

    @property
    def last(self) -> tuple[int, int] | None:
        with self._lock:
            return self.motors[-1] if self.motors else None


class StubSource:
    """A FrameSource that returns one rendered image every 10 ms."""

    def __init__(self, image: np.ndarray) -> None:
        self.image, self.closed = image, False

    def read(self) -> tuple[float, np.ndarray] | None:
        time.sleep(0.01)
        return time.monotonic(), self.image

    def close(self) -> None:
        self.closed = True


def marker_image(size: tuple[int, int] = (320, 240)) -> np.ndarray:
    """Marker 2, 5 cm, 0.3 m straight ahead of a camera at the robot origin, facing it."""
    from hal.kobot.backend import nominal_matrix
    from sim_hal.camera_render import CameraPose, Marker, PinholeRenderer

    renderer = PinholeRenderer(nominal_matrix(size), size)
    return renderer.render(CameraPose(0.0, 0.0, 0.0, 0.08), [Marker(2, 0.3, 0.0, 0.08, math.pi, 0.05)])


@pytest.fixture
def open_rig(tmp_path: Path) -> Iterator[Callable[..., tuple]]:
    """``open_rig(kind="emulator", clock=..., **serial)``: backend, MCU, robot and camera source."""
    pytest.importorskip("serial")
    pytest.importorskip("cv2")
    from hal.registry import open_backend

    opened: list[tuple] = []

    def make(kind: str = "emulator", clock: Callable[[], float] = lambda: 42.0, **serial: Any) -> tuple:
        robot = Robot()
        emu = make_mcu(kind, robot.sensors, robot.on_wheels, link_path=str(tmp_path / "ttyKOBOT")).start()
        source = StubSource(marker_image())
        port = {"port": emu.path, "start_timeout_s": 2.0, **serial}
        settings = {**GOOD, "serial": port, "camera": {"size": [320, 240]}}
        try:
            backend = open_backend("kobot", settings, source=source, clock=clock)
        except BaseException:
            emu.close()
            raise
        opened.append((backend, emu))
        return backend, emu, robot, source

    try:
        yield make
    finally:
        for backend, emu in opened:
            backend.close()
            emu.close()


@pytest.fixture
def rig(open_rig: Callable[..., tuple]) -> tuple:
    return open_rig()


def test_read_builds_a_calibrated_frame(rig: tuple) -> None:
    backend, _, robot, _ = rig
    assert wait_until(lambda: backend.camera.frames > 0 and backend.camera.latest() is not None)
    frame = backend.read()
    assert frame.t == 42.0
    assert frame.floor_raw == pytest.approx((127.5, 255.0, 0.0, 127.5))
    assert frame.intensity == pytest.approx(127.5)
    assert frame.proximity[0] == ProximityReading(Kind.ROBOT, 0.04)
    assert frame.proximity[4] == NOTHING  # 150 mm is beyond r_col
    assert frame.odometry == (0.0, 0.0, 0.0)
    (sighting,) = frame.landmarks
    assert sighting.marker_id == 2 and sighting.range_m == pytest.approx(0.3, rel=0.02)
    assert abs(sighting.bearing_rad) < math.radians(1)
    # 1000 ticks forward on both wheels, across the int32 wrap
    robot.values = robot.values._replace(
        encoder_left=wrap_int32(INT32_MAX + 501), encoder_right=wrap_int32(INT32_MAX + 501)
    )
    assert wait_until(lambda: backend.link.latest().report.encoder_left < 0)
    pose = backend.read().odometry
    assert pose.x == pytest.approx(M_PER_REV) and abs(pose.theta) < 1e-12


def test_drive_and_stop_reach_the_motors(rig: tuple) -> None:
    backend, _, robot, source = rig
    backend.drive(MotionCommand(0.1, 0.0))
    assert wait_until(lambda: robot.last == (100, 100), 0.5)
    backend.drive(MotionCommand(0.0, 2 * math.pi))
    assert wait_until(lambda: robot.last == (-140, 140), 0.5)
    backend.stop()
    assert wait_until(lambda: robot.last == (0, 0), 0.2)
    backend.close()
    assert source.closed and not backend.link.connected


def fault_after(backend) -> BackendFault | None:
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        try:
            backend.read()
        except BackendFault as exc:
            return exc
        time.sleep(0.02)
    return None


def test_without_a_window_an_unplugged_microcontroller_stops_the_motors_and_faults(open_rig) -> None:
    backend, emu, robot, _ = open_rig(reconnect_window_s=0)
    backend.drive(MotionCommand(0.14, 0.0))
    assert wait_until(lambda: robot.last == (140, 140), 0.5)
    emu.unplug()
    assert fault_after(backend) is not None
    assert backend.wheels == (0, 0)
    assert wait_until(lambda: robot.last == (0, 0), 0.6)  # the MCU's own 300 ms watchdog


def test_without_a_window_a_silent_microcontroller_stops_the_motors_and_faults(open_rig) -> None:
    backend, emu, robot, _ = open_rig(reconnect_window_s=0)
    backend.drive(MotionCommand(0.14, 0.0))
    assert wait_until(lambda: robot.last == (140, 140), 0.5)
    emu.silent = True
    t0 = time.monotonic()
    exc = fault_after(backend)
    assert exc is not None and "old" in str(exc)
    assert time.monotonic() - t0 < 1.0
    assert wait_until(lambda: robot.last == (0, 0), 0.2)  # the host commanded zero itself
    assert emu.watchdog_trips == 0


def test_no_microcontroller_on_the_port_is_a_fault(tmp_path: Path) -> None:
    pytest.importorskip("serial")
    pytest.importorskip("cv2")
    from hal.kobot.backend import open_backend

    settings = {**GOOD, "serial": {"port": str(tmp_path / "nothing"), "start_timeout_s": 0.3}}
    with pytest.raises(BackendFault, match="microcontroller"):
        open_backend(settings, source=StubSource(marker_image()))


# -- riding out microcontroller faults (hal.kobot.serial.reconnect_window_s) ------------------


def read_for(backend, seconds: float, period: float = 0.05) -> list:
    """Read (and drive forward) like the runtime for ``seconds``: (time, frame, status) per tick."""
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        frame = backend.read()
        backend.drive(MotionCommand(0.14, 0.0))
        out.append((time.monotonic(), frame, backend.status()))
        time.sleep(period)
    return out


def test_the_reconnect_window_defaults_to_30_s_and_is_checked() -> None:
    from hal.kobot.backend import parse_settings

    assert parse_settings(GOOD).serial.reconnect_window_s == 30.0
    for bad in (-1, 1e9, "soon"):
        with pytest.raises(ConfigError, match=r"^hal\.kobot\.serial\.reconnect_window_s:"):
            parse_settings({**GOOD, "serial": {"reconnect_window_s": bad}})


def test_an_mcu_reset_is_ridden_out_with_the_motors_stopped(open_rig, mcu_kind: str) -> None:
    backend, emu, robot, _ = open_rig(mcu_kind, clock=time.monotonic)
    backend.drive(MotionCommand(0.14, 0.0))
    assert wait_until(lambda: robot.last == (140, 140), 0.5)
    before = backend.read()
    assert backend.status()["mcu_state"] == "ok" and backend.status()["mcu_faults"] == 0
    emu.reset()  # the MCU reboots: motors off, no session, then HEARTBEATs ...
    emu.silent = True  # ... after a boot that takes a while
    ticks = read_for(backend, 0.6)  # never raises
    emu.silent = False
    ticks += read_for(backend, 1.0)
    assert any(st["mcu_state"] == "fault" for _, _, st in ticks)
    # A held tick repeats the previous frame (a fresh one has a later t).  Which ticks those are
    # is read from the frames: the status taken after a read can already show a fault that the
    # link thread saw after that read had returned a fresh frame.
    frames = [before, *(f for _, f, _ in ticks)]
    held = [i for i in range(1, len(frames)) if frames[i].t == frames[i - 1].t]
    assert len(held) >= 3, [st["mcu_state"] for _, _, st in ticks]  # silent for 0.6 s
    assert all(frames[i] == frames[i - 1]._replace(landmarks=()) for i in held)  # the world held still
    assert all(ticks[i - 1][2]["wheels_mm_s"] == [0, 0] for i in held)  # drive() kept the motors stopped
    status = backend.status()
    assert status["mcu_state"] == "ok" and status["mcu_faults"] == 1 and status["fault_s"] == 0.0
    assert status["last_fault"] and status["serial"]["reconnects"] == 1
    assert json.loads(json.dumps(status)) == status  # JSON-safe as it is
    assert ticks[-1][1].t > before.t  # fresh frames again
    assert wait_until(lambda: robot.last == (140, 140), 0.5)  # and the robot drives again


def test_a_fault_outlasting_the_window_ends_in_a_backend_fault(open_rig, mcu_kind: str) -> None:
    backend, emu, robot, _ = open_rig(mcu_kind, reconnect_window_s=1.0)
    backend.drive(MotionCommand(0.14, 0.0))
    assert wait_until(lambda: robot.last == (140, 140), 0.5)
    emu.silent = True
    t0 = time.monotonic()
    with pytest.raises(BackendFault, match=r"reconnect_window_s is 1 s") as err:
        read_for(backend, 3.0)
    assert 1.2 < time.monotonic() - t0 < 2.0  # the data went stale after 0.3 s, then 1 s of window
    assert "microcontroller" in str(err.value)
    assert backend.status()["mcu_state"] == "fault" and backend.wheels == (0, 0)
    assert wait_until(lambda: robot.last == (0, 0), 0.2)


def test_a_microcontroller_of_another_version_is_waited_for_at_start(mcu_kind: str, tmp_path: Path) -> None:
    pytest.importorskip("serial")
    pytest.importorskip("cv2")
    from hal.kobot.backend import open_backend

    port = str(tmp_path / "ttyKOBOT")
    with make_mcu(mcu_kind, protocol_version=2, link_path=port):
        serial_ = {"port": port, "start_timeout_s": 0.5, "reconnect_window_s": 1.5}
        settings = {**GOOD, "serial": serial_, "camera": {"enabled": False}}
        t0 = time.monotonic()
        with pytest.raises(BackendFault, match="v2"):
            open_backend(settings)
        assert 1.4 < time.monotonic() - t0 < 2.5  # retried for the window, not given up on in 30 ms


AGENT_SETTINGS = (
    "hal.backend=kobot",
    "hal.kobot.camera.enabled=false",
    "hal.kobot.odometry.ticks_per_rev=1000",
    "hal.kobot.floor.floor=[100,100,100,900]",
    "hal.kobot.floor.bright=[900,500,300,100]",
    "agent.tick_s=0.1",
)


def open_floor() -> Robot:
    """A robot on the plain floor with nothing around it: BEECLUST walks straight on."""
    from hal.kobot.mcu_emulator import SensorValues

    robot = Robot()
    robot.values = SensorValues((100, 100, 100, 900), 0, 0)
    return robot


def agent(port: str, tmp_path: Path, *settings: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "kobot_agent.cli", "--log-level", "INFO"]
    for kv in (
        *AGENT_SETTINGS,
        f"hal.kobot.serial.port={port}",
        f"state.dir={tmp_path / 'state'}",
        *settings,
    ):
        cmd += ["--set", kv]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    return subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env=env)


def test_the_agent_rides_out_mcu_resets_and_ends_only_after_the_window(tmp_path: Path) -> None:
    """Issue 12, item 11, against the real agent process: two resets survived, then a silence that lasts."""
    pytest.importorskip("serial")
    from hal.kobot.mcu_emulator import McuEmulator

    robot = open_floor()
    with McuEmulator(robot.sensors, robot.on_wheels, link_path=str(tmp_path / "ttyKOBOT")) as emu:
        proc = agent(emu.path, tmp_path, "hal.kobot.serial.reconnect_window_s=2")
        try:
            assert wait_until(lambda: robot.last == (140, 140), 10.0)  # BEECLUST walks
            for _ in range(2):
                emu.reset()
                assert wait_until(lambda: robot.last == (0, 0), 0.2)
                time.sleep(0.5)
                assert proc.poll() is None  # the agent is still there
                assert wait_until(lambda: robot.last == (140, 140), 3.0)  # and drives again
            emu.silent = True  # now for good
            t0 = time.monotonic()
            code = proc.wait(timeout=10.0)
            assert code == 1 and 2.0 < time.monotonic() - t0 < 4.0
        finally:
            if proc.poll() is None:
                proc.kill()
            err = proc.communicate()[1]
    assert err.count("lost: the MCU restarted") == 2  # each reset noticed at once by the link
    # the link is usually back in ~50 ms, before the agent's next tick; when a loaded machine makes
    # the handshake need HELLO retries (100 ms apart; 203 ms was seen), the backend sees the outage
    # too: it says so once, stops the motors, then says the microcontroller is back
    announced = err.count("the MCU restarted (a HEARTBEAT during the session); motors stopped")
    assert announced <= 2 and err.count("microcontroller back") == announced
    # the last silence: stale sensor data, not one of the resets
    assert "ms old (max 300 ms); motors stopped, waiting up to 2 s for the microcontroller" in err
    assert "reconnect_window_s is 2 s" in err and robot.last == (0, 0)
    assert "Traceback" not in err  # the designed way out is one line, not a crash report


def test_the_agent_waits_for_a_firmware_update_instead_of_exiting(tmp_path: Path) -> None:
    """A reply in another protocol version: retried slowly, and the agent runs once it speaks v1.

    Timed by the link's own promises, from its first handshake, not from the agent's start
    (Python takes 0.3 s to start here, seconds on a Pi or an emulated CPU): each retry opens the
    port again, which starts with the lone 0x00 of docs/mcu-protocol.md §7, at most once per
    ``backoff_max`` (1 s), and the backend waits ``reconnect_window_s`` for an update.
    """
    pytest.importorskip("serial")
    from hal.kobot.mcu import McuLinkConfig
    from hal.kobot.mcu_emulator import McuEmulator

    port = str(tmp_path / "ttyKOBOT")
    robot = open_floor()
    window, pace = 10.0, McuLinkConfig().backoff_max
    old = McuEmulator(protocol_version=2, link_path=port).start()
    proc = agent(port, tmp_path, f"hal.kobot.serial.reconnect_window_s={window:g}")
    try:
        assert wait_until(lambda: old.hellos_rx or proc.poll() is not None, 60.0)  # however slow the start
        # within its window the agent keeps retrying: three handshakes take two retry periods
        assert wait_until(lambda: len(old.empty_frames) >= 3 or proc.poll() is not None, window)
        assert proc.poll() is None
        opens = list(old.empty_frames)
        gaps = [b - a for a, b in itertools.pairwise(opens)]
        # once a second, not in a loop (an arrival is noticed up to one emulator pass late)
        assert len(opens) >= 3 and min(gaps) >= pace - old.max_pass_s, (gaps, old.max_pass_s)
        assert old.hellos_rx >= len(opens) and old.wheels_rx == 0  # each asked; the motors never commanded
        old.close()
        with McuEmulator(robot.sensors, robot.on_wheels, link_path=port):  # the updated firmware
            assert wait_until(lambda: robot.last == (140, 140), window)  # it walks within the window
            assert proc.poll() is None
            proc.terminate()
            assert proc.wait(timeout=5.0) == 0
    finally:
        old.close()
        if proc.poll() is None:
            proc.kill()
        err = proc.communicate()[1]
    assert err.count("MCU speaks protocol v2") == 1  # said once, not per retry
