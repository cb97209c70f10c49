"""``kobot-sim``: one swarm simulation per call (``kobot-sim serve``: the world server, sim_hal/serve).

kobot-sim --scenario paper-static --method beeclust --robots 10 --duration 50000 --seed 1
          [--set KEY=VALUE ...] [--out DIR] [--snapshot FILE.png] [--json]
          [--trajectory FILE.csv] [--animate FILE.gif|FILE.mp4] (sim_hal/watch.py)
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

from hal.cliutil import (
    Parser,
    add_set_option,
    check_output_file,
    csv_line,
    fail,
    interruptible,
    require_module,
    rounded,
    strict_json,
)
from hal.config import ConfigError, parse_override
from hal.rundir import claim
from kobot_agent import __version__
from kobot_agent.methods.registry import names as method_names
from kobot_agent.trace import TRACE_COLUMNS as TRACE_COLUMNS  # re-exported: the trace schema
from kobot_agent.trace import TRACE_HEADER, trace_line
from sim_hal import kernel, provenance
from sim_hal.scenario import PRESETS, load_scenario
from sim_hal.swarm import Swarm
from sim_hal.watch import add_options as add_watch_options
from sim_hal.watch import plan as plan_watch

#: the CSV files' columns (numbers rounded by hal.cliutil's policy, by column name); trace.csv's
#: TRACE_COLUMNS are the robot's own (kobot_agent.trace), shared with the on-robot trace
NAS_COLUMNS = ("t", "nas")
#: what kobot-sim writes into --out (--force removes these before a new run writes them)
OUT_FILES = ("nas.csv", "summary.json", "world.json", "trace.csv", "learning", "run.yaml", "scenario.yaml")

#: shorthand flags and the dotted key each one sets
SHORTHANDS = {
    "method": "controller.method",
    "robots": "robots",
    "duration": "duration",
    "schedule": "controller.rla.schedule",
    "amp": "controller.rla.amp",
    "period": "controller.rla.period",
    "sigma": "controller.rla.sigma",
    "epsilon": "controller.rla.epsilon",
    "tau_e": "controller.lba.tau_e",
    "noise_deg": "noise.sigma_deg",
    "noise_model": "noise.model",
}


def build_parser() -> Parser:
    p = Parser(
        prog="kobot-sim",
        description="Run one simulated swarm-aggregation experiment. "
        "kobot-sim serve --help: the world server that robot processes join.",
        version=__version__,
    )
    p.add_argument("--scenario", default="paper-static", help=f"preset ({', '.join(PRESETS)}) or a YAML file")
    p.add_argument(
        "--method", choices=method_names(), help="aggregation method (built-in or installed plugin)"
    )
    p.add_argument("--robots", type=int, help="swarm size N")
    p.add_argument("--duration", type=float, help="simulated seconds")
    p.add_argument("--seed", type=int, default=1, help="random seed (same seed, same run)")
    p.add_argument("--schedule", choices=("cyclical", "vdbe", "constant"), help="RLA epsilon schedule")
    p.add_argument("--amp", type=float, help="cyclical schedule amplitude AMP")
    p.add_argument("--period", type=float, help="cyclical schedule period p (epochs)")
    p.add_argument("--sigma", type=float, help="VDBE inverse sensitivity")
    p.add_argument("--epsilon", type=float, help="constant schedule epsilon")
    p.add_argument("--tau-e", dest="tau_e", type=int, help="LBA error threshold")
    p.add_argument("--noise-deg", dest="noise_deg", type=float, help="odometry noise sigma_n (deg)")
    p.add_argument(
        "--noise-model",
        dest="noise_model",
        choices=("paper", "independent", "drift"),
        help="odometry noise model",
    )
    add_set_option(
        p,
        "override any scenario or controller parameter by dotted key (docs/scenarios.md); "
        "sim.exact=true steps every robot every tick, ignoring the controllers' promises "
        "(slower, bit-identical results)",
    )
    p.add_argument(
        "--out",
        type=Path,
        help="write nas.csv, summary.json, run.yaml, scenario.yaml (and learning output) here; "
        "an existing folder must be empty unless --force",
    )
    p.add_argument("--force", action="store_true", help="replace an earlier run's files in --out")
    p.add_argument("--snapshot", type=Path, help="draw the world at the end of the run (PNG)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on the last line")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    add_watch_options(p)
    for action in p._actions:  # a shorthand's default is its key's value in the scenario
        if action.dest in SHORTHANDS:
            action.help = f"{action.help} (sets {SHORTHANDS[action.dest]}; default: the scenario's)"
    return p


def overrides_from(args: Any) -> list[tuple[str, Any]]:
    """Shorthand flags first, then ``--set`` (so ``--set`` wins)."""
    out = [(key, getattr(args, flag)) for flag, key in SHORTHANDS.items() if getattr(args, flag) is not None]
    for text in args.overrides:
        out.append(parse_override(text))
    return out


@interruptible("kobot-sim")
def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["serve"]:  # the world server (sim_hal/serve): kobot-sim serve --help
        from sim_hal.serve.cli import main as serve

        return serve(argv[1:])
    args = build_parser().parse_args(argv)
    args.argv = argv
    try:
        scenario = load_scenario(args.scenario, overrides_from(args))
        swarm = Swarm(scenario, args.seed, trace=args.out is not None)
    except (ConfigError, ValueError) as exc:
        fail(str(exc), "kobot-sim")
    if args.snapshot is not None and args.snapshot.suffix.lower() != ".png":
        fail(f"--snapshot {args.snapshot}: expected a .png file name", "kobot-sim")
    check_outputs(args)
    watch = plan_watch(args, scenario)
    tty = sys.stderr.isatty()

    def progress(t: float) -> None:
        if args.quiet:
            return
        line = f"kobot-sim: t {t:9.0f} / {scenario.duration:.0f} s  NAS {swarm.world.nas():.2f}"
        print(("\r" + line) if tty else line, end="" if tty else "\n", file=sys.stderr, flush=True)

    start = time.perf_counter()
    if watch is None:  # Ctrl-C or SIGTERM: one line (interruptible)
        swarm.run(scenario.duration, progress)
    else:
        watch.run(swarm, scenario.duration, progress)
    summary = swarm.summary()
    summary["wall_seconds"] = round(time.perf_counter() - start, 3)
    summary["kernel"] = kernel.name(swarm)
    if tty and not args.quiet:
        print(file=sys.stderr)
    if args.out is not None:
        provenance.describe_run(
            args.out, scenario, prog="kobot-sim", argv=args.argv, kernel=summary["kernel"], seed=args.seed
        )
        write_outputs(args.out, swarm, {**summary, "parameters": provenance.parameters(scenario)})
    if args.snapshot is not None:
        from sim_hal.snapshot import render_swarm, write_png

        write_png(args.snapshot, render_swarm(swarm))
    problem = watch.write(swarm) if watch is not None else None
    print_summary(summary, args.json)
    if problem is not None:  # the run and its other outputs are kept; the animation is not
        fail(problem, "kobot-sim", code=1)
    return 0


def check_outputs(args: Any) -> None:
    """Refuse an unwritable ``--out`` (or one holding another run, without ``--force``) or
    ``--snapshot`` in one line, before the run."""
    if args.out is not None:
        claim(args.out, force=args.force, prog="kobot-sim", owned=OUT_FILES)
    if args.snapshot is not None:
        check_output_file(args.snapshot, "--snapshot", "kobot-sim")
        require_module("matplotlib", "--snapshot", "kobot-sim")


def print_summary(summary: dict[str, Any], as_json: bool) -> None:
    """One JSON object on one line, or one ``key: value`` line per figure (numbers rounded alike)."""
    if as_json:
        print(strict_json(summary))
    else:
        for key, value in rounded(summary).items():
            print(f"{key:>26}: {value}")


def write_outputs(out: Path, swarm: Swarm, summary: dict[str, Any]) -> None:
    """NAS samples (CSV), summary and world (JSON); for a learning method each robot's final
    learning state, and for any method that took actions the trace of every finished action
    (epsilon and reward, from the controllers' events)."""
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "nas.csv", NAS_COLUMNS, swarm.samples)
    (out / "summary.json").write_text(strict_json(summary, indent=2) + "\n")
    world = swarm.world_description()
    # where the run left every robot (ground truth): the trajectory CSV has the whole run
    world["robots"] = [
        {**swarm.world.pose(i)._asdict(), "state": c.state.name} for i, c in enumerate(swarm.controllers)
    ]
    (out / "world.json").write_text(strict_json(world, indent=2) + "\n")
    write_learning(out, swarm, range(len(swarm.controllers)))


def write_csv(path: Path, columns: tuple[str, ...], rows: Any) -> None:
    """A CSV file: the header, then one line per row (numbers rounded by their column's name)."""
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(",".join(columns) + "\n")
        fh.writelines(csv_line(columns, row) for row in rows)


def write_learning(out: Path, swarm: Swarm, robots: Any) -> None:
    """``learning/robot-NNN.json`` and ``trace.csv`` for ``robots`` (indexes of the swarm's
    controllers): each one's final learning state (learning methods), and every finished action
    of any method that took actions."""
    robots = list(robots)
    states = {i: swarm.controllers[i].method.learning_state() for i in robots}
    if any(s is not None for s in states.values()):
        learning = out / "learning"
        learning.mkdir(exist_ok=True)
        for i, state in states.items():
            if state is not None:
                (learning / f"robot-{i:03d}.json").write_text(json.dumps(state.to_dict()) + "\n")
    traces = {i: swarm.recorders[i].rows or [] for i in robots}
    if not any(traces.values()) and all(s is None for s in states.values()):
        return
    with open(out / "trace.csv", "w", encoding="utf-8") as fh:
        fh.write(TRACE_HEADER)
        for i, rows in traces.items():
            fh.writelines(trace_line(i, r) for r in rows)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
