"""kobot-experiments: reproduce the paper's simulation experiments (docs/model.md §7), and custom sweeps.

    kobot-experiments {environment,noise,sensitivity,period,traces,policy,real,all,fov}
                      [--out DIR] [--workers N] [--trials N] [--seed-base K] [--quick]
                      [--executor local|dask] [--scheduler tcp://HOST:8786]
                      [--no-cache] [--cache DIR] [--code-version HASH]
    kobot-experiments sweep --methods A,B [--set KEY=V1,V2,... ...] [--trials N]
                      [--duration S] [--scenario NAME|FILE.yaml] [--out DIR] [same runner options]
    kobot-experiments real RUN_DIR... [--out DIR] [--trials N] [--seed-base K] [same runner options]

Runs the grid, caches every run under DIR/cache, writes DIR/results.csv,
DIR/series.csv, one PNG per figure and DIR/REPORT.md (a sweep: results.csv and
sweep.png; real runs: REAL.md, fig14_real_runs.png and real.json).  Missing
matplotlib, an unwritable --out and bad sweep input are refused in one line (exit 2)
before anything runs.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hal import rundir
from hal.cliutil import Parser, add_set_option, fail, interruptible
from hal.config import ConfigError, to_dict
from kobot_agent import __version__
from tools.experiments import grids
from tools.experiments.export import write_csv
from tools.experiments.progress import Progress
from tools.experiments.runner import Cache, code_version, execute

PROG = "kobot-experiments"
NAMES = grids.PAPER
SWEEP_ONLY = ("methods", "overrides", "duration", "scenario")
FORMATS = ("png", "pdf", "svg")
#: what a run writes into --out (--force removes these first; the run cache is kept)
OUT_FILES = (
    "results.csv", "series.csv", "REPORT.md", "sweep.json", "run.yaml", "scenarios.yaml",
    *(f"*.{ext}" for ext in FORMATS),
)  # fmt: skip
#: the progress of the command being run: runs done of total (for the interrupt's one line)
_RUNNING: dict[str, Progress] = {}


def _resume_hint() -> str:
    progress = _RUNNING.get("progress")
    if progress is None or not progress.total:
        return "no run had started"
    return f"{progress.done} of {progress.total} runs done and cached; rerun the same command to resume"


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = Parser(prog=PROG, description=__doc__.split("\n")[0], version=__version__)
    p.add_argument(
        "experiment",
        choices=(*NAMES, "all", "fov", "sweep"),
        help="a figure of the paper, all of them, the field-of-view sweep (not in all) or a custom sweep",
    )
    p.add_argument(
        "runs",
        nargs="*",
        type=Path,
        metavar="RUN_DIR",
        help="real only: kobot-arena run folders, beside simulated runs of their preset and duration",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("out/experiments"),
        metavar="DIR",
        help="output directory (default: out/experiments)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        metavar="N",
        help="parallel runs (default: all cores)",
    )
    p.add_argument(
        "--trials",
        type=int,
        default=None,
        metavar="N",
        help=f"seeded trials per point (default: {grids.FULL_TRIALS}; {grids.QUICK_TRIALS} with --quick)",
    )
    p.add_argument(
        "--seed-base",
        type=int,
        default=0,
        metavar="K",
        help="trial t uses seed K + t, to calibrate on seeds a report does not use (default: 0)",
    )
    p.add_argument("--quick", action="store_true", help="short runs and 2 trials: a smoke run of the grids")
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="print how many runs there are (and how many are cached); run none",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace the results of another run in --out (the run cache there is kept)",
    )
    p.add_argument("--format", choices=FORMATS, default="png", help="figure file format (PNG at 300 dpi)")
    p.add_argument(
        "--executor", choices=("local", "dask"), default="local", help="where the runs go (default: local)"
    )
    p.add_argument(
        "--scheduler", default=None, metavar="ADDR", help="Dask scheduler address (default: a local cluster)"
    )
    p.add_argument("--no-cache", action="store_true", help="neither read nor write the run cache")
    p.add_argument(
        "--cache", type=Path, default=None, metavar="DIR", help="cache directory (default: OUT/cache)"
    )
    p.add_argument(
        "--code-version",
        default=None,
        metavar="HASH",
        help="use this code version in cache keys instead of hashing the sources "
        "(to re-render from a cache made before an unrelated edit)",
    )
    p.add_argument(
        "--notes",
        type=Path,
        default=None,
        metavar="FILE.md",
        help="append this Markdown file to REPORT.md as its notes (the reading of this run's claims); "
        "docs/REPORT.md is written with --notes docs/report-notes.md",
    )
    s = p.add_argument_group("sweep")
    s.add_argument(
        "--methods",
        default=None,
        metavar="A,B",
        help=f"comma-separated, of: {', '.join(grids.method_names())} (registered methods and RLA labels)",
    )
    add_set_option(
        s, "KEY=V1,V2,...: sweep a dotted scenario or controller key over these values (repeatable)"
    )
    s.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="simulated seconds per run (default: the scenario's)",
    )
    s.add_argument(
        "--scenario", default=None, metavar="NAME", help=f"preset or YAML file (default: {grids.STATIC})"
    )
    args = p.parse_args(argv)
    if args.workers < 1 or (args.trials is not None and args.trials < 1):
        p.error("--workers and --trials must be at least 1")
    if args.seed_base < 0:
        p.error("--seed-base must be at least 0")
    if args.scheduler and args.executor != "dask":
        p.error("--scheduler needs --executor dask")
    if args.runs and args.experiment != "real":
        p.error(f"RUN_DIR ({args.runs[0]}): only 'real' takes run folders")
    if args.experiment == "sweep":
        if args.methods is None:
            p.error("sweep needs --methods A,B,...")
        if args.quick:
            p.error("--quick is for the paper's grids; a sweep takes --trials and --duration")
        if args.duration is not None and args.duration <= 0:
            p.error("--duration must be positive")
    else:
        given = [
            f"--{n.replace('overrides', 'set')}" for n in SWEEP_ONLY if getattr(args, n) not in (None, [])
        ]
        if given:
            p.error(f"{', '.join(given)}: only for 'sweep'")
    return args


def preflight(args: argparse.Namespace) -> None:
    """Refuse, in one line and before any work, what would fail after it: no matplotlib, no output."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:  # the runs, the tables and the report need none: said once, up front
        args.figures = False
        print(
            f"{PROG}: matplotlib is not installed: results and REPORT.md without figures "
            "(for the figures: pip install 'kobot-agent[plot]')",
            file=sys.stderr,
        )
    else:
        args.figures = True
    if args.executor == "dask":
        try:
            import distributed  # noqa: F401
        except ImportError:
            fail("--executor dask needs the 'cluster' extra: pip install 'kobot-agent[cluster]'", PROG)
    if args.notes is not None:
        try:
            args.notes_text = args.notes.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            fail(f"--notes {args.notes}: cannot be read ({getattr(exc, 'strerror', None) or exc})", PROG)
    if args.dry_run:
        return
    # before the cache folder is made in it: refuse a folder holding another run
    rundir.claim(args.out, force=args.force, prog=PROG, owned=OUT_FILES, identity=identity(args))
    dirs = [("--out", args.out)]
    if not args.no_cache:
        dirs.append(("--cache", args.cache or args.out / "cache"))
    for flag, d in dirs:
        try:
            d.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryFile(dir=d):
                pass
        except OSError as exc:
            fail(f"{flag} {d}: not writable ({exc.strerror or exc})", PROG)


