"""The live web view's cost: does the page keep up, how late is a pose on screen, what do viewers cost.

    python benchmarks/bench_web.py [--robots 20] [--rate 10] [--seconds 60] [--viewers 100]
                                   [--loop-hz 120] [--loop-seconds 10] [--rounds 3] [--max-rate 20]
                                   [--parts page,loop,station]

1. **The page**: a feeder publishes ``--robots`` robots (moving poses, full table rows) at
   ``--rate`` updates a second for ``--seconds`` to one page in Debian's headless Chromium
   (tools/arena/web/browser.py).  The page records, for every update it draws, the time from
   the update's ``sent`` stamp (taken in ``publish``) to the animation frame that drew it
   (``kobot.latency``); the benchmark reads it through Selenium: p50, p95, max, and p95 over
   the first and the second half (a growing backlog would show as a rising latency), the
   counts published, received and drawn, and the page's own JavaScript time per drawn update
   (``kobot.drawMs``).  CPU: this process's CPU time (the feeder and the
   server; the browser is other processes) and the web server thread's own, over wall time.
2. **Viewers vs the publisher**: a pose loop like the station's (sleep to the next 1/``--loop-hz``
   deadline, publish) for ``--loop-seconds`` with 0 viewers, then with ``--viewers`` WebSocket
   viewers connected (aiohttp clients in another process, which count what they get), ``--rounds``
   times alternately: how late each tick wakes (p50, p99, max), how long ``publish()`` takes and
   the web server thread's CPU.  Beside it the same paced loop runs in another process (which
   shares no interpreter lock with the server): what the machine's load alone does to a loop.
3. **The station's own pose loop**: a NatNet stream of ``--robots`` rigid bodies at ``--loop-hz``
   from another process (sim_hal/mocap/natnet.py's streamer, as a world server or Motive sends
   it, each frame stamped with the sender's monotonic clock), read by the station's NatNet
   source into a :class:`~tools.arena.station.Station` that feeds the live page through
   :class:`~tools.arena.live.LiveFeed` (10 updates a second) and a WebView, exactly the calls
   ``kobot-arena run --web`` makes per frame; with 0 and ``--viewers`` viewers, ``--rounds``
   times alternately: the time from a frame's send to the end of its processing (p50, p99,
   max), frames lost, the feed's cost per published update, and the web thread's CPU.

The load average is printed before and after: the build machine is shared.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from tools.arena.web import messages
from tools.arena.web.browser import Browser, unavailable
from tools.arena.web.server import WebView

_VIEWERS = r"""
import asyncio, sys, aiohttp
url, n, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
counts = [0] * n
async def viewer(session, i, ready):
    async with session.ws_connect(url) as ws:
        ready.append(i)
        async for msg in ws:
            counts[i] += 1
async def run():
    ready = []
    async with aiohttp.ClientSession() as session:
        tasks = [asyncio.ensure_future(viewer(session, i, ready)) for i in range(n)]
        while len(ready) < n:
            await asyncio.sleep(0.05)
        print("ready", flush=True)
        await asyncio.sleep(seconds)
        for t in tasks:
            t.cancel()
    print(min(counts), sum(counts), flush=True)
asyncio.run(run())
"""

#: a NatNet stream of n bodies circling the real-4 arena at hz, stamped with this clock (time.monotonic)
_STREAM = r"""
import math, sys, time
from sim_hal.mocap.natnet import MocapBody, NatNetStreamer
url, n, hz, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
s = NatNetStreamer(url)
period = 1.0 / hz
next_at = time.monotonic()
end = next_at + seconds
sent = 0
while next_at < end:
    delay = next_at - time.monotonic()
    if delay > 0:
        time.sleep(delay)
    now = time.monotonic()
    bodies = [MocapBody(i + 1, 1.4 + 1.1 * math.cos(0.3 * now + i), 0.7 + 0.5 * math.sin(0.3 * now + i),
                        0.3 * now + i + math.pi / 2, True) for i in range(n)]
    s.publish(time.monotonic(), bodies)
    sent += 1
    next_at += period
print(sent, flush=True)
"""

#: the same paced loop in another process (no GIL shared with the server): how late the machine runs
_PROBE = r"""
import sys, time
hz, seconds = float(sys.argv[1]), float(sys.argv[2])
period, late = 1.0 / hz, []
next_at = time.monotonic() + period
end = next_at + seconds
while next_at < end:
    delay = next_at - time.monotonic()
    if delay > 0:
        time.sleep(delay)
    late.append(time.monotonic() - next_at)
    next_at += period
