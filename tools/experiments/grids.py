"""docs/model.md §7's experiment grids as data: which simulations each figure of the paper needs.

A ``Condition`` is one point of a grid (a method at a noise level, one schedule
parameter, ...), a ``Run`` is one seeded trial of it.  Experiments that share a
condition (the period and trace figures reuse sensitivity runs, the policy figure
reuses the noise-free RLA runs of the noise experiment) produce the same ``Run``
and so the same cache key: the sweep computes each simulation once.
"""

from __future__ import annotations

from collections.abc import Sequence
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
#: the fov experiment (beyond the paper, docs/model.md §7.3): camera field of view (deg), noise (deg)
FOV_DEG = (62.2, 90.0, 120.0, 180.0, 270.0, 360.0)
FOV_NOISE_DEG = (0.0, 15.0)
#: Fig. 11: NAS time series for these periods (all in the sensitivity grid)
PERIOD_SERIES = (1.0, 10.0, 100.0, 500.0)
METHODS = ("beeclust", "lba", "rla-cyclical", "rla-vdbe")
#: labels beyond the registered method names: RLA with the schedules the grids use, spelled out
RLA_LABELS = ("rla-cyclical", "rla-vdbe")
REAL_METHODS = ("beeclust", "lba", "rla-cyclical")
REAL_SCENARIOS = ("real-4", "real-6")

FULL_DURATION = {STATIC: 50000.0, DYNAMIC: 100000.0, "real-4": 7200.0, "real-6": 7200.0}
QUICK_DURATION = {STATIC: 5000.0, DYNAMIC: 10000.0, "real-4": 2000.0, "real-6": 2000.0}
FULL_TRIALS = 5
QUICK_TRIALS = 2

Overrides = tuple[tuple[str, Any], ...]


@dataclass(frozen=True)
class Run:
    """One simulation: everything that determines its result except the code.

    ``scenario_sha`` is the SHA-256 of a scenario given as a YAML file (empty for a
    preset, whose text is part of the code version), so editing the file changes the key.
    """

    scenario: str
    overrides: Overrides
    seed: int
    duration: float
    scenario_sha: str = ""

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "scenario": self.scenario,
            "overrides": [list(kv) for kv in self.overrides],
            "seed": self.seed,
            "duration": self.duration,
        }
        if self.scenario_sha:
            out["scenario_sha"] = self.scenario_sha
        return out


@dataclass(frozen=True)
class Condition:
    """One grid point; ``tags`` name it for figures and the report (method, noise, p, ...)."""

    tags: tuple[tuple[str, Any], ...]
    scenario: str
    overrides: Overrides
    duration: float

    def tag(self, name: str) -> Any:
        return dict(self.tags)[name]

    def runs(self, seeds: Sequence[int]) -> list[Run]:
        return [Run(self.scenario, self.overrides, seed, self.duration) for seed in seeds]


@dataclass(frozen=True)
class Experiment:
    """A figure of the paper: its grid, the number of trials per grid point and their seeds.

    Trial t of every condition uses seed ``seed_base + t``.
    """

    name: str
    figure: str
    title: str
    conditions: tuple[Condition, ...]
    trials: int
    seed_base: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def seeds(self) -> range:
        return range(self.seed_base, self.seed_base + self.trials)

    def runs_of(self, cond: Condition) -> list[Run]:
        """The seeded runs of one of this experiment's conditions."""
        return cond.runs(self.seeds)

    def runs(self) -> list[Run]:
        return [r for c in self.conditions for r in self.runs_of(c)]

    def select(self, **tags: Any) -> list[Condition]:
        """The conditions whose tags include all of ``tags``."""
        return [c for c in self.conditions if all(dict(c.tags).get(k) == v for k, v in tags.items())]


def method_names() -> tuple[str, ...]:
    """The labels ``method_overrides`` knows: every registered method, then the RLA schedule labels."""
    from kobot_agent.methods.registry import names

    return (*names(), *RLA_LABELS)


def method_of(label: str) -> str:
    """The registered method a label runs (``rla-vdbe`` -> ``rla``)."""
    return "rla" if label in RLA_LABELS else label


def learns(label: str) -> bool:
    """Whether the method a label runs keeps a learning state (a "learning method" in the claims)."""
    from kobot_agent.methods.registry import learns as method_learns

    return method_learns(method_of(label))


def method_overrides(method: str, **rla: float) -> Overrides:
    """The overrides that select a method by label: the one place a method label is looked up.

    A registered method's name (``kobot_agent.methods.registry``: the built-in ``beeclust``,
    ``lba``, ``rla`` and any installed plugin) selects it with the preset's parameters; the
    labels ``rla-cyclical`` and ``rla-vdbe`` also spell out every parameter the schedule
    reads (p = 100, AMP = 1; sigma = 1 unless given), so equal conditions of different
    experiments produce equal keys.  Raises ``ValueError`` naming the known labels.
    """
    known = method_names()
    if method not in known:
        raise ValueError(f"unknown method {method!r} (known: {', '.join(known)})")
    if method not in RLA_LABELS:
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


def condition(
    scenario: str, duration: float, method: str, noise: float, fov: float | None = None, **rla: float
) -> Condition:
    """A grid point; the tags carry method, noise and any schedule parameter (and fov, if given).

    ``fov`` overrides ``sensing.fov_deg``; None (every paper grid) leaves the preset's.
    """
    ov = (*method_overrides(method, **rla), ("noise.sigma_deg", float(noise)))
    tags = (("method", method), ("noise", float(noise)), *sorted((k, float(v)) for k, v in rla.items()))
    if fov is not None:
        ov += (("sensing.fov_deg", float(fov)),)
        tags += (("fov", float(fov)),)
    return Condition(tags, scenario, tuple(sorted(ov)), duration)


