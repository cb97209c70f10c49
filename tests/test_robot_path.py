"""The robot path end to end: kobot-agent on the kobot backend against the emulated microcontroller.

The agent is a real subprocess on a real pty, its camera a replay of rendered frames; these are
the tests CI runs again on Debian 12's own OpenCV 4.6 and numpy 1.24 (marker ``robot``).
"""

from __future__ import annotations

import itertools
import json
import math
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import wait_until

cv2 = pytest.importorskip("cv2")
pytest.importorskip("serial")
pytestmark = pytest.mark.robot

from hal.frames import SensorFrame  # noqa: E402
from hal.kobot.backend import nominal_matrix  # noqa: E402
from hal.kobot.mcu_emulator import McuEmulator, SensorValues  # noqa: E402
from sim_hal.camera_render import CameraPose, Marker, PinholeRenderer  # noqa: E402

TICKS_PER_REV = 1000
WHEEL_RADIUS_M = 0.019
FLOOR, BRIGHT = [100, 100, 100, 100], [900, 900, 900, 900]
RUN_S = 60.0  # robot seconds the agent must run before SIGTERM (issue 11's acceptance)
STATUS_EVERY_S = 10.0


class WheelRobot:
    """The emulator's callbacks: encoders that integrate the commanded wheel speeds."""

    def __init__(self) -> None:
        self.left = self.right = 0.0  # mm/s
        self.counts = [0.0, 0.0]
        self.moved = False
        self._t = time.monotonic()
        self._lock = threading.Lock()

    def on_wheels(self, left: int, right: int) -> None:
        with self._lock:
            self.left, self.right = float(left), float(right)
            self.moved |= left != 0 or right != 0

    def sensors(self) -> SensorValues:
        with self._lock:
            now = time.monotonic()
            dt, self._t = now - self._t, now
            per_mm = TICKS_PER_REV / (2 * math.pi * WHEEL_RADIUS_M * 1000.0)
            self.counts[0] += self.left * dt * per_mm
            self.counts[1] += self.right * dt * per_mm
            left, right = (int(c) & 0xFFFFFFFF for c in self.counts)
        wrap = [v - (1 << 32) if v >= 1 << 31 else v for v in (left, right)]
        return SensorValues(tuple(FLOOR), wrap[0], wrap[1])


def landmark_frames(folder: Path, count: int = 3) -> None:
    """Rendered camera frames, each with landmark 0 (and 1) in view at 0.25-0.4 m."""
    size = (320, 240)
    renderer = PinholeRenderer(nominal_matrix(size), size)
    pose = CameraPose(0.0, 0.0, 0.0, 0.07)
    for i in range(count):
        markers = [
            Marker(0, 0.3 + 0.05 * i, 0.03, 0.07, math.pi - 0.2, 0.05),
            Marker(1, 0.35, -0.12, 0.07, math.pi + 0.3, 0.05),
        ]
        cv2.imwrite(str(folder / f"frame-{i:02d}.png"), renderer.render(pose, markers))


def kobot_settings(port: str, frames: Path, **camera: object) -> dict:
    return {
        "serial": {"port": port, "start_timeout_s": 3.0},
        "odometry": {"ticks_per_rev": TICKS_PER_REV},
        "floor": {"floor": FLOOR, "bright": BRIGHT},
        "camera": {"source": str(frames), "size": [320, 240], "fps": 20, **camera},
    }


