"""The world server's speed: protocol overhead per robot-tick, lock-step rates, real-time speeds.

    python benchmarks/bench_world.py [--agents 10 50] [--lockstep-s 1000] [--speeds 5 10 20 40 80]
                                     [--realtime-wall-s 8] [--skip-codec] [--skip-lockstep] [--skip-realtime]

1. The codec: CPU time per robot-tick to encode and decode one FRAME and one COMMAND (real
   frames of a 10-robot paper-static run), in this process.
2. The protocol's overhead per robot-tick: a lock-step world whose N robots are minimal
   responder processes (join, answer every frame with a stop: no controller, no runtime), for
   N = 1 and 10, against the same world stepped in-process with the same stops; the difference
   per robot-tick is what the round trip costs (sockets, scheduling, codec).
3. The maximum lock-step rate with real ``kobot-agent --hal sim`` processes (RLA, paper-static)
   for each ``--agents`` count: ticks per wall second and times real time.
4. Real time with 10 agents at each ``--speeds`` factor for ``--realtime-wall-s`` seconds of wall
   time: late commands per robot-tick, overruns, the largest step lag and the speed achieved.
   The sustainable speed is the highest with no overrun and under 1 % late commands.

``--reproduce S`` instead runs the acceptance check of issue 22: 10 RLA agents in lock-step over S
simulated seconds, twice, and kobot-sim for the same ``--seed``, and says whether the NAS series
and every robot's learning state (Q-table, epoch: its action count) are the same.

The machine (CPU, cores) and its load average before and after are printed: the figures are
only as quiet as the machine was.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hal.commands import STOP  # noqa: E402
from sim_hal.scenario import load_scenario  # noqa: E402
from sim_hal.serve import wire  # noqa: E402
from sim_hal.swarm import Swarm  # noqa: E402

BIN = Path(sys.executable).parent
RESPONDER = """
import sys
from hal.commands import STOP
from sim_hal.serve.client import WorldClient, WorldGone
c = WorldClient(sys.argv[1], kind="agent", robot_id=sys.argv[2], tick_s=0.512,
                body={"radius": 0.06, "max_speed": 0.14, "max_turn_rate": 6.283185307179586})
tick = -1
try:
    while True:
        tick = c.next_frame(tick).tick
        c.send(tick, STOP)
except WorldGone:
    pass
