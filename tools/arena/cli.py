"""``kobot-arena``: the experiment station (docs/arena.md).

    kobot-arena run --inventory FLEET.yaml --key-file K --source URL --scenario real-4|real-6|FILE.yaml
                    [--until steady|SECONDS] [--out DIR [--force]] [--allow-missing] [--hold-s S]
                    [--up y|z] [--config FILE] [--set KEY=VALUE ...] [--collect DIR] [--json]
                    [--web HOST:PORT [--allow-remote]] [--tui] [--truth tcp://HOST:PORT]
    kobot-arena watch --inventory FLEET.yaml [--key-file K] --source URL ... (STATUS only, no lease)
    kobot-arena calibrate --source URL --point BODY=X,Y --point BODY=X,Y [...] [--seconds S]
    kobot-arena replay RUN_DIR|POSES.csv [--out DIR] [--json] [--web HOST:PORT]
    kobot-arena validate-steady [--seeds A..B] [--scenarios ...] [--methods ...] [--workers N]

``python -m tools.arena`` is the same.  Bad usage and bad input (an unknown scenario, a bad URL,
an inventory or config error, a port or multicast group that cannot be had) are one line on
stderr and exit 2; a fleet or stream that is not ready for the run is one line and exit 1.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hal.cliutil import Parser, fail, number, path_arg, strict_json
from hal.config import ConfigError, build, parse_override, range_at, show
from kobot_agent import __version__
from tools.arena.config import StationConfig
from tools.inventory import InventoryError, add_limit_option, limited, load_inventory

PROG = "kobot-arena"
STATION_PREFIX = "station."


def build_parser() -> Parser:
    p = Parser(
        prog=PROG,
        description="The experiment station: track, compute NAS, run and record.",
        version=__version__,
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=Parser)
    run = sub.add_parser("run", help="check, start, watch and stop the robots; record the run")
    watch = sub.add_parser("watch", help="the same without sending anything but STATUS (no lease)")
    for q in (run, watch):
        _experiment_options(q, control=q is run)
    cal = sub.add_parser("calibrate", help="fit the tracker -> arena transform from bodies at known points")
    cal.add_argument("--source", metavar="URL", help="pose source (default: the config's source)")
    cal.add_argument("--config", type=path_arg, metavar="FILE", help="station config file (source, up)")
    cal.add_argument("--up", choices=("y", "z"), help="the tracker's up axis (default: the config's, y)")
    cal.add_argument(
        "--point",
        action="append",
        default=[],
        metavar="BODY=X,Y",
        help="a rigid body (its id, or a robot id of --inventory) at arena point X,Y m (two or more)",
    )
    cal.add_argument("--inventory", type=path_arg, metavar="FLEET.yaml", help="to name bodies by robot id")
    cal.add_argument(
        "--seconds",
        type=number(float, 0, 600, "s", lo_open=True),
        default=3.0,
        metavar="S",
        help="average the stream over S s",
    )
    cal.add_argument("--json", action="store_true", help="the fit as JSON on the last line of stdout")
    rep = sub.add_parser("replay", help="recompute NAS, steady state and summary from a run's poses.csv")
    rep.add_argument("run", type=path_arg, metavar="RUN_DIR|POSES.csv", help="a run folder or a poses CSV")
    rep.add_argument(
        "--scenario",
        metavar="NAME",
        help="the cue's scenario (default: the run's summary.json; needed without)",
    )
    rep.add_argument(
        "--hold-s",
        type=number(float, rng=range_at(StationConfig, "hold_s")),
        metavar="S",
        help="hold a lost pose this long (default: the run's)",
    )
    rep.add_argument(
        "--until",
        type=number(float, 0, 1e9, "s", lo_open=True),
        metavar="SECONDS",
        help="end at the first frame at or after this run time",
    )
    rep.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="scenario key, or station.KEY for the station's config (station.steady.tol=0.05)",
    )
    rep.add_argument("--out", type=path_arg, metavar="DIR", help="write series.csv and summary.json here")
    rep.add_argument("--force", action="store_true", help="write into a non-empty --out")
    rep.add_argument("--json", action="store_true", help="the summary as JSON on the last line of stdout")
    _view_options(rep, tui=False)
    val = sub.add_parser(
        "validate-steady", help="the steady-state rule on simulated runs, judged by the steady NAS it costs"
    )
    val.add_argument("--seeds", default="3000..3099", metavar="A..B", help="simulation seeds")
    val.add_argument(
        "--scenarios", default="real-4,real-6,paper-static,paper-dynamic", metavar="A,B", help="scenarios"
    )
    val.add_argument(
        "--methods",
        default="beeclust,lba,rla-cyclical,rla-vdbe",
        metavar="A,B",
        help="beeclust, lba, rla (the scenario's schedule), rla-cyclical, rla-vdbe",
    )
    val.add_argument(
        "--lag",
        type=number(int, rng=range_at(StationConfig, "steady.lag")),
        metavar="N",
        help="rule lag (samples; default: one window)",
    )
    val.add_argument(
        "--tol",
        type=number(float, rng=range_at(StationConfig, "steady.tol")),
        metavar="X",
        help="rule tolerance (default: the rule's, 0.05)",
    )
    val.add_argument(
        "--min-fraction",
        type=number(float, rng=range_at(StationConfig, "steady.min_fraction")),
        metavar="F",
        help="not steady before F of the phase (default: 0.7)",
    )
    val.add_argument(
        "--workers", type=number(int, 1, 64), default=2, metavar="N", help="parallel simulations"
    )
    val.add_argument("--json", action="store_true", help="the table as JSON on the last line of stdout")
    return p


def _experiment_options(q: argparse.ArgumentParser, control: bool) -> None:
    q.add_argument(
        "--inventory", type=path_arg, required=True, metavar="FLEET.yaml", help="the robots (and mocap_id)"
    )
    add_limit_option(q)
    key_help = "fleet key file (mode 0600)" + ("" if control else "; without it, tracking only")
    q.add_argument("--key-file", required=control, metavar="K", help=key_help)
    q.add_argument(
        "--source",
        metavar="URL",
        help="natnet://HOST:PORT, overhead:DEVICE|VIDEO or replay:FILE (default: the config's source)",
    )
    q.add_argument(
        "--scenario",
        default="real-4",
        metavar="NAME",
        help="real-4, real-6, another preset or FILE.yaml (the cue)",
    )
    q.add_argument(
        "--until",
        default="steady" if control else None,
        metavar="steady|SECONDS",
        help="end at the steady state or after SECONDS of run time"
        + ("" if control else " (default: until Ctrl-C)"),
    )
    q.add_argument(
        "--out",
        type=path_arg,
        metavar="DIR",
        help="the run folder (poses.csv, series.csv, events.jsonl, summary.json)",
    )
    q.add_argument("--force", action="store_true", help="write into a non-empty --out")
    if control:
        q.add_argument(
            "--allow-missing",
            action="store_true",
            help="run without robots that do not answer or are not tracked",
        )
        q.add_argument(
            "--lease-s",
            type=number(float, rng=range_at(StationConfig, "lease_s")),
            metavar="S",
            help="run lease (default: the config's, 10)",
        )
        q.add_argument(
            "--collect", type=path_arg, metavar="DIR", help="after the run: deploy/fleet collect into DIR"
        )
    q.add_argument(
        "--hold-s",
        type=number(float, rng=range_at(StationConfig, "hold_s")),
        metavar="S",
        help="hold a lost pose this long (default: the config's, 1)",
    )
    q.add_argument("--up", choices=("y", "z"), help="the tracker's up axis (default: the config's, y)")
    q.add_argument("--config", type=path_arg, metavar="FILE", help="station config file (docs/arena.md)")
    q.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="scenario key (cue.x=1.4), or station.KEY for the station's config (station.poll_s=1)",
    )
    q.add_argument("--sender", help="link sender id (default: USER@HOST, as kobot-fleet)")
    q.add_argument("--counter-file", metavar="FILE", help="link counter file (default: kobot-fleet's)")
    q.add_argument("--json", action="store_true", help="the summary as JSON on the last line of stdout")
    q.add_argument("--quiet", action="store_true", help="events only, no status line")
    q.add_argument(
        "--truth",
        metavar="tcp://HOST:PORT",
        help="a rehearsal's world server (kobot-sim serve): its true NAS shown and recorded beside the "
        "tracked one (series.csv nas_truth), never used for it",
    )
    _view_options(q, tui=True)


def _view_options(q: argparse.ArgumentParser, tui: bool) -> None:
    from tools.arena.web.cli import add_view_options

    add_view_options(q, tui=tui)


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point (``kobot-arena = tools.arena.cli:main``); returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        if args.command in ("run", "watch"):
            return _experiment(args)
        if args.command == "calibrate":
            return _calibrate(args)
        if args.command == "replay":
            return _replay(args)
        return _validate(args)
    except (ConfigError, InventoryError, ValueError) as exc:
        fail(str(exc), PROG)
    except KeyboardInterrupt:
        fail("interrupted", PROG, code=130)


# -- shared resolution ------------------------------------------------------------------------


def _split_overrides(texts: Sequence[str]) -> tuple[list[tuple[str, Any]], list[tuple[str, Any]]]:
    """(scenario overrides, station-config overrides) from ``--set`` texts."""
    scenario, station = [], []
    for text in texts:
        key, value = parse_override(text)
        if key.startswith(STATION_PREFIX):
            station.append((key[len(STATION_PREFIX) :], value))
        else:
            scenario.append((key, value))
    return scenario, station


def _settings(args: argparse.Namespace, extra: Sequence[tuple[str, Any]]) -> Any:
    from tools.arena.config import load_station_config

    overrides = list(extra)
    for flag, key in (("hold_s", "hold_s"), ("up", "up"), ("lease_s", "lease_s")):
        value = getattr(args, flag, None)
        if value is not None:
            overrides.append((key, value))
    return load_station_config(getattr(args, "config", None), overrides)


def _until(text: str | None) -> tuple[float | None, bool]:
    """``--until``: (seconds or None, steady?)."""
    if text is None:
        return None, False
    if text == "steady":
        return None, True
    try:
        seconds = float(text)
    except ValueError:
        seconds = math.nan
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"--until {show(text)}: expected 'steady' or a number of seconds > 0")
    return seconds, False


def _open(url: str, settings: Any, bodies: Sequence[int]) -> Any:
    from tools.arena.sources import SourceError, open_source

    try:
        return open_source(
            url,
            up=settings.up,
            transform=settings.transform,
            bodies=bodies,
            overhead=settings.overhead,
            connect_timeout=settings.connect_timeout_s,
        )
    except SourceError as exc:
        fail(str(exc), PROG)


# -- run / watch ------------------------------------------------------------------------------


def _experiment(args: argparse.Namespace) -> int:
    from sim_hal.scenario import load_scenario
    from tools.arena.record import out_dir_problem
    from tools.arena.run import Experiment, run_experiment
    from tools.arena.station import ArenaRobot, Station

    control = args.command == "run"
    scen_over, station_over = _split_overrides(args.overrides)
    settings = _settings(args, station_over)
    until, steady = _until(args.until)
    scenario = load_scenario(args.scenario, scen_over)
    robots_inv = limited(load_inventory(args.inventory), args.limit)
    robots = [ArenaRobot(r.id, r.mocap_id, r.host, r.link_port) for r in robots_inv]  # type: ignore[arg-type]
    url = args.source or settings.source
    if not url:
        raise ValueError("--source URL is needed (or source: in the --config file)")
    if args.out is not None and (problem := out_dir_problem(args.out, args.force)):
        fail(problem, PROG)
    collect_dir = getattr(args, "collect", None)
    if collect_dir is not None:
        from tools.arena.run import fleet_tool

        if fleet_tool() is None:
            fail(
                "--collect: deploy/fleet is not in this install (it ships with the project's checkout)", PROG
            )
    link = _link(args, robots, settings) if args.key_file else None
    info = {
        "scenario": scenario.name,
        "command": f"{PROG} " + " ".join(sys.argv[1:]),
        "mode": args.command,
        "until": args.until,
    }
    station = Station.for_scenario(robots, scenario, settings, until, info)
    station.until = until
    truth = _truth(args.truth)  # (first: a --truth that cannot be had is the only line)
    source = _open(url, settings, [r.body for r in robots])
    say_source(source)
    if truth is not None:
        print(
            f"{PROG}: truth {args.truth}: {truth.welcome.get('scenario')}, {truth.welcome.get('robots')} "
            "slots (a rehearsal's: shown and recorded beside the tracked NAS, never used for it)",
            file=sys.stderr,
            flush=True,
        )
    mode = "rehearsal" if truth is not None else args.command
    if truth is not None:
        station.info["truth"] = args.truth
    live, desk = _live(args, scenario, robots, mode, until, url, control, truth)
    exp = Experiment(
        robots=robots,
        station=station,
        source=source,
        link=link,
        until_steady=steady,
        out=args.out,
        allow_missing=getattr(args, "allow_missing", False),
        control=control,
        collect=collect_dir,
        inventory=args.inventory,
        quiet=args.quiet,
        live=live,
        desk=desk,
        truth=truth,
        console=not args.tui,
    )
    return run_experiment(exp, settings, json_out=args.json)


def _truth(url: str | None) -> Any:
    """``--truth``: the world server's observer stream (None without it); exit 2 when it cannot be had."""
    if url is None:
        return None
    from tools.arena.truth import TruthError, TruthStream

    try:
        stream = TruthStream(url)
    except TruthError as exc:
        fail(str(exc), PROG)
    return stream


