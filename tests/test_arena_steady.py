"""The steady-state rule (tools/arena/steady.py, docs/arena.md "Steady state"): the online detector
against the rule written as a batch, its minimum in each phase of a run, the station and its replay
honouring it, and the rule judged as validate-steady judges it on simulated series: stored
paper-static RLA runs (whose slow learning the rule's minimum is for) and a handful of short runs."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.config import ConfigError
from sim_hal.scenario import load_scenario
from tools.arena.config import StationConfig, load_station_config
from tools.arena.record import RunFolder
from tools.arena.sources import PoseFrame, TrackedPose
from tools.arena.station import ArenaRobot, Station
from tools.arena.steady import (
    AGREEMENT,
    WITHIN_SPREADS,
    SteadyDetector,
    SteadyRule,
    mser_truncation,
    offline_t_steady,
    online_t_steady,
    window_means,
    window_spread,
)

DATA = Path(__file__).parent / "data" / "steady_paper_static.txt"
ROBOTS = [ArenaRobot(f"kobot-{k:02d}", k) for k in (1, 2, 3, 4)]


def frame(t: float, poses: dict[int, tuple[float, float]]) -> PoseFrame:
    return PoseFrame(t, 0.0, tuple(TrackedPose(b, x, y, 0.0, True) for b, (x, y) in poses.items()))


# -- the detector is the rule ---------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.sampled_from([0.0, 0.25, 0.5, 0.75, 1.0]), min_size=0, max_size=400),
    st.integers(1, 80),
    st.one_of(st.just(-math.inf), st.floats(0.0, 5000.0)),
)
def test_the_online_detector_marks_the_first_sample_the_batch_rule_holds_at(values, lag, not_before) -> None:
    window, tol = 50, 0.1025  # means move in steps of 0.005: the tolerance is never a tie
    samples = [(10.0 * k, v) for k, v in enumerate(values)]
    c = np.concatenate([[0.0], np.cumsum(values)])
    means = (c[window:] - c[:-window]) / window if len(values) >= window else np.array([])
    expected = None
    for i in range(lag, len(means)):
        t = samples[i + window - 1][0]
        if t >= not_before and abs(means[i] - means[i - lag]) <= tol:
            expected = t
            break
    assert online_t_steady(samples, window, lag, tol, not_before) == expected


def test_the_minimum_is_a_fraction_of_each_phase() -> None:
    rule = SteadyRule()
    assert rule.min_fraction == 0.7 and rule.tol == 0.05 and rule.lag is None
    assert rule.not_before(0.0, 7200.0) == pytest.approx(5040.0)
    assert rule.not_before(50000.0, 50000.0) == pytest.approx(85000.0)  # after the move: of the rest
    assert rule.not_before(0.0, None) == 0.0  # no planned duration: no minimum
    d = SteadyRule(window=20, lag=5, min_fraction=0.5).detector(100, 10.0, 200.0)
    assert (d.window, d.lag, d.tol, d.not_before) == (20, 5, 0.05, 110.0)
    assert SteadyRule(min_fraction=0).detector(100, 0.0, 7200.0).not_before == 0.0
    for bad in (-0.1, 1.5, math.nan):
        with pytest.raises(ConfigError, match="min_fraction"):
            load_station_config(None, [("steady.min_fraction", bad)])


def test_mser_cuts_a_transient_and_keeps_a_stationary_series() -> None:
    rng = np.random.default_rng(3)
    flat = list(rng.normal(0.5, 0.05, 600))
    assert mser_truncation(flat) <= 50
    ramp = [min(0.7, 0.1 + 0.002 * k) + rng.normal(0, 0.02) for k in range(800)]
    d = mser_truncation(ramp)
    assert 200 <= d <= 400  # the ramp ends at sample 300
    samples = [(10.0 * k, v) for k, v in enumerate(ramp)]
    assert offline_t_steady(samples, 100) == samples[d + 99][0]


def test_the_spread_is_of_a_windows_reading_within_runs() -> None:
    assert window_means([1.0] * 10 + [0.0] * 10 + [1.0] * 10, 5) == [1.0, 1.0, 0.0]  # the second half
    rng = np.random.default_rng(5)
    # two runs at different levels: the spread is within each run, not between them
    runs = [list(level + rng.normal(0, 0.05, 4000)) for level in (0.2, 0.8)]
    assert window_spread(runs, 100) == pytest.approx(0.005, rel=0.3)  # 0.05 / sqrt(100)
    assert math.isnan(window_spread([[0.5] * 150], 100))  # one window in the second half: no spread


# -- the station runs it in each phase, and its replay the same ------------------------------------


def test_the_station_marks_t_steady_in_each_phase_no_earlier_than_its_minimum() -> None:
    """A dynamic scenario cut to 200 s: steady before the move at 0.7 x 100 s, after it at 100 + 0.7
    x 100 s, though two windows agree from 20 samples on (every robot stays on the first cue)."""
    scenario = load_scenario(
        "paper-dynamic", [("duration", 200), ("nas.interval_s", 1.0), ("nas.steady_samples", 10)]
    )
    s = Station.for_scenario(ROBOTS, scenario, StationConfig())
    s.begin()
    for k in range(0, 2001):
        s.on_frame(frame(0.1 * k, {b: (1.41, 1.41) for b in (1, 2, 3, 4)}))
    summary = s.summary()
    assert summary["t_steady"] == pytest.approx(70.0, abs=1.01) and summary["nas_at_steady"] == 1.0
    assert summary["t_steady_after_change"] == pytest.approx(170.0, abs=1.01)
    assert summary["settings"]["steady"]["planned_s"] == 200 and s.steady_after.level == 0.0
    assert [e.kind for e in s.events].count("steady") == 2
    # with no minimum the same run is steady after two windows in each phase
    s0 = Station.for_scenario(ROBOTS, scenario, load_station_config(None, [("steady.min_fraction", 0)]))
    s0.begin()
    for k in range(0, 2001):
        s0.on_frame(frame(0.1 * k, {b: (1.41, 1.41) for b in (1, 2, 3, 4)}))
    assert s0.t_steady == pytest.approx(20.0, abs=1.01)
    assert s0.summary()["t_steady_after_change"] == pytest.approx(120.0, abs=1.01)


def test_the_detector_is_fed_live_by_the_station_and_marks_t_steady() -> None:
    s = Station.for_scenario(ROBOTS, load_scenario("real-4"), StationConfig(poses_every_s=5.0))
    s.begin()
    rng = np.random.default_rng(1)
    for k in range(800):
        on = rng.random() < 0.5
        s.on_frame(frame(10.0 * k, {1: (1.4, 0.7) if on else (0.2, 0.2), 2: (1.4, 0.7), 3: (0.2, 0.2)}))
    samples = [(x.t, x.nas) for x in s.samples]
    assert s.t_steady == online_t_steady(samples, 100, None, 0.05, 0.7 * 7200)
    assert s.t_steady is not None and s.t_steady >= 5040 and any(e.kind == "steady" for e in s.events)
    det = SteadyDetector(100, None, 0.05, 5040.0)
    for t, v in samples:
        det.add(t, v)
    assert det.t_steady == s.t_steady and det.level == s.summary()["nas_at_steady"]


def test_a_replay_keeps_the_runs_planned_duration_and_so_its_t_steady(tmp_path: Path) -> None:
    """A run of --until 100 s: its minimum is 70 s, not 0.7 of the scenario's 7200 s, in the replay too."""
    scenario = load_scenario("real-4", [("nas.interval_s", 1.0), ("nas.steady_samples", 10)])
    live = Station.for_scenario(ROBOTS, scenario, StationConfig(), duration=100.0)
    live.until = 100.0
    folder = RunFolder(tmp_path / "run")
    live.observers.append(folder)
    live.begin()
    k = 0
    while not live.ended:
        live.on_frame(frame(0.25 * k, {b: (1.4, 0.7) if b != 4 else (0.2, 0.2) for b in (1, 2, 3, 4)}))
        k += 1
    folder.write_summary(live.summary())
    folder.close()
    assert live.t_steady == pytest.approx(70.0, abs=1.01)
    p = subprocess.run(
        [sys.executable, "-m", "tools.arena", "replay", str(tmp_path / "run"), "--json",
         "--set", "nas.interval_s=1", "--set", "nas.steady_samples=10"],  # the run's scenario keys
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    again = json.loads(p.stdout.strip().splitlines()[-1])
    assert again["t_steady"] == live.t_steady and again["settings"]["steady"]["not_before"] == 70.0


# -- judged on simulated series, as validate-steady judges them ------------------------------------


def stored_runs() -> dict[str, list[list[float]]]:
    runs: dict[str, list[list[float]]] = {}
    for line in DATA.read_text().splitlines():
        if line.startswith("#"):
            continue
        head, values = line.split(": ")
        runs.setdefault(head.split()[0], []).append(["0123456789A".index(c) / 10 for c in values])
    return runs


def shortfalls(series: list[list[float]], rule: SteadyRule) -> list[float | None]:
    """S - M(t_stop) of each 50000 s paper-static run (None: the rule never fired)."""
    out: list[float | None] = []
    for values in series:
        d = rule.detector(100, 0.0, 50000.0)
        fired = any(d.add(10.0 * (k + 1), v) for k, v in enumerate(values))
        out.append(math.fsum(values[-100:]) / 100 - d.level if fired and d.level is not None else None)
    return out


@pytest.mark.parametrize("method", ["rla-vdbe", "rla-cyclical"])
def test_on_paper_static_rla_the_rule_waits_out_the_slow_learning(method: str) -> None:
    """Stored calibration runs (tests/data): two windows that agree come at 2000 s, in VDBE's
    exploring plateau, and lose more than 2 s of the steady NAS; the rule's minimum does not."""
    series = stored_runs()[method]
    assert len(series) == 4 and all(len(v) == 5000 for v in series)
    bound = WITHIN_SPREADS * window_spread(series, 100)
    plain = shortfalls(series, SteadyRule(min_fraction=0.0))
    rule = shortfalls(series, SteadyRule())
    assert all(x is not None for x in plain + rule)
    assert all(x <= bound for x in rule), (rule, bound)  # type: ignore[operator]
    early = sum(x > bound for x in plain)  # type: ignore[operator]
    assert early == 4 if method == "rla-vdbe" else early >= 2, (plain, bound)


def test_validate_steady_judges_short_simulated_runs() -> None:
    """A slice of kobot-arena validate-steady: real-4, every method, three calibration seeds."""
    from tools.arena.validate import format_table, validate

    methods = ["beeclust", "lba", "rla-cyclical", "rla-vdbe"]
    report = validate(["real-4"], methods, [1000, 1001, 1002], workers=2)
    assert [g["name"] for g in report["groups"]] == [f"real-4 {m}" for m in methods]
    runs = report["runs"]
    assert len(runs) == 12 and all(r["online"] is not None and r["online"] >= 5040 for r in runs)
    assert all(r["offline"] is not None and r["late_s"] == r["online"] - r["offline"] for r in runs)
    # 12 runs cannot judge the 80 % acceptance (a rule within in 90 % of runs misses it on 12 in one
    # slice in nine; docs/arena.md gives the 100-seed validation): a rule that stops learners early
    # is within in almost none of them, one that holds in about nine of ten is within in half or more
    within = sum(r["within"] for r in runs) / len(runs)
    assert within >= 0.5 and AGREEMENT == 0.8, [(r["method"], r["seed"], r["shortfall"]) for r in runs]
    for g in report["groups"]:
        assert 0 < g["spread"] < 0.2 and 0.7 <= g["stop_fraction_median"] < 1.0
    assert "| real-4 rla-vdbe (3) |" in format_table(report)


def test_the_config_table_gives_every_key_of_the_rule_with_its_default() -> None:
    from dataclasses import fields

    text = (Path(__file__).resolve().parents[1] / "docs" / "arena.md").read_text()
    for f in fields(SteadyRule):
        default = "null" if f.default is None else f"{f.default:g}"
        assert f"| `steady.{f.name}` | {default} |" in text, f.name
