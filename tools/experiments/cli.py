"""kobot-experiments: reproduce the paper's simulation experiments (docs/model.md §7).

    kobot-experiments {environment,noise,sensitivity,period,traces,policy,real,all}
                      [--out DIR] [--workers N] [--trials N] [--quick]
                      [--executor local|dask] [--scheduler tcp://HOST:8786]
                      [--no-cache] [--cache DIR] [--code-version HASH]

Runs the grid, caches every run under DIR/cache, writes DIR/results.csv,
DIR/series.csv, one PNG per figure and DIR/REPORT.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from tools.experiments import grids
from tools.experiments.export import write_csv
from tools.experiments.progress import Progress
from tools.experiments.runner import Cache, code_version, execute

NAMES = ("environment", "noise", "sensitivity", "period", "traces", "policy", "real")


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="kobot-experiments", description=__doc__.split("\n")[0])
    p.add_argument("experiment", choices=(*NAMES, "all"))
    p.add_argument("--out", type=Path, default=Path("out/experiments"), help="output directory")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="parallel runs (default: cores)")
    p.add_argument("--trials", type=int, default=None, help="seeded trials per grid point (default 5)")
    p.add_argument("--quick", action="store_true", help="short runs and 2 trials: a smoke run")
    p.add_argument("--executor", choices=("local", "dask"), default="local")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address (default: a local cluster)")
    p.add_argument("--no-cache", action="store_true", help="neither read nor write the run cache")
    p.add_argument("--cache", type=Path, default=None, help="cache directory (default: OUT/cache)")
    p.add_argument(
        "--code-version",
        default=None,
        help="use this code version in cache keys instead of hashing the sources "
        "(to re-render from a cache made before an unrelated edit)",
    )
    args = p.parse_args(argv)
    if args.workers < 1 or (args.trials is not None and args.trials < 1):
        p.error("--workers and --trials must be at least 1")
    if args.scheduler and args.executor != "dask":
        p.error("--scheduler needs --executor dask")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse(argv)
    # import the simulator before hashing it and before the pool forks its workers
    import sim_hal.swarm  # noqa: F401

    version = args.code_version or code_version()
    git = "n/a (code version pinned)" if args.code_version else _git_head()
    experiments = grids.build(quick=args.quick, trials=args.trials)
    chosen = [experiments[n] for n in (NAMES if args.experiment == "all" else (args.experiment,))]
    runs = grids.unique_runs(chosen)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    cache = None if args.no_cache else Cache(args.cache or out / "cache", version)
    print(
        f"kobot-experiments {args.experiment}: {len(runs)} runs, {args.workers} workers, "
        f"code {version}{' (quick)' if args.quick else ''}",
        file=sys.stderr,
    )
    t0 = time.monotonic()
    results, stats = execute(
        runs,
        cache,
        workers=args.workers,
        executor=args.executor,
        scheduler=args.scheduler,
        progress=Progress(),
    )
    sim_wall = time.monotonic() - t0
    write_csv(out, chosen, results)
    from tools.experiments import figures, report

    written = figures.draw_all(out, chosen, results)
    meta = {
        "command": "kobot-experiments " + " ".join(argv if argv is not None else sys.argv[1:]),
        "code_version": version,
        "runs": stats.total,
        "computed": stats.computed,
        "cached": stats.cached,
        "sim_wall_s": sim_wall,
        "workers": args.workers,
        "quick": args.quick,
        "load": os.getloadavg(),
        "git": git,
    }
    report.write(out / "REPORT.md", chosen, results, meta, figures=written)
    print(
        f"done in {time.monotonic() - t0:.0f} s ({stats.computed} computed, {stats.cached} cached); "
        f"{len(written)} figures and REPORT.md in {out}",
        file=sys.stderr,
    )
    return 0


def _git_head() -> str:
    """HEAD's short hash, with ``+dirty`` when the simulator's sources differ from it (best effort)."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", "kobot_agent", "hal", "sim_hal"],
            cwd=root, capture_output=True, text=True,
        )  # fmt: skip
    except OSError:
        return "?"
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "") if head.returncode == 0 else "?"


if __name__ == "__main__":
    sys.exit(main())
