"""kobot-experiments sweep and the command line's checks before any work (real runs, short)."""

from __future__ import annotations

import csv
import sys

import pytest

from tools.experiments import cli, sweep

SHORT = ["--scenario", "real-4", "--duration", "200", "--workers", "2"]


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_sweep_writes_results_and_a_figure_and_resumes_from_the_cache(tmp_path, capsys):
    args = ["sweep", "--methods", "beeclust,rla", "--set", "sensing.fov_deg=62.2,360", "--trials", "2"]
    assert cli.main([*args, *SHORT, "--out", str(tmp_path)]) == 0
    rows = _rows(tmp_path / "results.csv")
    assert len(rows) == 2 * 2 * 2
    assert {(r["method"], r["sensing.fov_deg"], r["seed"]) for r in rows} == {
        (m, f, s) for m in ("beeclust", "rla") for f in ("62.2", "360.0") for s in ("0", "1")
    }
    for r in rows:
        assert 0 <= float(r["nas_steady"]) <= 1 and 0 <= float(r["nas_tail_mean"]) <= 1
        assert len(r["nas_steady"].partition(".")[2]) <= 4  # rounded to 4 decimals
    assert any(int(r["actions"]) > 0 for r in rows if r["method"] == "rla")
    png = tmp_path / "sweep.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    assert "8 computed, 0 cached" in capsys.readouterr().err
    # 360 and 360.0 are one setting: the repeat is served from the cache
    again = ["sweep", "--methods", "rla,beeclust", "--set", "sensing.fov_deg=360,62.2", "--trials", "2"]
    assert (
        cli.main([*again, *SHORT, "--out", str(tmp_path / "again"), "--cache", str(tmp_path / "cache")]) == 0
    )
    assert "0 computed, 8 cached" in capsys.readouterr().err


def test_sweep_of_two_keys_on_a_dynamic_scenario(tmp_path):
    args = [
        "sweep",
        "--methods",
        "rla-vdbe",
        "--set",
        "noise.sigma_deg=0,15",
        "--set",
        "controller.rla.sigma=1,50",
    ]
    out = tmp_path / "o"
    assert (
        cli.main(
            [*args, "--scenario", "paper-dynamic", "--duration", "200", "--trials", "1", "--out", str(out)]
        )
        == 0
    )
    rows = _rows(out / "results.csv")
    assert {(r["noise.sigma_deg"], r["controller.rla.sigma"]) for r in rows} == {
        ("0.0", "1.0"), ("0.0", "50.0"), ("15.0", "1.0"), ("15.0", "50.0"),
    }  # fmt: skip
    assert all(r["nas_tail_mean_before_change"] != "" for r in rows)
    assert (out / "sweep.png").stat().st_size > 5000


def test_a_swept_key_wins_over_the_methods_defaults():
    s = sweep.build("paper-static", ["rla-cyclical"], ["controller.rla.period=10,500"], trials=1)
    periods = {dict(r.overrides)["controller.rla.period"] for r in s.runs()}
    assert periods == {10.0, 500.0}
    assert sweep.split_values("1,[2, 3],x") == ["1", "[2, 3]", "x"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--methods", "beeclust,bee"], "unknown method 'bee'"),
        (["--methods", "rla", "--set", "sensing.fov=90"], "sensing.fov: unknown key"),
        (["--methods", "rla", "--set", "sensing.fov_deg=90,500"], "fov_deg"),
        (["--methods", "rla", "--set", "sensing.fov_deg=wide"], "fov_deg"),
        (["--methods", "rla", "--set", "controller.method=lba"], "set it with --methods"),
        (["--methods", "rla", "--set", "sensing.fov_deg"], "expected KEY=V1,V2"),
        (["--methods", "rla", "--set", "sensing"], "expected KEY=V1,V2"),
        (["--methods", "rla", "--scenario", "paper-moon"], "unknown scenario 'paper-moon'"),
        ([], "sweep needs --methods"),
        (["--methods", "rla", "--quick"], "--quick is for the paper's grids"),
    ],
)
def test_bad_sweeps_are_refused_in_one_line_before_anything_runs(tmp_path, capsys, args, message):
    out = tmp_path / "never"
    with pytest.raises(SystemExit) as exc:
        cli.main(["sweep", *args, "--out", str(out)])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert err.startswith("kobot-experiments: error: ")
    assert not out.exists()


def test_sweep_options_belong_to_sweep(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["noise", "--set", "sensing.fov_deg=90"])
    assert exc.value.code == 2 and "--set: only for 'sweep'" in capsys.readouterr().err


def test_without_matplotlib_the_runs_and_report_go_on_without_figures_said_once(
    tmp_path, capsys, monkeypatch
):
    """The Quick start's install (no plot extra) runs the experiments: tables and report, no figures."""
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib raises ImportError
    for argv in (["real", "--quick"], ["sweep", "--methods", "beeclust", *SHORT]):
        out = tmp_path / argv[0]
        assert cli.main([*argv, "--out", str(out), "--workers", "1"]) == 0
        err = capsys.readouterr().err
        notes = [line for line in err.splitlines() if "matplotlib is not installed" in line]
        assert len(notes) == 1 and "pip install 'kobot-agent[plot]'" in notes[0]
        assert (out / "results.csv").is_file() and not list(out.glob("*.png"))
    assert (tmp_path / "real" / "REPORT.md").is_file()


def test_unwritable_out_is_refused_before_any_work(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory\n")
    with pytest.raises(SystemExit) as exc:
        cli.main(["real", "--quick", "--out", str(blocker / "out")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and len(err.strip().splitlines()) == 1
    assert f"--out {blocker / 'out'}: not writable" in err


def test_trials_and_seed_base_reach_every_run_and_the_report(tmp_path):
    assert cli.main(["real", "--quick", "--trials", "1", "--seed-base", "7", "--out", str(tmp_path)]) == 0
    rows = _rows(tmp_path / "results.csv")
    assert len(rows) == 6 and {r["seed"] for r in rows} == {"7"}
    text = (tmp_path / "REPORT.md").read_text()
    assert "**1 trial per grid point**, seeds 7..7" in text
    assert "load average (1/5/15 min)" in text and "wall time" in text and "at git " in text
