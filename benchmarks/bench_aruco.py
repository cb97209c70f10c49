"""Benchmark: landmark detection plus pose per frame, and its accuracy, at 320x240 and 640x480.

Frames are rendered once up front (a Pi camera v2 pinhole model, 5 cm markers with distinct ids,
one to three of them 0.2-0.5 m away across the field of view, their normals up to 50 degrees
off facing the camera, one marker in eight exactly head-on, a quarter of the frames empty),
then ``LandmarkDetector.detect`` is timed on each: ArUco detection, edge refinement and pose,
everything the camera thread spends per frame.  Each sighting is compared with the rendered
truth: range (relative), bearing and yaw errors.  Run it with each OpenCV to compare them (the
OS's 4.6 in a ``--system-site-packages`` venv, a pip 4.10 or 5.x in another).  The Pi 3B+ is
several times slower than a desktop core; 320x240 should stay well under 10 ms here.

    python benchmarks/bench_aruco.py [--frames 400] [--seed 1]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

SIZES = ((320, 240), (640, 480))
CAMERA_Z = MARKER_Z = 0.08  # level camera, markers at its height: head-on is exactly head-on

Truth = dict[int, tuple[float, float, float]]  # marker id -> (range, bearing, yaw)


def render_frames(
    size: tuple[int, int], frames: int, rng: np.random.Generator
) -> tuple[np.ndarray, list[np.ndarray], list[Truth]]:
    """The camera matrix, ``frames`` rendered frames with 0-3 markers each, and their truth."""
    from hal.robot import KOBOT
    from sim_hal.camera_render import CameraPose, Marker, PinholeRenderer

    w, h = size
    f = 0.5 * w / math.tan(math.radians(KOBOT.camera_hfov_deg / 2))
    k = np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])
    renderer = PinholeRenderer(k, size)
    pose = CameraPose(0.0, 0.0, 0.0, CAMERA_Z)
    images, truths = [], []
    for _ in range(frames):
        count = 0 if rng.random() < 0.25 else int(rng.integers(1, 4))
        bearings = rng.permutation(np.linspace(-0.35, 0.35, 3))[:count]
        ids = rng.permutation(50)[:count]
        markers, truth = [], {}
        for marker_id, bearing in zip(ids, bearings, strict=True):
            r = rng.uniform(0.2, 0.5)
            mx, my = r * math.cos(bearing), r * math.sin(bearing)
            off = 0.0 if rng.random() < 0.125 else math.radians(rng.uniform(-50, 50))
            normal = math.atan2(-my, -mx) + off
            markers.append(Marker(int(marker_id), mx, my, MARKER_Z, normal, 0.05))
            truth[int(marker_id)] = (r, float(bearing), normal)
        images.append(renderer.render(pose, markers))
        truths.append(truth)
    return k, images, truths


def angle_deg(a: float, b: float) -> float:
    return abs(math.degrees(math.remainder(a - b, math.tau)))


def bench(size: tuple[int, int], frames: int, seed: int) -> dict:
    """Per-frame detect() times (ms), markers found, and the errors against the truth."""
    from hal.kobot.aruco import LandmarkDetector

    k, images, truths = render_frames(size, frames, np.random.default_rng(seed))
    detector = LandmarkDetector(k, None, 0.05, max_range_m=0.6)
    for img in images[:20]:  # warm-up
        detector.detect(img)
    times, errors, found, wrong = [], [], 0, 0
    for img, truth in zip(images, truths, strict=True):
        t0 = time.perf_counter()
        sightings = detector.detect(img)
        times.append(1e3 * (time.perf_counter() - t0))
        for s in sightings:
            if s.marker_id not in truth:
                wrong += 1
                continue
            found += 1
            r, b, y = truth[s.marker_id]
            errors.append((abs(s.range_m - r) / r, angle_deg(s.bearing_rad, b), angle_deg(s.yaw_rad, y)))
    e = np.array(errors).reshape(-1, 3)
    return {
        "size": f"{size[0]}x{size[1]}",
        "frames": len(images),
        "markers": f"{found}/{sum(len(t) for t in truths)}",
        "wrong": wrong,
        "non_finite": getattr(detector, "non_finite", 0),
        "median_ms": float(np.median(times)),
        "p90_ms": float(np.percentile(times, 90)),
        "range_pct": (100 * float(np.median(e[:, 0])), 100 * float(e[:, 0].max())),
        "bearing_deg": (float(np.median(e[:, 1])), float(e[:, 1].max())),
        "yaw_deg": (float(np.median(e[:, 2])), float(np.percentile(e[:, 2], 90)), float(e[:, 2].max())),
    }


def main(argv: list[str] | None = None) -> int:
    """Print the benchmark table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=400, help="frames per resolution (default 400)")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    root = str(Path(__file__).resolve().parents[1])
    if root not in sys.path:  # run as a script from a checkout
        sys.path.insert(0, root)
    import cv2

    print(
        f"LandmarkDetector.detect per frame (OpenCV {cv2.__version__}, numpy {np.__version__}, "
        f"{cv2.getNumThreads()} threads)"
    )
    print(
        f"{'size':>8} {'found':>9} {'median ms':>10} {'p90 ms':>7}  {'range % med/max':>16}"
        f"  {'bearing deg med/max':>19}  {'yaw deg med/p90/max':>20}"
    )
    for size in SIZES:
        r = bench(size, args.frames, args.seed)
        rng_, brg, yaw = r["range_pct"], r["bearing_deg"], r["yaw_deg"]
        print(
            f"{r['size']:>8} {r['markers']:>9} {r['median_ms']:>10.2f} {r['p90_ms']:>7.2f}"
            f"  {rng_[0]:>7.3f} / {rng_[1]:<6.3f}  {brg[0]:>8.3f} / {brg[1]:<8.3f}"
            f"  {yaw[0]:>5.2f} / {yaw[1]:>5.2f} / {yaw[2]:<5.2f}"
            + (f"  wrong ids {r['wrong']}" if r["wrong"] else "")
            + (f"  non-finite {r['non_finite']}" if r["non_finite"] else "")
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