late.sort()
print(late[len(late) // 2], late[int(0.99 * len(late))], flush=True)
"""


class Feeder:
    """``n`` robots circling a 4 x 3 m arena: an update message per call (cheap: the server is measured)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.ids = [f"kobot-{i + 1:02d}" for i in range(n)]
        self.t = 0.0

    def scene(self) -> dict[str, Any]:
        marks = [{"id": k, "x": 0.0, "y": 0.75 * (k + 1), "nx": 1.0, "ny": 0.0} for k in range(3)]
        cue = {"x": 2.0, "y": 1.5, "radius": 0.8, "sigma_m": 0.27, "peak": 255.0}
        return messages.scene("run", {"width": 4.0, "height": 3.0}, cue, marks, self.ids, control=True)

    def update(self, dt: float) -> dict[str, Any]:
        self.t += dt
        poses, rows = [], []
        for i, rid in enumerate(self.ids):
            a = 0.2 * self.t + 2 * math.pi * i / self.n
            x, y = 2.0 + 1.5 * math.cos(a), 1.5 + 1.2 * math.sin(a)
            poses.append(messages.pose(rid, x, y, a + math.pi / 2))
            rows.append(
                messages.robot_row(
                    rid,
                    method="rla",
                    state="RUNNING",
                    behaviour=("WALK", "TURN", "WAIT", "DRIVE")[i % 4],
                    epsilon=0.5,
                    actions=int(self.t),
                    last_reward=0.0,
                    last_save_ok=True,
                    faults=0,
                    last_seen_s=0.4,
                    link_ok=True,
                    tracked=True,
                )
            )
        on_cue = sum((p["x"] - 2.0) ** 2 + (p["y"] - 1.5) ** 2 <= 0.64 for p in poses) / self.n
        return messages.update(self.t, poses, nas=on_cue, robots=rows, cue={"x": 2.0, "y": 1.5})


def thread_cpu(native_id: int) -> float:
    """CPU seconds (user + system) of this process's thread ``native_id`` so far (Linux /proc)."""
    fields = Path(f"/proc/self/task/{native_id}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))] if s else math.nan


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def page(robots: int, rate: float, seconds: float) -> None:
    problem = unavailable()
    if problem:
        print(f"page: skipped ({problem})")
        return
    feeder = Feeder(robots)
    view = WebView()
    url = view.start()
    view.publish_scene(feeder.scene())
    view.publish(feeder.update(0.0))
    with Browser(1400, 1000) as b:
        b.driver.get(url)
        time.sleep(3.0)  # the page loads and draws its first frames
        b.driver.execute_script("window.kobot.latency = []; window.kobot.drawMs = []")
        base = b.driver.execute_script("return [window.kobot.received, window.kobot.rendered]")
        published0 = view.stats()["updates_published"]
        assert view.native_id is not None
        cpu0, web0, wall0 = time.process_time(), thread_cpu(view.native_id), time.monotonic()
        period, next_at = 1.0 / rate, time.monotonic()
        while time.monotonic() - wall0 < seconds:
            view.publish(feeder.update(period))
            next_at += period
            time.sleep(max(0.0, next_at - time.monotonic()))
        wall = time.monotonic() - wall0
        cpu, web = time.process_time() - cpu0, thread_cpu(view.native_id) - web0
        published = view.stats()["updates_published"] - published0
        time.sleep(1.0)  # the last updates arrive
        lat, draw, received, rendered, coalesced = b.driver.execute_script(
            "const k = window.kobot; return [k.latency, k.drawMs, k.received, k.rendered, k.coalesced]"
        )
    stats = view.stats()
    view.close()
    half = len(lat) // 2
    print(f"page: {robots} robots at {rate:g} updates/s for {wall:.0f} s (load {load()})")
    print(
        f"  published {published}, received {received - base[0]}, drawn {rendered - base[1]}"
        f" (coalesced in the page {coalesced}, at the server {stats['updates_coalesced']},"
        f" dropped {stats['updates_dropped']})"
    )
    print(
        f"  pose-to-screen latency (ms): p50 {pct(lat, 0.5):.1f}, p95 {pct(lat, 0.95):.1f},"
        f" max {max(lat):.1f}; p95 first half {pct(lat[:half], 0.95):.1f}, second half"
        f" {pct(lat[half:], 0.95):.1f}"
    )
    js = f"p50 {pct(draw, 0.5):.2f} ms, p95 {pct(draw, 0.95):.2f} ms"
    print(f"  the page's JavaScript per drawn update: {js}")
    print(
        f"  CPU: this process {100 * cpu / wall:.1f} % of one core (feeder + server),"
        f" the web server thread {100 * web / wall:.1f} %"
    )


def pose_loop(view: WebView, feeder: Feeder, hz: float, seconds: float) -> tuple[list[float], list[float]]:
    """Ticks' lateness and publish() times (s) of a paced loop that publishes every tick."""
    period = 1.0 / hz
    late, calls = [], []
    next_at = time.monotonic() + period
    end = time.monotonic() + seconds
    while next_at < end:
        delay = next_at - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        late.append(time.monotonic() - next_at)
        update = feeder.update(period)
        start = time.perf_counter()
        view.publish(update)
        calls.append(time.perf_counter() - start)
        next_at += period
    return late, calls


def viewers_vs_none(robots: int, viewers: int, hz: float, seconds: float, rounds: int, rate: float) -> None:
    """Alternate runs with 0 and ``viewers`` viewers, so that both see the machine's load alike."""
    feeder = Feeder(robots)
    view = WebView(max_rate=rate)
    view.start()
    view.publish_scene(feeder.scene())
    assert view.native_id is not None
    summary: dict[int, list[tuple[float, ...]]] = {0: [], viewers: []}
    for _ in range(rounds):
        for n in (0, viewers):
            proc = None
            if n:
                ws_url = f"ws://127.0.0.1:{view.port}/ws"
                proc = subprocess.Popen(
                    [sys.executable, "-c", _VIEWERS, ws_url, str(n), str(seconds + 3)],
                    stdout=subprocess.PIPE,
                    text=True,
                )
                assert proc.stdout is not None
                assert proc.stdout.readline().strip() == "ready"
                time.sleep(1.0)
            probe = subprocess.Popen(
                [sys.executable, "-c", _PROBE, str(hz), str(seconds)], stdout=subprocess.PIPE, text=True
            )
            before, web0, wall0 = view.stats(), thread_cpu(view.native_id), time.monotonic()
            late, calls = pose_loop(view, feeder, hz, seconds)
            web = 100 * (thread_cpu(view.native_id) - web0) / (time.monotonic() - wall0)
            after = view.stats()
            other = [float(x) for x in probe.communicate(timeout=60)[0].split()]
            got = f"; the same loop in another process: p50 {1e3 * other[0]:.2f}, p99 {1e3 * other[1]:.2f}"
            if proc is not None:
                out, _ = proc.communicate(timeout=60)
                got += f"; each viewer got >= {int(out.split()[-2])}"
            sent = after["updates_sent"] - before["updates_sent"]
            dropped = after["updates_dropped"] - before["updates_dropped"]
            summary[n].append((pct(late, 0.5), pct(late, 0.99), pct(calls, 0.99), other[0], other[1]))
            print(
                f"  {n:3d} viewers: tick lateness (ms) p50 {1e3 * pct(late, 0.5):.2f}, p99"
                f" {1e3 * pct(late, 0.99):.2f}, max {1e3 * max(late):.1f}; publish() (us) p50"
                f" {1e6 * pct(calls, 0.5):.1f}, p99 {1e6 * pct(calls, 0.99):.1f}, max {1e6 * max(calls):.0f};"
                f" web thread {web:.1f} % of a core; frames sent {sent}, dropped {dropped}{got}"
                f"; load {os.getloadavg()[0]:.1f}"
            )
    for n, rows in summary.items():
        p50, p99, call, o50, o99 = (sorted(col)[len(col) // 2] for col in zip(*rows, strict=True))
        print(
            f"  median over {rounds} rounds, {n:3d} viewers: lateness p50 {1e3 * p50:.2f} ms,"
            f" p99 {1e3 * p99:.2f} ms (another process's: p50 {1e3 * o50:.2f}, p99 {1e3 * o99:.2f});"
            f" publish() p99 {1e6 * call:.1f} us"
        )
    view.close()


def station_loop(robots: int, viewers: int, hz: float, seconds: float, rounds: int) -> None:
    """The station's NatNet loop feeding the page, with 0 and ``viewers`` viewers (part 3 above)."""
    import socket

    from sim_hal.scenario import load_scenario
    from tools.arena.config import StationConfig
    from tools.arena.live import LiveFeed
    from tools.arena.sources import open_source
    from tools.arena.station import ArenaRobot, Station

    scenario = load_scenario("real-4")
    arena_robots = [ArenaRobot(f"kobot-{i + 1:02d}", i + 1) for i in range(robots)]
    view = WebView()
    view.start()
    assert view.native_id is not None
    scene = messages.scene_from_scenario(scenario, [r.id for r in arena_robots], "run")
    summary: dict[int, list[tuple[float, ...]]] = {0: [], viewers: []}
    for _ in range(rounds):
        for n in (0, viewers):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                probe.bind(("127.0.0.1", 0))
                port = probe.getsockname()[1]
            source = open_source(f"natnet://127.0.0.1:{port}?version=4.1", bodies=range(1, robots + 1))
            station = Station.for_scenario(arena_robots, scenario, StationConfig())
            feed = LiveFeed([view], scene)
            station.observers.append(feed)
            proc = None
            if n:
                proc = subprocess.Popen(
                    [
                        sys.executable,
                        "-c",
                        _VIEWERS,
                        f"ws://127.0.0.1:{view.port}/ws",
                        str(n),
                        str(seconds + 4),
                    ],
                    stdout=subprocess.PIPE,
                    text=True,
                )
                assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
                time.sleep(1.0)
            stream = subprocess.Popen(
                [
                    sys.executable,
                    "-c",
                    _STREAM,
                    f"natnet://127.0.0.1:{port}",
                    str(robots),
                    str(hz),
                    str(seconds),
                ],
                stdout=subprocess.PIPE,
                text=True,
            )
            station.begin()
            lat, feed_cost = [], []
            web0, cpu0, wall0 = thread_cpu(view.native_id), time.process_time(), time.monotonic()
            while stream.poll() is None or time.monotonic() - wall0 < 1.0:
                frame = source.read(0.2)
                if frame is None:
                    if stream.poll() is not None:
                        break
                    continue
                station.on_frame(frame)
                before = feed.published
                start = time.perf_counter()
                feed.poll(station)
                if feed.published > before:
                    feed_cost.append(time.perf_counter() - start)
                lat.append(time.monotonic() - frame.t)
            wall = time.monotonic() - wall0
            web = 100 * (thread_cpu(view.native_id) - web0) / wall
            cpu = 100 * (time.process_time() - cpu0) / wall
            sent = int(stream.communicate(timeout=30)[0].split()[-1])
            got = ""
            if proc is not None:
                out, _ = proc.communicate(timeout=60)
                got = f"; each viewer got >= {int(out.split()[-2])} frames"
            source.close()
            lost = sent - len(lat)
            summary[n].append((pct(lat, 0.5), pct(lat, 0.99), max(lat), pct(feed_cost, 0.5), web))
            print(
                f"  {n:3d} viewers: frame send -> processed (ms) p50 {1e3 * pct(lat, 0.5):.2f}, p99"
                f" {1e3 * pct(lat, 0.99):.2f}, max {1e3 * max(lat):.1f}; frames {len(lat)} of {sent}"
                f" (lost {lost}); feed per published update (us) p50 {1e6 * pct(feed_cost, 0.5):.0f},"
                f" p99 {1e6 * pct(feed_cost, 0.99):.0f} ({len(feed_cost)} updates); this process"
                f" {cpu:.1f} % of a core, the web thread {web:.1f} %{got}; load {os.getloadavg()[0]:.1f}"
            )
    for n, rows in summary.items():
        p50, p99, worst, cost, web = (sorted(col)[len(col) // 2] for col in zip(*rows, strict=True))
        print(
            f"  median over {rounds} rounds, {n:3d} viewers: send -> processed p50 {1e3 * p50:.2f} ms,"
            f" p99 {1e3 * p99:.2f} ms, max {1e3 * worst:.1f} ms; feed {1e6 * cost:.0f} us an update;"
            f" web thread {web:.1f} %"
        )
    view.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", type=int, default=20)
    p.add_argument("--rate", type=float, default=10.0, help="updates a second to the page")
    p.add_argument("--seconds", type=float, default=60.0, help="the page's run")
    p.add_argument("--viewers", type=int, default=100)
    p.add_argument("--loop-hz", type=float, default=120.0, help="the publisher loop's rate")
    p.add_argument("--loop-seconds", type=float, default=10.0)
    p.add_argument("--rounds", type=int, default=3, help="alternating runs with 0 and --viewers viewers")
    p.add_argument("--max-rate", type=float, default=20.0, help="WebView max_rate: frames/s a viewer gets")
    p.add_argument("--parts", default="page,loop,station", help="which parts to run (page, loop, station)")
    args = p.parse_args()
    parts = set(args.parts.split(","))
    print(f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    print(f"load average before: {load()}")
    if "page" in parts:
        page(args.robots, args.rate, args.seconds)
    if "loop" in parts:
        print(
            f"publisher loop at {args.loop_hz:g} Hz, {args.robots} robots, {args.loop_seconds:g} s each,"
            f" viewers get {args.max_rate:g} frames/s:"
        )
        viewers_vs_none(
            args.robots, args.viewers, args.loop_hz, args.loop_seconds, args.rounds, args.max_rate
        )
    if "station" in parts:
        print(
            f"the station's NatNet loop: {args.robots} bodies at {args.loop_hz:g} Hz, {args.loop_seconds:g} s"
            " each, the page fed 10 updates/s:"
        )
        station_loop(args.robots, args.viewers, args.loop_hz, args.loop_seconds, args.rounds)
    print(f"load average after: {load()}")


if __name__ == "__main__":
    main()
