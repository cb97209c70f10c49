"""Issue 27, a researcher's first hour: runs that describe themselves, clean interrupts, sweeps
that cross only what applies, tables with a column per condition key, scenario files that
extend a preset, the HIL's field of view and the small items (one test per finding at least;
packaging is tests/test_packaging.py, figures tests/test_figures.py, the README tests/test_readme.py).
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from helpers import wait_until

from sim_hal.cli import main as kobot_sim
from sim_hal.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _tool(name: str) -> list[str]:
    script = BIN / name
    modules = {"kobot-experiments": "tools.experiments", "kobot-sim": "sim_hal", "kobot-hil": "sim_hal.hil"}
    return [str(script)] if script.exists() else [sys.executable, "-m", modules[name]]


# -- finding 2: kobot-sim --out describes its run; a used folder is refused --------------------------


def test_kobot_sim_out_holds_the_command_code_kernel_and_resolved_scenario(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    argv = ["--method", "rla", "--schedule", "vdbe", "--sigma", "5", "--duration", "300", "--out", str(out)]
    assert kobot_sim([*argv, "--quiet", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed["kernel"] in ("compiled", "python")
    run = yaml.safe_load((out / "run.yaml").read_text())
    assert run["command"].startswith("kobot-sim --method rla --schedule vdbe --sigma 5")
    assert run["tool"] == "kobot-sim" and run["version"] and run["code_version"] and run["kernel"]
    assert "commit" in run and run["seed"] == 1
    summary = json.loads((out / "summary.json").read_text())
    params = summary["parameters"]
    assert params["controller.method"] == "rla" and params["controller.rla.schedule"] == "vdbe"
    assert params["controller.rla.sigma"] == 5.0 and params["duration"] == 300.0
    assert params["sensing.fov_deg"] == 180.0  # the preset's own setting, not the built-in default
    assert "controller.rla.alpha" not in params  # a default is not listed
    # the resolved scenario runs again as it is: the same run
    again = tmp_path / "again"
    assert kobot_sim(["--scenario", str(out / "scenario.yaml"), "--out", str(again), "--quiet"]) == 0
    first, second = (json.loads((d / "summary.json").read_text()) for d in (out, again))
    for key in ("nas_steady", "nas_mean", "actions", "mean_reward", "robot_ticks"):
        assert first[key] == second[key], key


def test_a_folder_holding_another_run_is_refused_unless_force(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    assert (
        kobot_sim(["--method", "rla", "--robots", "6", "--duration", "200", "--out", str(out), "--quiet"])
        == 0
    )
    assert len(list((out / "learning").iterdir())) == 6
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        kobot_sim(["--method", "rla", "--robots", "3", "--duration", "200", "--out", str(out), "--quiet"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--force" in err and "holds an earlier run" in err
    (out / "notes.txt").write_text("mine")  # not kobot-sim's: --force leaves it
    assert (
        kobot_sim(
            ["--method", "rla", "--robots", "3", "--duration", "200", "--out", str(out), "--quiet", "--force"]
        )
        == 0
    )
    assert sorted(p.name for p in (out / "learning").iterdir()) == [f"robot-{i:03d}.json" for i in range(3)]
    assert (out / "notes.txt").read_text() == "mine"
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x").write_text("x")
    with pytest.raises(SystemExit):
        kobot_sim(["--duration", "10", "--out", str(tmp_path / "other"), "--quiet"])
    assert "is not empty" in capsys.readouterr().err


def test_experiments_out_describes_the_sweep_and_resumes_the_same_command(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    argv = [
        *_tool("kobot-experiments"),
        "sweep",
        "--methods",
        "beeclust",
        "--trials",
        "1",
        "--duration",
        "200",
    ]
    argv += ["--workers", "1", "--out", str(out)]
    first = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert first.returncode == 0, first.stderr
    run = yaml.safe_load((out / "run.yaml").read_text())
    assert run["command"].startswith("kobot-experiments sweep --methods beeclust")
    assert run["code_version"] and run["kernel"] in ("compiled", "python") and "commit" in run
    scenarios = yaml.safe_load((out / "scenarios.yaml").read_text())
    assert (
        scenarios["paper-static"]["sensing"]["fov_deg"] == 180.0 and "controller" in scenarios["paper-static"]
    )
    again = subprocess.run(argv, capture_output=True, text=True, timeout=120)  # the same command: a resume
    assert again.returncode == 0 and "1 cached" in again.stderr, again.stderr
    other = subprocess.run([*argv[:-2], "--out", str(out), "--trials", "2"], capture_output=True, text=True)
    assert other.returncode == 2 and "--force" in other.stderr
    forced = subprocess.run([*argv, "--trials", "2", "--force"], capture_output=True, text=True, timeout=120)
    assert forced.returncode == 0, forced.stderr
    assert "1 cached" in forced.stderr  # --force keeps the run cache


# -- finding 3: interrupts ----------------------------------------------------------------------


def _descendants(pid: int) -> set[int]:
    """Every living process whose parent chain leads to ``pid`` (from /proc)."""
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            parents[int(entry.name)] = int(fields[1])
    out, frontier = set(), {pid}
    while frontier:
        frontier = {child for child, parent in parents.items() if parent in frontier} - out
        out |= frontier
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _ctrl_c_as_in_a_terminal() -> None:
    """A job started in the background (CI's, a nohup) inherits SIGINT ignored, and Python then
    leaves it ignored: give the tool the SIGINT of a command typed at a terminal."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_an_interrupted_sweep_ends_in_one_line_and_leaves_no_process(tmp_path: Path, sig: int) -> None:
    argv = [*_tool("kobot-experiments"), "sweep", "--methods", "beeclust,lba", "--trials", "40"]
    argv += [
        "--duration",
        "20000",
        "--workers",
        "2",
        "--out",
        str(tmp_path / "out"),
        "--set",
        "sim.kernel=python",
    ]
    proc = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=_ctrl_c_as_in_a_terminal,
    )  # fmt: skip
    try:
        wait_until(lambda: len(_descendants(proc.pid)) >= 2, timeout=60)  # the pool's workers
        workers = _descendants(proc.pid)
        wait_until(lambda: any((tmp_path / "out" / "cache").rglob("*.json")), timeout=120)  # runs done
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 128 + sig, err
    assert "Traceback" not in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("kobot-experiments: " + ("terminated" if sig == signal.SIGTERM else "interrupted"))
    assert "runs done and cached; rerun the same command to resume" in last and " of 80 " in last, last
    deadline = time.monotonic() + 10
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [w for w in workers if _alive(w)], "a worker outlived kobot-experiments"


