"""kobot-experiments: grids, cache, executors, report and figures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_hal.scenario import load_scenario
from tools.experiments import bootstrap, claims_static, cli, figures, grids, report
from tools.experiments.claims import STEADY, TAIL
from tools.experiments.grids import Run
from tools.experiments.runner import Cache, code_version, execute, run_key
from tools.experiments.simulate import simulate

# ---------------------------------------------------------------- grids (docs/model.md §7)


def test_grids_match_spec_section_7():
    g = grids.build()
    paper = ("environment", "noise", "sensitivity", "period", "traces", "policy", "real")
    assert set(g) == {*paper, "late-move", "fov"}
    assert (*paper, "late-move") == grids.PAPER and set(grids.BEYOND) == {"late-move", "fov"}
    late = g["late-move"].conditions  # beyond the paper: the cue moves at 100000 s
    assert {(c.scenario, c.duration) for c in late} == {("paper-dynamic", 200000.0)}
    assert [(c.tag("method"), dict(c.tags).get("sigma")) for c in late] == [
        ("beeclust", None), ("rla-cyclical", None), ("rla-vdbe", 1.0), ("rla-vdbe", 50.0),
    ]  # fmt: skip
    assert all(e.trials == 5 and list(e.seeds) == [0, 1, 2, 3, 4] for e in g.values())
    noise = g["noise"]
    assert {c.tag("noise") for c in noise.conditions} == {0, 5, 15, 30, 45, 60, 90, 135, 180}
    assert {c.tag("method") for c in noise.conditions} == {"beeclust", "lba", "rla-cyclical", "rla-vdbe"}
    assert len(noise.conditions) == 36
    assert {(c.scenario, c.duration) for c in noise.conditions} == {("paper-static", 50000.0)}
    env = g["environment"]
    assert {c.tag("noise") for c in env.conditions} == {0, 15}
    assert {(c.scenario, c.duration) for c in env.conditions} == {("paper-dynamic", 100000.0)}
    sens = g["sensitivity"]
    cyc = sens.select(method="rla-cyclical")
    assert sorted(c.tag("period") for c in cyc if c.tag("amp") == 1.0 and c.tag("period") != 100) == [
        0.01, 0.1, 1, 10, 50, 150, 200, 500,
    ]  # fmt: skip
    assert sorted(c.tag("amp") for c in cyc if c.tag("period") == 100) == [
        0.12, 0.25, 0.37, 0.5, 0.62, 0.75, 0.87, 1.0, 1.0,  # AMP = 1 is also p = 100
    ]  # fmt: skip
    assert [c.tag("sigma") for c in sens.select(method="rla-vdbe")] == [0.01, 0.05, 0.1, 0.5, 1, 5, 10, 50]
    assert {(c.scenario, c.duration) for c in sens.conditions} == {("paper-dynamic", 100000.0)}
    real = g["real"]
    assert {(c.tag("scenario"), c.tag("method")) for c in real.conditions} == {
        (s, m) for s in ("real-4", "real-6") for m in ("beeclust", "lba", "rla-cyclical")
    }
    assert {c.duration for c in real.conditions} == {7200.0}
    traces = g["traces"].conditions
    assert [(c.tag("method"), dict(c.tags).get("period"), dict(c.tags).get("sigma")) for c in traces] == [
        ("rla-cyclical", 100.0, None),
        ("rla-vdbe", None, 50.0),
    ]


def test_conditions_load_the_parameters_they_name():
    g = grids.build()
    vdbe = g["sensitivity"].select(method="rla-vdbe", sigma=50.0)[0]
    sc = load_scenario(vdbe.scenario, vdbe.overrides)
    assert (sc.controller.method, sc.controller.rla.schedule, sc.controller.rla.sigma) == (
        "rla",
        "vdbe",
        50.0,
    )
    lba = g["environment"].select(method="lba", noise=15.0)[0]
    sc = load_scenario(lba.scenario, lba.overrides)
    assert (sc.controller.method, sc.controller.lba.tau_e, sc.noise.sigma_deg) == ("lba", 4, 15.0)
    assert sc.cue.move_to is not None


def test_shared_conditions_are_one_run():
    g = grids.build()
    env = g["environment"].select(method="rla-cyclical", noise=0.0)[0].runs(range(5))
    sens = g["sensitivity"].select(method="rla-cyclical", period=100.0, amp=1.0)[0].runs(range(5))
    assert env == sens
    assert len(grids.unique_runs(list(g.values()))) < sum(len(e.runs()) for e in g.values())


def test_quick_grid_is_shorter_and_smaller():
    q = grids.build(quick=True)
    assert all(e.trials == 2 for e in q.values())
    assert max(c.duration for e in q.values() for c in e.conditions) <= 10000
    assert len(q["noise"].conditions) == 36


def test_every_grid_honours_trials_and_seed_base():
    for quick in (False, True):
        g = grids.build(quick=quick, trials=3, seed_base=1001)
        for e in g.values():
            assert e.trials == 3 and {r.seed for r in e.runs()} == {1001, 1002, 1003}
            assert len(e.runs()) == 3 * len(e.conditions)
    a = grids.build(trials=2)["noise"].runs()
    b = grids.build(trials=2, seed_base=10)["noise"].runs()
    assert not {run_key(r, "v") for r in a} & {run_key(r, "v") for r in b}


def test_fov_grid_and_the_paper_grids_inherit_the_presets_fov():
    g = grids.build()
    for name in grids.PAPER:  # no paper grid names the field of view: the preset's applies
        assert all("sensing.fov_deg" not in dict(c.overrides) for c in g[name].conditions), name
    fov = g["fov"]
    assert len(fov.conditions) == 4 * 6 * 2
    assert {c.tag("fov") for c in fov.conditions} == {62.2, 90, 120, 180, 270, 360}
    assert {c.tag("noise") for c in fov.conditions} == {0, 15}
    assert {(c.scenario, c.duration) for c in fov.conditions} == {("paper-static", 50000.0)}
    own = grids.preset_fov("paper-static")
    for c in fov.conditions:
        sc = load_scenario(c.scenario, c.overrides)
        assert sc.sensing.fov_deg == c.tag("fov") and sc.noise.sigma_deg == c.tag("noise")
        if c.tag("fov") == own:  # the preset's own fov: the noise experiment's runs, computed once
            same = g["noise"].select(method=c.tag("method"), noise=c.tag("noise"))[0]
            assert fov.runs_of(c) == g["noise"].runs_of(same)
    assert grids.build(quick=True)["fov"].conditions[0].duration == 5000.0


def test_method_names_are_looked_up_in_one_place():
    assert grids.method_overrides("rla") == (("controller.method", "rla"),)
    assert dict(grids.method_overrides("rla-vdbe"))["controller.rla.sigma"] == 1.0
    with pytest.raises(ValueError, match=r"unknown method 'bee'.*beeclust, lba, rla"):
        grids.method_overrides("bee")


# ---------------------------------------------------------------- cache keys

BASE = Run("real-4", (("controller.method", "rla"), ("noise.sigma_deg", 30.0)), 0, 7200.0)


@pytest.mark.parametrize(
    "other",
    [
        Run("real-6", BASE.overrides, 0, 7200.0),
        Run("real-4", (("controller.method", "lba"), ("noise.sigma_deg", 30.0)), 0, 7200.0),
        Run("real-4", (("controller.method", "rla"), ("noise.sigma_deg", 15.0)), 0, 7200.0),
        Run("real-4", (*BASE.overrides, ("controller.rla.amp", 0.5)), 0, 7200.0),
        Run("real-4", BASE.overrides, 1, 7200.0),
        Run("real-4", BASE.overrides, 0, 7000.0),
    ],
)
def test_cache_key_changes_with_every_parameter(other):
    assert run_key(other, "v1") != run_key(BASE, "v1")


def test_cache_key_changes_with_code_version(tmp_path):
    assert run_key(BASE, "v1") == run_key(Run(*vars(BASE).values()), "v1")
    assert run_key(BASE, "v1") != run_key(BASE, "v2")
    for pkg in ("kobot_agent", "hal", "sim_hal"):
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "a.py").write_text("x = 1\n")
    before = code_version.__wrapped__(tmp_path)
    (tmp_path / "sim_hal" / "a.py").write_text("x = 2\n")
    assert code_version.__wrapped__(tmp_path) != before
    assert len(code_version()) == 16


# ---------------------------------------------------------------- sweeps

TINY = [
    Run("real-4", (("controller.method", m),), seed, 60.0) for m in ("beeclust", "rla") for seed in (0, 1)
]


def _forbidden(run):
    raise AssertionError(f"simulated {run} although it was cached")


def _strip(result):
    return {k: v for k, v in result["summary"].items() if k != "wall_seconds"}, result["nas"]


def test_sweep_then_repeat_is_served_from_cache(tmp_path):
    cache = Cache(tmp_path, "test")
    results, stats = execute(TINY, cache, workers=2)
    assert (stats.total, stats.computed, stats.cached) == (4, 4, 0)
    assert set(results) == set(TINY)
    assert results[TINY[2]]["summary"]["method"] == "rla" and "q_mean" in results[TINY[2]]["rla"]
    again, stats = execute(TINY, cache, workers=2, fn=_forbidden)
    assert (stats.computed, stats.cached) == (0, 4)
    assert {r: _strip(v) for r, v in again.items()} == {r: _strip(v) for r, v in results.items()}
    _, stats = execute(TINY, Cache(tmp_path, "other-code"), workers=1)
    assert stats.computed == 4


def test_interrupted_sweep_resumes(tmp_path):
    cache = Cache(tmp_path, "test")
    execute(TINY[:2], cache, workers=1)
    ran = []

    def counting(run):
        ran.append(run)
        return simulate(run)

    results, stats = execute(TINY, cache, workers=1, fn=counting)
    assert ran == TINY[2:] and stats.computed == 2 and len(results) == 4


def test_dask_executor_matches_local_pool():
    distributed = pytest.importorskip("distributed")
    local, _ = execute(TINY, None, workers=2)
    with distributed.LocalCluster(
        processes=False, n_workers=2, threads_per_worker=1, dashboard_address=None
    ) as cluster:
        remote, stats = execute(TINY, None, executor="dask", scheduler=cluster.scheduler_address)
    assert stats.computed == 4
    assert {r: _strip(v) for r, v in remote.items()} == {r: _strip(v) for r, v in local.items()}


def test_cli_quick_real_writes_outputs_and_reuses_cache(tmp_path, capsys):
    assert cli.main(["real", "--quick", "--out", str(tmp_path), "--workers", "2"]) == 0
    for name in ("results.csv", "series.csv", "fig14_real.png", "REPORT.md"):
        assert (tmp_path / name).stat().st_size > 0
    assert len((tmp_path / "results.csv").read_text().splitlines()) == 1 + 12
    capsys.readouterr()
    notes = tmp_path / "notes.md"
    notes.write_text("## Notes on this run\n\nLBA is within 0.01 of BEECLUST on real-6.\n")
    assert cli.main(["real", "--quick", "--out", str(tmp_path), "--notes", str(notes)]) == 0
    assert "0 computed, 12 cached" in capsys.readouterr().err
    report_text = (tmp_path / "REPORT.md").read_text()
    assert report_text.rstrip().endswith("LBA is within 0.01 of BEECLUST on real-6.")


def test_unreadable_notes_are_refused_before_any_work(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["real", "--quick", "--out", str(tmp_path / "o"), "--notes", str(tmp_path / "missing.md")])
    assert exc.value.code == 2 and "--notes" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------- the summary's tail mean


def test_tail_mean_is_the_mean_over_the_second_half_of_each_part():
    from sim_hal.swarm import Swarm

    for name, dynamic in (("paper-static", False), ("paper-dynamic", True)):
        sc = load_scenario(name, [("duration", 400.0), ("robots", 2)])
        swarm = Swarm(sc, 0)
        swarm.run(sc.duration)
        # replace the NAS samples by a known series: NAS = t / 1000 every 10 s
        swarm.samples = [(float(t), t / 1000) for t in range(0, 400, 10)]
        s = swarm.summary()
        end = swarm.t  # 400.384: the second half starts at 200.192
        assert s["nas_tail_mean"] == pytest.approx(np.mean([t / 1000 for t in range(210, 400, 10)]))
        assert end / 2 > 200
        if dynamic:
            assert swarm.change_time == 200.0
            before = [t / 1000 for t in range(100, 200, 10)]  # [100, 200)
            after = [t / 1000 for t in range(310, 400, 10)]  # [300.192, 400.384)
            assert s["nas_tail_mean_before_change"] == pytest.approx(np.mean(before))
            assert s["nas_tail_mean_after_change"] == pytest.approx(np.mean(after))
        else:
            assert "nas_tail_mean_before_change" not in s


# ---------------------------------------------------------------- report and figures


def _fake(run: Run, nas: float, change: bool, tail: float | None = None) -> dict:
    """A result with a constant NAS series, just what the report and figures read."""
    dur = run.duration
    t = [k * 500.0 for k in range(int(dur // 500))]
    tail = nas if tail is None else tail
    world = {
        "arena": {"width": 2.82, "height": 5.65},
        "cue_start": {"x": 1.41, "y": 1.41, "radius": 1.0},
        "cue_now": {"x": 1.41, "y": 1.41, "radius": 1.0},
        "landmarks": [{"marker_id": 0, "x": 0.0, "y": 1.41, "nx": 1.0, "ny": 0.0}],
    }
    actions = [[1.25, 90.0], [1.25, 0.0]]
    return {
        "summary": {"nas_steady": nas, "nas_steady_before_change": nas, "nas_steady_after_change": nas,
                    "nas_tail_mean": tail, "nas_tail_mean_before_change": tail,
                    "nas_tail_mean_after_change": tail, "sim_seconds": dur},
        "change_time": dur / 2 if change else None,
        "nas": {"t": t, "v": [nas] * len(t)},
        "world": world,
        "rla": {"eps_before": 0.5, "eps_after": 0.1, "reward_before": 10.0, "reward_after": 5.0,
                "reward": {"t": t, "v": [5.0] * len(t), "n": [3] * len(t)},
                "robot0_eps": {"t": [0.0, 100.0], "row": [0, 0], "eps": [1.0, 0.9]},
                "q_mean": [[10.0, -1.0]], "actions": actions, "landmark_ids": [0]},
    }  # fmt: skip


def _synthetic(exps, nas_of, jitter=0.0, tail_of=None):
    """Every run's result: NAS ``nas_of(condition)`` spread by ``jitter`` steps (shuffled per condition)."""
    results = {}
    for e in exps:
        for i, c in enumerate(e.conditions):
            order = np.random.default_rng(i).permutation(e.trials)
            for k, r in zip(order, e.runs_of(c), strict=True):
                nas = nas_of(c) + jitter * (k - (e.trials - 1) / 2)
                tail = None if tail_of is None else tail_of(c)
                results[r] = _fake(r, nas, c.scenario == "paper-dynamic", tail)
    return results