def _live(
    args: argparse.Namespace,
    scenario: Any,
    robots: Sequence[Any],
    mode: str,
    until: float | None,
    url: str,
    control: bool,
    truth: Any,
) -> tuple[Any, Any]:
    """``--web`` / ``--tui``: the live feed and (run with --web) the operator's desk; (None, None) without."""
    if not (args.web or args.tui):
        return None, None
    from tools.arena.live import LiveFeed, OperatorDesk
    from tools.arena.web import messages
    from tools.arena.web.cli import open_views

    desk = OperatorDesk() if control and args.web else None
    views = open_views(args, PROG, control=desk)
    scene = messages.scene_from_scenario(
        scenario,
        [r.id for r in robots],
        mode,
        duration=until,
        control=desk is not None,
        robot_radius=scenario.robot.radius,
        title=f"{scenario.name} · {len(robots)} robots · {url}",
    )
    return LiveFeed(views, scene, truth=truth.at if truth is not None else None), desk


def say_source(source: Any) -> None:
    info = getattr(source, "info", {})
    parts = [
        f"{k} {v}" for k, v in info.items() if k in ("mode", "listen", "group", "command", "natnet_version")
    ]
    print(f"{PROG}: source {info.get('url')}: " + ", ".join(parts), file=sys.stderr, flush=True)
    if info.get("warning"):
        print(f"{PROG}: warning: {info['warning']}", file=sys.stderr, flush=True)
    if info.get("supported") is False:
        print(
            f"{PROG}: warning: the server streams NatNet {info.get('natnet_version')}, which this station "
            "does not "
            "decode (3.0, 3.1, 4.0, 4.1): its frames are counted as unknown_version",
            file=sys.stderr,
            flush=True,
        )


