"""``kobot-sim serve``: the world server's command line and its outputs (docs/world-protocol.md).

kobot-sim serve --scenario paper-static --robots 10 [--listen HOST:PORT] [--speed F|max]
                [--seed S] [--duration S] [--peers] [--out DIR] [--json] [--mocap URL] ...
                [--web HOST:PORT] [--tui]
"""

from __future__ import annotations

import dataclasses
import math
import re
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from hal.cliutil import Parser, add_set_option, check_output_dir, fail, strict_json
from hal.config import ConfigError, parse_override, to_dict
from kobot_agent import __version__
from kobot_agent.methods.registry import names as method_names
from sim_hal.cli import NAS_COLUMNS, print_summary, write_csv, write_learning
from sim_hal.scenario import PRESETS, Scenario, load_scenario
from sim_hal.serve.server import STEPPINGS, TickView, WorldServer
from sim_hal.serve.wire import DEFAULT_PORT
from sim_hal.world import place_landmarks

PROG = "kobot-sim serve"
#: series.csv: nas.csv's samples with the server's own figures at the same instants
SERIES_COLUMNS = ("t", "nas", "robots_in_world", "connected", "late_commands", "overruns", "wall_s")
SHORTHANDS = {"method": "controller.method", "robots": "robots", "duration": "duration"}
_LISTEN = re.compile(r"(?:\[([0-9A-Fa-f:.]+)\]|([^\s:\[\]]+)):(\d{1,5})")


