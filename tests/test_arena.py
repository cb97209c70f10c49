"""The station without robots: NAS from poses, tracking loss, the run folder and its replay, calibration,
the inventory's mocap_id, and kobot-arena's command line (the steady state: tests/test_arena_steady.py)."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import one_line_exit_2
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.nas import nas
from sim_hal.scenario import load_scenario
from tools.arena.calibrate import fit_rigid
from tools.arena.config import StationConfig, load_station_config
from tools.arena.record import RunFolder
from tools.arena.sources import PoseFrame, TrackedPose, Transform2D
from tools.arena.sources.replay import ReplaySource
from tools.arena.station import ArenaRobot, Station
from tools.inventory import InventoryError, parse_inventory

ARENA = [sys.executable, "-m", "tools.arena"]
ROBOTS = [ArenaRobot(f"kobot-{k:02d}", k) for k in (1, 2, 3, 4)]


def arena(*args: str, **kw) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*ARENA, *args], capture_output=True, text=True, timeout=120, **kw)


def station(hold_s: float = 1.0, **kw) -> Station:
    cfg = StationConfig(hold_s=hold_s, poses_every_s=0.5)
    return Station.for_scenario(ROBOTS, load_scenario("real-4"), cfg, **kw)


def frame(t: float, poses: dict[int, tuple[float, float] | None]) -> PoseFrame:
    """Bodies at (x, y) (tracked) or None (sent untracked)."""
    bodies = tuple(TrackedPose(b, *(p or (0.0, 0.0)), 0.0, p is not None) for b, p in poses.items())
    return PoseFrame(t, 0.0, bodies)


ON, OFF = (1.4, 0.7), (0.2, 0.2)  # real-4's cue: radius 0.3 at (1.4, 0.7)


# -- NAS, tracking loss -------------------------------------------------------------------------


def test_nas_is_the_simulators_function_over_the_counted_robots() -> None:
    s = station()
    s.begin()
    s.on_frame(frame(100.0, {1: ON, 2: ON, 3: OFF, 4: OFF}))
    assert s.samples[0].nas == 0.5 == nas([1.4, 1.4, 0.2, 0.2], [0.7, 0.7, 0.2, 0.2], 1.4, 0.7, 0.09)
    assert (s.samples[0].t, s.samples[0].counted, s.samples[0].t_source) == (0.0, 4, 100.0)


def test_a_lost_robot_is_held_for_hold_s_then_left_out_and_flagged() -> None:
    s = station(hold_s=2.0)
    s.begin()
    s.on_frame(frame(0.0, {1: ON, 2: ON, 3: ON, 4: OFF}))
    for k in range(1, 100):  # 0.1 s frames; robot 1 is lost from t = 5 s to t = 8 s
        t = 0.1 * k
        s.on_frame(frame(t, {1: None if 5.0 <= t < 8.0 else ON, 2: ON, 3: ON, 4: OFF}))
        tr = s.tracks[1]
        if 5.0 <= t <= 6.9:
            assert tr.counted and not tr.tracked and (tr.x, tr.y) == ON  # held
        elif 7.05 < t < 8.0:
            assert not tr.counted and tr.flagged
    kinds = [(e.kind, e.robot, e.t) for e in s.events]
    lost = next(e for e in kinds if e[0] == "tracking_lost")
    back = next(e for e in kinds if e[0] == "tracking_back")
    assert lost[1] == back[1] == "kobot-01" and 6.9 < lost[2] <= 7.1 and 7.9 < back[2] <= 8.1
    assert s.tracking_stats()["robots"]["kobot-01"]["losses"] == 1


def test_nas_counts_only_the_counted_robots_and_is_none_without_any() -> None:
    s = station(hold_s=0.0)
    s.begin()
    s.on_frame(frame(0.0, {1: ON, 2: None, 3: None, 4: OFF}))  # 2, 3 never tracked
    assert s.samples[0].nas == 0.5 and s.samples[0].counted == 2
    assert {e.robot for e in s.events if e.kind == "never_tracked"} == {"kobot-02", "kobot-03"}
    s.on_frame(frame(10.0, {1: None, 2: None, 3: None, 4: None}))
    assert s.samples[1].nas is None and s.samples[1].counted == 0
    assert s.series() == [(0.0, 0.5)]


def test_a_body_missing_from_the_frame_is_untracked_and_unknown_bodies_are_counted() -> None:
    s = station(hold_s=0.0)
    s.begin()
    s.on_frame(frame(0.0, {1: ON, 2: ON, 3: ON, 4: ON, 99: ON}))
    s.on_frame(frame(10.0, {1: ON, 2: ON, 3: ON}))  # 4 missing altogether
    assert s.samples[1].counted == 3 and s.unknown_bodies == {99}
    assert s.tracking_stats()["unknown_bodies"] == [99]


def test_samples_fall_on_the_first_frame_at_or_after_each_interval_and_until_ends_before_it() -> None:
    s = station()
    s.until = 30.0
    s.begin()
    for k in range(0, 400):
        s.on_frame(frame(1000.0 + 0.13 * k, {1: ON, 2: ON, 3: OFF, 4: OFF}))
        if s.ended:
            break
    assert [x.t for x in s.samples] == [0.0, 10.01, 20.02]
    assert s.ended == "until" and s.t == 30.03


def test_the_cue_moves_at_its_time_and_steady_state_starts_again() -> None:
    scen = load_scenario("paper-dynamic", [("duration", 1000.0)])
    s = Station.for_scenario(ROBOTS, scen, StationConfig())
    assert s.move == (scen.cue.move_to[0], scen.cue.move_to[1], 500.0)
    s.begin()
    for t in range(0, 1000, 10):
        s.on_frame(frame(float(t), {1: (1.41, 1.41), 2: (1.41, 1.41), 3: OFF, 4: OFF}))
    assert [e.kind for e in s.events].count("cue_moved") == 1
    before = [x.nas for x in s.samples if x.t < 500]
    after = [x.nas for x in s.samples if x.t >= 500]
    assert set(before) == {0.5} and set(after) == {0.0}
    assert s.summary()["nas_steady_before_change"] == 0.5


def test_self_reported_nas_is_the_share_of_robots_reporting_an_intensity_above_0() -> None:
    s = station()
    s.on_statuses(
        [
            ("kobot-01", {"ok": True, "state": "RUNNING", "intensity": 120.0}),
            ("kobot-02", {"ok": True, "state": "RUNNING", "intensity": 0.0}),
            ("kobot-03", {"ok": True, "state": "RUNNING", "intensity": 3}),
            ("kobot-04", TimeoutError("no reply")),
        ],
        0.0,
    )
    assert s.nas_self == 2 / 3
    assert [e.kind for e in s.events] == ["link_lost"]


def test_a_robot_that_stops_during_the_run_is_a_fault_event() -> None:
    s = station()
    s.begin()
    s.on_frame(frame(0.0, {1: ON}))
    s.on_statuses([("kobot-01", {"ok": True, "state": "RUNNING"})], 0.0)
    s.on_statuses([("kobot-01", {"ok": True, "state": "STOPPED", "last_save_ok": False})], 1.0)
    assert [(e.kind, e.robot) for e in s.events if e.kind == "robot_fault"] == [
        ("robot_fault", "kobot-01"),
        ("robot_fault", "kobot-01"),
    ]


# -- the run folder and its replay --------------------------------------------------------------


def synthetic_run(out: Path, align: bool = False) -> dict:
    """A station fed a jittery stream with tracking losses, written to a run folder."""
    cfg = StationConfig(hold_s=1.5, poses_every_s=0.5, align_samples=align)
    s = Station.for_scenario(ROBOTS, load_scenario("real-4"), cfg)
    s.until = 400.0
    folder = RunFolder(out)
    s.observers.append(folder)
    rng = np.random.default_rng(11)
    pos = {b: np.array([rng.uniform(0.2, 2.6), rng.uniform(0.2, 1.2)]) for b in (1, 2, 3, 4)}
    s.begin()
    t = 5000.0
    while not s.ended:
        t += float(rng.uniform(0.005, 0.02))
        poses = {}
        for b, p in pos.items():
            p += rng.normal(0, 0.003, 2)
            p[:] = np.clip(p, 0.1, [2.7, 1.3])
            phase = (t - 5000.0) % 20.0
            # 2: lost for 3 s every 20 s (left out after hold_s) and often for a frame; 3: 1 s (held)
            lost = (b == 2 and (phase < 3.0 or rng.random() < 0.3)) or (b == 3 and 10.0 <= phase < 11.0)
            lost = lost or rng.random() < 0.01
            poses[b] = None if lost else (float(p[0]), float(p[1]))
        if rng.random() < 0.001:  # a gap in the stream
            t += 2.5
        s.on_frame(frame(t, poses))
    summary = s.summary()
    folder.write_summary(summary)
    folder.close()
    return summary


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize("align", [False, True], ids=["from-the-start", "aligned-to-the-source-clock"])
def test_a_run_folder_replays_to_the_same_series_and_summary(tmp_path: Path, align: bool) -> None:
    summary = synthetic_run(tmp_path / "run", align)
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == [
        "events.jsonl", "poses.csv", "series.csv", "summary.json"
    ]  # fmt: skip
    series = read_csv(tmp_path / "run" / "series.csv")
    assert list(series[0])[:2] == ["t", "nas"] and len(series) == summary["nas_samples"] + sum(
        1 for r in series if r["nas"] == ""
    )
    assert any(r["counted"] != r["robots"] for r in series)  # some samples had robots left out
    if align:  # samples on the source's own 10 s grid: the first frame at or after each multiple
        late = sorted(float(r["source_t"]) % 10 for r in series)  # a gap in the stream delays one
        assert late[-1] < 2.6 and late[len(late) // 2] < 0.05 and float(series[0]["t"]) > 0
    p = arena("replay", str(tmp_path / "run"), "--out", str(tmp_path / "again"), "--json")
    assert p.returncode == 0, p.stderr
    again = json.loads(p.stdout.strip().splitlines()[-1])
    cols = ["t", "nas", "tracked", "counted", "robots", "nas_window"]  # source_t: the replay's is run time
    replayed = read_csv(tmp_path / "again" / "series.csv")
    assert [[r[c] for c in cols] for r in replayed] == [[r[c] for c in cols] for r in series]
    recorded = json.loads((tmp_path / "run" / "summary.json").read_text())
    for key in ("nas_steady", "nas_tail_mean", "nas_mean", "nas_samples", "t_steady", "duration_s"):
        assert again[key] == recorded[key], key


def test_replay_of_a_kobot_sim_trajectory_gives_kobot_sims_nas_series(tmp_path: Path) -> None:
    sim = subprocess.run(
        [sys.executable, "-m", "sim_hal.cli", "--scenario", "real-4", "--method", "rla", "--duration", "2500",
         "--seed", "8", "--out", str(tmp_path / "sim"), "--trajectory", str(tmp_path / "traj.csv"),
         "--quiet"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert sim.returncode == 0, sim.stderr
    rows = read_csv(tmp_path / "traj.csv")
    with open(tmp_path / "poses.csv", "w") as fh:  # the trajectory's columns but state, and tracked
        fh.write("t,robot,x,y,theta,tracked\n")
        fh.writelines(f"{r['t']},{r['robot']},{r['x']},{r['y']},{r['theta']},1\n" for r in rows)
    p = arena("replay", str(tmp_path / "poses.csv"), "--scenario", "real-4", "--until", "2500",
              "--out", str(tmp_path / "rep"), "--json")  # fmt: skip
    assert p.returncode == 0, p.stderr
    expected = read_csv(tmp_path / "sim" / "nas.csv")
    got = read_csv(tmp_path / "rep" / "series.csv")
    assert [r["t"] for r in got] == [r["t"] for r in expected]
    cue = load_scenario("real-4").cue
    by_t: dict[str, list[dict[str, str]]] = {}
    for r in rows:
        by_t.setdefault(r["t"], []).append(r)
    for e, g in zip(expected, got, strict=True):
        if e["nas"] != g["nas"]:  # only a robot within the CSV's 0.05 mm rounding of the cue's edge
            edge = [
                abs(math.hypot(float(r["x"]) - cue.x, float(r["y"]) - cue.y) - cue.radius)
                for r in by_t[e["t"]]
            ]
            assert min(edge) < 1e-4, (e, g)
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    truth = json.loads((tmp_path / "sim" / "summary.json").read_text())
    mismatches = sum(e["nas"] != g["nas"] for e, g in zip(expected, got, strict=True))
    if mismatches == 0:
        for key in ("nas_steady", "nas_tail_mean", "nas_mean", "nas_samples"):
            assert summary[key] == truth[key], key


def test_replay_source_reads_bodies_tracked_flags_and_seen_times(tmp_path: Path) -> None:
    path = tmp_path / "poses.csv"
    path.write_text(
        "t,robot,x,y,theta,tracked,body,seen_t\n"
        "0.000,a,1.0,1.0,0.0,1,7,0.000\n0.000,b,,,,0,9,\n"
        "0.500,a,1.0,1.0,0.0,0,7,0.000\nnot,a,row\n0.500,b,2.0,2.0,0.1,1,9,0.500\n"
    )
    src = ReplaySource(str(path))
    f0, f1 = src.read(), src.read()
    assert src.read() is None and src.ended
    assert [(p.body, p.tracked, p.seen) for p in f0.bodies] == [(7, True, 0.0), (9, False, None)]
    assert [(p.body, p.tracked, p.seen) for p in f1.bodies] == [(7, False, 0.0), (9, True, 0.5)]
    assert src.stats()["bad_rows"] == 1 and src.labels == {7: "a", 9: "b"}


# -- calibration ----------------------------------------------------------------------------------


@settings(max_examples=50, deadline=None)
@given(
    st.floats(-180, 180),
    st.floats(-5, 5),
    st.floats(-5, 5),
    st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=2, max_size=6, unique=True),
)
def test_the_rigid_fit_recovers_a_known_transform(theta, tx, ty, floor) -> None:
    spread = max(math.dist(a, b) for a in floor for b in floor)
    if spread < 0.1:
        return
    t = Transform2D(theta, tx, ty)
    arena_pts = [t.apply(x, y, 0.0)[:2] for x, y in floor]
    fit = fit_rigid(floor, arena_pts)
    assert fit.max < 1e-9
    for (x, y), (ax, ay) in zip(floor, arena_pts, strict=True):
        bx, by, _ = fit.transform.apply(x, y, 0.0)
        assert abs(bx - ax) < 1e-9 and abs(by - ay) < 1e-9


def test_calibrate_prints_a_snippet_the_station_reads(tmp_path: Path) -> None:
    truth = Transform2D(30.0, 0.5, -0.25)
    floor = {1: (0.0, 0.0), 2: (2.0, 0.0), 3: (0.0, 1.0)}
    lines = ["t,robot,x,y,theta,tracked,body"]
    for k in range(20):
        for b, (x, y) in floor.items():
            lines.append(f"{0.1 * k:.3f},{b},{x + 0.0005 * (-1) ** k:.5f},{y:.5f},0.0,1,{b}")
    (tmp_path / "cal.csv").write_text("\n".join(lines) + "\n")
    points = [
        f"--point={b}={ax},{ay}"
        for b, (ax, ay, _) in ((b, truth.apply(x, y, 0)) for b, (x, y) in floor.items())
    ]
    p = arena("calibrate", "--source", f"replay:{tmp_path / 'cal.csv'}", *points, "--seconds", "5")
    assert p.returncode == 0, p.stderr
    (tmp_path / "station.yaml").write_text(p.stdout)
    cfg = load_station_config(tmp_path / "station.yaml")
    assert cfg.transform.theta_deg == pytest.approx(30.0, abs=1e-4)
    assert (cfg.transform.tx, cfg.transform.ty) == pytest.approx((0.5, -0.25), abs=1e-4)
    assert cfg.source.startswith("replay:") and cfg.up == "y"


def test_calibrate_names_a_body_that_is_not_in_the_stream(tmp_path: Path) -> None:
    (tmp_path / "cal.csv").write_text("t,robot,x,y,theta,body\n0.0,a,0,0,0,1\n0.0,b,1,0,0,2\n")
    source = f"replay:{tmp_path / 'cal.csv'}"
    p = arena("calibrate", "--source", source, "--point", "1=0,0", "--point", "5=1,0", "--seconds", "1")
    one_line_exit_2(p, "not tracked", "bodies 5")


# -- the inventory's mocap_id -------------------------------------------------------------------------


def test_mocap_id_defaults_to_the_1_based_position_and_can_be_set() -> None:
    robots = parse_inventory(
        {
            "robots": [
                {"id": "a", "host": "h"},
                {"id": "b", "host": "h", "mocap_id": 12},
                {"id": "c", "host": "h"},
            ]
        }
    )
    assert [r.mocap_id for r in robots] == [1, 12, 3]


@pytest.mark.parametrize(
    ("entries", "needle"),
    [
        (
            [{"id": "a", "host": "h"}, {"id": "b", "host": "h", "mocap_id": 1}],
            r"robots\[1\] \(b\): mocap_id: 1 is also robots\[0\] \(a\)'s",
        ),
        (
            [{"id": "a", "host": "h", "mocap_id": 2}, {"id": "b", "host": "h"}],
            r"mocap_id: 2 \(its default: the 1-based position\) is also robots\[0\] \(a\)'s",
        ),
        ([{"id": "a", "host": "h", "mocap_id": -1}], r"\(a\): mocap_id: got -1"),
        ([{"id": "a", "host": "h", "mocap_id": "one"}], r"\(a\): mocap_id: got 'one'"),
        ([{"id": "a", "host": "h", "mocap_id": True}], r"\(a\): mocap_id: got True"),
    ],
)  # fmt: skip
def test_bad_or_duplicate_mocap_ids_name_both_entries(entries, needle) -> None:
    with pytest.raises(InventoryError, match=needle):
        parse_inventory({"robots": entries}, "FLEET.yaml")


def test_mocap_id_is_not_a_default() -> None:
    with pytest.raises(InventoryError, match=r"defaults\.mocap_id: unknown key"):
        parse_inventory({"defaults": {"mocap_id": 3}, "robots": [{"id": "a", "host": "h"}]})


# -- the command line -------------------------------------------------------------------------------


NATNET = "natnet://127.0.0.1:0?version=4.1"


def inventory(tmp_path: Path) -> Path:
    path = tmp_path / "FLEET.yaml"
    path.write_text("robots:\n  - {id: kobot-01, host: 127.0.0.1, link_port: 1}\n")
    return path


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["watch", "--source", NATNET, "--scenario", "nope"], "unknown scenario 'nope'"),
        (["watch", "--source", NATNET, "--until", "soon"], "--until 'soon'"),
        (["watch", "--source", "nonsense"], "--source 'nonsense'"),
        (["watch"], "--source URL is needed"),
        (["watch", "--source", NATNET, "--set", "station.hold_s=-1"], "hold_s: got -1"),
        (["watch", "--source", NATNET, "--set", "station.steady.tol=2"], "steady.tol"),
        (["watch", "--source", "replay:/nonexistent.csv"], "No such file"),
    ],
)  # fmt: skip
def test_bad_usage_is_one_line_exit_2(tmp_path: Path, args: list[str], needle: str) -> None:
    p = arena(args[0], "--inventory", str(inventory(tmp_path)), *args[1:])
    one_line_exit_2(p, needle)


def test_a_non_empty_out_is_refused_unless_forced(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    p = arena("watch", "--inventory", str(inventory(tmp_path)), "--source", "natnet://127.0.0.1:0?version=4.1",
              "--out", str(out))  # fmt: skip
    one_line_exit_2(p, "not empty", "--force")
    assert (out / "notes.txt").read_text() == "mine"


def test_run_needs_a_key_file(tmp_path: Path) -> None:
    p = arena("run", "--inventory", str(inventory(tmp_path)), "--source", "natnet://127.0.0.1:0?version=4.1")
    one_line_exit_2(p, "--key-file")


def test_watch_without_a_key_tracks_and_records_until_the_end_of_a_replay(tmp_path: Path) -> None:
    poses = tmp_path / "poses.csv"
    rows = ["t,robot,x,y,theta,body"]
    for k in range(0, 250):
        rows += [f"{0.2 * k:.3f},kobot-01,1.4,0.7,0.0,1", f"{0.2 * k:.3f},kobot-02,0.2,0.2,0.0,2"]
    poses.write_text("\n".join(rows) + "\n")
    inv = tmp_path / "FLEET.yaml"
    inv.write_text("robots:\n  - {id: kobot-01, host: 127.0.0.1}\n  - {id: kobot-02, host: 127.0.0.1}\n")
    p = arena(
        "watch",
        "--inventory",
        str(inv),
        "--source",
        f"replay:{poses}",
        "--out",
        str(tmp_path / "w"),
        "--json",
    )
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    assert summary["nas_samples"] == 5 and summary["nas_mean"] == 0.5 and summary["ended"] == "source-ended"
    assert summary["mode"] == "watch" and [r["id"] for r in summary["inventory"]] == ["kobot-01", "kobot-02"]
    assert read_csv(tmp_path / "w" / "series.csv")[0]["nas"] == "0.5000"


@pytest.mark.skipif(
    __import__("importlib").util.find_spec("tools.arena.sources.overhead") is not None,
    reason="the overhead-camera source is installed: its own tests cover it",
)
def test_an_overhead_source_without_its_module_is_one_line_exit_2(tmp_path: Path) -> None:
    p = arena("watch", "--inventory", str(inventory(tmp_path)), "--source", "overhead:/dev/video0")
    one_line_exit_2(p, "overhead:/dev/video0", "not available")


@settings(max_examples=25, deadline=None)
@given(
    hold=st.floats(0.0, 5.0),
    poses_every=st.floats(0.05, 3.0),
    lag=st.one_of(st.none(), st.integers(1, 30)),
    window=st.one_of(st.none(), st.integers(1, 30)),
    tol=st.floats(0.001, 1.0),
    min_fraction=st.floats(0.0, 1.0),
    duration=st.floats(10.0, 200.0),
    align=st.booleans(),
    seed=st.integers(0, 1000),
)
def test_any_accepted_config_runs_and_replays_to_the_same_series(
    tmp_path_factory, hold, poses_every, lag, window, tol, min_fraction, duration, align, seed
) -> None:
    """Accepted means runnable: whatever load_station_config accepts, a run honours and replays exactly."""
    overrides = [
        ("hold_s", hold), ("poses_every_s", poses_every), ("steady.lag", lag), ("steady.window", window),
        ("steady.tol", tol), ("steady.min_fraction", min_fraction), ("align_samples", align),
    ]  # fmt: skip
    cfg = load_station_config(None, overrides)
    scenario = load_scenario("real-4", [("nas.interval_s", 1.0), ("duration", duration)])
    out = tmp_path_factory.mktemp("run")
    live = Station.for_scenario(ROBOTS, scenario, cfg)
    folder = RunFolder(out)
    live.observers.append(folder)
    rng = np.random.default_rng(seed)
    live.begin()
    t = float(rng.uniform(0, 100))
    for _ in range(600):
        t += float(rng.uniform(0.01, 0.2))
        live.on_frame(
            frame(
                t,
                {
                    b: None if rng.random() < 0.2 else (float(rng.uniform(0.1, 2.7)), 0.7)
                    for b in (1, 2, 3, 4)
                },
            )
        )
    live.end("test")
    folder.write_summary(live.summary())
    folder.close()
    replay = Station.for_scenario(ROBOTS, scenario, cfg)
    replay.grid_t0 = live.grid_t0
    source = ReplaySource(str(out / "poses.csv"))
    replay.begin()
    while (f := source.read()) is not None:
        replay.on_frame(f)
    source.close()
    assert [(s.t, s.nas, s.counted) for s in replay.samples] == [
        (s.t, s.nas, s.counted) for s in live.samples
    ]
    assert replay.t_steady == live.t_steady
