"""Profile ``kobot-agent --hal kobot`` against the emulated microcontroller, every thread.

    python benchmarks/profile_kobot_agent.py [--seconds 60] [--top 12] [--mcu emulator|firmware]
                                             [--code CHECKOUT] [--no-profile]

The agent runs as on a robot (real time, 0.512 s ticks, BEECLUST, camera off) in a child
process whose serial port is a pseudo-terminal served by the microcontroller in this process.
The child runs every thread under its own ``cProfile`` and prints, per thread, the CPU time
per agent tick (``time.thread_time``; the main thread's from the first tick on, without
start-up; measured without the profiler's overhead in a first run) and the functions with
the most own time.  A tick's budget is 512 ms; the figure to
watch is each thread's CPU per tick as a share of it.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
from pathlib import Path

CHILD = r"""
import cProfile, io, pstats, sys, threading, time
profile = sys.argv[1] == "1"
top = int(sys.argv[2])
argv = sys.argv[3:]
stats, cpu = {}, {}
orig = threading.Thread.run
def run(self):
    p = cProfile.Profile() if profile else None
    t0 = time.thread_time()
    if p: p.enable()
    try:
        orig(self)
    finally:
        if p:
            p.disable()
            stats[self.name] = p
        cpu[self.name] = time.thread_time() - t0
threading.Thread.run = run
from kobot_agent import cli
import kobot_agent.runtime as rt
ticks = {}
orig_run = rt.Runtime.run
def rrun(self, duration=None):
    t0 = time.thread_time()
    try:
        return orig_run(self, duration)
    finally:
        ticks["n"] = self.ticks
        cpu["main (tick loop)"] = time.thread_time() - t0
rt.Runtime.run = rrun
p = cProfile.Profile() if profile else None
if p: p.enable()
code = cli.main(argv)
if p:
    p.disable()
    stats["main"] = p
n = max(1, ticks.get("n", 1))
print(f"ticks {n}")
for name, c in cpu.items():
    print(f"thread {name}: {1e3 * c / n:.3f} ms CPU per tick ({100 * c / n / 0.512:.2f} % of 512 ms)")
for name, prof in stats.items():
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(top)
    body = out.getvalue()
    print(f"==== {name}")
    print(body[body.find("ncalls"):].rstrip())
sys.exit(code)
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--top", type=int, default=12)
    ap.add_argument("--mcu", choices=("emulator", "firmware"), default="emulator")
    ap.add_argument("--code", help="profile the host code of another checkout (e.g. an older commit)")
    ap.add_argument("--no-profile", action="store_true", help="only the CPU figures, without cProfile")
    args = ap.parse_args()
    if args.mcu == "firmware":
        from sim_hal.hil.firmware import FirmwareMcu as Mcu
    else:
        from hal.kobot.mcu_emulator import McuEmulator as Mcu
    from hal.kobot.mcu_emulator import SensorValues

    counts = [0]

    def sensors() -> SensorValues:
        counts[0] += 3
        return SensorValues((60, 70, 50, 65), counts[0], counts[0])

    root = Path(args.code).resolve() if args.code else Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}")
    for profile in ("0",) if args.no_profile else ("0", "1"):
        with Mcu(sensors) as mcu:
            agent = ["--hal", "kobot", "--duration", str(args.seconds), "--log-level", "WARNING"]
            for kv in (
                f"hal.kobot.serial.port={mcu.path}",
                "hal.kobot.camera.enabled=false",
                "hal.kobot.odometry.ticks_per_rev=1440",
                "hal.kobot.floor.floor=[61,74,52,68]",
                "hal.kobot.floor.bright=[931,902,957,944]",
                "agent.status_every_s=1000000",
            ):
                agent += ["--set", kv]
            cmd = [sys.executable, "-c", CHILD, profile, str(args.top), *agent]
            timeout = args.seconds + 60
            proc = subprocess.run(cmd, env=env, cwd=root, capture_output=True, text=True, timeout=timeout)
        print("-- with cProfile" if profile == "1" else "-- CPU without the profiler")
        print(proc.stdout.rstrip())
        if proc.returncode != 0:
            print(proc.stderr, file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
