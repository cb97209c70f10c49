"""Watching the swarm (issue 14, item 4): kobot-sim --trajectory, --animate and the annotated
--snapshot, and the recorder that only observes a run (a watched run is the same run)."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from helpers import one_line_exit_2

from sim_hal.palette import rgb255
from sim_hal.record import STATES, TRAJECTORY_COLUMNS, observe, record
from sim_hal.scenario import load_scenario
from sim_hal.snapshot import BOTTOM, STATE_COLOURS, TOP, Painter, render_swarm
from sim_hal.swarm import Swarm

BIN = Path(sys.executable).parent


def kobot_sim(*args: str, cwd: Path | None = None, env: dict[str, str] | None = None, timeout: float = 120):
    script = BIN / "kobot-sim"
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "sim_hal.cli"]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=timeout, cwd=cwd, env=env)


def summary_of(p: subprocess.CompletedProcess[str]) -> dict:
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    out.pop("wall_seconds")
    return out


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# -- the acceptance commands ------------------------------------------------------------------


def test_animate_gif_of_a_600_s_run_has_at_least_50_frames(tmp_path: Path) -> None:
    from PIL import Image

    p = kobot_sim("--animate", "out.gif", "--duration", "600", cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    with Image.open(tmp_path / "out.gif") as gif:
        assert gif.format == "GIF"
        assert gif.n_frames >= 50
        assert gif.info["duration"] == 100  # 10 frames a second by default
        world = Swarm(load_scenario("paper-static"), 1).world
        from sim_hal.animate import default_scale

        h, w, _ = Painter(world, default_scale(world)).shape
        assert gif.size == (w, h)
        first = np.asarray(gif.convert("RGB")).copy()
        gif.seek(gif.n_frames - 1)
        last = np.asarray(gif.convert("RGB"))
    assert (first != last).any()  # the robots moved, the time changed
    assert oct(os.stat(tmp_path / "out.gif").st_mode & 0o777) != oct(0o600)  # as any file the user writes


def test_trajectory_has_one_row_per_robot_per_sample(tmp_path: Path) -> None:
    traj, out = tmp_path / "t.csv", tmp_path / "o"
    p = kobot_sim(
        "--robots", "4", "--duration", "200", "--trajectory", str(traj), "--out", str(out), "--json"
    )  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    with open(traj) as fh:
        assert fh.readline().strip() == ",".join(TRAJECTORY_COLUMNS)
    rows = read_csv(traj)
    times = sorted({float(r["t"]) for r in rows})
    assert len(times) == 21  # every 10 s (the scenario's NAS interval) from 0 to 200 s
    assert len(rows) == 4 * len(times)
    for k, t in enumerate(times):
        at = [r for r in rows if float(r["t"]) == t]
        assert [int(r["robot"]) for r in at] == [0, 1, 2, 3]
        assert 10 * k <= t < 10 * k + 0.512  # the first tick at or after the asked time
    assert {r["state"] for r in rows} <= set(STATES)
    assert all(0 < float(r["x"]) < 2.82 and 0 < float(r["y"]) < 5.65 for r in rows)
    assert all(-3.1416 <= float(r["theta"]) <= 3.1416 for r in rows)
    # the samples line up with the NAS series: the same ticks
    nas_times = [float(r["t"]) for r in read_csv(out / "nas.csv")]
    assert nas_times == times[: len(nas_times)]


def test_trajectory_every_sets_the_interval(tmp_path: Path) -> None:
    traj = tmp_path / "t.csv"
    p = kobot_sim("--robots", "3", "--duration", "100", "--trajectory", str(traj), "--trajectory-every", "25")
    assert p.returncode == 0, p.stderr[-2000:]
    rows = read_csv(traj)
    assert len(rows) == 3 * 5  # 0, 25, 50, 75, 100 s
    assert sorted({round(float(r["t"]) / 25) for r in rows}) == [0, 1, 2, 3, 4]


def test_watching_gives_the_same_run_as_not_watching(tmp_path: Path) -> None:
    # a dynamic scenario (the cue moves mid-run) with a learning method, fast path on
    common = ("--scenario", "paper-dynamic", "--method", "rla", "--duration", "800", "--seed", "7", "--json")
    plain = summary_of(kobot_sim(*common))
    watched = summary_of(
        kobot_sim(
            *common,
            "--trajectory", str(tmp_path / "t.csv"), "--trajectory-every", "3",
            "--animate", str(tmp_path / "a.gif"), "--animate-from", "300", "--animate-every", "7.7",
            "--snapshot", str(tmp_path / "s.png"),
        )
    )  # fmt: skip
    assert watched == plain
    assert plain["actions"] > 0  # the run did something a changed run would show


@pytest.mark.parametrize("exact", [False, True])
def test_recorded_samples_are_the_runs_truth(exact: bool) -> None:
    overrides = [("robots", 6), ("sim.exact", exact)]
    swarm = Swarm(load_scenario("paper-static", overrides), 3)
    rec = record(swarm, 300.0, every=30.0)
    assert rec.x.shape == rec.y.shape == rec.theta.shape == rec.state.shape == (11, 6)
    for k, t in enumerate(rec.t):
        alone = Swarm(load_scenario("paper-static", overrides), 3)
        alone.run(float(30 * k))  # one plain run straight to the sample's time
        assert alone.t == t
        for i in range(6):
            assert alone.world.pose(i) == (rec.x[k, i], rec.y[k, i], rec.theta[k, i])
            assert alone.controllers[i].state.name == rec.state[k, i]
        assert alone.world.nas() == rec.nas[k]
    assert dict(swarm.samples)[rec.t[5]] == rec.nas[5]  # the NAS series holds the same value


def test_record_goes_on_where_it_stopped() -> None:
    scenario = load_scenario("paper-static", [("robots", 4)])
    once = Swarm(scenario, 2)
    whole = record(once, 200.0)
    twice = Swarm(scenario, 2)
    first, second = record(twice, 100.0), record(twice, 200.0)
    assert list(first.t) + list(second.t[1:]) == list(whole.t)
    assert second.t[0] == first.t[-1]
    assert (np.vstack([first.x, second.x[1:]]) == whole.x).all()
    assert twice.summary() == once.summary()


# -- the snapshot's annotations ---------------------------------------------------------------


@pytest.fixture(scope="module")
def swarm() -> Swarm:
    s = Swarm(load_scenario("paper-static"), 1)
    s.run(300.0)
    return s


def test_snapshot_axes_are_in_metres_at_the_scale_asked_for(swarm: Swarm) -> None:
    painter = Painter(swarm.world, 100.0)
    img = painter.draw(None)
    w, h = swarm.world.width, swarm.world.height
    assert img.shape[0] == round(TOP + h * 100.0 + BOTTOM) or img.shape[0] == painter.height
    x0, y0 = painter.to_px(0.0, 0.0)
    x1, y1 = painter.to_px(w, h)
    assert (x1 - x0, y0 - y1) == pytest.approx((w * 100.0, h * 100.0))
    lo, hi = painter.ax.get_xlim(), painter.ax.get_ylim()
    assert lo == (0.0, w) and hi == (0.0, h) and painter.ax.get_xlabel() == "x (m)"
    # the arena's frame is drawn where to_px says (a dark line on the left wall, off its landmarks)
    assert img[round(y0 + 0.05 * (y1 - y0)), round(x0)].max() < 100


def test_snapshot_title_names_the_run_time_and_nas_and_only_it_changes(swarm: Swarm) -> None:
    sample = observe(swarm)
    later = replace(sample, t=sample.t + 1000.0)
    fuller = replace(sample, nas=1.0)
    painter = Painter(swarm.world, 120.0, "rla, paper-static, seed 1")
    a = painter.draw(sample)
    assert (
        painter.title.get_text()
        == f"rla, paper-static, seed 1\nt = {sample.t:.1f} s    NAS = {sample.nas:.2f}"
    )
    for other in (painter.draw(later), painter.draw(fuller)):
        changed = (a != other).any(axis=2)
        assert changed[:TOP].any() and not changed[TOP:].any()
    assert painter.title.get_fontsize() >= 10 and min(t.get_fontsize() for t in painter.ax.texts) >= 9


def test_render_swarm_is_titled_with_method_scenario_and_seed() -> None:
    s = Swarm(load_scenario("real-4", [("controller.method", "lba")]), 7)
    painter = Painter(s.world, 120.0)
    from sim_hal.snapshot import run_label

    assert run_label(s) == "lba, real-4, seed 7"
    del painter
    # an animation's frame of the paper's arena was 251 x 538 px with a 1x bitmap font
    from sim_hal.animate import default_scale

    paper = Swarm(load_scenario("paper-static"), 1).world
    h, w, _ = Painter(paper, default_scale(paper)).shape
    assert w >= 450 and h >= 650


def test_snapshot_labels_every_landmark_with_its_id(swarm: Swarm) -> None:
    painter = Painter(swarm.world, 120.0)
    painter.draw(None)
    ids = sorted(t.get_text() for t in painter.ax.texts)
    assert ids == sorted(str(lm.marker_id) for lm in swarm.world.landmarks)
    for t, lm in zip(sorted(painter.ax.texts, key=lambda t: int(t.get_text())),
                     sorted(swarm.world.landmarks, key=lambda lm: lm.marker_id), strict=True):  # fmt: skip
        x, y = t.xy
        assert abs(x - lm.x) < 0.2 and abs(y - lm.y) < 0.2  # by its marker


def test_snapshot_colours_each_robot_by_its_state(swarm: Swarm) -> None:
    sample = observe(swarm)
    painter = Painter(swarm.world, 120.0)
    for state, colour in STATE_COLOURS.items():
        img = painter.draw(replace(sample, state=(state,) * swarm.world.n))
        for i in range(swarm.world.n):  # a point on the body, off the heading line
            th = sample.theta[i] + np.pi / 2
            cx, cy = painter.to_px(sample.x[i] + 0.5 * swarm.world.radius * np.cos(th),
                                   sample.y[i] + 0.5 * swarm.world.radius * np.sin(th))  # fmt: skip
            assert np.abs(img[int(cy), int(cx)].astype(int) - rgb255(colour)).max() <= 2, state
    assert set(STATE_COLOURS) == set(STATES)


def test_cli_snapshot_is_annotated(tmp_path: Path) -> None:
    from PIL import Image

    p = kobot_sim("--duration", "300", "--snapshot", str(tmp_path / "s.png"))
    assert p.returncode == 0, p.stderr[-2000:]
    img = np.asarray(Image.open(tmp_path / "s.png").convert("RGB"))
    swarm = Swarm(load_scenario("paper-static"), 1)
    swarm.run(300.0)
    assert (img == render_swarm(swarm)).all()  # the swarm at the end, with every annotation


def test_an_animation_shows_the_cue_where_it_was() -> None:
    swarm = Swarm(load_scenario("paper-dynamic", [("duration", 40.0), ("robots", 2)]), 1)
    rec = record(swarm, 40.0, every=10.0)
    painter = Painter(swarm.world, 60.0)
    before, after = painter.draw(rec.samples[0]), painter.draw(rec.samples[-1])
    for frame, (x, y) in ((before, (1.41, 1.41)), (after, (1.41, 4.23))):
        cx, cy = painter.to_px(x, y)
        assert frame[int(cy), int(cx)][0] < 120  # the cue's dark centre


# -- windows, formats and frame rate ----------------------------------------------------------


def test_animation_window_every_and_fps(tmp_path: Path) -> None:
    from PIL import Image

    gif = tmp_path / "w.gif"
    p = kobot_sim(
        "--duration", "300", "--animate", str(gif), "--animate-from", "100", "--animate-to", "200",
        "--animate-every", "10", "--fps", "5",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    with Image.open(gif) as im:
        assert im.n_frames == 11
        assert im.info["duration"] == 200


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="ffmpeg is not installed")
def test_animate_mp4_with_ffmpeg(tmp_path: Path) -> None:
    mp4 = tmp_path / "out.mp4"
    p = kobot_sim("--duration", "300", "--animate", str(mp4), "--animate-every", "5")
    assert p.returncode == 0, p.stderr[-2000:]
    probe = subprocess.run(
        ["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0",
         "-show_entries", "stream=nb_read_frames", "-of", "default=nw=1:nk=1", str(mp4)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert probe.returncode == 0, probe.stderr
    assert int(probe.stdout.strip()) == 61


# -- bad input: one line, exit 2, before the run ------------------------------------------------


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["--animate", "{d}/out.avi"], ["--animate", "expected a .gif or .mp4"]),
        (["--trajectory", "{d}/t.txt"], ["--trajectory", "expected a .csv"]),
        (["--animate", "{f}/out.gif"], ["--animate", "not writable"]),
        (["--trajectory", "{f}/t.csv"], ["--trajectory", "not writable"]),
        (
            ["--animate", "{d}/a.gif", "--animate-to", "100001"],
            ["--animate-to 100001", "after the run's end"],
        ),
        (["--animate", "{d}/a.gif", "--animate-from", "100000"], ["--animate-from 100000", "not before"]),
        (["--animate", "{d}/a.gif", "--animate-from", "-5"], ["--animate-from -5", "before the run's start"]),
        (["--animate", "{d}/a.gif", "--animate-from", "50", "--animate-to", "20"], ["not before"]),
        (
            ["--animate", "{d}/a.gif", "--animate-every", "0.1"],
            ["--animate-every 0.1", "shorter than one tick"],
        ),
        (["--animate", "{d}/a.gif", "--animate-every", "1"], ["100001 frames", "(1000)"]),
        (["--animate", "{d}/a.gif", "--fps", "0"], ["--fps 0"]),
        (["--animate", "{d}/a.gif", "--fps", "inf"], ["--fps", "finite"]),
        (["--trajectory", "{d}/t.csv", "--trajectory-every", "0"], ["--trajectory-every 0", "> 0"]),
        (["--trajectory", "{d}/t.csv", "--trajectory-every", "nan"], ["--trajectory-every", "finite"]),
        (["--trajectory-every", "5"], ["--trajectory-every needs --trajectory"]),
        (["--animate-to", "50"], ["--animate-to needs --animate"]),
        (["--fps", "20"], ["--fps needs --animate"]),
    ],
)
def test_bad_watch_options_are_one_line_exit_2_before_the_run(
    tmp_path: Path, a_file: Path, args: list[str], needles: list[str]
) -> None:
    d = tmp_path / "outputs"
    args = [a.format(d=d, f=a_file) for a in args]
    p = kobot_sim("--duration", "100000", *args, timeout=60)
    one_line_exit_2(p, *needles)
    assert "kobot-sim: t" not in p.stderr  # no progress line: the run never started
    assert not d.exists() or not any(d.iterdir())  # and nothing was written


def test_a_gif_without_pillow_names_the_fix_before_the_run(tmp_path: Path) -> None:
    code = (
        "import runpy, sys\n"
        "sys.modules['PIL'] = None  # import PIL raises ImportError, as when not installed\n"
        "sys.argv = ['sim_hal.cli', *sys.argv[1:]]\n"
        "runpy.run_module('sim_hal.cli', run_name='__main__', alter_sys=True)\n"
    )
    p = subprocess.run(
        [sys.executable, "-c", code, "--duration", "100000", "--animate", str(tmp_path / "a.gif")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    one_line_exit_2(p, "Pillow (PIL) is not installed", "pip install")
    assert not (tmp_path / "a.gif").exists()


def test_an_mp4_without_ffmpeg_names_the_fix_before_the_run(tmp_path: Path) -> None:
    empty = tmp_path / "bin"
    empty.mkdir()
    env = {**os.environ, "PATH": str(empty)}
    p = kobot_sim("--duration", "100000", "--animate", str(tmp_path / "a.mp4"), env=env, timeout=60)
    one_line_exit_2(p, "--animate", "a.mp4: ffmpeg is not on PATH", "apt install ffmpeg", "or write a .gif")
    assert "kobot-sim: t" not in p.stderr


def test_a_failing_encoder_is_one_line_exit_1_and_keeps_the_rest(tmp_path: Path) -> None:
    fake = tmp_path / "bin" / "ffmpeg"  # an ffmpeg that refuses, as one without an MP4 encoder does
    fake.parent.mkdir()
    fake.write_text("#!/bin/sh\necho 'Unknown encoder libx264' >&2\nexit 1\n")
    fake.chmod(0o755)
    env = {**os.environ, "PATH": f"{fake.parent}:{os.environ.get('PATH', '')}"}
    out = tmp_path / "o"
    out.mkdir()
    p = kobot_sim(
        "--duration", "100", "--animate", str(out / "a.mp4"), "--trajectory", str(out / "t.csv"), "--json",
        env=env,
    )  # fmt: skip
    assert p.returncode == 1, p.stderr[-2000:]
    assert p.stderr.strip().splitlines()[-1] == (
        f"kobot-sim: error: --animate {out / 'a.mp4'}: ffmpeg failed: Unknown encoder libx264"
    )
    assert json.loads(p.stdout.strip().splitlines()[-1])["sim_seconds"] > 100  # the summary is kept
    assert sorted(f.name for f in out.iterdir()) == ["t.csv"]  # no half-written animation left
    assert len(read_csv(out / "t.csv")) == 10 * 11
