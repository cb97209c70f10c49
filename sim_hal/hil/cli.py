"""``kobot-hil``: run a swarm whose robot 0 goes through the real kobot backend (docs/hil.md)."""

from __future__ import annotations

import argparse
import sys
import time

from hal.cliutil import Parser, add_set_option, fail, number
from hal.config import ConfigError, parse_override, range_at, show
from kobot_agent import __version__
from kobot_agent.methods.registry import names as method_names
from sim_hal.cli import SEED, print_summary
from sim_hal.hil.run import MCUS, HilRun
from sim_hal.scenario import PRESETS, Scenario, load_scenario


def camera_size(text: str) -> tuple[int, int]:
    """``WxH`` (argparse type), each side 32..4096 pixels."""
    w, sep, h = text.partition("x")
    side = number(int, 32, 4096)
    try:
        if not sep:
            raise argparse.ArgumentTypeError("")
        return side(w), side(h)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"got {show(text)}, expected WxH, each 32..4096 pixels") from None


def build_parser() -> Parser:
    p = Parser(
        prog="kobot-hil",
        description="Run a swarm whose robot 0 goes through the real kobot backend.",
        version=__version__,
    )
    p.add_argument("--scenario", default="paper-static", help=f"preset ({', '.join(PRESETS)}) or a YAML file")
    robots = number(int, rng=range_at(Scenario, "robots"))
    p.add_argument(
        "--robots", type=robots, help="swarm size N (robot 0 on the kobot path; default: the scenario's)"
    )
    duration = number(float, rng=range_at(Scenario, "duration"))
    p.add_argument("--duration", type=duration, default=300.0, help="simulated seconds")
    p.add_argument("--seed", type=SEED, default=1, help="random seed")
    p.add_argument(
        "--method", choices=method_names(), help="aggregation method (built-in or installed plugin)"
    )
    p.add_argument(
        "--noise-deg",
        dest="noise_deg",
        type=number(float, rng=range_at(Scenario, "noise.sigma_deg")),
        help="odometry noise sigma_n (deg; default: the scenario's)",
    )
    add_set_option(p, "override any scenario or controller parameter by dotted key")
    p.add_argument(
        "--camera-size",
        default="320x240",
        type=camera_size,
        help="emulated camera resolution WxH (32..4096 each)",
    )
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
    return p


def _one_line(exc: Exception) -> str:
    """A failed firmware build reports the compiler's last lines: keep the first."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else repr(exc)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    flags = {"robots": args.robots, "duration": args.duration, "controller.method": args.method}
    flags["noise.sigma_deg"] = args.noise_deg
    overrides = [(k, v) for k, v in flags.items() if v is not None]
    try:
        overrides += [parse_override(text) for text in args.overrides]
        scenario = load_scenario(args.scenario, overrides)
        size = args.camera_size
    except (ConfigError, ValueError) as exc:
        fail(str(exc), "kobot-hil")
    if args.firmware is not None and args.mcu != "firmware":
        fail("--firmware needs --mcu firmware", "kobot-hil")
    start = time.perf_counter()
    try:
        run = HilRun(scenario, args.seed, size, mcu=args.mcu, firmware=args.firmware)
    except Exception as exc:
        fail(f"cannot start the kobot path: {_one_line(exc)}", "kobot-hil", code=1)

    def progress(t: float) -> None:
        if not args.quiet:
            print(
                f"kobot-hil: t {t:7.0f} / {scenario.duration:.0f} s  NAS {run.swarm.world.nas():.2f}",
                file=sys.stderr,
            )

    try:
        with run:
            run.run(scenario.duration, progress)
            summary = run.summary()
    except KeyboardInterrupt:
        fail("interrupted", "kobot-hil", code=130)
    except Exception as exc:  # a BackendFault mid-run: the kobot path failed
        fail(f"tick {run.ticks}: {exc}", "kobot-hil", code=1)
    summary["wall_seconds"] = round(time.perf_counter() - start, 3)
    print_summary(summary, args.json)
    return 0
