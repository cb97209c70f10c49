"""Hardware-in-the-loop: the real kobot backend against a simulated robot over a pty.

The end-to-end runs go through both microcontrollers: the Python emulator and the compiled
firmware core (``kobot-hil --mcu firmware``), which must give the same run for a seed.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from typing import Any

import pytest

pytest.importorskip("cv2")
pytest.importorskip("serial")

from mcu_rig import FIRMWARE, MCUS, firmware_binary

from hal.geometry import rotate, wrap_angle
from hal.kobot.mcu import McuLinkConfig
from sim_hal.hil import HilRun
from sim_hal.hil import run as hil_run
from sim_hal.hil.devices import SimRobot
from sim_hal.scenario import load_scenario

pytestmark = pytest.mark.robot

#: summary keys that depend on the run, not on the wall clock or the microcontroller's timing
SCIENCE = (
    "nas_steady",
    "nas_mean",
    "robot_ticks",
    "actions",
    "mean_reward",
    "camera_frames",
    "landmark_detections",
    "sim_landmark_sightings",
    "landmark_matched",
    "landmark_range_err_m",
    "landmark_bearing_err_deg",
    "hil_ticks",
)


def run_hil(mcu: str, *args: str) -> dict:
    cmd = [sys.executable, "-m", "sim_hal.hil", "--mcu", mcu, *args, "--json", "--quiet"]
    if mcu == "firmware":
        cmd += ["--firmware", str(firmware_binary())]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=90)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("mcu", MCUS)
def test_kobot_hil_runs_end_to_end_and_reports_its_counters(mcu: str) -> None:
    summary = run_hil(mcu, "--scenario", "real-4", "--robots", "3", "--duration", "60", "--seed", "2")
    assert summary["scenario"] == "real-4" and summary["robots"] == 3 and "nas_steady" in summary
    assert summary["mcu"] == mcu
    assert summary["hil_ticks"] == math.ceil(60 / 0.512) <= summary["camera_frames"]  # one per tick
    assert summary["landmark_detections"] > 0 and summary["serial_frames_rx"] > 0
    assert summary["serial_crc_errors"] == 0 and summary["serial_frames_lost"] == 0
    assert summary["sync_timeouts"] == 0
    # what the detector measured on rendered frames agrees with the sim's own sightings
    assert summary["landmark_matched"] > 0
    assert summary["landmark_range_err_m"] < 0.01 and summary["landmark_bearing_err_deg"] < 1.0


def test_the_firmware_core_and_the_emulator_give_the_same_run() -> None:
    args = ("--scenario", "paper-static", "--robots", "3", "--duration", "120", "--seed", "5")
    args += ("--method", "rla")  # landmark actions: camera, odometry and wheels all matter
    emulator, firmware = run_hil("emulator", *args), run_hil("firmware", *args)
    assert {k: firmware[k] for k in SCIENCE} == {k: emulator[k] for k in SCIENCE}
    assert emulator["landmark_detections"] > 0 and emulator["actions"] > 0
    for s in (emulator, firmware):
        assert s["serial_crc_errors"] == s["serial_frames_lost"] == s["sync_timeouts"] == 0


def test_paper_static_4_robots_300_s_has_the_same_detections_on_the_firmware() -> None:
    args = ("--scenario", "paper-static", "--robots", "4", "--duration", "300")
    emulator, firmware = run_hil("emulator", *args), run_hil("firmware", *args)
    assert firmware["serial_crc_errors"] == 0 and firmware["sync_timeouts"] == 0
    assert firmware["landmark_detections"] == emulator["landmark_detections"] > 0
    assert {k: firmware[k] for k in SCIENCE} == {k: emulator[k] for k in SCIENCE}


def test_kobot_hil_refuses_a_firmware_it_cannot_use(tmp_path) -> None:
    cmd = [sys.executable, "-m", "sim_hal.hil", "--duration", "5", "--quiet"]
    proc = subprocess.run([*cmd, "--firmware", str(tmp_path)], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and "--firmware needs --mcu firmware" in proc.stderr
    bad = [*cmd, "--mcu", "firmware", "--firmware", str(tmp_path / "nothing")]
    proc = subprocess.run(bad, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 1 and len(proc.stderr.strip().splitlines()) == 1
    assert "neither kobot-mcu-sim nor a firmware source folder" in proc.stderr


def relative_truth(run: HilRun, start: tuple[float, float, float]) -> tuple[float, float, float]:
    """Robot 0's true motion since ``start``, in the frame it started in."""
    x0, y0, th0 = start
    x, y, th = run.swarm.world.pose(0)
    dx, dy = rotate(x - x0, y - y0, -th0)
    return dx, dy, th - th0