def _noise_claim(exp, results, rd=STEADY):
    _, cl = claims_static.noise(exp, results, rd)
    return next(c for c in cl if c.text.startswith("LBA falls faster"))


def _paperlike(c):  # LBA falls steeply, RLA slowly
    base = {"beeclust": 0.37, "lba": 0.7, "rla-cyclical": 0.7, "rla-vdbe": 0.6}[c.tag("method")]
    slope = {"lba": 0.004, "rla-cyclical": 0.001}.get(c.tag("method"), 0.0)
    return max(0.37, base - slope * c.tag("noise"))


def test_report_gives_intervals_and_verdicts_both_ways_and_inconclusive():
    noise = grids.build(quick=True, trials=5)["noise"]
    claim = _noise_claim(noise, _synthetic([noise], _paperlike, jitter=0.005))
    assert claim.verdict == bootstrap.HOLDS
    (test,) = claim.tests
    assert test.ci.lo <= test.ci.estimate <= test.ci.hi and test.ci.lo > 0
    flat = _synthetic([noise], lambda c: 0.6 if c.tag("method") == "lba" else _paperlike(c), jitter=0.005)
    claim = _noise_claim(noise, flat)
    assert claim.verdict == bootstrap.FAILS and "LBA" in claim.why_not and claim.tests[0].ci.hi < 0
    # a small true difference and a wide spread over the trials: the interval straddles 0
    close = _synthetic(
        [noise], lambda c: 0.5 + (0.02 if c.tag("method") == "lba" and c.tag("noise") == 0 else 0), jitter=0.1
    )
    claim = _noise_claim(noise, close)
    assert claim.verdict == bootstrap.INCONCLUSIVE and claim.tests[0].ci.lo < 0 < claim.tests[0].ci.hi
    text = report.render([noise], flat, {"command": "test", "git": "abc1234", "code_version": "v1"})
    row = next(line for line in text.splitlines() if "| LBA falls faster" in line)
    assert row.endswith("| **does not hold** | **does not hold** |")
    line = next(ln for ln in text.splitlines() if ln.startswith("- steady NAS:") and "LBA's drop" in ln)
    assert "95 %" not in line and "[" in line and "needs > 0: **does not hold**" in line
    assert "abc1234" in text and "v1" in text and "5 trials per grid point" in text and "seeds 0..4" in text
    fov = load_scenario("paper-static").sensing.fov_deg  # the calibrated value (docs/model.md §7.3)
    assert f"paper-static {fov:g} deg" in text and "real-4 62.2, real-6 62.2 deg" in text