def build_parser() -> Parser:
    p = Parser(
        prog=PROG,
        description="Run one simulated arena that robot processes join: kobot-agent --hal sim "
        "--set hal.sim.world=tcp://HOST:PORT, kobot-hil --world tcp://HOST:PORT --id ID.",
        version=__version__,
    )
    p.add_argument("--scenario", default="paper-static", help=f"preset ({', '.join(PRESETS)}) or a YAML file")
    p.add_argument(
        "--method",
        choices=method_names(),
        help="the scenario's method, the peers' and --print-agent-config's (sets controller.method)",
    )
    p.add_argument("--robots", type=int, help="robot slots N (sets robots; default: the scenario's)")
    p.add_argument(
        "--duration", type=float, help="simulated seconds (sets duration; default: the scenario's)"
    )
    p.add_argument("--seed", type=int, default=1, help="random seed (same seed, same join order: same run)")
    add_set_option(p, "override any scenario or controller parameter by dotted key (docs/scenarios.md)")
    p.add_argument(
        "--listen", default=f"127.0.0.1:{DEFAULT_PORT}", metavar="HOST:PORT", help="TCP address (port 0: any)"
    )
    p.add_argument(
        "--allow-remote", action="store_true", help="allow a --listen or --web address beyond loopback"
    )
    p.add_argument("--speed", default="max", help="times real time, or 'max' (as fast as the robots answer)")
    p.add_argument(
        "--stepping",
        choices=STEPPINGS,
        help="lockstep (wait for every robot each tick) or realtime (the clock does not wait); "
        "default: lockstep at --speed max, else realtime",
    )
    p.add_argument("--peers", action="store_true", help="slots without a robot are simulated peers, not idle")
    p.add_argument(
        "--agents",
        type=int,
        help="the first tick waits until this many robots have joined (default: N, with --peers 0)",
    )
    p.add_argument("--ids", help="ID,ID,...: the robot ids that may join, in slot order (default: any)")
    p.add_argument("--mocap", metavar="URL", help="stream true poses as NatNet: natnet://HOST:PORT")
    p.add_argument(
        "--mocap-rate", type=float, default=120.0, metavar="HZ", help="NatNet frames per wall second"
    )
    p.add_argument("--mocap-noise-m", type=float, default=0.0, metavar="M", help="NatNet position jitter (m)")
    p.add_argument(
        "--mocap-dropout", type=float, default=0.0, metavar="P", help="probability a body is sent untracked"
    )
    p.add_argument(
        "--out", type=Path, help="write nas.csv, series.csv, summary.json, world.json (and peers' learning)"
    )
    p.add_argument("--json", action="store_true", help="events as JSON lines on stdout, the summary last")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument(
        "--print-agent-config",
        action="store_true",
        help="print a kobot-agent config (YAML) for a robot of this world and exit",
    )
    from tools.arena.web.cli import add_view_options  # stdlib only; the views load with --web/--tui

    add_view_options(p, remote=False)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        overrides = [(k, getattr(args, f)) for f, k in SHORTHANDS.items() if getattr(args, f) is not None]
        scenario = load_scenario(args.scenario, overrides + [parse_override(t) for t in args.overrides])
        host, port = parse_listen(args.listen)
        speed = parse_speed(args.speed)
        ids = tuple(i.strip() for i in args.ids.split(",")) if args.ids else ()
    except (ConfigError, ValueError) as exc:
        fail(str(exc), PROG)
    if args.print_agent_config:
        sys.stdout.write(agent_config_yaml(scenario, f"tcp://{_host(host)}:{port or DEFAULT_PORT}"))
        return 0
    if args.out is not None:
        check_output_dir(args.out, "--out", PROG)
    stepping = args.stepping or ("lockstep" if speed is None else "realtime")
    names = {k + 1: (ids[k] if k < len(ids) else f"slot-{k + 1}") for k in range(scenario.robots)}
    mocap = open_mocap(args, names)
    emit = _printer(args.json)  # the server names each rigid body after the robot that joins its slot
    try:
        server = WorldServer(
            scenario,
            args.seed,
            stepping=stepping,
            speed=speed,
            duration=scenario.duration,
            peers=args.peers,
            agents=args.agents,
            ids=ids,
            listen=(host, port),
            allow_remote=args.allow_remote,
            trace=args.out is not None,
            mocap=mocap,
            events=emit,
        )
    except (ConfigError, ValueError) as exc:
        if mocap is not None:
            mocap.close()
        fail(str(exc), PROG)
    _note(f"listening on {server.url} ({len(server.slots)} slots, {stepping}, speed {args.speed})", args)
    listening = {"event": "listening", "url": server.url, "robots": len(server.slots), "stepping": stepping}
    if mocap is not None:  # where a NatNet client sends NAT_CONNECT (data port - 1 unless that was taken)
        listening["mocap"] = {"url": args.mocap, "command_port": mocap.command_port}
        _note(f"NatNet frames to {args.mocap}, command port {mocap.command_port}", args)
    emit(listening)
    feed = _views(args, server, emit)
    if feed is not None:  # the page's event log too
        server.events = lambda event: (emit(event), feed.on_event(event))
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(
            sig, lambda number, _f: server.request_stop(f"stopped by {signal.Signals(number).name}")
        )
    if not (args.quiet or args.tui):
        server.observers.append(_progress(server, scenario))
    start = time.perf_counter()
    try:
        summary = server.serve()
    finally:
        if feed is not None:
            feed.close()
    summary["wall_seconds"] = round(time.perf_counter() - start, 3)
    if args.out is not None:
        write_outputs(args.out, server, summary)
    if summary["ended"] != "end of run":
        where = f"; outputs written to {args.out}" if args.out is not None else ""
        _note(f"{summary['ended']} at t = {summary['sim_seconds']:.1f} s{where}", args, force=True)
    print_summary(summary, args.json)
    return 0


def _views(args: Any, server: WorldServer, emit: Any) -> Any:
    """``--web`` / ``--tui``: the world's truth in the live views (read-only), or None."""
    if not (args.web or args.tui):
        return None
    from tools.arena.web.cli import open_views
    from tools.arena.web.world import WorldFeed

    # with --json, stdout is JSON lines: the page's address goes to stderr and into a "web" event
    views = open_views(args, PROG, out=sys.stderr if args.json else None)
    for view in views:
        if hasattr(view, "viewer_url"):
            emit({"event": "web", "url": view.viewer_url})
    feed = WorldFeed(server, views)
    server.observers.append(feed)
    return feed


