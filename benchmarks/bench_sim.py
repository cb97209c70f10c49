"""Simulator speed, side by side with the plain peer, and the cost per robot-tick vs swarm size.

    python benchmarks/bench_sim.py [--pairs 3] [--duration 100000] [--peer PATH]

1. The same workload (paper-static, 10 robots, ``--duration`` simulated seconds) as
   whole processes, alternating: the peer (``--peer``, default
   ``../shared/reference/refsim.py`` from the project root), then ``kobot-sim`` on the
   compiled kernel (``--set sim.kernel=compiled``, when ``pip install .`` built it), then
   ``kobot-sim`` in pure Python (``--set sim.kernel=python``), for
   BEECLUST and for RLA with the cyclical schedule, ``--pairs`` rounds each.  Prints each
   wall and CPU time (user + system) and the median of the per-round ratios peer / kobot-sim
   (above 1: kobot-sim is faster), by wall time and by CPU time.  Interleaving keeps the
   wall-time ratios fair under other load; the CPU-time ratios are steadier still.
2. The cost per robot-tick (CPU time in this process) at N = 10, 100 and 1000, the
   arena (and cue) scaled by sqrt(N / 10) to keep the paper's density, on each
   implementation.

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


def timed(cmd: list[str]) -> tuple[float, float]:
    """Wall time and CPU time (user + system) of one whole process (it must succeed)."""
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, cwd=ROOT)
    _, status, usage = os.wait4(proc.pid, 0)
    elapsed = time.perf_counter() - start
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise subprocess.CalledProcessError(proc.returncode, cmd)
    return elapsed, usage.ru_utime + usage.ru_stime


def kobot_sim(method: str, seed: str, duration: float, args: list[str], kernel: str) -> list[str]:
    """The ``kobot-sim`` command line of one run on ``kernel`` (sim.kernel)."""
    sim = [sys.executable, "-m", "sim_hal.cli", "--method", method, "--seed", seed, "--quiet"]
    return [*sim, "--duration", f"{duration:g}", *args, "--set", f"sim.kernel={kernel}"]


def side_by_side(peer: Path, pairs: int, duration: float, kernels: list[str]) -> None:
    """Peer and kobot-sim (each of ``kernels``) alternating: wall and CPU times, median ratios."""
    for name, (peer_args, sim_args) in WORKLOADS.items():
        method = name.split("-")[0]
        peer_t: list[tuple[float, float]] = []
        sim_t: dict[str, list[tuple[float, float]]] = {k: [] for k in kernels}
        for k in range(pairs):
            seed = str(k + 1)
            p = timed([sys.executable, str(peer), method, seed, f"{duration:g}", *peer_args])
            peer_t.append(p)
            line = f"  {name:12s} round {k + 1}: peer {p[0]:5.2f} s ({p[1]:5.2f} s CPU)"
            for kernel in kernels:
                s = timed(kobot_sim(method, seed, duration, sim_args, kernel))
                sim_t[kernel].append(s)
                line += f"; {kernel} {s[0]:5.2f} s ({s[1]:5.2f} s CPU), ratio {p[0] / s[0]:5.2f}"
            print(line)
        print(
            f"{name:12s} N=10 {duration:.0f} s: peer median {statistics.median(w for w, _ in peer_t):.2f} s "
            f"({statistics.median(c for _, c in peer_t):.2f} s CPU)"
        )
        for kernel in kernels:
            walls = statistics.median(p[0] / s[0] for p, s in zip(peer_t, sim_t[kernel], strict=True))
            cpus = statistics.median(p[1] / s[1] for p, s in zip(peer_t, sim_t[kernel], strict=True))
            runs = sim_t[kernel]
            print(
                f"{'':12s}   kobot-sim ({kernel}) median {statistics.median(w for w, _ in runs):.2f} s "
                f"({statistics.median(c for _, c in runs):.2f} s CPU): "
                f"median ratio peer / kobot-sim {walls:.2f} (by CPU time {cpus:.2f})"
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


def per_robot_tick(n: int, duration: float, seed: int, kernel: str) -> float:
    """CPU microseconds per robot-tick of one in-process run on ``kernel`` (sim.kernel)."""
    from sim_hal.scenario import load_scenario
    from sim_hal.swarm import Swarm

    scenario = load_scenario("paper-static", [*scaled(n, duration), ("sim.kernel", kernel)])
    swarm = Swarm(scenario, seed)
    cpu = time.process_time()
    swarm.run(scenario.duration)
    return (time.process_time() - cpu) / (swarm.ticks * n) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=3, help="interleaved peer / kobot-sim rounds per workload")
    ap.add_argument("--duration", type=float, default=100000.0, help="simulated seconds of each run")
    ap.add_argument("--peer", type=Path, default=PEER, help="the plain peer simulation (refsim.py)")
    ap.add_argument("--scaling-duration", type=float, default=1000.0, help="simulated s at N = 100, 1000")
    ap.add_argument("--repeats", type=int, default=3, help="runs per swarm size (median)")
    args = ap.parse_args()
    print(
        f"machine: {cpu_model()}, {os.cpu_count()} cores, {platform.machine()}, "
        f"Python {platform.python_version()}; load average (1, 5, 15 min) before: {load()}"
    )
    from sim_hal.kernel import available

    kernels = ["compiled", "python"] if available() else ["python"]
    if "compiled" not in kernels:
        print("the compiled kernel is not built (pip install . with gcc, python3-dev): timing Python only")
    if args.peer.is_file():
        side_by_side(args.peer, args.pairs, args.duration, kernels)
    else:
        print(f"peer {args.peer} not found: skipping the side-by-side timing (give its path with --peer)")
    for kernel in kernels:
        costs = {}
        for n in (10, 100, 1000):
            duration = args.scaling_duration * (10 if n == 10 else 1)
            runs = [per_robot_tick(n, duration, s, kernel) for s in range(1, args.repeats + 1)]
            costs[n] = statistics.median(runs)
            each = ", ".join(f"{c:.3f}" for c in runs)
            median = f"{costs[n]:6.3f} us CPU per robot-tick (median of {args.repeats}: {each})"
            print(f"{kernel:8s} N={n:5d}: {median}")
        print(f"{kernel:8s} ratio N=1000 / N=10: {costs[1000] / costs[10]:.2f}")
    print(f"load average after: {load()}")


if __name__ == "__main__":
    main()
