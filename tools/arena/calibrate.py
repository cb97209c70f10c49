"""``kobot-arena calibrate``: the tracker's floor plane -> the arena frame, from bodies at known points.

Place two or more rigid bodies (robots, or any marker sets) at points whose arena coordinates you
know (the arena's corners, tape marks), read them from the stream for a few seconds, and the
least-squares rigid fit (rotation and translation, no scale: Kabsch in 2D) gives the transform the
station applies (config ``transform``).  The residuals say how good it is; a fit that a mirror
image would match better means the up axis is wrong.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from tools.arena.sources import PoseSource, Transform2D

#: a residual above this (m) is printed as a warning; above POOR_M the calibration fails
WARN_M = 0.01
POOR_M = 0.05


@dataclass(frozen=True)
class Fit:
    """A fitted transform and how well it maps the points."""

    transform: Transform2D
    residuals: tuple[float, ...]  #: per point, m
    mirror_rms: float  #: rms of the best fit that also mirrors (a wrong up axis fits that better)

    @property
    def rms(self) -> float:
        return math.sqrt(sum(r * r for r in self.residuals) / len(self.residuals))

    @property
    def max(self) -> float:
        return max(self.residuals)


def fit_rigid(floor: Sequence[tuple[float, float]], arena: Sequence[tuple[float, float]]) -> Fit:
    """Least-squares rotation + translation with ``R floor + t ~ arena`` (two or more distinct points)."""
    if len(floor) != len(arena) or len(floor) < 2:
        raise ValueError("calibration needs two or more points")
    angle, tx, ty, residuals = _fit(floor, arena, mirror=False)
    _, _, _, mirrored = _fit(floor, arena, mirror=True)
    mirror_rms = math.sqrt(sum(r * r for r in mirrored) / len(mirrored))
    return Fit(Transform2D(math.degrees(angle), tx, ty), tuple(residuals), mirror_rms)


def _fit(
    floor: Sequence[tuple[float, float]], arena: Sequence[tuple[float, float]], mirror: bool
) -> tuple[float, float, float, list[float]]:
    pts = [(x, -y) if mirror else (x, y) for x, y in floor]
    n = len(pts)
    px, py = sum(p[0] for p in pts) / n, sum(p[1] for p in pts) / n
    qx, qy = sum(q[0] for q in arena) / n, sum(q[1] for q in arena) / n
    dot = cross = 0.0
    for (ax, ay), (bx, by) in zip(pts, arena, strict=True):
        ax, ay, bx, by = ax - px, ay - py, bx - qx, by - qy
        dot += ax * bx + ay * by
        cross += ax * by - ay * bx
    if dot == 0.0 and cross == 0.0:
        raise ValueError("the points coincide: place the bodies at distinct points")
    angle = math.atan2(cross, dot)
    c, s = math.cos(angle), math.sin(angle)
    tx, ty = qx - (c * px - s * py), qy - (s * px + c * py)
    residuals = [
        math.hypot(c * x - s * y + tx - bx, s * x + c * y + ty - by)
        for (x, y), (bx, by) in zip(pts, arena, strict=True)
    ]
    return angle, tx, ty, residuals


@dataclass(frozen=True)
class Averaged:
    """A body's floor-plane position averaged over the frames it was tracked in."""

    x: float
    y: float
    frames: int
    spread: float  #: rms distance of the samples from their mean (m): how still it was


def average_poses(source: PoseSource, bodies: Sequence[int], seconds: float) -> dict[int, Averaged]:
    """Each body's mean tracked position over ``seconds`` of the stream (bodies never tracked: absent)."""
    sums: dict[int, list[float]] = {b: [0.0, 0.0, 0.0, 0] for b in bodies}  # sx, sy, sxx + syy, n
    deadline = time.monotonic() + seconds
    while (remaining := deadline - time.monotonic()) > 0:
        frame = source.read(min(0.1, remaining))
        if frame is None:
            if getattr(source, "ended", False):
                break
            continue
        for p in frame.bodies:
            acc = sums.get(p.body)
            if acc is not None and p.tracked:
                acc[0] += p.x
                acc[1] += p.y
                acc[2] += p.x * p.x + p.y * p.y
                acc[3] += 1
    out = {}
    for body, (sx, sy, s2, n) in sums.items():
        if n:
            mx, my = sx / n, sy / n
            out[body] = Averaged(mx, my, int(n), math.sqrt(max(0.0, s2 / n - mx * mx - my * my)))
    return out


def snippet(fit: Fit, source: str, up: str, points: Mapping[int, tuple[float, float]]) -> str:
    """The config snippet ``--config`` reads (YAML, commented)."""
    lines = [
        f"# kobot-arena calibrate, {time.strftime('%Y-%m-%d %H:%M')}: {len(points)} bodies "
        f"({', '.join(f'{b} at ({x:g}, {y:g})' for b, (x, y) in points.items())})",
        f"# residuals: rms {fit.rms * 1000:.1f} mm, max {fit.max * 1000:.1f} mm",
        f"source: {source}",
        f"up: {up}",
        "transform:",
        f"  theta_deg: {fit.transform.theta_deg:.6f}",
        f"  tx: {fit.transform.tx:.6f}",
        f"  ty: {fit.transform.ty:.6f}",
    ]
    return "\n".join(lines) + "\n"