def test_the_agent_on_the_kobot_backend_runs_60_s_and_exits_0_on_sigterm(tmp_path: Path) -> None:
    """kobot-agent --hal kobot: on OpenCV 4.6 this died with signal 11 at start-up."""
    frames = tmp_path / "frames"
    frames.mkdir()
    landmark_frames(frames)
    robot = WheelRobot()
    log_path = tmp_path / "agent.log"
    with McuEmulator(robot.sensors, robot.on_wheels) as emu, log_path.open("w") as log_file:
        sets = {f"hal.kobot.{k}": v for k, v in flatten(kobot_settings(emu.path, frames, loop=True)).items()}
        sets.update(
            {
                "controller.method": "lba",
                "agent.status_every_s": STATUS_EVERY_S,
                "state.dir": str(tmp_path / "state"),
                "link.enabled": False,
            }
        )
        cmd = [sys.executable, "-m", "kobot_agent.cli", "--hal", "kobot"]
        for key, value in sets.items():
            cmd += ["--set", f"{key}={json.dumps(value)}"]
        agent = subprocess.Popen(cmd, stdout=log_file, stderr=subprocess.STDOUT, text=True)
        try:
            wanted = int(RUN_S / STATUS_EVERY_S) + 1  # status lines at robot time 0, 10, ..., 60 s
            # timed from the agent's first status line: its start-up (Python, numpy, OpenCV) is
            # the machine's, a second here, a minute on an emulated CPU under load
            started = wait_until(lambda: agent.poll() is not None or status_lines(log_path), 300.0)
            assert started and agent.poll() is None, log_path.read_text()[-3000:]
            done = wait_until(
                lambda: agent.poll() is not None or len(status_lines(log_path)) >= wanted, RUN_S + 30
            )
            assert done and agent.poll() is None, log_path.read_text()[-3000:]
            agent.send_signal(signal.SIGTERM)
            assert agent.wait(timeout=10) == 0, log_path.read_text()[-3000:]
        finally:
            if agent.poll() is None:
                agent.kill()
                agent.wait()
        assert emu.wheels == (0, 0)  # the motors were stopped on the way out
    text = log_path.read_text()
    assert "Traceback" not in text and "tick failed" not in text, text[-3000:]
    first, last = status_lines(log_path)[0], status_lines(log_path)[-1]
    assert float(last["t"]) - float(first["t"]) >= RUN_S
    # the camera ran all along, seeing the landmarks: its frames grew in every status period (how
    # many is the machine's detection speed: 20 a second here, one under emulation)
    frames = [int(line["cam_frames"]) for line in status_lines(log_path)]
    assert all(a < b for a, b in itertools.pairwise(frames[1:])), frames
    assert int(last["cam_detections"]) >= int(last["cam_frames"]) > 0
    assert last["cam_non_finite"] == "0" and last["cam_ended"] == "False"
    assert last["mcu_crc"] == "0" and robot.moved
    shown = subprocess.run(
        [sys.executable, "-m", "kobot_agent.cli", "--show-state", "--set", f"state.dir={tmp_path / 'state'}"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    state = json.loads(shown.stdout.strip().splitlines()[-1], parse_constant=refuse)
    assert state["status"] == "loaded" and state["method"] == "lba", shown


def flatten(tree: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def status_lines(path: Path) -> list[dict[str, str]]:
    lines = [line for line in path.read_text().splitlines() if " status t=" in line]
    return [dict(re.findall(r"(\w+)=(\S+)", line.split(" status ", 1)[1])) for line in lines]


def refuse(token: str) -> None:
    raise ValueError(f"not JSON: {token}")


@pytest.fixture
def backend(tmp_path: Path, request: pytest.FixtureRequest):
    """The kobot backend on the emulated MCU, its camera replaying rendered frames."""
    from hal.registry import open_backend

    frames = tmp_path / "frames"
    frames.mkdir()
    landmark_frames(frames)
    robot = WheelRobot()
    emu = McuEmulator(robot.sensors, robot.on_wheels).start()
    camera = getattr(request, "param", {"loop": True})
    try:
        opened = open_backend("kobot", kobot_settings(emu.path, frames, **camera))
    except BaseException:
        emu.close()
        raise
    try:
        yield opened
    finally:
        opened.close()
        emu.close()


def test_a_nan_pose_from_the_detector_never_reaches_the_controller(
    backend, monkeypatch: pytest.MonkeyPatch
) -> None:
    """solvePnP answering ok with NaN (seen with OpenCV 5.1) for a while, on real frames."""
    from kobot_agent.agent import Agent
    from kobot_agent.config import load_config

    agent = Agent(load_config(None, [("controller.method", "lba"), ("agent.tick_s", 0.05)]))
    seen: list[SensorFrame] = []
    step = agent.controller.step

    def recording_step(frame, now, rng):
        seen.append(frame)
        return step(frame, now, rng)

    monkeypatch.setattr(agent.controller, "step", recording_step)
    real_solve, poison = cv2.solvePnP, threading.Event()

    def solve(*args, **kwargs):
        if poison.is_set():
            nan = np.full((3, 1), np.nan)
            return True, nan, nan
        return real_solve(*args, **kwargs)

    monkeypatch.setattr(cv2, "solvePnP", solve)
    rng = np.random.default_rng(0)

    def run(seconds: float) -> list[SensorFrame]:
        start = len(seen)
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            backend.drive(agent.tick(backend.read(), rng))
            time.sleep(0.05)
        return seen[start:]

    detector = backend.camera.detector
    assert wait_until(lambda: backend.camera.detections > 0, 3.0)
    clean = run(0.5)
    poison.set()
    frames_before = backend.camera.frames
    assert wait_until(lambda: backend.camera.frames > frames_before + 2, 3.0)  # fresh frames only
    poisoned = run(1.0)
    poison.clear()
    healed = run(0.5)
    for frame in seen:
        for s in frame.landmarks:
            assert math.isfinite(s.range_m) and math.isfinite(s.bearing_rad) and math.isfinite(s.yaw_rad)
    assert any(f.landmarks for f in clean) and any(f.landmarks for f in healed)
    assert poisoned and not any(f.landmarks for f in poisoned)
    assert detector.non_finite >= 10
    assert backend.diagnostics()["cam_non_finite"] == detector.non_finite


@pytest.mark.parametrize("backend", [{"loop": False, "fps": 5}], indirect=True)
def test_a_replay_camera_that_runs_out_shows_in_the_status(backend) -> None:
    assert backend.diagnostics()["cam_ended"] is False  # 3 frames at 5 fps: 0.6 s
    assert wait_until(lambda: backend.diagnostics()["cam_ended"], 3.0)
    assert backend.camera.frames == 3 and backend.camera.running
    assert wait_until(lambda: backend.read().landmarks == (), 2.0)  # and no sighting outlives it


def test_a_looping_replay_camera_keeps_delivering(backend) -> None:
    assert wait_until(lambda: backend.camera.frames > 7, 3.0)
    assert backend.diagnostics()["cam_ended"] is False
    assert backend.camera.source.loops >= 2


#: the widest JSON form of each STATUS value a robot on the kobot backend can send: a counter of
#: 10 digits (a year of 300 events a second), a duration or sum of 7 digits and a sign, 3 decimals;
#: the bounded ones at their bound
WIDE_INT, WIDE_FLOAT = 9_999_999_999, -9_999_999.123
WIDE = {
    "epoch": 2**53,  # MAX_EPOCH
    "epsilon": 1.0001,  # 1 + EPSILON_SLACK, at 4 decimals
    "intensity": 65535.0,  # the mean of four 16-bit floor values, at 1 decimal
    "lease_remaining_s": 3599.999,
    "reconnect_window_s": 3599.999,
    "wheels_mm_s": [-9999, -9999],
    "mcu_firmware": "255.255.255",
    "mcu_state": "closed",
    "last_fault": "f" * 120,  # fault messages are cut to 120 characters for STATUS
    "last_mcu_error": "e" * 120,
    # a /dev/serial/by-id path is about 80 characters; a longer port name is the operator's choice
    "mcu_port": "/dev/serial/by-id/usb-" + "X" * 78,
    "behaviour": "DRIVE",
    "state": "STOPPED",
    "trace_error": "OSError: " + "t" * 160,  # Trace._failed's longest reason
}
#: a robot 30 days up (5 million ticks of 0.512 s, 2.6 million s) with ordinary ids and counts
LONG_RUN = {
    "int": 999_999_999,
    "float": 2_592_000.123,
    "robot_id": "kobot-01",
    "sender": "operator@lab-station",
}


def widest(value: object, key: str = "", ints: int = WIDE_INT, floats: float = WIDE_FLOAT) -> object:
    """``value`` at its widest JSON form (:data:`WIDE`, else ``ints`` and ``floats``), same type."""
    if key in WIDE:
        return WIDE[key]
    if isinstance(value, bool) or value is None:
        return value
    if isinstance(value, int):
        return ints
    if isinstance(value, float):
        return floats
    if isinstance(value, dict):
        return {k: widest(v, k, ints, floats) for k, v in value.items()}
    if isinstance(value, list):
        return [widest(v, "", ints, floats) for v in value]
    return value


@pytest.fixture
def kobot_status(backend, tmp_path) -> dict:
    """A STATUS body from a robot on the kobot backend: the real backend's report, an RLA agent
    RUNNING under a lease, a failing trace; every key a reply can carry."""
    from kobot_agent.agent import Agent
    from kobot_agent.config import load_config
    from kobot_agent.runtime import Runtime

    cfg = load_config(
        None,
        [
            ("hal.backend", "kobot"),
            *((f"hal.kobot.{k}", v) for k, v in flatten(kobot_settings("/dev/null", tmp_path)).items()),
            ("controller.method", "rla"),
            ("state.dir", str(tmp_path / "state")),
        ],
    )
    runtime = Runtime(backend, Agent(cfg), np.random.default_rng(1), cfg.agent.tick_s, speed=None)
    runtime.handle("START", {"lease_s": 3600.0})
    runtime.intensity = 0.5
    body = runtime.handle("STATUS", {"lease_s": 3600.0})
    assert {"mcu_port", "last_fault", "last_mcu_error", "serial", "camera"} <= set(body["hal"]), body
    body.update(last_save_ok=False, last_reward=-0.5, epsilon=0.5, link_rejected=0, ok=True, trace_error="")
    return body


def test_a_long_run_status_reply_on_the_kobot_backend_fits_a_datagram_whole(kobot_status) -> None:
    """30 days up, in a fault with every message at its longest: the whole STATUS fits, with room."""
    from kobot_agent.link.wire import KIND_REPLY, MAX_DATAGRAM, encode_frame

    body = widest(kobot_status, ints=LONG_RUN["int"], floats=LONG_RUN["float"])
    body["robot_id"] = LONG_RUN["robot_id"]
    frame = encode_frame(b"k" * 32, KIND_REPLY, LONG_RUN["sender"], 2**64 - 1, body, 2**64 - 1)
    print(f"a long run's STATUS reply: {len(frame)} of {MAX_DATAGRAM} bytes")
    assert len(frame) <= MAX_DATAGRAM - 200  # room for a few more fields


def test_the_widest_status_reply_on_the_kobot_backend_fits_a_datagram_whole(kobot_status) -> None:
    """Every value at its widest and 64-character robot and sender ids: still one datagram, whole
    (nothing ``shortened``); the margin is quoted in docs/link-protocol.md."""
    from kobot_agent.link.wire import KIND_REPLY, MAX_DATAGRAM, MAX_SENDER_LEN, encode_frame

    body = widest(kobot_status)
    body["robot_id"] = "r" * 64
    frame = encode_frame(b"k" * 32, KIND_REPLY, "s" * MAX_SENDER_LEN, 2**64 - 1, body, 2**64 - 1)
    print(f"the widest STATUS reply: {len(frame)} of {MAX_DATAGRAM} bytes")
    assert len(frame) <= MAX_DATAGRAM
