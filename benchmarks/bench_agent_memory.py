"""Peak memory and task count of kobot-agent on the kobot backend: what sizes the unit's limits.

The real agent (``python -m kobot_agent.cli``, as systemd starts it) runs with ``hal.backend:
kobot`` against the emulated microcontroller on a pseudo-terminal (reports every 20 ms, as the
firmware sends them), its camera replaying a video of rendered ArUco markers at 30 fps (so
OpenCV detects and solves a pose on every frame), RLA learning and saving, the link enabled.
Every 0.2 s this samples ``/proc/PID/status`` (VmRSS, VmHWM: the peak resident set, Threads)
and ends with SIGTERM.  ``deploy/kobot-agent.service``'s ``MemoryMax=`` and ``TasksMax=`` are
set from these figures with headroom (docs/deploy.md).

    python benchmarks/bench_agent_memory.py [--seconds 120] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hal.kobot.backend import nominal_matrix  # noqa: E402
from hal.kobot.mcu_emulator import McuEmulator, SensorValues  # noqa: E402
from sim_hal.camera_render import CameraPose, Marker, PinholeRenderer  # noqa: E402
from sim_hal.hil.devices import BRIGHT_RAW, FLOOR_RAW, MARKER_EDGE_M, MOUNT, TICKS_PER_REV  # noqa: E402

SIZE = (320, 240)
FPS = 30


def write_video(path: Path, seconds: float) -> None:
    """A robot turning slowly in a ring of six markers 0.2-0.5 m away, as an MJPG AVI."""
    import cv2

    renderer = PinholeRenderer(nominal_matrix(SIZE), SIZE)
    markers = []
    for i in range(6):
        a, r = i * math.pi / 3, 0.25 + 0.05 * i
        markers.append(Marker(i, r * math.cos(a), r * math.sin(a), MOUNT.z, a + math.pi, MARKER_EDGE_M))
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, SIZE, False)
    frames = int(seconds * FPS)
    for n in range(frames):
        pose = CameraPose(0.0, 0.0, 2 * math.pi * n / (FPS * 12), MOUNT.z)
        writer.write(renderer.render(pose, markers))
    writer.release()


class Robot:
    """The emulated MCU's world: fixed floor readings, encoders that follow the wheel speeds."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.left = self.right = 0
        self.counts = [0.0, 0.0]
        self.t = time.monotonic()

    def on_wheels(self, left: int, right: int) -> None:
        with self.lock:
            self._advance()
            self.left, self.right = left, right

    def _advance(self) -> None:
        now = time.monotonic()
        ticks_per_mm = TICKS_PER_REV / (2 * math.pi * 19.0)
        self.counts[0] += self.left * (now - self.t) * ticks_per_mm
        self.counts[1] += self.right * (now - self.t) * ticks_per_mm
        self.t = now

    def sensors(self) -> SensorValues:
        with self.lock:
            self._advance()
            wrap = lambda c: (int(c) + 2**31) % 2**32 - 2**31  # noqa: E731
            floor = tuple(int(v) for v in FLOOR_RAW)
            return SensorValues(floor, wrap(self.counts[0]), wrap(self.counts[1]))


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def status(pid: int) -> dict[str, int]:
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM", "Threads"):
            out[key] = int(value.split()[0])
    return out


def run(seconds: float) -> dict[str, float]:
    with tempfile.TemporaryDirectory(prefix="kobot-mem-") as tmp:
        tmp_path = Path(tmp)
        video = tmp_path / "markers.avi"
        write_video(video, seconds + 5)
        key = tmp_path / "fleet.key"
        key.write_bytes(os.urandom(32))
        key.chmod(0o600)
        robot = Robot()
        with McuEmulator(robot.sensors, robot.on_wheels) as emu:
            config = {
                "agent": {"status_every_s": 10},
                "controller": {"method": "rla"},
                "hal": {
                    "backend": "kobot",
                    "kobot": {
                        "serial": {"port": emu.path},
                        "camera": {"source": str(video), "size": list(SIZE), "fps": FPS},
                        "landmarks": {"marker_length_m": MARKER_EDGE_M},
                        "odometry": {"ticks_per_rev": TICKS_PER_REV},
                        "floor": {"floor": list(FLOOR_RAW), "bright": list(BRIGHT_RAW)},
                    },
                },
                "link": {"enabled": True, "bind": "127.0.0.1", "port": free_port(), "key_file": str(key)},
                "state": {"dir": str(tmp_path / "state"), "save_every_s": 1.0},
            }
            (tmp_path / "config.yaml").write_text(yaml.safe_dump(config))
            argv = [sys.executable, "-m", "kobot_agent.cli", "--config", str(tmp_path / "config.yaml")]
            log = open(tmp_path / "agent.log", "w")  # noqa: SIM115
            proc = subprocess.Popen(argv, stderr=log, cwd=ROOT)
            peak_rss = peak_threads = 0
            try:
                deadline = time.monotonic() + seconds
                while time.monotonic() < deadline and proc.poll() is None:
                    s = status(proc.pid)
                    peak_rss, peak_threads = max(peak_rss, s["VmHWM"]), max(peak_threads, s["Threads"])
                    time.sleep(0.2)
                if proc.poll() is not None:
                    raise SystemExit(
                        f"the agent exited {proc.returncode}:\n{(tmp_path / 'agent.log').read_text()}"
                    )
                final = status(proc.pid)
                proc.send_signal(signal.SIGTERM)
                code = proc.wait(10)
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
                log.close()
            text = (tmp_path / "agent.log").read_text()
            frames = [line for line in text.splitlines() if "cam_frames=" in line]
    return {
        "seconds": seconds,
        "peak_rss_mb": round(max(peak_rss, final["VmHWM"]) / 1024, 1),
        "final_rss_mb": round(final["VmRSS"] / 1024, 1),
        "peak_threads": peak_threads,
        "exit": code,
        "last_status": frames[-1].split(" status ", 1)[-1] if frames else "",
        "cpus": os.cpu_count() or 0,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=120.0)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    result = run(args.seconds)
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:>14}: {v}")


if __name__ == "__main__":
    main()
