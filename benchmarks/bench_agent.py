"""The agent's own costs: tick-loop time excluding the HAL, and resident memory over a simulated day.

    python benchmarks/bench_agent.py [--ticks 200000] [--repeats 5]

1. The runtime ticking an RLA agent against a backend that does nothing (a
   fixed frame, a no-op drive), with the UDP link open on 127.0.0.1 and the
   state store in a temporary folder: wall time per tick (median of repeats).
2. ``kobot-agent --hal sim --speed max`` for 86400 simulated seconds as a
   subprocess: peak resident memory (VmHWM) and the RSS at the end.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hal.frames import CLEAR, DARK_FLOOR, Pose, SensorFrame
from kobot_agent.agent import Agent
from kobot_agent.config import load_config
from kobot_agent.link import LinkServer
from kobot_agent.runtime import Runtime
from kobot_agent.store import StateStore


class NullBackend:
    """A HAL that costs nothing: the same frame every tick, with the clock moving."""

    def __init__(self) -> None:
        self.t = 0.0

    def read(self) -> SensorFrame:
        self.t += 0.512
        return SensorFrame(self.t, DARK_FLOOR, 0.0, CLEAR, (), Pose(0.0, 0.0, 0.0))

    def drive(self, command: object) -> None:
        pass

    def stop(self) -> None:
        pass

    def close(self) -> None:
        pass


def tick_cost(ticks: int) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = load_config(None, [("controller.method", "rla"), ("state.dir", tmp)])
        agent = Agent(cfg)
        link = LinkServer("127.0.0.1", 0, b"k" * 32, lambda c, a: {}, robot_id="bench")
        runtime = Runtime(
            NullBackend(),
            agent,
            np.random.default_rng(0),
            0.512,
            speed=None,
            status_every_s=1e12,
            store=StateStore(tmp),
            link=link,
        )
        start = time.perf_counter()
        runtime.run(duration=ticks * 0.512 - 0.1)
        took = time.perf_counter() - start
        link.close()
        return took / runtime.ticks


def memory_over_a_day() -> tuple[int, int, float]:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            sys.executable,
            "-m",
            "kobot_agent.cli",
            "--hal",
            "sim",
            "--speed",
            "max",
            "--duration",
            "86400",
            "--set",
            "controller.method=rla",
            "--set",
            f"state.dir={tmp}",
            "--set",
            "agent.status_every_s=1e9",
        ]
        start = time.perf_counter()
        proc = subprocess.Popen(cmd, stderr=subprocess.DEVNULL)
        rss = 0
        peak = 0
        while proc.poll() is None:
            try:
                fields = dict(
                    line.split(":", 1) for line in Path(f"/proc/{proc.pid}/status").read_text().splitlines()
                )
                rss = int(fields["VmRSS"].split()[0])
                peak = max(peak, int(fields["VmHWM"].split()[0]))
            except (OSError, KeyError, ValueError):
                pass
            time.sleep(0.05)
        if proc.returncode != 0:
            raise SystemExit(f"the agent exited {proc.returncode}: {' '.join(cmd)}")
        return peak, rss, time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=200_000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, Python {platform.python_version()}")
    costs = [tick_cost(args.ticks) * 1e6 for _ in range(args.repeats)]
    print(
        f"tick loop without the HAL: median {statistics.median(costs):.1f} us per tick "
        f"(runs {', '.join(f'{c:.1f}' for c in costs)}; target < 1000 us)"
    )
    peak, rss, wall = memory_over_a_day()
    print(
        f"sim HAL, 86400 simulated s at max speed ({wall:.1f} s wall): peak RSS {peak / 1024:.1f} MB, "
        f"at the end {rss / 1024:.1f} MB (target < 100 MB)"
    )


if __name__ == "__main__":
    main()
