"""Simulator speed, side by side with the plain peer, and the cost per robot-tick vs swarm size.

    python benchmarks/bench_sim.py [--pairs 3] [--duration 100000] [--peer PATH]

1. The same workload (paper-static, 10 robots, ``--duration`` simulated seconds) as
   whole processes, alternating: the peer (``--peer``, default
   ``../shared/reference/refsim.py`` from the project root) then ``kobot-sim``, for
   BEECLUST and for RLA with the cyclical schedule, ``--pairs`` pairs each.  Prints
   each time and the median of the per-pair ratios peer / kobot-sim (above 1:
   kobot-sim is faster).  Interleaving keeps the ratio fair under other load.
2. The cost per robot-tick (CPU time in this process) at N = 10, 100 and 1000, the
   arena (and cue) scaled by sqrt(N / 10) to keep the paper's density.

The machine (CPU model, cores) and its load average before and after are printed too.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PEER = ROOT / ".." / "shared" / "reference" / "refsim.py"
WORKLOADS = {"beeclust": ([], []), "rla-cyclical": (["--schedule", "cyclical"], ["--schedule", "cyclical"])}


def cpu_model() -> str:
    """The CPU's model name (Linux), else what platform says."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def wall(cmd: list[str]) -> float:
    """Wall time of one whole process (it must succeed)."""
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, cwd=ROOT)
    return time.perf_counter() - start


def side_by_side(peer: Path, pairs: int, duration: float) -> None:
    for name, (peer_args, sim_args) in WORKLOADS.items():
        method = name.split("-")[0]
        ratios, peer_s, sim_s = [], [], []
        for k in range(pairs):
            seed = str(k + 1)
            p = wall([sys.executable, str(peer), method, seed, f"{duration:g}", *peer_args])
            sim = [sys.executable, "-m", "sim_hal.cli", "--method", method, "--seed", seed, "--quiet"]
            s = wall([*sim, "--duration", f"{duration:g}", *sim_args])
            peer_s.append(p)
            sim_s.append(s)
            ratios.append(p / s)
            print(f"  {name:12s} pair {k + 1}: peer {p:6.2f} s, kobot-sim {s:6.2f} s, ratio {p / s:5.2f}")
        print(
            f"{name:12s} N=10 {duration:.0f} s: peer median {statistics.median(peer_s):.2f} s, "
            f"kobot-sim median {statistics.median(sim_s):.2f} s, "
            f"median ratio peer / kobot-sim {statistics.median(ratios):.2f}"
        )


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


def per_robot_tick(n: int, duration: float, seed: int) -> float:
    """CPU microseconds per robot-tick of one in-process run."""
    from sim_hal.scenario import load_scenario
    from sim_hal.swarm import Swarm

    scenario = load_scenario("paper-static", scaled(n, duration))
    swarm = Swarm(scenario, seed)
    cpu = time.process_time()
    swarm.run(scenario.duration)
    return (time.process_time() - cpu) / (swarm.ticks * n) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=3, help="interleaved peer / kobot-sim pairs per workload")
    ap.add_argument("--duration", type=float, default=100000.0, help="simulated seconds of each run")
    ap.add_argument("--peer", type=Path, default=PEER, help="the plain peer simulation (refsim.py)")
    ap.add_argument("--scaling-duration", type=float, default=1000.0, help="simulated s at N = 100, 1000")
    ap.add_argument("--repeats", type=int, default=3, help="runs per swarm size (median)")
    args = ap.parse_args()
    print(
        f"machine: {cpu_model()}, {os.cpu_count()} cores, {platform.machine()}, "
        f"Python {platform.python_version()}; load average (1, 5, 15 min) before: {load()}"
    )
    if args.peer.is_file():
        side_by_side(args.peer, args.pairs, args.duration)
    else:
        print(f"peer {args.peer} not found: skipping the side-by-side timing (give its path with --peer)")
    costs = {}
    for n in (10, 100, 1000):
        duration = args.scaling_duration * (10 if n == 10 else 1)
        runs = [per_robot_tick(n, duration, s) for s in range(1, args.repeats + 1)]
        costs[n] = statistics.median(runs)
        each = ", ".join(f"{c:.2f}" for c in runs)
        print(f"N={n:5d}: {costs[n]:5.2f} us CPU per robot-tick (median of {args.repeats}: {each})")
    print(f"ratio N=1000 / N=10: {costs[1000] / costs[10]:.2f}")
    print(f"load average after: {load()}")


if __name__ == "__main__":
    main()
