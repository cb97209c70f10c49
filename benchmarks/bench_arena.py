"""Benchmark: the station's pose loop on a NatNet stream, its CPU share and its pose-to-NAS latency.

A sender process, written here from the documented NatNet 4.1 layout (docs/arena.md, the NatNet
table; independent of the station's decoder and of the world server's encoder), streams frames
of ``--bodies`` rigid bodies (Y-up, moving on circles, one in fifty frames untracked) to the
station over UDP on 127.0.0.1 at ``--rate`` frames per second, each frame's timestamp being the
sender's CLOCK_MONOTONIC at the moment it is sent.  This process runs the station's pose loop as
``kobot-arena run`` does (NatNetSource.read, Station.on_frame, the run folder's writer with
poses.csv at its default rate) and measures:

- its CPU time (user + system, every thread) over the wall time: the share of one core;
- pose-to-NAS latency: from the frame's send to the live NAS (``Station.nas_now``) computed from
  it, per frame; and from the send to a NAS sample written (``nas.interval_s`` set to 1 s here
  so that there are many);
- frames sent, received and dropped.

    python benchmarks/bench_arena.py [--seconds 20] [--rate 240] [--bodies 20] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import socket
import struct
import sys
import tempfile
import time
from pathlib import Path


def natnet_frame(frame: int, timestamp: float, bodies: list[tuple[int, float, float, float, bool]]) -> bytes:
    """A NatNet 4.1 NAT_FRAMEOFDATA datagram (message 7), Y-up, rigid bodies only (docs/arena.md)."""
    rb = b"".join(
        struct.pack("<i3f4ffh", i, x, 0.08, -y, 0.0, math.sin(th / 2), 0.0, math.cos(th / 2), 0.0004, int(ok))
        for i, x, y, th, ok in bodies
    )
    payload = struct.pack("<i", frame)
    payload += struct.pack("<ii", 0, 0)  # marker sets: count, byte count
    payload += struct.pack("<ii", 0, 0)  # legacy markers
    payload += struct.pack("<ii", len(bodies), len(rb)) + rb
    payload += struct.pack("<ii", 0, 0)  # skeletons
    payload += struct.pack("<ii", 0, 0)  # assets (4.1)
    payload += struct.pack("<ii", 0, 0)  # labeled markers
    payload += struct.pack("<ii", 0, 0)  # force plates
    payload += struct.pack("<ii", 0, 0)  # devices
    payload += struct.pack("<IId", 0, 0, timestamp) + struct.pack("<QQQ", 0, 0, 0) + struct.pack("<II", 0, 0)
    payload += struct.pack("<hi", 0, 0)  # params, end-of-data tag
    return struct.pack("<HH", 7, len(payload)) + payload


def sender(
    address: tuple[str, int], rate: float, bodies: int, seconds: float, sent: multiprocessing.Value
) -> None:
    """Stream at ``rate`` Hz for ``seconds`` to ``address`` (its own process)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    period = 1.0 / rate
    start = time.monotonic()
    k = 0
    while (now := time.monotonic()) < start + seconds:
        due = start + k * period
        if now < due:
            time.sleep(due - now)
        t = k * period
        poses = [
            (
                i + 1,
                1.4 + 0.6 * math.cos(0.1 * t + i),
                0.7 + 0.5 * math.sin(0.1 * t + i),
                0.1 * t + i,
                (k + i) % 50 != 0,
            )
            for i in range(bodies)
        ]
        sock.sendto(natnet_frame(k, time.monotonic(), poses), address)
        k += 1
    sent.value = k


def percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q / 100 * len(s)))] if s else math.nan