def identity(args: argparse.Namespace) -> dict[str, Any]:
    """What makes two invocations the same run (so a rerun into the same --out resumes it)."""
    keys = ("experiment", "quick", "trials", "seed_base", "methods", "overrides", "duration", "scenario")
    return {k: getattr(args, k) for k in keys}


def _scenarios(names: Sequence[str]) -> dict[str, Any]:
    """The resolved scenarios (with their controller config) that the runs start from."""
    from sim_hal.scenario import load_scenario

    return {name: to_dict(load_scenario(name)) for name in dict.fromkeys(names)}


@interruptible(PROG, _resume_hint)
def main(argv: Sequence[str] | None = None) -> int:
    args = parse(argv)
    _RUNNING.clear()
    started, load_start = time.monotonic(), os.getloadavg()
    sweep = None
    if args.experiment == "sweep":
        from tools.experiments import sweep as sweeps

        try:
            sweep = sweeps.build(
                args.scenario or grids.STATIC,
                [m.strip() for m in args.methods.split(",") if m.strip()],
                args.overrides,
                args.trials or grids.FULL_TRIALS,
                args.seed_base,
                args.duration,
            )
        except (ConfigError, ValueError, OSError) as exc:
            fail(str(exc), PROG)
    real_runs = None
    if args.runs:
        from tools.experiments import realruns

        try:
            real_runs = [realruns.load_run(path) for path in args.runs]
        except (realruns.RunFolderError, ConfigError) as exc:
            fail(str(exc), PROG)
    preflight(args)
    # import the simulator before hashing it and before the pool forks its workers
    import sim_hal.swarm  # noqa: F401
    from sim_hal import kernel

    version = args.code_version or code_version()
    git = "n/a (code version pinned)" if args.code_version else (rundir.commit() or "?")
    out: Path = args.out
    cache = None if args.no_cache else Cache(args.cache or out / "cache", version)
    if real_runs is not None:
        sims = realruns.simulated_runs(real_runs, args.trials or grids.FULL_TRIALS, args.seed_base)
        runs = sorted({r for rs in sims.values() for r in rs}, key=lambda r: -r.duration)
        chosen = []
    elif sweep is not None:
        runs = sweep.runs()
        chosen = []
    else:
        experiments = grids.build(quick=args.quick, trials=args.trials, seed_base=args.seed_base)
        chosen = [experiments[n] for n in (NAMES if args.experiment == "all" else (args.experiment,))]
        runs = grids.unique_runs(chosen)
    engine = "compiled" if kernel.available() else "python"
    head = f"{PROG} {args.experiment}: {len(runs)} runs"
    if args.dry_run:
        cached = (
            sum(cache.get(r) is not None for r in runs) if cache is not None and cache.root.is_dir() else 0
        )
        print(f"{head} ({cached} cached, {len(runs) - cached} to compute); dry run: nothing was run")
        return 0
    used = (
        [sweep.scenario] if sweep is not None else sorted({c.scenario for e in chosen for c in e.conditions})
    )
    rundir.describe(
        out, prog=PROG, argv=argv, code_version=version, kernel=engine, identity=identity(args),
        extra={"runs": len(runs), "workers": args.workers, "executor": args.executor},
        files={"scenarios.yaml": _scenarios(used)},
    )  # fmt: skip
    print(
        f"{head}, {args.workers} workers, code {version}, kernel {engine}{' (quick)' if args.quick else ''}",
        file=sys.stderr,
    )
    if engine == "python":
        print(f"{PROG}: {kernel.notice()}", file=sys.stderr)
    t0 = time.monotonic()
    results, stats = execute(
        runs,
        cache,
        workers=args.workers,
        executor=args.executor,
        scheduler=args.scheduler,
        progress=_RUNNING.setdefault("progress", Progress()),
    )
    sim_wall = time.monotonic() - t0
    meta = {
        "command": rundir.command_line(PROG, argv),
        "code_version": version,
        "git": git,
        "runs": stats.total,
        "computed": stats.computed,
        "cached": stats.cached,
        "sim_wall_s": sim_wall,
        "workers": args.workers,
        "quick": args.quick,
        "load_start": [round(x, 2) for x in load_start],
    }
    if real_runs is not None:
        written = realruns.write(out, real_runs, sims, results, meta)
        print(
            f"done in {time.monotonic() - started:.0f} s: {', '.join(p.name for p in written)} in {out}",
            file=sys.stderr,
        )
        return 0
    if sweep is not None:
        return _finish_sweep(out, sweep, results, meta, started, args.format if args.figures else None)
    write_csv(out, chosen, results)
    from tools.experiments import figures, report

    written = figures.draw_all(out, chosen, results, args.format) if args.figures else {}
    meta |= {"load": os.getloadavg(), "wall_s": time.monotonic() - started}
    notes = getattr(args, "notes_text", None)
    report.write(out / "REPORT.md", chosen, results, meta, figures=written, notes=notes)
    print(
        f"done in {time.monotonic() - started:.0f} s ({stats.computed} computed, {stats.cached} cached); "
        f"{len(written)} figures and REPORT.md in {out}",
        file=sys.stderr,
    )
    return 0