def preset_fov(scenario: str) -> float:
    """The camera field of view (deg) a preset uses: what every grid but ``fov`` inherits."""
    from sim_hal.scenario import load_scenario

    return load_scenario(scenario).sensing.fov_deg


def fov_conditions(duration: float) -> tuple[Condition, ...]:
    """The fov experiment's grid: 4 methods x fov x noise {0, 15} deg on paper-static.

    At the preset's own fov the override is left out, so those runs are the noise
    experiment's runs (one cache entry, computed once); the tag still names the fov.
    """
    own = preset_fov(STATIC)
    out = []
    for z in FOV_NOISE_DEG:
        for m in METHODS:
            for f in FOV_DEG:
                c = condition(STATIC, duration, m, z, fov=f)
                if f == own:
                    c = Condition(c.tags, c.scenario, condition(STATIC, duration, m, z).overrides, duration)
                out.append(c)
    return tuple(out)


#: the experiments ``all`` runs: the paper's figures, then the late move (beyond the paper: the
#: paper's claims about the moved cue, looked at again with twice the learning time before the
#: move); ``fov`` is the calibration, beyond the paper too, run on its own
PAPER = ("environment", "noise", "sensitivity", "period", "traces", "policy", "real", "late-move")
#: the experiments whose claims are not the paper's (the report counts them apart)
BEYOND = ("late-move", "fov")
#: the late move: the cue moves at this multiple of paper-dynamic's t_change
LATE_FACTOR = 2.0
LATE_METHODS = (
    ("beeclust", {}),
    ("rla-cyclical", {"period": 100.0, "amp": 1.0}),
    ("rla-vdbe", {"sigma": 1.0}),
)
LATE_METHODS += (("rla-vdbe", {"sigma": 50.0}),)


def _reads(key: str, method: str) -> bool:
    """Whether a run of ``method`` reads ``key``: a method's own section only its own runs do."""
    from kobot_agent.methods.registry import names

    parts = key.split(".")
    if len(parts) > 2 and parts[0] == "controller" and parts[1] in names():
        return parts[1] == method
    return True


def with_base(experiments: dict[str, Experiment], base: Overrides) -> dict[str, Experiment]:
    """The experiments with ``base`` added to every condition's overrides (``--set`` on a paper grid).

    A key of a method's own section (``controller.rla.*``) goes only to that method's runs: the
    others never read it, so they stay the preset's runs (the same cache entries).  Raises
    ``ValueError`` for a key some grid point sets itself (sweep that key instead).
    """
    if not base:
        return experiments
    keys = {k for k, _ in base}
    out = {}
    for name, e in experiments.items():
        conds = []
        for c in e.conditions:
            clash = sorted(keys & {k for k, _ in c.overrides})
            if clash:
                raise ValueError(f"--set {clash[0]}: the {name} grid sets it itself (sweep it with 'sweep')")
            method = dict(c.overrides).get("controller.method", "")
            extra = tuple(kv for kv in base if _reads(kv[0], method))
            conds.append(Condition(c.tags, c.scenario, tuple(sorted((*c.overrides, *extra))), c.duration))
        out[name] = Experiment(e.name, e.figure, e.title, tuple(conds), e.trials, e.seed_base, e.extra)
    return out


def build(quick: bool = False, trials: int | None = None, seed_base: int = 0) -> dict[str, Experiment]:
    """Every experiment by name: the paper's (docs/model.md §7) in the order ``all`` runs them, then fov."""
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
    fov = fov_conditions(sta)
    late_dur = dyn if quick else LATE_FACTOR * dyn  # quick runs stay smoke tests of at most 10000 s
    late = tuple(condition(DYNAMIC, late_dur, m, 0.0, **p) for m, p in LATE_METHODS)
    k = seed_base
    exps = [
        Experiment("environment", "fig07_environment", "Environment (Fig. 7)", env, n, k),
        Experiment("noise", "fig09_noise", "Noise (Fig. 9)", noise, n, k),
        Experiment("sensitivity", "fig10_sensitivity", "Parameter sensitivity (Fig. 10)", sens, n, k),
        Experiment("period", "fig11_period", "Effect of the period (Fig. 11)", period, n, k),
        Experiment("traces", "fig12_epsilon", "Epsilon and reward traces (Fig. 12, 13)", traces, n, k),
        Experiment("policy", "fig08_policy", "Learned actions (Fig. 8)", policy, n, k),
        Experiment("real", "fig14_real", "Real-robot scenarios in simulation (Fig. 14)", real, n, k),
        Experiment(
            "late-move",
            "late_move",
            "The cue moves later (beyond the paper: Fig. 10's sigma = 50)",
            late,
            n,
            k,
        ),
        Experiment("fov", "fov_sweep", "Field of view (beyond the paper)", fov, n, k),
    ]
    return {e.name: e for e in exps}


def unique_runs(experiments: list[Experiment]) -> list[Run]:
    """All runs of these experiments, each once, longest first (better packing on the pool)."""
    seen: dict[Run, None] = {}
    for e in experiments:
        for r in e.runs():
            seen.setdefault(r, None)
    return sorted(seen, key=lambda r: -r.duration)