def _link(args: argparse.Namespace, robots: list[Any], settings: Any) -> Any:
    from kobot_agent.link import (
        SENDER_RE,
        CounterError,
        KeyFileError,
        LinkClient,
        default_counter_file,
        default_sender,
        load_key,
    )
    from tools.arena.fleetlink import FleetLink

    try:
        key = load_key(args.key_file)
    except KeyFileError as exc:
        fail(str(exc), PROG)
    sender = args.sender or default_sender()
    if not SENDER_RE.fullmatch(sender):
        fail(f"--sender {show(sender)}: expected 1-64 characters of A-Za-z0-9._@:-", PROG)
    try:
        client = LinkClient(key, sender, args.counter_file or default_counter_file(sender))
    except (ValueError, CounterError) as exc:
        fail(str(exc), PROG)
    return FleetLink(robots, client, settings.link_timeout_s)


# -- calibrate ----------------------------------------------------------------------------------


def _calibrate(args: argparse.Namespace) -> int:
    from tools.arena.calibrate import POOR_M, WARN_M, average_poses, fit_rigid, snippet

    settings = _settings(args, [])
    url = args.source or settings.source
    if not url:
        raise ValueError("--source URL is needed (or source: in the --config file)")
    points = _points(args)
    if len(points) < 2:
        raise ValueError("calibrate needs two or more --point BODY=X,Y")
    if not (math.isfinite(args.seconds) and 0 < args.seconds <= 600):
        raise ValueError(f"--seconds {args.seconds:g}: expected 0 < S <= 600")
    from dataclasses import replace

    from tools.arena.sources import IDENTITY

    source = _open(url, replace(settings, transform=IDENTITY), list(points))
    try:
        seen = average_poses(source, list(points), args.seconds)
    finally:
        source.close()
    missing = [b for b in points if b not in seen]
    if missing:
        stats = {k: v for k, v in source.stats().items() if v}
        fail(
            f"not tracked in {args.seconds:g} s: bodies {', '.join(map(str, missing))} "
            f"(source counts: {stats})",
            PROG,
        )
    bodies = list(points)
    fit = fit_rigid([(seen[b].x, seen[b].y) for b in bodies], [points[b] for b in bodies])
    text = snippet(fit, url, settings.up, points)
    for b, r in zip(bodies, fit.residuals, strict=True):
        print(
            f"{PROG}: body {b}: floor ({seen[b].x:.4f}, {seen[b].y:.4f}) over {seen[b].frames} frames "
            f"(spread {seen[b].spread * 1000:.1f} mm) -> residual {r * 1000:.1f} mm",
            file=sys.stderr,
        )
    if args.json:
        doc = {
            "transform": {
                "theta_deg": fit.transform.theta_deg,
                "tx": fit.transform.tx,
                "ty": fit.transform.ty,
            },
            "up": settings.up,
            "source": url,
            "residuals_m": list(fit.residuals),
            "rms_m": fit.rms,
            "max_m": fit.max,
            "mirror_rms_m": fit.mirror_rms,
            "bodies": {str(b): {"x": seen[b].x, "y": seen[b].y, "frames": seen[b].frames} for b in bodies},
        }
        print(strict_json(doc, rounding=False))
    else:
        sys.stdout.write(text)
    if len(points) >= 3 and fit.mirror_rms < fit.rms / 2:
        print(f"{PROG}: warning: a mirror image fits these points better: is --up right?", file=sys.stderr)
    if fit.max > POOR_M:
        print(f"{PROG}: error: residual {fit.max * 1000:.0f} mm: check the points and --up", file=sys.stderr)
        return 1
    if fit.max > WARN_M:
        print(f"{PROG}: warning: residual {fit.max * 1000:.0f} mm is large", file=sys.stderr)
    return 0