def _finish_sweep(out: Path, sweep: Any, results: dict, meta: dict, started: float, fmt: str | None) -> int:
    """Write a sweep's results.csv, sweep.FMT (no figure when ``fmt`` is None: no matplotlib) and
    sweep.json (the command, code, load and timings, the figure's caption)."""
    from tools.experiments import figures
    from tools.experiments import sweep as sweeps

    rows = sweeps.write_csv(out / "results.csv", sweep, results)
    figure = out / f"sweep.{fmt}" if fmt else None
    if figure is not None:
        sweeps.draw(figure, sweep, results)
    meta |= {
        "figure": figure.name if figure else None,
        "caption": figures.CAPTIONS.pop(figure, "") if figure else "",
        "load": [round(x, 2) for x in os.getloadavg()],
        "wall_s": round(time.monotonic() - started, 3),
        "scenario": sweep.scenario,
        "methods": list(sweep.methods),
        "keys": {k: list(v) for k, v in sweep.keys},
        "trials": sweep.trials,
        "seeds": [sweep.seed_base, sweep.seed_base + sweep.trials - 1],
        "duration": sweep.duration,
    }
    meta["sim_wall_s"] = round(meta["sim_wall_s"], 3)
    (out / "sweep.json").write_text(json.dumps(meta, indent=2) + "\n")
    print(
        f"done in {meta['wall_s']:.0f} s ({meta['computed']} computed, {meta['cached']} cached); "
        f"results.csv ({rows} rows), {figure.name + ' and ' if figure else ''}sweep.json in {out}",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
