"""Benchmark: the overhead camera's pose source, its speed per frame and its accuracy.

Frames are rendered once up front from the simulator's world (sim_hal/overhead_render.py): a
swarm of 10 robots in the real-6 arena (2.8 x 2.8 m) runs for 300 s, then each of its next
``--frames`` ticks (0.512 s apart, so robots move up to 7 cm between frames: more than at a
camera's 15-30 frames/s) is drawn at 1280x960 by a ceiling camera 2.8 m up, tilted 3 degrees,
with a wide webcam's lens (80 deg, barrel distortion, off-centre principal point, blur,
vignetting, noise).  The robot-top markers (DICT_5X5_100, 6.5 cm) lie 10 cm above the floor, the
corner markers (10 cm) 15 cm outside the arena's corners: the source's defaults.

Then ``OverheadTracker.process`` is timed on each frame (detection, the second look, the
homography, the poses: everything the station spends per frame after the camera delivered it),
in wall time and in the process's CPU time (all its threads: on a shared machine the wall time
grows with the load, the CPU time much less; on an idle one the wall time is at most the CPU
time), and each robot's pose is compared with the truth.  ``--video`` also times ``read()`` on the same
frames as an MJPG video (decoding included).  ``--uncalibrated`` adds a run with the nominal
pinhole (no calibration: the lens's distortion uncorrected), ``--paper-static`` the 2.82 x 5.65 m
arena from a camera 3.7 m up (markers of 14 pixels: past what this camera and marker can do).
Medians come with a 95 % bootstrap interval over frames; the seeds were not used for tuning
(the tests and the tuning used 5, 41, 100-103, 200-205 and 300).

    python benchmarks/bench_overhead.py [--frames 60] [--seeds 1000 1001 1002 1003 1004]
                                        [--video] [--uncalibrated] [--paper-static]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SIZE = (1280, 960)


def scene(scenario_name: str, settings, seed: int):
    """The renderer, the camera and the swarm for one seed."""
    from sim_hal.overhead_render import CeilingCamera, OverheadRenderer, arena_for
    from sim_hal.scenario import load_scenario
    from sim_hal.swarm import Swarm

    scenario = load_scenario(scenario_name, [("robots", 10)])
    w, h = scenario.arena.width, scenario.arena.height
    corners = [
        (i, x, y) for i, (x, y) in zip(settings.corner_ids, settings.corner_points().tolist(), strict=True)
    ]
    arena = arena_for(
        scenario, corners, settings.corner_marker_m, settings.robot_marker_m, settings.marker_height_m
    )
    if w == h:
        camera = CeilingCamera(size=SIZE, x=w / 2, y=h / 2, height_m=2.8)
    else:  # the long side along the image's width
        camera = CeilingCamera(size=SIZE, x=w / 2, y=h / 2, height_m=3.7, heading=0.0)
    swarm = Swarm(scenario, seed)
    swarm.run(300.0)
    return OverheadRenderer(camera, arena, settings.dictionary), camera, swarm


def render(scenario_name: str, settings, seeds: list[int], frames: int):
    """Per seed: the renderer and its (time, truth, image) frames."""
    from sim_hal.overhead_render import robot_poses

    out = []
    for seed in seeds:
        renderer, camera, swarm = scene(scenario_name, settings, seed)
        rng = np.random.default_rng(seed)
        shots = []
        for _ in range(frames):
            swarm.step()
            truth = robot_poses(swarm, range(1, 11))
            shots.append((swarm.t, truth, renderer.render(truth, rng)))
        out.append((renderer, camera, shots))
    return out


def errors(truth, bodies) -> tuple[list[float], list[float], int]:
    from hal.geometry import wrap_angle

    seen = {b.body: b for b in bodies}
    pos, head, missed = [], [], 0
    for robot in truth:
        b = seen.get(robot.marker_id)
        if b is None:
            missed += 1
        else:
            pos.append(math.hypot(b.x - robot.x, b.y - robot.y))
            head.append(abs(math.degrees(wrap_angle(b.theta - robot.theta))))
    return pos, head, missed


def median_ci(values: list[float], rng: np.random.Generator, n: int = 2000) -> tuple[float, float, float]:
    """The median and its 95 % bootstrap interval."""
    a = np.asarray(values, dtype=np.float64)
    boot = np.median(rng.choice(a, size=(n, len(a)), replace=True), axis=1)
    return float(np.median(a)), float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))


def track(rendered, settings, calibrated: bool) -> dict:
    """Time process() on every frame and compare the poses with the truth."""
    from hal.kobot.backend import nominal_matrix
    from tools.arena.sources.overhead import OverheadTracker

    times, cpu, pos, head, missed, total = [], [], [], [], 0, 0
    for renderer, _, shots in rendered:
        if calibrated:
            k, dist = renderer.camera_matrix, renderer.dist_coeffs
        else:
            k, dist = nominal_matrix(SIZE, settings.hfov_deg), np.zeros(5)
        tracker = OverheadTracker(settings, k, dist)
        tracker.process(shots[0][2], shots[0][0] - 10.0)  # warm-up (and the first homography)
        for t, truth, image in shots:
            c0, t0 = time.process_time(), time.perf_counter()
            bodies = tracker.process(image, t)
            times.append(1e3 * (time.perf_counter() - t0))
            cpu.append(1e3 * (time.process_time() - c0))
            p, h, m = errors(truth, bodies)
            pos += p
            head += h
            missed += m
            total += len(truth)
    return {"times": times, "cpu": cpu, "pos": pos, "head": head, "found": total - missed, "total": total}


def video_read(rendered, settings) -> list[float]:
    """read() per frame from the frames written as an MJPG video (decoding included), ms."""
    import cv2
    import yaml

    from tools.arena.sources.overhead import open_overhead

    times = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, (renderer, _, shots) in enumerate(rendered):
            video = Path(tmp) / f"run-{k}.avi"
            writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 1 / 0.512, SIZE)
            for _, _, image in shots:
                writer.write(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))
            writer.release()
            cal = Path(tmp) / "cam.yaml"
            cal.write_text(
                yaml.safe_dump(
                    {
                        "image_size": list(SIZE),
                        "camera_matrix": renderer.camera_matrix.tolist(),
                        "dist_coeffs": renderer.dist_coeffs.tolist(),
                    }
                )
            )
            source = open_overhead(str(video), dataclasses.replace(settings, calibration=str(cal)))
            try:
                source.read(1.0)
                while True:
                    t0 = time.perf_counter()
                    if source.read(1.0) is None:
                        break
                    times.append(1e3 * (time.perf_counter() - t0))
            finally:
                source.close()
    return times


def row(label: str, result: dict, rng: np.random.Generator) -> str:
    t = np.asarray(result["times"])
    pm, plo, phi = median_ci([1e2 * v for v in result["pos"]], rng)
    hm, hlo, hhi = median_ci(result["head"], rng)
    p95 = np.percentile(result["pos"], 95) * 1e2
    h95 = np.percentile(result["head"], 95)
    ms, cpu = float(np.median(t)), float(np.median(result["cpu"]))
    return (
        f"| {label} | {result['found']}/{result['total']} | {ms:.1f} ms ({1e3 / ms:.0f}/s) "
        f"| {np.percentile(t, 90):.1f} ms | {cpu:.1f} ms | {pm:.3f} cm [{plo:.3f}, {phi:.3f}] | {p95:.3f} cm "
        f"| {hm:.2f} deg [{hlo:.2f}, {hhi:.2f}] | {h95:.2f} deg |"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=60, help="frames per seed")
    p.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001, 1002, 1003, 1004])
    p.add_argument("--video", action="store_true", help="also time read() on an MJPG video of the frames")
    p.add_argument("--uncalibrated", action="store_true", help="also track with the nominal pinhole")
    p.add_argument("--paper-static", action="store_true", help="also the 2.82 x 5.65 m arena")
    args = p.parse_args(argv)

    import logging

    import cv2

    from tools.arena.sources.overhead import OverheadSettings

    logging.getLogger("hal.kobot.camera").setLevel(logging.ERROR)  # "end of the video": expected
    load_before = os.getloadavg()
    rng = np.random.default_rng(0)
    settings = OverheadSettings()
    rendered = render("real-6", settings, args.seeds, args.frames)
    rows = [row("real-6, calibrated", track(rendered, settings, True), rng)]
    if args.uncalibrated:
        rows.append(row("real-6, nominal pinhole", track(rendered, settings, False), rng))
    if args.paper_static:
        wide = OverheadSettings(arena_m=(2.82, 5.65))
        big = render("paper-static", wide, args.seeds, args.frames)
        rows.append(row("paper-static (3.7 m up), calibrated", track(big, wide, True), rng))
    video = video_read(rendered, settings) if args.video else None
    load_after = os.getloadavg()
    print(
        f"OpenCV {cv2.__version__}, numpy {np.__version__}; {len(args.seeds)} seeds x {args.frames} frames "
        f"of {SIZE[0]}x{SIZE[1]}; load average {load_before[0]:.2f} before, {load_after[0]:.2f} after "
        f"({os.cpu_count()} cores)"
    )
    print()
    print(
        "| frames | robots found | process() median | p90 | CPU time median "
        "| position error median [95 % CI] | p95 | heading error median [95 % CI] | p95 |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for line in rows:
        print(line)
    if video:
        v = np.asarray(video)
        print(
            f"\nread() from an MJPG video (decode + track): median {np.median(v):.1f} ms "
            f"({1e3 / np.median(v):.0f} frames/s), p90 {np.percentile(v, 90):.1f} ms"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