"""


def load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def tool(name: str) -> list[str]:
    script = BIN / name
    modules = {"kobot-sim": "sim_hal.cli", "kobot-agent": "kobot_agent.cli"}
    return [str(script)] if script.exists() else [sys.executable, "-m", modules[name]]


def codec() -> None:
    sc = load_scenario("paper-static", [("robots", 10)])
    swarm = Swarm(sc, 1)
    frames = []
    for _ in range(200):
        frames += [swarm.senses.frame(i, swarm.t) for i in range(10)]
        swarm.step()
    start = time.process_time()
    rounds = 5
    for _ in range(rounds):
        for k, f in enumerate(frames):
            wire.decode_frame(wire.encode_frame(k, f)[6:])
            wire.decode_command(wire.encode_command(k, STOP)[6:])
    per = (time.process_time() - start) / (rounds * len(frames))
    print(f"codec: {per * 1e6:.1f} us CPU per robot-tick (encode + decode of a FRAME and a COMMAND)")


class World:
    """``kobot-sim serve`` in a process; its URL from the listening event."""

    def __init__(self, *args: str) -> None:
        cmd = [*tool("kobot-sim"), "serve", "--listen", "127.0.0.1:0", "--json", "--quiet", *args]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        assert self.proc.stdout is not None
        first = json.loads(self.proc.stdout.readline())
        self.url = first["url"]

    def summary(self, timeout: float) -> dict[str, Any]:
        assert self.proc.stdout is not None
        out, _ = self.proc.communicate(timeout=timeout)
        return json.loads(out.strip().splitlines()[-1])


def run_world(world_args: list[str], robots: list[list[str]], timeout: float) -> dict[str, Any]:
    """A world with these robot processes (their command lines, {url} filled in): its summary."""
    world = World(*world_args)
    procs = [
        subprocess.Popen(
            [a.replace("{url}", world.url) for a in cmd], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        for cmd in robots
    ]
    try:
        return world.summary(timeout)
    finally:
        for p in procs:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()


def overhead(duration: float) -> None:
    for n in (1, 10):
        robots = [[sys.executable, "-c", RESPONDER, "{url}", f"r{k}"] for k in range(n)]
        args = ["--robots", str(n), "--method", "beeclust", "--duration", str(duration)]
        s = run_world(args, robots, 600)
        wall_per_tick = 1.0 / (s["achieved_speed"] / 0.512)
        sc = load_scenario("paper-static", [("robots", n), ("controller.method", "beeclust")])
        swarm = Swarm(sc, 1, external=tuple(range(n)))
        stops = dict.fromkeys(range(n), STOP)
        start = time.perf_counter()
        ticks = 2000
        for _ in range(ticks):
            for i in range(n):  # what the server senses and sends per tick, without the sockets
                wire.encode_frame(swarm.ticks, swarm.senses.frame(i, swarm.t))
            swarm.step(stops)
        inproc = (time.perf_counter() - start) / ticks
        extra = (wall_per_tick - inproc) / n
        print(
            f"overhead N={n:>2}: lock-step {1 / wall_per_tick:7.0f} ticks/s with responder processes, "
            f"{1 / inproc:8.0f} ticks/s in-process: {extra * 1e6:6.0f} us wall per robot-tick "
            "for the round trip"
        )


def lockstep(counts: list[int], duration: float, tmp: Path) -> None:
    for n in counts:
        config = tmp / f"agent-{n}.yaml"
        args = ["--robots", str(n), "--method", "rla"]
        config.write_text(subprocess.run([*tool("kobot-sim"), "serve", *args, "--print-agent-config"],
                                         capture_output=True, text=True, check=True).stdout)  # fmt: skip
        robots = [
            [*tool("kobot-agent"), "--config", str(config), "--speed", "max", "--log-level", "WARNING",
             "--set", "hal.sim.world={url}", "--set", f"robot.id=r{k}", "--set", f"state.dir={tmp}/s{n}-{k}"]
            for k in range(n)
        ]  # fmt: skip
        start_load = load()
        s = run_world([*args, "--duration", str(duration)], robots, 3600)
        ticks_s = s["achieved_speed"] / 0.512
        print(
            f"lock-step {n:>3} agents (RLA, {duration:.0f} s simulated): {ticks_s:6.0f} ticks/s = "
            f"{s['achieved_speed']:6.1f} x real time, {ticks_s * n:7.0f} robot-ticks/s "
            f"(load {start_load} -> {load()})"
        )


def realtime(speeds: list[float], wall_s: float, tmp: Path) -> None:
    n = 10
    config = tmp / "agent-rt.yaml"
    args = ["--robots", str(n), "--method", "rla"]
    config.write_text(subprocess.run([*tool("kobot-sim"), "serve", *args, "--print-agent-config"],
                                     capture_output=True, text=True, check=True).stdout)  # fmt: skip
    for speed in speeds:
        robots = [
            [*tool("kobot-agent"), "--config", str(config), "--speed", "max", "--log-level", "WARNING",
             "--set", "hal.sim.world={url}", "--set", f"robot.id=r{k}",
             "--set", f"state.dir={tmp}/rt{speed}-{k}"]
            for k in range(n)
        ]  # fmt: skip
        duration = speed * wall_s
        start_load = load()
        s = run_world([*args, "--speed", str(speed), "--duration", str(duration)], robots, wall_s * 3 + 120)
        robot_ticks = s["ticks"] * n
        late = s["late_commands"]
        share = 100 * late / robot_ticks
        lag = s["max_step_lag_s"] * 1000
        print(
            f"real time x{speed:<5g} 10 agents: {late:5d} late commands ({share:5.2f} % of {robot_ticks} "
            f"robot-ticks), {s['overruns']} overruns, max step lag {lag:6.1f} ms "
            f"(tick {512 / speed:5.1f} ms), "
            f"achieved x{s['achieved_speed']:.1f} (load {start_load} -> {load()})"
        )


def reproduce(duration: float, seed: int, n: int, tmp: Path) -> None:
    """Lock-step, n RLA agents, twice, and kobot-sim, same seed: NAS series and learning states."""
    args = ["--robots", str(n), "--method", "rla", "--seed", str(seed)]
    config = tmp / "agent-repro.yaml"
    config.write_text(subprocess.run([*tool("kobot-sim"), "serve", *args, "--print-agent-config"],
                                     capture_output=True, text=True, check=True).stdout)  # fmt: skip
    runs = []
    for run in (1, 2):
        out = tmp / f"repro{run}"
        robots = [
            [*tool("kobot-agent"), "--config", str(config), "--speed", "max", "--log-level", "WARNING",
             "--set", "hal.sim.world={url}", "--set", f"robot.id=r{k}", "--set", f"state.dir={out}/r{k}"]
            for k in range(n)
        ]  # fmt: skip
        start_load = load()
        s = run_world([*args, "--duration", str(duration), "--out", str(out / "truth")], robots, 7200)
        states = {
            s["id_map"][f"r{k}"]: json.loads((out / f"r{k}" / "state.json").read_text())["payload"]
            for k in range(n)
        }
        runs.append(((out / "truth" / "nas.csv").read_text(), states))
        print(
            f"reproduce run {run}: {n} agents, {duration:.0f} s, seed {seed}: {s['ticks']} ticks, "
            f"{s['achieved_speed']:.1f} x real time, {s['wall_seconds']:.0f} s wall, "
            f"nas_steady {s['nas_steady']}, nas_tail_mean {s['nas_tail_mean']}, late {s['late_commands']} "
            f"(load {start_load} -> {load()})"
        )
    ref = tmp / "repro-ref"
    subprocess.run([*tool("kobot-sim"), *args, "--duration", str(duration), "--out", str(ref), "--quiet"],
                   check=True, stdout=subprocess.DEVNULL)  # fmt: skip
    ref_states = {k + 1: json.loads((ref / "learning" / f"robot-{k:03d}.json").read_text()) for k in range(n)}
    ref_nas = (ref / "nas.csv").read_text()
    (nas1, states1), (nas2, states2) = runs
    actions = [states1[slot]["epoch"] for slot in sorted(states1)]
    samples = len(ref_nas.splitlines()) - 1
    print(
        f"  NAS series ({samples} samples): run 1 == run 2: {nas1 == nas2}; == kobot-sim: {nas1 == ref_nas}"
    )
    same = f"run 1 == run 2: {states1 == states2}; == kobot-sim: {states1 == ref_states}"
    print(f"  learning states (Q-tables, epochs): {same}")
    ref_actions = [ref_states[k]["epoch"] for k in sorted(ref_states)]
    print(f"  action counts by slot: {actions}; kobot-sim: {ref_actions}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, nargs="+", default=[10, 50], help="lock-step agent counts")
    ap.add_argument("--lockstep-s", type=float, default=1000.0, help="simulated s of each lock-step run")
    ap.add_argument("--overhead-s", type=float, default=1000.0, help="simulated s of each responder run")
    ap.add_argument("--speeds", type=float, nargs="+", default=[5, 10, 20, 40, 80], help="real-time factors")
    ap.add_argument("--realtime-wall-s", type=float, default=8.0, help="wall seconds of each real-time run")
    ap.add_argument(
        "--reproduce", type=float, metavar="S", help="only: lock-step twice and kobot-sim over S s"
    )
    ap.add_argument("--seed", type=int, default=424242, help="the --reproduce runs' seed")
    ap.add_argument("--skip-codec", action="store_true")
    ap.add_argument("--skip-overhead", action="store_true")
    ap.add_argument("--skip-lockstep", action="store_true")
    ap.add_argument("--skip-realtime", action="store_true")
    opts = ap.parse_args()
    machine = f"{cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    print(f"machine: {machine}; load before: {load()}")
    with tempfile.TemporaryDirectory() as tmp:
        if opts.reproduce is not None:
            reproduce(opts.reproduce, opts.seed, 10, Path(tmp))
            print(f"load after: {load()}")
            return
        if not opts.skip_codec:
            codec()
        if not opts.skip_overhead:
            overhead(opts.overhead_s)
        if not opts.skip_lockstep:
            lockstep(opts.agents, opts.lockstep_s, Path(tmp))
        if not opts.skip_realtime:
            realtime(opts.speeds, opts.realtime_wall_s, Path(tmp))
    print(f"load after: {load()}")


if __name__ == "__main__":
    main()