@pytest.mark.parametrize("noise_deg", [0.0, 30.0])
def test_kobot_odometry_reproduces_the_world(noise_deg: float) -> None:
    overrides = [("robots", 3), ("controller.method", "rla"), ("noise.sigma_deg", noise_deg)]
    with HilRun(load_scenario("paper-static", overrides), seed=3) as run:
        world = run.swarm.world
        start = world.pose(0)
        worst_true = worst_odo = 0.0
        moved = 0.0
        for _ in range(150):
            truth, sim_odo = relative_truth(run, start), world.odometry[0]
            pose = run.tick().odometry  # the kobot path's dead reckoning from encoder counts
            moved = max(moved, math.hypot(*truth[:2]))
            worst_true = max(worst_true, math.hypot(pose.x - truth[0], pose.y - truth[1]))
            worst_odo = max(worst_odo, math.hypot(pose.x - sim_odo.x, pose.y - sim_odo.y))
            assert abs(wrap_angle(pose.theta - sim_odo.theta)) < math.radians(0.2)
        assert run.sync_timeouts == 0 and run.backend.odometry.rebases == 0
        assert moved > 1.0  # it drove, and turned (the heading checks above)
    assert worst_odo < 0.002  # the encoders carry the sim's odometry, noise included
    if noise_deg == 0.0:
        assert worst_true < 0.002  # ... which without noise is the true motion
    else:
        assert worst_true > 0.05  # with noise, dead reckoning drifts from the truth


def test_kobot_hil_without_a_compiler_says_so_in_one_line(tmp_path) -> None:
    cmd = [sys.executable, "-m", "sim_hal.hil", "--mcu", "firmware", "--duration", "5", "--quiet"]
    env = {"PATH": str(tmp_path), "HOME": str(tmp_path)}  # neither cmake nor a C++ compiler on it
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=30, env=env, cwd=str(FIRMWARE.parent))
    assert proc.returncode == 1 and proc.stderr.count("\n") == 1, proc.stderr
    assert "cmake is not installed" in proc.stderr


class StallingSensors:
    """Robot 0's sensor callback, which on request blocks the microcontroller's thread (no report
    sent, nothing read) for ``stall_s``: a slow MCU, or a host preempted with its emulator."""

    def __init__(self, sensors: Any, stall_s: float) -> None:
        self.sensors, self.stall_s = sensors, stall_s
        self.request, self.stalled = threading.Event(), threading.Event()

    def __call__(self, robot: SimRobot) -> Any:
        if self.request.is_set():
            self.request.clear()
            self.stalled.set()
            time.sleep(self.stall_s)
        return self.sensors(robot)


def test_a_slow_microcontroller_gives_the_same_run_without_sync_timeouts(monkeypatch) -> None:
    """Stalls longer than the link's max_age, just before the tick's wheel command goes out:
    in simulated time nothing waited, so the run is the one of an unstalled machine."""
    monkeypatch.setattr(hil_run, "SYNC_TIMEOUT_S", 3.0)  # a hang here is the bug: keep it short
    overrides = [("robots", 3), ("controller.method", "rla")]
    scenario = load_scenario("paper-static", overrides)

    stall = StallingSensors(SimRobot.sensors, 1.5 * McuLinkConfig().max_age)
    monkeypatch.setattr(SimRobot, "sensors", lambda robot: stall(robot))

    def trace(stall_every: int) -> tuple[list, int]:
        with HilRun(scenario, seed=4) as run:
            read = run.backend.read

            def slow_read() -> Any:
                frame = read()
                if stall_every and run.ticks % stall_every == 0:
                    stall.request.set()
                    assert stall.stalled.wait(5.0)  # the MCU's thread is now asleep
                    stall.stalled.clear()
                return frame

            run.backend.read = slow_read
            out = [(run.tick().odometry, run.robot.wheels) for _ in range(40)]
            return out, run.sync_timeouts

    fast, fast_timeouts = trace(0)
    slow, slow_timeouts = trace(5)
    assert fast_timeouts == slow_timeouts == 0
    assert slow == fast
    assert any(wheels != (0, 0) for _, wheels in fast)  # it drove: the wheels mattered
