"""``kobot-hil``: run a swarm whose robot 0 goes through the real kobot backend (docs/hil.md)."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

from hal.cliutil import Parser, add_set_option, fail, interruptible
from hal.config import ConfigError, parse_override
from hal.rundir import claim
from kobot_agent import __version__
from kobot_agent.config import ROBOT_ID
from kobot_agent.methods.registry import names as method_names
from sim_hal import kernel, provenance
from sim_hal.cli import OUT_FILES, print_summary, write_outputs
from sim_hal.hil.run import MCUS, HilRun
from sim_hal.scenario import PRESETS, load_scenario


def build_parser() -> Parser:
    p = Parser(
        prog="kobot-hil",
        description="Run a swarm whose robot 0 goes through the real kobot backend.",
        version=__version__,
    )
    p.add_argument("--scenario", help=f"preset ({', '.join(PRESETS)}) or a YAML file (default: paper-static)")
    p.add_argument(
        "--robots", type=int, help="swarm size N (robot 0 on the kobot path; default: the scenario's)"
    )
    p.add_argument(
        "--duration", type=float, help="simulated seconds (default: 300; with --world: until the run ends)"
    )
    p.add_argument("--seed", type=int, help="random seed (default: 1)")
    p.add_argument(
        "--world",
        metavar="tcp://HOST:PORT",
        help="be one robot of this world server (kobot-sim serve) instead of robot 0 of a private swarm",
    )
    p.add_argument("--id", dest="robot_id", help="with --world: this robot's id (its slot is the server's)")
    p.add_argument(
        "--method", choices=method_names(), help="aggregation method (built-in or installed plugin)"
    )
    p.add_argument(
        "--noise-deg",
        dest="noise_deg",
        type=float,
        help="odometry noise sigma_n (deg; default: the scenario's)",
    )
    add_set_option(p, "override any scenario or controller parameter by dotted key")
    p.add_argument("--camera-size", default="320x240", help="emulated camera resolution WxH")
    p.add_argument(
        "--mcu",
        choices=MCUS,
        default="emulator",
        help="robot 0's microcontroller: the Python emulator (default) or the compiled firmware core",
    )
    p.add_argument(
        "--firmware",
        metavar="PATH",
        help="with --mcu firmware: a built kobot-mcu-sim or the firmware/ sources (default: found and built)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON on the last line")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument(
        "--out",
        type=Path,
        help="write kobot-sim's files (nas.csv, summary.json, world.json, run.yaml, scenario.yaml) here",
    )
    p.add_argument("--force", action="store_true", help="replace an earlier run's files in --out")
    return p


def _one_line(exc: Exception) -> str:
    """A failed firmware build reports the compiler's last lines: keep the first."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else repr(exc)


@interruptible("kobot-hil")
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    args.argv = sys.argv[1:] if argv is None else list(argv)
    if args.world is not None:
        return _main_world(args)
    if args.robot_id is not None:
        fail("--id needs --world (robot 0 of a private swarm has no id)", "kobot-hil")
    flags = {"robots": args.robots, "duration": 300.0 if args.duration is None else args.duration}
    flags.update({"controller.method": args.method, "noise.sigma_deg": args.noise_deg})
    overrides = [(k, v) for k, v in flags.items() if v is not None]
    try:
        overrides += [parse_override(text) for text in args.overrides]
        scenario = load_scenario(args.scenario or "paper-static", overrides)
        size = _size(args)
    except (ConfigError, ValueError) as exc:
        fail(str(exc), "kobot-hil")
    _check_firmware(args)
    if args.out is not None:
        claim(args.out, force=args.force, prog="kobot-hil", owned=OUT_FILES)
    start = time.perf_counter()
    try:
        run = HilRun(
            scenario,
            1 if args.seed is None else args.seed,
            size,
            mcu=args.mcu,
            firmware=args.firmware,
            progress=_building,
        )
    except Exception as exc:
        fail(f"cannot start the kobot path: {_one_line(exc)}", "kobot-hil", code=1)
    if run.fov_note is not None:
        print(f"kobot-hil: {run.fov_note}", file=sys.stderr)

    def progress(t: float) -> None:
        if not args.quiet:
            print(
                f"kobot-hil: t {t:7.0f} / {scenario.duration:.0f} s  NAS {run.world.nas():.2f}",
                file=sys.stderr,
            )

    return _run(run, scenario.duration, progress, args, start)


