"""A picture of the world: arena, cue, landmarks and robots, as a PNG.

Rasterised with numpy and written by the project's one PNG writer (hal/png.py), so a
snapshot needs no plotting package.  One pixel is ``1 / scale`` metres; y points up as in the arena.
"""

from __future__ import annotations

import math

import numpy as np

from hal.png import write_png
from sim_hal.world import World

__all__ = ["render", "write_png"]

WHITE = (255, 255, 255)
WALL = (40, 40, 40)
ROBOT = (200, 40, 40)
HEADING = (255, 230, 120)
LANDMARK = (30, 90, 220)


def render(world: World, scale: float = 120.0) -> np.ndarray:
    """The world as an RGB image (rows top to bottom = y from height down to 0)."""
    border = 6
    w = int(world.width * scale) + 2 * border
    h = int(world.height * scale) + 2 * border
    img = np.empty((h, w, 3), np.uint8)
    img[:] = WALL
    img[border : h - border, border : w - border] = WHITE
    cols = (np.arange(w) - border + 0.5) / scale
    rows = world.height - (np.arange(h) - border + 0.5) / scale
    px, py = np.meshgrid(cols, rows)
    inside = (px >= 0) & (px <= world.width) & (py >= 0) & (py <= world.height)
    cue = world.cue
    d2 = (px - cue.x) ** 2 + (py - cue.y) ** 2
    on_cue = inside & (d2 <= cue.radius2)
    level = np.zeros_like(px)
    level[on_cue] = np.vectorize(lambda a, b: cue.intensity(a, b))(px[on_cue], py[on_cue]) / 255.0
    shade = (255 - 150 * level - 40 * on_cue).clip(0, 255).astype(np.uint8)
    for c in range(3):
        img[..., c] = np.where(on_cue, shade, img[..., c])

    def disc(x: float, y: float, r: float, colour: tuple[int, int, int]) -> None:
        img[(px - x) ** 2 + (py - y) ** 2 <= r * r] = colour

    for lm in world.landmarks:
        sx, sy = 0.05 * abs(lm.ny) + 0.02, 0.05 * abs(lm.nx) + 0.02
        img[(abs(px - lm.x) <= sx) & (abs(py - lm.y) <= sy)] = LANDMARK
    for i in range(world.n):
        x, y, th = world.xs[i], world.ys[i], world.ths[i]
        disc(x, y, world.radius, ROBOT)
        for k in range(1, 8):
            f = world.radius * k / 8
            disc(x + f * math.cos(th), y + f * math.sin(th), 0.012, HEADING)
    return img
