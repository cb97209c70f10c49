"""Run many simulations: a disk cache keyed by parameters and code, and two executors.

The key of a run is a hash of its full parameter set (scenario, every override,
seed, duration), the result format and the code version (a hash of the simulator's
and controller's sources), so an interrupted sweep resumes where it stopped, a
repeated one is free, and an edit to the simulator invalidates what it could change.
The local executor is a process pool (no extra dependency); ``dask`` sends the same
runs to a Dask distributed scheduler.  Results are written to the cache by this
process as they arrive, so remote workers need no shared disk.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import json
import multiprocessing
import os
import signal
import sys
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sim_hal.provenance import CODE_PACKAGES, code_version  # noqa: F401  (re-exported)
from tools.experiments.grids import Run
from tools.experiments.progress import Progress
from tools.experiments.simulate import RESULT_VERSION, simulate

ROOT = Path(__file__).resolve().parents[2]

Result = dict[str, Any]


def run_key(run: Run, version: str) -> str:
    """The cache key: parameters, result format and code version, hashed."""
    data = {**run.as_dict(), "result_version": RESULT_VERSION, "code": version}
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:32]


class Cache:
    """One JSON file per run under ``root/ab/<key>.json``, written atomically."""

    def __init__(self, root: Path, version: str) -> None:
        self.root = Path(root)
        self.version = version

    def path(self, run: Run) -> Path:
        key = run_key(run, self.version)
        return self.root / key[:2] / f"{key}.json"

    def get(self, run: Run) -> Result | None:
        try:
            return json.loads(self.path(run).read_text())["result"]
        except (OSError, ValueError, KeyError):
            return None

    def put(self, run: Run, result: Result) -> None:
        path = self.path(run)
        path.parent.mkdir(parents=True, exist_ok=True)
        doc = {"run": run.as_dict(), "code": self.version, "result": result}
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        with os.fdopen(fd, "w") as fh:
            json.dump(doc, fh)
        os.replace(tmp, path)


@dataclass
class SweepStats:
    total: int = 0
    cached: int = 0
    computed: int = 0


def _worker_init() -> None:
    """In each worker: Ctrl-C is the parent's to handle (it terminates the pool), and on Linux
    the worker dies with its parent even when the parent is killed outright."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        if os.getppid() == 1:  # the parent died before prctl took effect
            os._exit(1)


def _paired(fn: Callable[[Run], Result], run: Run) -> tuple[Run, Result]:
    return run, fn(run)


def _local(runs: list[Run], workers: int, fn: Callable[[Run], Result]) -> Iterator[tuple[Run, Result]]:
    """The runs on a pool of ``workers`` processes, as they finish.  However the caller stops
    (done, an error, Ctrl-C or SIGTERM raised in it), the pool is terminated: no worker outlives it."""
    # fork: workers run exactly the code this process imported when the code version was taken
    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("fork" if "fork" in methods else None)
    pool = ctx.Pool(processes=workers, initializer=_worker_init)
    try:
        yield from pool.imap_unordered(functools.partial(_paired, fn), runs)
        pool.close()
    finally:
        pool.terminate()
        pool.join()


def _dask(runs: list[Run], workers: int, scheduler: str | None, fn: Callable[[Run], Result]):
    try:
        from distributed import Client, LocalCluster
        from distributed import as_completed as dask_completed
    except ImportError as exc:  # the optional extra
        raise SystemExit(
            "--executor dask needs the 'cluster' extra: pip install 'kobot-agent[cluster]'"
        ) from exc
    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, dashboard_address=None)
        scheduler = cluster.scheduler_address
    client = Client(scheduler)
    try:
        futures = [client.submit(fn, r, pure=False, key=f"kobot-run-{i}") for i, r in enumerate(runs)]
        index = {f.key: r for f, r in zip(futures, runs, strict=True)}
        for fut in dask_completed(futures):
            yield index[fut.key], fut.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def execute(
    runs: list[Run],
    cache: Cache | None,
    workers: int = 1,
    executor: str = "local",
    scheduler: str | None = None,
    progress: Progress | None = None,
    fn: Callable[[Run], Result] = simulate,
) -> tuple[dict[Run, Result], SweepStats]:
    """Results of ``runs``: from the cache where present, else computed (and cached as they finish)."""
    results: dict[Run, Result] = {}
    todo: list[Run] = []
    for r in dict.fromkeys(runs):
        hit = cache.get(r) if cache is not None else None
        if hit is None:
            todo.append(r)
        else:
            results[r] = hit
    stats = SweepStats(total=len(results) + len(todo), cached=len(results))
    if progress is not None:
        progress.start(stats.total, stats.cached)
    if todo:
        if executor == "dask":
            stream = _dask(todo, workers, scheduler, fn)
        elif workers <= 1:
            stream = ((r, fn(r)) for r in todo)
        else:
            stream = _local(todo, workers, fn)
        try:
            for run, result in stream:
                results[run] = result
                stats.computed += 1
                if cache is not None:
                    cache.put(run, result)
                if progress is not None:
                    progress.advance()
        finally:
            close = getattr(stream, "close", None)
            if close is not None:  # a pool is terminated now, not when the generator is collected
                close()
    if progress is not None:
        progress.finish()
    return results, stats
