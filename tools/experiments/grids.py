"""docs/model.md §7's experiment grids as data: which simulations each figure of the paper needs.

A ``Condition`` is one point of a grid (a method at a noise level, one schedule
parameter, ...), a ``Run`` is one seeded trial of it.  Experiments that share a
condition (the period and trace figures reuse sensitivity runs, the policy figure
reuses the noise-free RLA runs of the noise experiment) produce the same ``Run``
and so the same cache key: the sweep computes each simulation once.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

STATIC = "paper-static"
DYNAMIC = "paper-dynamic"

#: docs/model.md §7 (Table 1 of the paper)
NOISE_DEG = (0.0, 5.0, 15.0, 30.0, 45.0, 60.0, 90.0, 135.0, 180.0)
PERIODS = (0.01, 0.1, 1.0, 10.0, 50.0, 100.0, 150.0, 200.0, 500.0)
AMPS = (0.12, 0.25, 0.37, 0.5, 0.62, 0.75, 0.87, 1.0)
SIGMAS = (0.01, 0.05, 0.1, 0.5, 1.0, 5.0, 10.0, 50.0)
ENV_NOISE_DEG = (0.0, 15.0)
#: Fig. 11: NAS time series for these periods (all in the sensitivity grid)
PERIOD_SERIES = (1.0, 10.0, 100.0, 500.0)
METHODS = ("beeclust", "lba", "rla-cyclical", "rla-vdbe")
REAL_METHODS = ("beeclust", "lba", "rla-cyclical")
REAL_SCENARIOS = ("real-4", "real-6")

FULL_DURATION = {STATIC: 50000.0, DYNAMIC: 100000.0, "real-4": 7200.0, "real-6": 7200.0}
QUICK_DURATION = {STATIC: 5000.0, DYNAMIC: 10000.0, "real-4": 2000.0, "real-6": 2000.0}
FULL_TRIALS = 5
QUICK_TRIALS = 2

Overrides = tuple[tuple[str, Any], ...]


@dataclass(frozen=True)
class Run:
    """One simulation: everything that determines its result except the code."""

    scenario: str
    overrides: Overrides
    seed: int
    duration: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario,
            "overrides": [list(kv) for kv in self.overrides],
            "seed": self.seed,
            "duration": self.duration,
        }


@dataclass(frozen=True)
class Condition:
    """One grid point; ``tags`` name it for figures and the report (method, noise, p, ...)."""

    tags: tuple[tuple[str, Any], ...]
    scenario: str
    overrides: Overrides
    duration: float

    def tag(self, name: str) -> Any:
        return dict(self.tags)[name]

    def runs(self, trials: int) -> list[Run]:
        return [Run(self.scenario, self.overrides, seed, self.duration) for seed in range(trials)]


@dataclass(frozen=True)
class Experiment:
    """A figure of the paper: its grid and the number of trials per grid point."""

    name: str
    figure: str
    title: str
    conditions: tuple[Condition, ...]
    trials: int
    extra: dict[str, Any] = field(default_factory=dict)

    def runs(self) -> list[Run]:
        return [r for c in self.conditions for r in c.runs(self.trials)]

    def select(self, **tags: Any) -> list[Condition]:
        """The conditions whose tags include all of ``tags``."""
        return [c for c in self.conditions if all(dict(c.tags).get(k) == v for k, v in tags.items())]


def method_overrides(method: str, **rla: float) -> Overrides:
    """Explicit overrides for a method label; every RLA parameter the schedule reads is spelt out.

    Spelling them out (rather than relying on the preset's defaults) makes equal
    conditions of different experiments produce equal keys.
    """
    if method in ("beeclust", "lba"):
        return (("controller.method", method),)
    schedule = method.removeprefix("rla-")
    out: list[tuple[str, Any]] = [("controller.method", "rla"), ("controller.rla.schedule", schedule)]
    if schedule == "cyclical":
        out += [
            ("controller.rla.amp", float(rla.get("amp", 1.0))),
            ("controller.rla.period", float(rla.get("period", 100.0))),
        ]
    elif schedule == "vdbe":
        out.append(("controller.rla.sigma", float(rla.get("sigma", 1.0))))
    return tuple(out)


def condition(scenario: str, duration: float, method: str, noise: float, **rla: float) -> Condition:
    """A grid point; the tags carry method, noise and any schedule parameter."""
    ov = (*method_overrides(method, **rla), ("noise.sigma_deg", float(noise)))
    tags = (("method", method), ("noise", float(noise)), *sorted((k, float(v)) for k, v in rla.items()))
    return Condition(tags, scenario, tuple(sorted(ov)), duration)


def build(quick: bool = False, trials: int | None = None) -> dict[str, Experiment]:
    """Every experiment of docs/model.md §7, by name, in the order ``all`` runs them."""
    dur = QUICK_DURATION if quick else FULL_DURATION
    n = trials if trials is not None else (QUICK_TRIALS if quick else FULL_TRIALS)
    dyn, sta = dur[DYNAMIC], dur[STATIC]
    env = tuple(condition(DYNAMIC, dyn, m, z) for z in ENV_NOISE_DEG for m in METHODS)
    noise = tuple(condition(STATIC, sta, m, z) for m in METHODS for z in NOISE_DEG)
    sens = (
        *(condition(DYNAMIC, dyn, "rla-cyclical", 0.0, period=p, amp=1.0) for p in PERIODS),
        *(condition(DYNAMIC, dyn, "rla-cyclical", 0.0, period=100.0, amp=a) for a in AMPS),
        *(condition(DYNAMIC, dyn, "rla-vdbe", 0.0, sigma=s) for s in SIGMAS),
    )
    period = tuple(condition(DYNAMIC, dyn, "rla-cyclical", 0.0, period=p, amp=1.0) for p in PERIOD_SERIES)
    traces = (
        condition(DYNAMIC, dyn, "rla-cyclical", 0.0, period=100.0, amp=1.0),
        condition(DYNAMIC, dyn, "rla-vdbe", 0.0, sigma=50.0),
    )
    policy = (condition(STATIC, sta, "rla-cyclical", 0.0, period=100.0, amp=1.0),)
    real = tuple(
        Condition((("scenario", s), ("method", m)), s, tuple(sorted(method_overrides(m))), dur[s])
        for s in REAL_SCENARIOS
        for m in REAL_METHODS
    )
    exps = [
        Experiment("environment", "fig07_environment", "Environment (Fig. 7)", env, n),
        Experiment("noise", "fig09_noise", "Noise (Fig. 9)", noise, n),
        Experiment("sensitivity", "fig10_sensitivity", "Parameter sensitivity (Fig. 10)", sens, n),
        Experiment("period", "fig11_period", "Effect of the period (Fig. 11)", period, n),
        Experiment("traces", "fig12_epsilon", "Epsilon and reward traces (Fig. 12, 13)", traces, n),
        Experiment("policy", "fig08_policy", "Learned actions (Fig. 8)", policy, n),
        Experiment("real", "fig14_real", "Real-robot scenarios in simulation (Fig. 14)", real, n),
    ]
    return {e.name: e for e in exps}


def unique_runs(experiments: list[Experiment]) -> list[Run]:
    """All runs of these experiments, each once, longest first (better packing on the pool)."""
    seen: dict[Run, None] = {}
    for e in experiments:
        for r in e.runs():
            seen.setdefault(r, None)
    return sorted(seen, key=lambda r: -r.duration)
