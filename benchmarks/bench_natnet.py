"""The NatNet stream's cost: encoding and sending one frame, and the CPU it takes at a camera's rate.

    python benchmarks/bench_natnet.py [--frames 5000] [--seconds 5] [--bodies 20]

1. ``NatNetStreamer.publish`` per frame (validation, jitter and dropout draws, encoding, the
   ``sendto``), timed call by call for ``--frames`` frames to a receiver on 127.0.0.1 in another
   process, for NatNet 3.1 and 4.1, noise-free and with jitter and dropout; beside it a bare
   ``sendto`` of a datagram of the same size, so encoding = publish - send.
2. A paced loop like the world server's (sleep to the next period, publish) at 120 and 240 Hz
   for ``--seconds``: this process's CPU time over wall time, the fraction of one core it takes,
   and how many frames the receiver counted.

The load average is printed before and after: the build machine is shared.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import socket
import statistics
import subprocess
import sys
import time

import numpy as np

from sim_hal.mocap import MocapBody, NatNetStreamer

_RECEIVER = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
s.settimeout(1.0)
count = 0
try:
    while True:
        s.recv(1 << 16)
        count += 1
except TimeoutError:
    pass
print(count, flush=True)
"""


class Receiver:
    """A subprocess that counts datagrams until a second passes without one."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", _RECEIVER], stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None
        self.port = int(self.proc.stdout.readline())

    def count(self) -> int:
        out, _ = self.proc.communicate(timeout=30)
        return int(out.split()[-1])


def swarm(n: int, seed: int = 1) -> list[MocapBody]:
    rng = np.random.default_rng(seed)
    return [
        MocapBody(i + 1, float(x), float(y), float(t), True)
        for i, (x, y, t) in enumerate(
            zip(rng.uniform(0, 4, n), rng.uniform(0, 3, n), rng.uniform(-math.pi, math.pi, n), strict=True)
        )
    ]


def per_frame(version: str, noisy: bool, bodies: list[MocapBody], frames: int) -> tuple[float, float, float]:
    """Median and 90th percentile of publish() (us), and the median bare sendto of its size (us)."""
    receiver = Receiver()
    settings = {"noise_m": 0.002, "dropout": 0.05, "seed": 1} if noisy else {}
    with NatNetStreamer(f"natnet://127.0.0.1:{receiver.port}", version=version, **settings) as s:
        times = []
        for k in range(frames):
            start = time.perf_counter_ns()
            s.publish(k / 120.0, bodies)
            times.append(time.perf_counter_ns() - start)
        size = s.stats()["bytes_sent"] // s.stats()["frames_sent"]
    packet = bytes(size)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.setblocking(False)
        sends = []
        for _ in range(frames):
            start = time.perf_counter_ns()
            raw.sendto(packet, ("127.0.0.1", receiver.port))
            sends.append(time.perf_counter_ns() - start)
    receiver.count()
    times.sort()
    return statistics.median(times) / 1e3, times[int(0.9 * len(times))] / 1e3, statistics.median(sends) / 1e3


def paced(rate: float, seconds: float, bodies: list[MocapBody]) -> tuple[float, int, int]:
    """CPU fraction of one core of a paced publishing loop, frames sent, frames received."""
    receiver = Receiver()
    with NatNetStreamer(f"natnet://127.0.0.1:{receiver.port}") as s:
        frames = int(rate * seconds)
        cpu0, wall0 = time.process_time(), time.monotonic()
        for k in range(frames):
            delay = wall0 + k / rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            s.publish(k / rate, bodies)
        cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
        sent = s.stats()["frames_sent"]
    return cpu / wall, sent, receiver.count()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--frames", type=int, default=5000)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--bodies", type=int, default=20)
    args = parser.parse_args()
    bodies = swarm(args.bodies)
    print(
        f"# {platform.machine()}, {platform.processor() or platform.platform()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, numpy {np.__version__}"
    )
    print(f"# load average before: {', '.join(f'{v:.2f}' for v in os.getloadavg())}")
    print(f"\n{args.bodies} bodies, {args.frames} frames each (us per frame)")
    print(
        "| NatNet | jitter + dropout | publish median | publish p90 | bare sendto | encoding (difference) |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for version in ("3.1", "4.1"):
        for noisy in (False, True):
            median, p90, send = per_frame(version, noisy, bodies, args.frames)
            noise = "yes" if noisy else "no"
            print(f"| {version} | {noise} | {median:.1f} | {p90:.1f} | {send:.1f} | {median - send:.1f} |")
    print(f"\npaced like the world server, NatNet 4.1, {args.bodies} bodies, {args.seconds:g} s each")
    print("| rate | CPU of one core | frames sent | frames received |")
    print("| --- | --- | --- | --- |")
    for rate in (120.0, 240.0):
        fraction, sent, received = paced(rate, args.seconds, bodies)
        print(f"| {rate:g} Hz | {100 * fraction:.2f} % | {sent} | {received} |")
    print(f"\n# load average after: {', '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
