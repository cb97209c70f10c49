"""Custom sweeps: ``kobot-experiments sweep --methods A,B --set KEY=V1,V2 ...``, the cross product.

Every point of methods x (values of each key) x trials is one ``Run`` on the same
runner, cache and progress bar as the paper's grids.  A key of a method's own section
(``controller.lba.tau_e``, ``controller.rla.sigma``, a plugin's ``controller.<name>.*``) is
crossed with that method only: the other methods run once, with the key left out (an empty
cell in its column), instead of repeating the same simulation for every value.  Everything is checked before
anything runs: each method name (``grids.method_overrides``) and each key and value,
by building the scenario with the overrides of every point.  A value is stored as
the scenario holds it after building (``360`` for a float key becomes ``360.0``), so
equal settings give equal cache keys whatever their spelling.
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hal.config import ConfigError, parse_override, to_dict
from tools.experiments import grids
from tools.experiments.export import RUN_COLUMNS, rounded
from tools.experiments.grids import Run

#: keys a sweep sets through its own options, not through --set
RESERVED = {"controller.method": "--methods", "duration": "--duration"}


@dataclass(frozen=True)
class Sweep:
    """A validated sweep: the scenario, the methods, each key with its values, trials and duration."""

    scenario: str
    scenario_sha: str
    methods: tuple[str, ...]
    keys: tuple[tuple[str, tuple[Any, ...]], ...]
    trials: int
    seed_base: int
    duration: float
    dynamic: bool

    @property
    def names(self) -> list[str]:
        return [k for k, _ in self.keys]

    def values(self, method: str, key: str) -> tuple[Any, ...]:
        """The values ``key`` takes for ``method``: its own, or ``(None,)`` where it does not apply."""
        return dict(self.keys)[key] if applies(method, key) else (None,)

    def points(self) -> list[tuple[str, tuple[Any, ...]]]:
        """(method, one value per key; None: the key does not apply) for every point of the sweep."""
        out = []
        for m in self.methods:
            out += [(m, c) for c in itertools.product(*(self.values(m, k) for k in self.names))]
        return out

    def overrides(self, method: str, values: Sequence[Any]) -> grids.Overrides:
        merged = dict(grids.method_overrides(method))
        # a swept key wins over the method's; one that does not apply to the method is left out
        merged.update((k, v) for k, v in zip(self.names, values, strict=True) if applies(method, k))
        return tuple(sorted(merged.items()))

    def run(self, method: str, values: Sequence[Any], seed: int) -> Run:
        return Run(self.scenario, self.overrides(method, values), seed, self.duration, self.scenario_sha)

    def runs(self) -> list[Run]:
        seeds = range(self.seed_base, self.seed_base + self.trials)
        return [self.run(m, v, s) for m, v in self.points() for s in seeds]


def applies(method: str, key: str) -> bool:
    """Whether a swept key concerns ``method``: every key does, but a method section's keys
    (``controller.<name>.*`` of a registered method) only concern that method."""
    from kobot_agent.methods.registry import names

    parts = key.split(".")
    if len(parts) < 3 or parts[0] != "controller" or parts[1] not in names():
        return True
    return parts[1] == grids.method_of(method)


def split_values(raw: str) -> list[str]:
    """``"1,[2,3],x"`` -> ``["1", "[2,3]", "x"]``: commas inside brackets or braces do not split."""
    out, depth, cur = [], 0, ""
    for ch in raw:
        depth += ch in "[{"
        depth -= ch in "]}"
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    return [*out, cur]


def parse_set(text: str) -> tuple[str, list[Any]]:
    """``"KEY=V1,V2"`` -> ``(KEY, [V1, V2])``, each value read as YAML like ``--set`` elsewhere."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or not raw.strip():
        raise ConfigError(f"--set {text!r}: expected KEY=V1,V2,...")
    if key in RESERVED:
        raise ConfigError(f"--set {key}: set it with {RESERVED[key]}")
    return key, [parse_override(f"{key}={v.strip()}")[1] for v in split_values(raw)]


def _held(scenario: Any, key: str) -> Any:
    """The value of a dotted key as the built scenario holds it (lists as tuples, hashable)."""
    node = scenario
    for part in key.split("."):
        node = getattr(node, part)
    if hasattr(node, "__dataclass_fields__") or isinstance(node, dict):
        raise ConfigError(f"--set {key}: a section, not a parameter (give one of its keys)")
    return tuple(node) if isinstance(node, list) else node


