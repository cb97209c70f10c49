"""Simulator speed: real-time factor of the paper run and the cost per robot-tick vs swarm size.

    python benchmarks/bench_sim.py [--repeats 5] [--duration 100000]

1. paper-static, 10 robots, BEECLUST (and RLA) for ``--duration`` simulated
   seconds: wall time and simulated seconds per wall second (median of repeats).
2. cost per robot-tick at N = 10, 100, 1000, the arena (and cue) scaled with
   sqrt(N / 10) to keep the paper's density, over the same simulated time.
Runs on one core, one run at a time.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import time

from sim_hal.scenario import load_scenario
from sim_hal.swarm import Swarm


def timed_run(overrides: list[tuple[str, object]], seed: int) -> tuple[float, float, int]:
    """(wall s, CPU s of this process, robot-ticks) of one run."""
    scenario = load_scenario("paper-static", overrides)
    swarm = Swarm(scenario, seed)
    start, cpu = time.perf_counter(), time.process_time()
    swarm.run(scenario.duration)
    return time.perf_counter() - start, time.process_time() - cpu, swarm.ticks * scenario.robots


def scaled(n: int, duration: float) -> list[tuple[str, object]]:
    k = math.sqrt(n / 10)
    return [
        ("robots", n),
        ("duration", duration),
        ("arena.width", 2.82 * k),
        ("arena.height", 5.65 * k),
        ("cue.x", 1.41 * k),
        ("cue.y", 1.41 * k),
        ("cue.radius", 1.0 * k),
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=100000.0)
    ap.add_argument("--scaling-duration", type=float, default=1000.0)
    args = ap.parse_args()
    load = os.getloadavg()[0]
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"load average {load:.2f} at start (CPU time is less disturbed by other load than wall time)"
    )
    medians = {}
    for method in ("beeclust", "rla"):
        runs = [
            timed_run([("duration", args.duration), ("controller.method", method)], s)
            for s in range(1, args.repeats + 1)
        ]
        wall = statistics.median(r[0] for r in runs)
        cpu = medians[method] = statistics.median(r[1] for r in runs)
        each = ", ".join(f"{r[1]:.2f}" for r in runs)
        print(
            f"paper-static {method:8s} N=10 {args.duration:.0f} s: median {wall:6.2f} s wall, "
            f"{cpu:6.2f} s CPU ({args.duration / cpu:6.0f} x real time by CPU; CPU per run {each})"
        )
    print(f"RLA / BEECLUST cost: {medians['rla'] / medians['beeclust']:.2f}")
    costs = {}
    for n in (10, 100, 1000):
        reps = args.repeats if n < 1000 else min(3, args.repeats)
        per = []
        for s in range(1, reps + 1):
            _, cpu, robot_ticks = timed_run(scaled(n, args.scaling_duration * (10 if n == 10 else 1)), s)
            per.append(cpu / robot_ticks * 1e6)
        costs[n] = statistics.median(per)
        print(f"N={n:5d}: {costs[n]:6.2f} us CPU per robot-tick (median of {reps})")
    print(f"ratio N=1000 / N=10: {costs[1000] / costs[10]:.2f}")


if __name__ == "__main__":
    main()