def test_kobot_sim_ends_in_one_line_on_sigterm(tmp_path: Path) -> None:
    argv = [*_tool("kobot-sim"), "--duration", "100000000", "--set", "sim.kernel=python"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stderr.readline()  # the first progress line: the run (and its handler) is on
        assert first.startswith("kobot-sim: t"), first
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 143, err
    assert "Traceback" not in err and err.strip().splitlines()[-1] == "kobot-sim: terminated"


def test_dry_run_prints_the_run_count_and_runs_nothing(tmp_path: Path) -> None:
    out = tmp_path / "never"
    p = subprocess.run(
        [*_tool("kobot-experiments"), "all", "--quick", "--dry-run", "--out", str(out)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "kobot-experiments all: 144 runs (0 cached, 144 to compute); dry run" in p.stdout
    assert not out.exists()


# -- finding 4: sweeps and tables ---------------------------------------------------------------


def test_a_method_section_key_is_crossed_with_its_method_only() -> None:
    from tools.experiments import sweep

    sw = sweep.build("paper-static", ["beeclust", "lba", "rla-vdbe"], ["controller.lba.tau_e=3,4,5"], 2)
    runs = sw.runs()
    assert len(runs) == (1 + 3 + 1) * 2  # BEECLUST and RLA once each, LBA per value
    assert len(set(runs)) == len(runs)
    beeclust = [r for r in runs if ("controller.method", "beeclust") in r.overrides]
    assert all(not any(k == "controller.lba.tau_e" for k, _ in r.overrides) for r in beeclust)
    both = sweep.build(
        "paper-static", ["lba", "rla"], ["controller.rla.sigma=1,5", "noise.sigma_deg=0,15"], 1
    )
    assert len(both.runs()) == 2 + 4  # LBA x noise; RLA x sigma x noise


def test_sweep_results_csv_leaves_a_key_that_does_not_apply_empty(tmp_path: Path) -> None:
    from tools.experiments import sweep

    result = sweep.run(["beeclust", "lba"], ["controller.lba.tau_e=3,5"], trials=1, duration=200)
    path = tmp_path / "results.csv"
    assert sweep.write_csv(path, result.sweep, result.results) == 3
    rows = list(csv.DictReader(path.open()))
    assert [(r["method"], r["controller.lba.tau_e"]) for r in rows] == [
        ("beeclust", ""),
        ("lba", "3"),
        ("lba", "5"),
    ]


def test_all_results_csv_has_one_column_per_condition_key() -> None:
    from tools.experiments import grids
    from tools.experiments.export import condition_keys

    exps = grids.build(quick=True, trials=1)
    chosen = [exps[n] for n in grids.PAPER]
    keys = condition_keys(chosen)
    assert {"method", "noise", "period", "amp", "sigma"} <= set(keys) and "condition" not in keys


def test_all_results_csv_columns_are_filled_per_condition(tmp_path: Path) -> None:
    from tools.experiments import grids
    from tools.experiments.export import write_csv

    exp = grids.build(quick=True, trials=1)["sensitivity"]
    fake = {"summary": {"nas_steady": 0.5}, "nas": {"t": [0.0], "v": [0.5]}}
    write_csv(tmp_path, [exp], {r: fake for r in exp.runs()})
    rows = list(csv.DictReader((tmp_path / "results.csv").open()))
    assert "condition" not in rows[0] and {"method", "noise", "period", "amp", "sigma"} <= set(rows[0])
    vdbe = [r for r in rows if r["method"] == "rla-vdbe"]
    assert vdbe and all(r["sigma"] and not r["period"] for r in vdbe)
    series = list(csv.DictReader((tmp_path / "series.csv").open()))
    assert series[0]["method"] and "condition" not in series[0]


def test_recording_to_dataframe_and_a_clear_error_without_pandas(monkeypatch: pytest.MonkeyPatch) -> None:
    pd = pytest.importorskip("pandas")
    from sim_hal.record import record
    from sim_hal.swarm import Swarm

    swarm = Swarm(load_scenario("paper-static", [("robots", 4), ("duration", 60.0)]), 1)
    rec = record(swarm, 60.0)
    frame = rec.to_dataframe()
    assert isinstance(frame, pd.DataFrame) and list(frame.columns) == [
        "t",
        "robot",
        "x",
        "y",
        "theta",
        "state",
    ]
    assert len(frame) == 4 * len(rec.samples) and frame["x"].iloc[0] == rec.x[0, 0]
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(ImportError, match=r"pandas is not installed .*pip install pandas"):
        rec.to_dataframe()


def test_quick_report_gives_no_bold_verdicts(tmp_path: Path) -> None:
    from tools.experiments import grids, report

    exp = grids.build(quick=True)["real"]  # 2 trials
    fake = {"summary": {"nas_steady": 0.5, "nas_tail_mean": 0.5}, "nas": {"t": [], "v": []}}
    text = report.render([exp], {r: fake for r in exp.runs()}, {"quick": True})
    assert "too few trials" in text and "**does not hold**" not in text and "| holds |" not in text


# -- finding 6: the small items -----------------------------------------------------------------


def test_the_quick_start_run_prints_its_final_nas() -> None:
    argv = [str(BIN / "kobot-agent"), "--hal", "sim", "--speed", "max", "--duration", "600"]
    if not Path(argv[0]).exists():
        argv[:1] = [sys.executable, "-m", "kobot_agent"]
    p = subprocess.run(
        argv, capture_output=True, text=True, timeout=120, env={**os.environ, "XDG_STATE_HOME": "/tmp"}
    )
    assert p.returncode == 0, p.stderr
    last = p.stdout.strip().splitlines()[-1]
    assert (
        last.startswith("kobot-agent: simulated 600 s of 10 robots: the swarm's NAS") and "steady NAS" in last
    )


def test_mean_reward_is_null_when_no_action_was_rewarded(capsys) -> None:
    assert kobot_sim(["--method", "beeclust", "--duration", "100", "--json", "--quiet"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["mean_reward"] is None


def test_show_state_exits_0_for_a_valid_state_of_another_method(tmp_path: Path) -> None:
    from kobot_agent.cli import main as agent

    state = tmp_path / "state"
    run = [*("--hal", "sim", "--speed", "max", "--duration", "300"), "--set", f"state.dir={state}"]
    assert agent([*run, "--set", "controller.method=rla"]) == 0
    shown = subprocess.run(
        [sys.executable, "-m", "kobot_agent", "--set", f"state.dir={state}", "--set", "controller.method=lba",
         "--show-state"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert shown.returncode == 0, shown.stdout + shown.stderr
    summary = json.loads(shown.stdout)
    assert summary["method"] == "rla" and summary["matches_config"] is False and "rla" in summary["error"]


def test_a_scenario_file_extends_a_preset(tmp_path: Path) -> None:
    custom = tmp_path / "wide.yaml"
    custom.write_text("base: paper-static\nrobots: 6\ncue: {radius: 0.8}\n")
    sc, preset = load_scenario(str(custom)), load_scenario("paper-static")
    assert sc.robots == 6 and sc.cue.radius == 0.8
    assert sc.sensing.fov_deg == preset.sensing.fov_deg == 180.0  # the preset's, not the 62.2 default
    assert sc.cue.x == preset.cue.x and sc.controller == preset.controller
    child = tmp_path / "sub" / "narrow.yaml"
    child.parent.mkdir()
    child.write_text("base: ../wide.yaml\nsensing: {fov_deg: 90}\n")
    assert load_scenario(str(child)).robots == 6 and load_scenario(str(child)).sensing.fov_deg == 90.0
    loop = tmp_path / "loop.yaml"
    loop.write_text("base: loop.yaml\n")
    from hal.config import ConfigError

    with pytest.raises(ConfigError, match="extends itself"):
        load_scenario(str(loop))
    with pytest.raises(ConfigError, match="unknown scenario"):
        (tmp_path / "bad.yaml").write_text("base: paper-statik\n")
        load_scenario(str(tmp_path / "bad.yaml"))


# -- finding 8: the HIL's field of view ------------------------------------------------------


def test_the_hil_camera_matches_the_scenarios_field_of_view_or_says_why_not() -> None:
    from sim_hal.hil.run import camera_fov

    assert camera_fov(load_scenario("real-4"), (320, 240)) == (62.2, None)
    assert camera_fov(load_scenario("paper-static", [("sensing.fov_deg", 90.0)]), (320, 240)) == (90.0, None)
    fov, why = camera_fov(load_scenario("paper-static"), (320, 240))
    assert fov == 62.2 and "180 deg" in why and "sensing.fov_deg" in why and len(why.splitlines()) == 1


def test_kobot_hil_renders_the_matched_view_and_names_a_mismatch(tmp_path: Path) -> None:
    pytest.importorskip("cv2")
    pytest.importorskip("serial")
    base = [*_tool("kobot-hil"), "--robots", "2", "--duration", "5", "--json", "--quiet"]
    wide = subprocess.run([*base, "--set", "sensing.fov_deg=90", "--out", str(tmp_path / "h")],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert wide.returncode == 0, wide.stderr
    assert json.loads(wide.stdout.strip().splitlines()[-1])["camera_fov_deg"] == 90.0
    assert "camera sees" not in wide.stderr
    assert yaml.safe_load((tmp_path / "h" / "run.yaml").read_text())["camera_fov_deg"] == 90.0
    paper = subprocess.run(base, capture_output=True, text=True, timeout=120)
    assert paper.returncode == 0, paper.stderr
    notes = [line for line in paper.stderr.splitlines() if "camera sees" in line]
    assert len(notes) == 1 and "not the scenario's 180 deg" in notes[0]


# -- finding 5: the firmware from an installed package -------------------------------------------


def test_the_firmware_is_found_in_the_package_and_its_build_shows_progress(
    tmp_path: Path, monkeypatch
) -> None:
    import shutil

    from sim_hal.hil import firmware

    if shutil.which("cmake") is None or firmware.compiler() is None:
        pytest.skip("needs cmake and a C++ compiler")
    packaged = tmp_path / "firmware_src"
    shutil.copytree(ROOT / "firmware", packaged, ignore=shutil.ignore_patterns("build"))
    monkeypatch.setattr(firmware, "PACKAGED", packaged)
    monkeypatch.setattr(firmware, "source_dir", lambda: packaged)  # as from site-packages
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert (
        firmware.default_build_dir(packaged)
        == tmp_path / "cache" / "kobot-agent" / f"firmware-{__import__('kobot_agent').__version__}"
    )
    lines: list[str] = []
    binary = firmware.build(packaged, progress=lines.append)
    assert binary.is_file() and binary.parent == firmware.default_build_dir(packaged)
    assert lines[0].startswith("first use: configuring with CMake")
    assert any("%]" in line for line in lines[1:]), lines
    monkeypatch.setattr(firmware, "source_dir", lambda: None)
    with pytest.raises(firmware.FirmwareUnavailable, match="KOBOT_FIRMWARE_DIR"):
        firmware.build()
