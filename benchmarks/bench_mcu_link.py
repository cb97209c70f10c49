"""How often the host's WHEELS frames reach the microcontroller, and the deadman's margin.

    python benchmarks/bench_mcu_link.py [--seconds 60] [--mcu emulator|firmware] [--code CHECKOUT]

The host side runs as it does on a robot: ``McuLink`` in its own process (a child process
renewing a 100 mm/s target every 0.512 s, like the agent's tick), talking over a real
pseudo-terminal to the microcontroller in this process (the Python emulator or the compiled
firmware core).  The microcontroller timestamps every WHEELS frame it applies; the figures
are the intervals between them (p50, p99, max) and the deadman's margin: how long the MCU
would go without a command if the two frames after any one were lost, i.e. the sum of three
consecutive intervals (its p99 and its maximum), against the 300 ms deadman
(docs/mcu-protocol.md §8).  ``--code`` runs the host side of another checkout, so an older
commit can be measured the same way.
"""

from __future__ import annotations

import argparse
import itertools
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

HOST = """
import sys, time
from hal.kobot.mcu import McuLink, McuLinkConfig
link = McuLink(McuLinkConfig(port=sys.argv[1]))
link.start(timeout=5.0)
end = time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    link.set_wheels(100, 100)
    time.sleep(0.512)
link.close()
"""


def percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="how long the host drives (default 60)")
    ap.add_argument("--mcu", choices=("emulator", "firmware"), default="emulator")
    ap.add_argument("--code", help="run the host code of another checkout (e.g. an older commit)")
    args = ap.parse_args()
    times: list[float] = []
    lock = threading.Lock()

    def on_wheels(left: int, right: int) -> None:
        if (left, right) == (100, 100):
            with lock:
                times.append(time.monotonic())

    if args.mcu == "firmware":
        from sim_hal.hil.firmware import FirmwareMcu

        mcu = FirmwareMcu(on_wheels=on_wheels)
    else:
        from hal.kobot.mcu_emulator import McuEmulator

        mcu = McuEmulator(on_wheels=on_wheels)
    root = Path(args.code).resolve() if args.code else Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    with mcu, tempfile.TemporaryDirectory():
        host = [sys.executable, "-c", HOST, mcu.path, str(args.seconds)]
        subprocess.run(host, check=True, env=env, cwd=root, timeout=args.seconds + 30)
    with lock:
        gaps = [b - a for a, b in itertools.pairwise(times)]
    if len(gaps) < 10:
        print("too few WHEELS frames arrived", file=sys.stderr)
        return 1
    threes = [sum(gaps[i : i + 3]) for i in range(len(gaps) - 2)]
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}")
    print(f"mcu: {args.mcu}, {len(times)} WHEELS frames over {args.seconds:.0f} s")
    print(
        f"interval: p50 {1e3 * percentile(gaps, 0.5):.1f} ms, p99 {1e3 * percentile(gaps, 0.99):.1f} ms, "
        f"max {1e3 * max(gaps):.1f} ms"
    )
    p99, worst = 1e3 * percentile(threes, 0.99), 1e3 * max(threes)
    print(
        f"two frames lost in a row: silence p99 {p99:.1f} ms (deadman margin {300 - p99:.1f} ms), "
        f"longest {worst:.1f} ms (margin {300 - worst:.1f} ms)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