def _points(args: argparse.Namespace) -> dict[int, tuple[float, float]]:
    ids = {}
    if args.inventory is not None:
        ids = {r.id: r.mocap_id for r in load_inventory(args.inventory)}
    out: dict[int, tuple[float, float]] = {}
    for text in args.point:
        name, _, coords = text.partition("=")
        xy = coords.split(",")
        try:
            x, y = (float(v) for v in xy)
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError
        except ValueError:
            raise ValueError(f"--point {show(text)}: expected BODY=X,Y (metres)") from None
        if name.strip().isdigit():
            body = int(name)
        elif name in ids:
            body = ids[name]
        else:
            raise ValueError(
                f"--point {show(text)}: {show(name)} is neither a body id nor a robot of --inventory"
            )
        if body in out:
            raise ValueError(f"--point {show(text)}: body {body} given twice")
        out[body] = (x, y)
    return out


# -- replay -------------------------------------------------------------------------------------


def _replay(args: argparse.Namespace) -> int:
    from sim_hal.scenario import load_scenario
    from tools.arena.record import RunFolder, out_dir_problem
    from tools.arena.run import print_summary, replay_folder
    from tools.arena.sources import SourceError
    from tools.arena.sources.replay import ReplaySource
    from tools.arena.station import ArenaRobot, Station

    path: Path = args.run
    poses = path / "poses.csv" if path.is_dir() else path
    recorded: dict[str, Any] = {}
    if path.is_dir() and (path / "summary.json").is_file():
        try:
            recorded = json.loads((path / "summary.json").read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ValueError(f"{path / 'summary.json'}: not readable JSON ({exc})") from None
    scen_over, station_over = _split_overrides(args.overrides)
    rec_settings = recorded.get("settings") or {}
    steady = rec_settings.get("steady") or {}
    base = [(f"steady.{k}", steady[k]) for k in ("window", "lag", "tol", "min_fraction") if k in steady]
    for key in ("hold_s", "align_samples"):
        if key in rec_settings:
            base.append((key, rec_settings[key]))
    settings = _settings(args, [*base, *station_over])
    name = args.scenario or recorded.get("scenario")
    if not name:
        raise ValueError(f"{path}: no summary.json naming the scenario: give --scenario")
    if args.scenario is None and "cue" in rec_settings:  # the recorded cue, as the run had it
        cue = rec_settings["cue"]
        scen_over = [("cue.x", cue["x"]), ("cue.y", cue["y"]), ("cue.radius", cue["radius"]), *scen_over]
    scenario = load_scenario(name, scen_over)
    try:
        source = ReplaySource(str(poses))
    except SourceError as exc:
        fail(str(exc), PROG)
    inventory = recorded.get("inventory")
    if inventory:
        robots = [
            ArenaRobot(r["id"], int(r["body"]), r.get("host", ""), int(r.get("port", 0))) for r in inventory
        ]
    else:  # robots as the file names them (a converted kobot-sim trajectory, say)
        robots = [ArenaRobot(label, body) for body, label in sorted(_labels(poses).items())]
    move = rec_settings.get("move")
    duration = recorded.get("duration_s")
    info = {"scenario": scenario.name, "replay_of": str(path), "method": recorded.get("method")}
    if args.until is not None and not (math.isfinite(args.until) and args.until > 0):
        raise ValueError(f"--until {args.until:g}: expected seconds > 0")
    planned = args.until if args.until is not None else steady.get("planned_s")  # as the run had it
    station = Station.for_scenario(robots, scenario, settings, planned, info)
    station.until = args.until
    if settings.align_samples and rec_settings.get("t0_source") is not None:
        station.grid_t0 = float(rec_settings["t0_source"])
    if move is not None and args.scenario is None:
        station.move = (float(move["x"]), float(move["y"]), float(move["t"]))
        station.change_time = station.move[2]
    folder = None
    if args.out is not None:
        if problem := out_dir_problem(args.out, args.force):
            fail(problem, PROG)
        folder = RunFolder(args.out, poses=False)
        station.observers.append(folder)
    index, views = None, []
    if args.web:  # opened first: its URL before the summary, which stays the last line of stdout
        from tools.arena.replayview import ReplayIndex
        from tools.arena.web.cli import open_views

        views = open_views(args, PROG)
        index = ReplayIndex(station)
        station.observers.append(index)
    replay_folder(station, source, duration if args.scenario is None and args.until is None else None)
    summary = station.summary()
    summary["source_stats"] = source.stats()
    source.close()
    if folder is not None:
        folder.write_summary(summary)
        folder.close()
    print_summary(summary, args.json)
    if index is not None:
        from tools.arena.replayview import serve_replay

        return serve_replay(views, PROG, index, scenario, path, recorded)
    return 0


def _labels(poses: Path) -> dict[int, str]:
    """Body id -> robot label of every row of a poses CSV (one pass over the file)."""
    from tools.arena.sources.replay import ReplaySource

    source = ReplaySource(str(poses))
    try:
        while source.read(0.0) is not None:
            pass
        return dict(source.labels)
    finally:
        source.close()


# -- validate-steady ------------------------------------------------------------------------------


def _validate(args: argparse.Namespace) -> int:
    from tools.arena.steady import SteadyRule
    from tools.arena.validate import format_table, parse_methods, parse_seeds, validate

    seeds = parse_seeds(args.seeds)
    scenarios = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    methods = parse_methods(args.methods)
    if args.workers < 1:
        raise ValueError("--workers must be at least 1")
    given = {"lag": args.lag, "tol": args.tol, "min_fraction": args.min_fraction}
    rule = build(SteadyRule, {k: v for k, v in given.items() if v is not None})
    report = validate(scenarios, methods, seeds, rule=rule, workers=args.workers)
    print(format_table(report), file=sys.stderr if args.json else sys.stdout)
    if args.json:
        print(strict_json(report))
    if report["agrees"]:
        return 0
    need = report["agreement_required"]
    short = [f"{g['name']} ({g['within']:.0%})" for g in report["groups"] if g["within"] < need]
    print(
        f"kobot-arena validate-steady: within in fewer than {need:.0%} of the runs: " + ", ".join(short),
        file=sys.stderr,
    )
    return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