def _size(args: Any) -> tuple[int, int]:
    w, _, h = args.camera_size.partition("x")
    return int(w), int(h)


def _check_firmware(args: Any) -> None:
    if args.firmware is not None and args.mcu != "firmware":
        fail("--firmware needs --mcu firmware", "kobot-hil")


def _main_world(args: Any) -> int:
    """``--world URL --id ID``: one robot of a world server, on the kobot path."""
    from sim_hal.hil.world import RemoteWorld
    from sim_hal.serve.client import JoinRefused, WorldGone
    from sim_hal.serve.wire import REFUSALS, parse_world_url

    owned = {"--scenario": args.scenario, "--robots": args.robots, "--seed": args.seed}
    owned.update({"--method": args.method, "--noise-deg": args.noise_deg, "--set": args.overrides or None})
    owned["--out"] = args.out  # the world server's --out records the run's ground truth
    given = [flag for flag, value in owned.items() if value is not None]
    if given:
        fail(f"{', '.join(given)}: with --world the world server owns the scenario", "kobot-hil")
    if args.robot_id is None or not ROBOT_ID.fullmatch(args.robot_id):
        fail("--world needs --id ID (1-64 characters of A-Za-z0-9._-)", "kobot-hil")
    try:
        parse_world_url(args.world)
        size = _size(args)
    except ValueError as exc:
        fail(f"--world: {exc}" if "--" not in str(exc) else str(exc), "kobot-hil")
    _check_firmware(args)
    start = time.perf_counter()
    try:
        world = RemoteWorld(args.world, args.robot_id)
    except JoinRefused as exc:
        fail(
            f"{args.world} refused {args.robot_id}: {exc} ({exc.code})",
            "kobot-hil",
            code=2 if exc.code in REFUSALS else 1,
        )
    except (WorldGone, ValueError) as exc:
        fail(str(exc), "kobot-hil", code=1)
    try:
        run = HilRun(None, None, size, mcu=args.mcu, firmware=args.firmware, world=world)
    except Exception as exc:
        world.close()
        fail(f"cannot start the kobot path: {_one_line(exc)}", "kobot-hil", code=1)

    def progress(t: float) -> None:
        if not args.quiet:
            print(f"kobot-hil: t {t:7.0f} s in {args.world} (slot {world.slot})", file=sys.stderr)

    return _run(run, args.duration, progress, args, start)


def _run(run: HilRun, duration: float | None, progress: Any, args: Any, start: float) -> int:
    try:
        with run:
            run.run(duration, progress)
            summary = run.summary()
    except Exception as exc:  # a BackendFault mid-run: the kobot path failed
        fail(f"tick {run.ticks}: {exc}", "kobot-hil", code=1)
    summary["wall_seconds"] = round(time.perf_counter() - start, 3)
    if run.swarm is not None:  # a world server's robot: the server knows how it steps
        summary["kernel"] = kernel.name(run.swarm)
    if args.out is not None:  # only a private swarm's run (--world refuses --out)
        scenario, seed = run.swarm.scenario, run.swarm.seed
        provenance.describe_run(
            args.out, scenario, prog="kobot-hil", argv=args.argv, kernel=summary["kernel"], seed=seed,
            extra={"mcu": args.mcu, "camera_size": list(_size(args)), "camera_fov_deg": run.camera_fov_deg},
        )  # fmt: skip
        write_outputs(args.out, run.swarm, {**summary, "parameters": provenance.parameters(scenario)})
    print_summary(summary, args.json)
    return 0


def _building(line: str) -> None:
    """The firmware's first build takes about a minute: show its progress, one line a step."""
    print(f"kobot-hil: building the firmware: {line}", file=sys.stderr, flush=True)
