"""``kobot-hil``: run a swarm whose robot 0 goes through the real kobot backend (docs/hil.md)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from hal.cliutil import Parser, add_set_option, fail, interruptible
from hal.config import ConfigError, parse_override
from hal.rundir import claim
from kobot_agent import __version__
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
    p.add_argument("--scenario", default="paper-static", help=f"preset ({', '.join(PRESETS)}) or a YAML file")
    p.add_argument(
        "--robots", type=int, help="swarm size N (robot 0 on the kobot path; default: the scenario's)"
    )
    p.add_argument("--duration", type=float, default=300.0, help="simulated seconds")
    p.add_argument("--seed", type=int, default=1, help="random seed")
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
    flags = {"robots": args.robots, "duration": args.duration, "controller.method": args.method}
    flags["noise.sigma_deg"] = args.noise_deg
    overrides = [(k, v) for k, v in flags.items() if v is not None]
    try:
        overrides += [parse_override(text) for text in args.overrides]
        scenario = load_scenario(args.scenario, overrides)
        w, _, h = args.camera_size.partition("x")
        size = (int(w), int(h))
    except (ConfigError, ValueError) as exc:
        fail(str(exc), "kobot-hil")
    if args.firmware is not None and args.mcu != "firmware":
        fail("--firmware needs --mcu firmware", "kobot-hil")
    if args.out is not None:
        claim(args.out, force=args.force, prog="kobot-hil", owned=OUT_FILES)
    start = time.perf_counter()
    try:
        run = HilRun(scenario, args.seed, size, mcu=args.mcu, firmware=args.firmware, progress=_building)
    except Exception as exc:
        fail(f"cannot start the kobot path: {_one_line(exc)}", "kobot-hil", code=1)
    if run.fov_note is not None:
        print(f"kobot-hil: {run.fov_note}", file=sys.stderr)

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
    except Exception as exc:  # a BackendFault mid-run: the kobot path failed
        fail(f"tick {run.ticks}: {exc}", "kobot-hil", code=1)
    summary["wall_seconds"] = round(time.perf_counter() - start, 3)
    summary["kernel"] = kernel.name(run.swarm)
    if args.out is not None:
        provenance.describe_run(
            args.out, scenario, prog="kobot-hil", argv=argv, kernel=summary["kernel"], seed=args.seed,
            extra={"mcu": args.mcu, "camera_size": list(size), "camera_fov_deg": run.camera_fov_deg},
        )  # fmt: skip
        write_outputs(args.out, run.swarm, {**summary, "parameters": provenance.parameters(scenario)})
    print_summary(summary, args.json)
    return 0


def _building(line: str) -> None:
    """The firmware's first build takes about a minute: show its progress, one line a step."""
    print(f"kobot-hil: building the firmware: {line}", file=sys.stderr, flush=True)