def build(
    scenario: str,
    methods: Sequence[str],
    sets: Sequence[str],
    trials: int,
    seed_base: int = 0,
    duration: float | None = None,
) -> Sweep:
    """Parse and check a sweep; ``ConfigError`` or ``ValueError`` (one line) before anything runs."""
    from sim_hal.scenario import PRESETS, load_scenario

    if not methods:
        raise ConfigError("--methods: give at least one method")
    for m in methods:
        grids.method_overrides(m)  # ValueError naming the known methods
    parsed = [parse_set(s) for s in sets]
    names = [k for k, _ in parsed]
    if len(set(names)) != len(names):
        raise ConfigError(f"--set: a key is given twice ({', '.join(names)})")
    base = load_scenario(scenario)
    # a YAML scenario's key is its resolved contents (a base it extends included)
    resolved = json.dumps(to_dict(base), sort_keys=True, default=str).encode()
    sha = "" if scenario in PRESETS else hashlib.sha256(resolved).hexdigest()
    dur = base.duration if duration is None else duration
    canon: list[list[Any]] = [[] for _ in parsed]
    for i, (key, values) in enumerate(parsed):  # each value alone, to name the bad one
        for v in values:
            try:
                held = _held(load_scenario(scenario, [(key, v)]), key)
            except AttributeError:
                raise ConfigError(f"--set {key}: unknown key") from None
            if held not in canon[i]:
                canon[i].append(held)
    sweep = Sweep(
        scenario, sha, tuple(dict.fromkeys(methods)),
        tuple((k, tuple(v)) for (k, _), v in zip(parsed, canon, strict=True)),
        trials, seed_base, dur, base.change_time is not None,
    )  # fmt: skip
    for m, values in sweep.points():  # every combination together (keys may constrain each other)
        load_scenario(scenario, [*sweep.overrides(m, values), ("duration", dur)])
    return sweep