def bench(seconds: float, rate: float, bodies: int) -> dict:
    from sim_hal.scenario import load_scenario
    from tools.arena.config import StationConfig
    from tools.arena.record import RunFolder
    from tools.arena.sources.natnet import NatNetSource
    from tools.arena.station import ArenaRobot, Station, StationObserver

    robots = [ArenaRobot(f"r{i + 1:02d}", i + 1) for i in range(bodies)]
    scenario = load_scenario("real-4", [("nas.interval_s", 1.0)])
    station = Station.for_scenario(robots, scenario, StationConfig())
    sample_latency: list[float] = []

    class Latency(StationObserver):
        def on_sample(self, st, sample) -> None:
            sample_latency.append(time.monotonic() - sample.t_source)

    out = Path(tempfile.mkdtemp(prefix="bench-arena-"))
    folder = RunFolder(out)
    station.observers += [folder, Latency()]
    source = NatNetSource("natnet://127.0.0.1:0?version=4.1&command_port=9", bodies=[r.body for r in robots])
    sent = multiprocessing.Value("i", 0)
    proc = multiprocessing.Process(target=sender, args=(source.address, rate, bodies, seconds, sent))
    station.begin()
    live_latency: list[float] = []
    cpu0, wall0 = time.process_time(), time.monotonic()
    proc.start()
    last = time.monotonic()
    while time.monotonic() - last < 1.0:
        frame = source.read(0.2)
        if frame is None:
            if not proc.is_alive():
                break
            continue
        last = time.monotonic()
        station.on_frame(frame)
        station.nas_now()
        live_latency.append(time.monotonic() - frame.t)
    wall = last - wall0
    cpu = time.process_time() - cpu0
    proc.join()
    folder.close()
    stats = source.stats()
    source.close()
    for p in out.iterdir():
        p.unlink()
    out.rmdir()
    ms = [1000 * v for v in live_latency]
    sms = [1000 * v for v in sample_latency]
    return {
        "rate_hz": rate,
        "bodies": bodies,
        "seconds": round(wall, 2),
        "frames_sent": sent.value,
        "frames_received": stats["frames"],
        "dropped": sent.value - stats["frames"],
        "problems": {k: v for k, v in stats.items() if k in ("truncated", "oversized", "garbage") and v},
        "cpu_share_of_one_core": round(cpu / wall, 4),
        "cpu_us_per_frame": round(1e6 * cpu / max(1, stats["frames"]), 1),
        "live_nas_latency_ms": {q: round(percentile(ms, q), 3) for q in (50, 95, 99, 100)},
        "sample_latency_ms": {q: round(percentile(sms, q), 3) for q in (50, 95, 100)},
        "samples": len(sample_latency),
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="stream length (default 20)")
    parser.add_argument("--rate", type=float, default=240.0, help="frames per second (default 240)")
    parser.add_argument("--bodies", type=int, default=20, help="rigid bodies per frame (default 20)")
    parser.add_argument("--json", action="store_true", help="one JSON object on the last line")
    args = parser.parse_args(argv)
    root = str(Path(__file__).resolve().parents[1])
    if root not in sys.path:  # run as a script from a checkout
        sys.path.insert(0, root)
    load = [round(x, 2) for x in os.getloadavg()]
    r = bench(args.seconds, args.rate, args.bodies)
    r["load_average_before"] = load
    if args.json:
        print(json.dumps(r))
        return 0
    print(
        f"kobot-arena pose loop: NatNet 4.1, {r['bodies']} bodies at {r['rate_hz']:g} Hz for {r['seconds']} s"
    )
    print(
        f"  frames sent {r['frames_sent']}, received {r['frames_received']}, dropped {r['dropped']}"
        f" {r['problems'] or ''}"
    )
    print(
        f"  CPU: {100 * r['cpu_share_of_one_core']:.2f} % of one core ({r['cpu_us_per_frame']} us per frame)"
    )
    lat = r["live_nas_latency_ms"]
    print(f"  send -> live NAS: median {lat[50]} ms, p95 {lat[95]} ms, p99 {lat[99]} ms, max {lat[100]} ms")
    s = r["sample_latency_ms"]
    print(
        f"  send -> NAS sample written ({r['samples']} samples): median {s[50]} ms, p95 {s[95]} ms,"
        f" max {s[100]} ms"
    )
    print(f"  load average (1, 5, 15 min): {r['load_average_before']} before, {r['load_average']} after")
    return 0


if __name__ == "__main__":
    sys.exit(main())
