"""Benchmark: landmark detection plus pose per frame, at 320x240 and 640x480.

Frames are rendered once up front (a Pi camera v2 pinhole model, 5 cm markers, one to three of
them 0.2-0.5 m away across the field of view, a quarter of the frames empty), then
``LandmarkDetector.detect`` is timed on each: ArUco detection, edge refinement and solvePnP,
everything the camera thread spends per frame.  The Pi 3B+ is several times slower than a
desktop core; 320x240 should stay well under 10 ms here.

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


def render_frames(
    size: tuple[int, int], frames: int, rng: np.random.Generator
) -> tuple[np.ndarray, list[np.ndarray], int]:
    """The camera matrix, ``frames`` rendered frames with 0-3 markers each, and the marker count."""
    from sim_hal.camera_render import CameraPose, Marker, PinholeRenderer

    w, h = size
    f = 0.5 * w / math.tan(math.radians(62.2 / 2))
    k = np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])
    renderer = PinholeRenderer(k, size)
    pose = CameraPose(0.0, 0.0, 0.0, 0.08)
    out, total = [], 0
    for _ in range(frames):
        count = 0 if rng.random() < 0.25 else int(rng.integers(1, 4))
        bearings = rng.permutation(np.linspace(-0.35, 0.35, 3))[:count]
        markers = []
        for i, bearing in enumerate(bearings):
            r = rng.uniform(0.2, 0.5)
            mx, my = r * math.cos(bearing), r * math.sin(bearing)
            normal = math.atan2(-my, -mx) + math.radians(rng.uniform(-50, 50))
            markers.append(Marker(int(rng.integers(0, 50)) if i else 0, mx, my, 0.07, normal, 0.05))
        out.append(renderer.render(pose, markers))
        total += len(markers)
    return k, out, total


def bench(size: tuple[int, int], frames: int, seed: int) -> dict:
    """Per-frame detect() times (ms) and how many markers were found."""
    from hal.kobot.aruco import LandmarkDetector

    k, images, rendered = render_frames(size, frames, np.random.default_rng(seed))
    detector = LandmarkDetector(k, None, 0.05, max_range_m=0.6)
    for img in images[:20]:  # warm-up
        detector.detect(img)
    times, found = [], 0
    for img in images:
        t0 = time.perf_counter()
        found += len(detector.detect(img))
        times.append(1e3 * (time.perf_counter() - t0))
    return {
        "size": f"{size[0]}x{size[1]}",
        "frames": len(images),
        "markers": f"{found}/{rendered}",
        "median_ms": float(np.median(times)),
        "p90_ms": float(np.percentile(times, 90)),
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

    print(f"LandmarkDetector.detect per frame (OpenCV {cv2.__version__}, {cv2.getNumThreads()} threads)")
    print(f"{'size':>8} {'frames':>7} {'found':>9} {'median ms':>10} {'p90 ms':>8}")
    for size in SIZES:
        r = bench(size, args.frames, args.seed)
        print(
            f"{r['size']:>8} {r['frames']:>7} {r['markers']:>9} {r['median_ms']:>10.2f} {r['p90_ms']:>8.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