def test_report_says_where_the_two_readings_disagree():
    noise = grids.build(quick=True, trials=5)["noise"]
    # steady NAS paper-like; the tail mean has LBA flat: the readings disagree on "LBA falls faster"
    results = _synthetic(
        [noise],
        _paperlike,
        jitter=0.002,
        tail_of=lambda c: 0.6 if c.tag("method") == "lba" else _paperlike(c),
    )
    assert _noise_claim(noise, results).verdict == bootstrap.HOLDS
    assert _noise_claim(noise, results, TAIL).verdict == bootstrap.FAILS
    text = report.render([noise], results, {"command": "test"})
    label = next(ln.split(" | ")[0].strip("| ") for ln in text.splitlines() if "| LBA falls faster" in ln)
    line = next(ln for ln in text.splitlines() if ln.startswith("The two readings disagree on"))
    assert f"{label} (steady NAS holds, tail mean does not hold)" in line


def test_figures_are_png_files_that_say_what_they_show(tmp_path, monkeypatch):
    captions, real_caption = [], figures.caption
    monkeypatch.setattr(
        figures, "caption", lambda fig, text: (captions.append(text), real_caption(fig, text))
    )
    exps = list(grids.build(quick=True).values())
    results = _synthetic(exps, lambda c: 0.5)
    written = figures.draw_all(tmp_path, exps, results)
    assert (
        len(written) == 10
        and (tmp_path / "fov_sweep.png") in written
        and (tmp_path / "late_move.png") in written
    )
    for path in written:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000
    assert len(captions) == 10  # every figure has a footer naming the trials, seeds and run length
    for text in captions:
        assert "2 trials (seeds 0..1)" in text or "first trial (seed 0)" in text, text
        assert " s," in text or " s." in text
    text = report.render(exps, results, {"command": "test"}, written)
    assert text.count("![fig") == 8 and "## Learned actions" in text and "![fov_sweep]" in text
    assert "![late_move]" in text and "*(beyond the paper)*" in text
    assert "largest |median - 0.70|" in text
    assert not any(math.isnan(v) for v in figures.world_vector({"nx": 1.0, "ny": 0.0}, 1.0, 90.0))
    assert figures.world_vector({"nx": 1.0, "ny": 0.0}, 1.0, 90.0) == pytest.approx((1.0, 0.0))
    assert figures.world_vector({"nx": 1.0, "ny": 0.0}, 1.0, 0.0) == pytest.approx((0.0, -1.0))


def test_a_tie_up_to_rounding_is_not_an_ordering():
    real = grids.build(quick=True, trials=5)["real"]
    nas = {"beeclust": 0.1666666666666666, "lba": 0.16666666666666663, "rla-cyclical": 0.3}
    results = _synthetic([real], lambda c: nas[c.tag("method")])
    _, cl = claims_static.real(real, results, STEADY)
    assert [c.verdict for c in cl] == [bootstrap.FAILS, bootstrap.FAILS]
    nas["lba"] = 0.2
    _, cl = claims_static.real(real, _synthetic([real], lambda c: nas[c.tag("method")]), STEADY)
    assert [c.verdict for c in cl] == [bootstrap.HOLDS, bootstrap.HOLDS]