def parse_listen(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[v6]:PORT``) -> (host, port); port 0 picks a free one."""
    m = _LISTEN.fullmatch(text.strip())
    if not m or int(m.group(3)) > 65535:
        raise ValueError(f"--listen {text!r}: expected HOST:PORT, e.g. 127.0.0.1:{DEFAULT_PORT}")
    return m.group(1) or m.group(2), int(m.group(3))


def parse_speed(text: str) -> float | None:
    if text == "max":
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"--speed {text!r}: expected a positive number or 'max'")
    return value


def _host(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def open_mocap(args: Any, names: dict[int, str]) -> Any:
    """The NatNet output for ``--mocap`` (None without it); bad flags or no encoder: exit 2."""
    if args.mocap is None:
        return None
    from sim_hal.serve.mocap import MocapOutput, MocapUnavailable, parse_url

    rate, noise, dropout = args.mocap_rate, args.mocap_noise_m, args.mocap_dropout
    try:
        if not (math.isfinite(rate) and 0 < rate <= 1000):
            raise ValueError(f"--mocap-rate {rate}: expected 0 < Hz <= 1000")
        if not (math.isfinite(noise) and noise >= 0):
            raise ValueError(f"--mocap-noise-m {noise}: expected >= 0")
        if not 0 <= dropout <= 1:
            raise ValueError(f"--mocap-dropout {dropout}: expected 0..1")
        parse_url(args.mocap)
        seed = int(np.random.SeedSequence(args.seed, spawn_key=(0, 2)).generate_state(1)[0])
        return MocapOutput(args.mocap, rate, noise_m=noise, dropout=dropout, seed=seed, names=names)
    except MocapUnavailable as exc:
        fail(f"--mocap: {exc}", PROG)
    except (ValueError, OSError) as exc:
        fail(f"--mocap {args.mocap}: {exc}" if str(args.mocap) not in str(exc) else str(exc), PROG)


def agent_config_yaml(scenario: Scenario, url: str) -> str:
    """A kobot-agent config for a robot of this world: its tick, body and the scenario's controller."""
    ids = tuple(
        lm.marker_id
        for lm in place_landmarks(scenario.arena.width, scenario.arena.height, scenario.landmarks.per_wall)
    )
    controller = dataclasses.replace(scenario.controller, landmark_ids=ids)
    data = {
        "hal": {"backend": "sim", "sim": {"world": url}},
        "agent": {"tick_s": scenario.dt, "seed": None},
        "robot": {"id": "kobot-01", "body": to_dict(scenario.robot)},
        "controller": to_dict(controller),
    }
    head = [
        f"# kobot-agent config for a robot of the world at {url} (scenario {scenario.name}),",
        "# written by kobot-sim serve --print-agent-config: its tick, robot body and controller match.",
        "# Per robot set robot.id, state.dir and the link (link.enabled, link.port, link.key_file);",
        "# run it with --speed max: the world paces its robots (docs/rehearsal.md).",
    ]
    return "\n".join(head) + "\n" + yaml.safe_dump(data, sort_keys=False)


def write_outputs(out: Path, server: WorldServer, summary: dict[str, Any]) -> None:
    """kobot-sim --out's files from the true poses, plus series.csv (docs/world-protocol.md#outputs)."""
    swarm = server.swarm
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "nas.csv", NAS_COLUMNS, swarm.samples)
    write_csv(out / "series.csv", SERIES_COLUMNS, server.series)
    (out / "summary.json").write_text(strict_json(summary, indent=2) + "\n")
    world = swarm.world_description()
    world["robots"] = [
        {
            **swarm.world.pose(s.index)._asdict(),
            "state": swarm.controllers[s.index].state.name if s.kind == "peer" else None,
            "slot": s.number,
            "id": s.robot_id,
            "kind": s.kind,
            "in_world": s.index not in swarm.world.absent,
        }
        for s in server.slots
    ]
    (out / "world.json").write_text(strict_json(world, indent=2) + "\n")
    write_learning(out, swarm, [s.index for s in server.slots if s.kind == "peer"])


def _printer(as_json: bool) -> Any:
    def emit(event: dict[str, Any]) -> None:
        if as_json:
            print(strict_json(event), flush=True)

    return emit


def _note(text: str, args: Any, force: bool = False) -> None:
    if force or not args.quiet:
        print(f"{PROG}: {text}", file=sys.stderr, flush=True)


def _progress(server: WorldServer, scenario: Scenario) -> Any:
    """The progress line as an observer of the loop: at most one a wall second."""
    last = [0.0]

    def show(view: TickView) -> None:
        if view.wall - last[0] < 1.0:
            return
        last[0] = view.wall
        joined = f"{sum(s.conn is not None for s in server.slots)}/{len(server.slots)}"
        print(
            f"{PROG}: t {view.t:9.0f} / {scenario.duration:.0f} s  NAS {view.nas:.2f}  robots {joined}",
            file=sys.stderr,
            flush=True,
        )

    return show