def rows(sweep: Sweep, results: dict[Run, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per finished run: ``method``, each swept key (None where it does not apply),
    ``seed``, then the summary's figures (:data:`~tools.experiments.export.RUN_COLUMNS`)."""
    out = []
    for m, values in sweep.points():
        for seed in range(sweep.seed_base, sweep.seed_base + sweep.trials):
            res = results.get(sweep.run(m, values, seed))
            if res is not None:
                s = res["summary"]
                out.append({"method": m, **dict(zip(sweep.names, values, strict=True)), "seed": seed}
                           | {k: s.get(k) for k in RUN_COLUMNS})  # fmt: skip
    return out


def write_csv(path: Path, sweep: Sweep, results: dict[Run, dict[str, Any]]) -> int:
    """results.csv: :func:`rows`, numbers rounded, empty where a key does not apply; rows written."""
    table = rows(sweep, results)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(("method", *sweep.names, "seed", *RUN_COLUMNS))
        for row in table:
            w.writerow(("" if v is None else rounded(k, v) for k, v in row.items()))
    return len(table)


@dataclass
class SweepResults:
    """A finished sweep from Python: the validated :class:`Sweep` and each run's result."""

    sweep: Sweep
    results: dict[Run, dict[str, Any]]

    def rows(self) -> list[dict[str, Any]]:
        """results.csv's rows as dicts, at full precision (see :func:`rows`)."""
        return rows(self.sweep, self.results)

    def to_dataframe(self) -> Any:
        """The rows as a pandas DataFrame (pandas is not a dependency: ImportError naming the fix)."""
        from sim_hal.record import dataframe

        return dataframe(self.rows(), ["method", *self.sweep.names, "seed", *RUN_COLUMNS])


def run(
    methods: Sequence[str],
    sets: Sequence[str] = (),
    *,
    scenario: str = grids.STATIC,
    trials: int = grids.FULL_TRIALS,
    seed_base: int = 0,
    duration: float | None = None,
    workers: int = 1,
    cache: str | Path | None = None,
) -> SweepResults:
    """``kobot-experiments sweep`` from Python: the same checks, runner and (with ``cache``, a
    folder) the same cache, so a repeated call is read back.  ``sets`` are the ``--set`` texts,
    ``KEY=V1,V2,...``; bad input raises ``ConfigError`` or ``ValueError`` before anything runs."""
    from tools.experiments.runner import Cache, code_version, execute

    sweep = build(scenario, list(methods), list(sets), trials, seed_base, duration)
    store = Cache(Path(cache), code_version()) if cache is not None else None
    results, _ = execute(sweep.runs(), store, workers=workers)
    return SweepResults(sweep, results)


def _numeric(values: Sequence[Any]) -> bool:
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


def _label(v: Any) -> str:
    return f"{v:g}" if _numeric([v]) else str(v)


def draw(path: Path, sweep: Sweep, results: dict[Run, dict[str, Any]]) -> None:
    """NAS (median, quartile bars) against the first swept key with several values, per method.

    One line per method and per value of the other swept keys (colour: method, line
    style: the other keys' values).  Columns: steady NAS and tail mean; a dynamic
    scenario has one row before and one after the move.
    """
    import numpy as np

    from tools.experiments.figures import NAS_AXIS, QUARTILES, _plt, caption, color, save
    from tools.experiments.stats import quartiles

    plt = _plt()
    varying = [i for i, (_, v) in enumerate(sweep.keys) if len(v) > 1]
    xi = varying[0] if varying else None
    rows = (
        (("before the move", "_before_change"), ("after the move", "_after_change"))
        if sweep.dynamic
        else (("", ""),)
    )
    fig, axes = plt.subplots(len(rows), 2, figsize=(11, 4.2 * len(rows)), sharey=True, squeeze=False)
    xs = sweep.keys[xi][1] if xi is not None else ("",)
    numeric = xi is not None and _numeric(xs)
    pos = np.asarray(xs, dtype=float) if numeric else np.arange(len(xs), dtype=float)
    log = numeric and min(pos) > 0 and max(pos) / min(pos) >= 100
    others = [i for i in range(len(sweep.keys)) if i != xi]
    combos = list(itertools.product(*(sweep.keys[i][1] for i in others)))
    styles = ["-", "--", ":", "-."]
    seeds = range(sweep.seed_base, sweep.seed_base + sweep.trials)
    for r, (when, suffix) in enumerate(rows):
        for c, (base, name) in enumerate((("nas_steady", "steady NAS"), ("nas_tail_mean", "tail mean"))):
            ax = axes[r, c]
            for k, m in enumerate(sweep.methods):
                own = [c for c in combos if all(applies(m, sweep.keys[i][0]) or c[n] == combos[0][n]
                                                 for n, i in enumerate(others))]  # fmt: skip
                for j, combo in enumerate(own):
                    q = []
                    for x in xs:
                        values = list(combo)
                        if xi is not None:
                            values.insert(xi, x)
                        # a key that does not apply to m: its one run, drawn flat across the axis
                        values = [
                            v if applies(m, key) else None
                            for (key, _), v in zip(sweep.keys, values, strict=True)
                        ]
                        runs = [results.get(sweep.run(m, values, s)) for s in seeds]
                        q.append(quartiles([res["summary"].get(base + suffix) for res in runs if res]))
                    q = np.array(q)
                    extra = ", ".join(
                        f"{sweep.keys[i][0]} = {_label(v)}"
                        for i, v in zip(others, combo, strict=True)
                        if applies(m, sweep.keys[i][0])
                    )
                    ax.errorbar(
                        _shift(pos, k - (len(sweep.methods) - 1) / 2, log), q[:, 1],
                        yerr=[q[:, 1] - q[:, 0], q[:, 2] - q[:, 1]], marker="o", ms=3, capsize=3,
                        color=color(m), ls=styles[j % len(styles)],
                        label=m + (f" ({extra})" if extra else ""),
                    )  # fmt: skip
            if xi is not None:
                ax.set_xlabel(sweep.keys[xi][0] + ("" if numeric else " (categories)"))
                if log:
                    ax.set_xscale("log")
            ax.set_xticks(pos, [_label(x) for x in xs])
            ax.set(ylim=(0, 1), title=f"{name}{', ' + when if when else ''}")
            if c == 0:
                ax.set_ylabel(NAS_AXIS)
    axes[0, 0].legend(fontsize=8)
    fixed = [f"{k} = {_label(v[0])}" for k, v in sweep.keys if len(v) == 1]
    caption(
        fig,
        f"{sweep.scenario}, {sweep.duration:g} s, {sweep.trials} trials per point (seeds {seeds.start}.."
        f"{seeds.stop - 1}){'; fixed: ' + ', '.join(fixed) if fixed else ''}. Points: medians over the "
        f"trials; bars: {QUARTILES}. Steady NAS: mean of the last 100 samples; tail mean: mean over the "
        "second half"
        + (" of each half of the run around the cue move." if sweep.dynamic else " of the run."),
    )
    save(fig, path)


def _shift(pos: Any, k: float, log: bool) -> Any:
    """Positions moved by k small steps (2 % of the axis; a factor on a log axis) so bars do not overlap."""
    if log:
        return pos * 1.04**k
    span = float(max(pos) - min(pos)) if len(pos) > 1 else 1.0
    return pos + 0.02 * span * k
