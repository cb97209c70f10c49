"""A picture of the world: arena, cue, landmarks with their ids, robots, time, NAS and a scale bar.

Rasterised with numpy (labels in the 5 x 7 font of sim_hal/font.py) and written by the project's
one PNG writer (hal/png.py), so a snapshot needs no plotting package.  One pixel is ``1 / scale``
metres; y points up as in the arena.  Below the arena a panel holds the time and NAS, the legend
of behaviour-state colours and the scale bar.  The animation (sim_hal/animate.py) draws its
frames with the same :class:`Painter`.

- :func:`render`: the world now (or as a :class:`~sim_hal.record.Sample` says) as an RGB array;
- :func:`render_swarm`: a swarm now, with every annotation (what ``kobot-sim --snapshot`` writes).
"""

from __future__ import annotations

import math

import numpy as np

from hal.png import write_png
from sim_hal.font import ADVANCE, HEIGHT, LINE, draw_text, text_size
from sim_hal.record import STATES, Sample, observe
from sim_hal.swarm import Swarm
from sim_hal.world import Landmark, World

__all__ = ["STATE_COLOURS", "Painter", "render", "render_swarm", "write_png"]

WHITE = (255, 255, 255)
WALL = (40, 40, 40)
PANEL = (246, 246, 246)
TEXT = (20, 20, 20)
#: the scale bar's colour (nothing else is drawn in it)
SCALE_BAR = (0, 0, 0)
HEADING = (255, 255, 255)
LANDMARK = (120, 40, 160)
#: a robot's colour by its behaviour state; NO_STATE when the picture has no states
STATE_COLOURS: dict[str, tuple[int, int, int]] = {
    "WALK": (40, 110, 230),
    "TURN": (240, 150, 20),
    "WAIT": (215, 30, 30),
    "DRIVE": (30, 160, 60),
}
NO_STATE = (110, 110, 110)
BORDER = 6
#: scale bar lengths to choose from (m): the longest that fits in 40 % of the arena's width
NICE_LENGTHS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0)


def render(world: World, scale: float = 120.0, sample: Sample | None = None) -> np.ndarray:
    """The world as an RGB image (rows top to bottom = y from height down to 0).

    With a ``sample`` (:func:`sim_hal.record.observe`) the robots, cue, time, NAS and state
    colours are the sample's; without one, the world's robots as they are now, in one colour.
    """
    return Painter(world, scale).draw(sample)


def render_swarm(swarm: Swarm, scale: float = 120.0) -> np.ndarray:
    """``swarm`` now: robots coloured by behaviour state, time and NAS in the panel."""
    return render(swarm.world, scale, observe(swarm))


def scale_bar_length(width_m: float) -> float:
    """The scale bar's length (m): the longest of :data:`NICE_LENGTHS` within 40 % of ``width_m``."""
    fitting = [v for v in NICE_LENGTHS if v <= 0.4 * width_m]
    return fitting[-1] if fitting else NICE_LENGTHS[0]


def _metres(value: float) -> str:
    return f"{value:g} m" if value >= 1 else f"{value * 100:g} cm"


class Painter:
    """Draws frames of one world at one ``scale`` (px per m), the static parts drawn once."""

    def __init__(self, world: World, scale: float = 120.0) -> None:
        self.world = world
        self.scale = float(scale)
        self.arena_w = int(world.width * scale) + 2 * BORDER
        self.arena_h = int(world.height * scale) + 2 * BORDER
        self.font_scale = 2 if self.arena_w >= 300 else 1
        self._legend = self._layout_legend()
        rows = len(self._legend) + 3  # time and NAS, the legend's lines, the scale bar (2 lines)
        self.panel_h = rows * LINE * self.font_scale + BORDER
        self.shape = (self.arena_h + self.panel_h, self.arena_w, 3)
        self.bar_m = scale_bar_length(world.width)
        #: where the scale bar is drawn: (top row, left column, length in px)
        self.bar = (self._row(len(self._legend) + 1) + 2 * self.font_scale, BORDER, round(self.bar_m * scale))
        cols = (np.arange(self.arena_w) - BORDER + 0.5) / scale
        rows_m = world.height - (np.arange(self.arena_h) - BORDER + 0.5) / scale
        self._px, self._py = np.meshgrid(cols, rows_m)
        self._backgrounds: dict[tuple[float, float], np.ndarray] = {}

    # -- layout ----------------------------------------------------------------------------

    def _row(self, line: int) -> int:
        """The top pixel row of the panel's text line ``line`` (0 first)."""
        return self.arena_h + BORDER + line * LINE * self.font_scale

    def _layout_legend(self) -> list[list[tuple[int, str]]]:
        """The legend's items (x, state) on as many lines as the width needs."""
        f = self.font_scale
        lines: list[list[tuple[int, str]]] = [[]]
        x = BORDER
        for name in STATES:
            item_w = (HEIGHT + ADVANCE) * f + text_size(name, f)[0]
            if lines[-1] and x + item_w > self.arena_w - BORDER:
                lines.append([])
                x = BORDER
            lines[-1].append((x, name))
            x += item_w + 2 * ADVANCE * f
        return lines

    # -- the static layers -----------------------------------------------------------------

    def _background(self, cue: tuple[float, float]) -> np.ndarray:
        """Arena, cue at ``cue``, landmarks with ids, legend and scale bar (cached per cue place)."""
        key = (round(cue[0], 6), round(cue[1], 6))
        if key not in self._backgrounds:
            self._backgrounds[key] = self._draw_background(cue)
        return self._backgrounds[key]

    def _draw_background(self, cue_at: tuple[float, float]) -> np.ndarray:
        world, f = self.world, self.font_scale
        h, w = self.arena_h, self.arena_w
        img = np.empty(self.shape, np.uint8)
        img[:] = PANEL
        img[:h] = WALL
        img[BORDER : h - BORDER, BORDER : w - BORDER] = WHITE
        px, py = self._px, self._py
        inside = (px >= 0) & (px <= world.width) & (py >= 0) & (py <= world.height)
        cue = world.cue
        dx, dy = cue.x - cue_at[0], cue.y - cue_at[1]  # the cue's shape, moved to where it was
        on_cue = inside & ((px - cue_at[0]) ** 2 + (py - cue_at[1]) ** 2 <= cue.radius2)
        level = np.zeros_like(px)
        intensity = np.vectorize(cue.intensity)
        level[on_cue] = intensity(px[on_cue] + dx, py[on_cue] + dy) / 255.0
        shade = (255 - 150 * level - 40 * on_cue).clip(0, 255).astype(np.uint8)
        arena = img[:h]
        for c in range(3):
            arena[..., c] = np.where(on_cue, shade, arena[..., c])
        for lm in world.landmarks:
            sx, sy = 0.05 * abs(lm.ny) + 0.02, 0.05 * abs(lm.nx) + 0.02
            arena[(abs(px - lm.x) <= sx) & (abs(py - lm.y) <= sy)] = LANDMARK
            self._landmark_id(img, lm)
        for line, items in enumerate(self._legend):
            top = self._row(line + 1)
            for x, name in items:
                r = HEIGHT * f / 2
                self._disc_px(img, x + r, top + r, r, STATE_COLOURS[name])
                draw_text(img, name, x + (HEIGHT + ADVANCE) * f, top, TEXT, f)
        top, left, length = self.bar
        img[top : top + 3 * f, left : left + length] = SCALE_BAR
        img[top - 2 * f : top + 5 * f, left : left + f] = SCALE_BAR  # end ticks
        img[top - 2 * f : top + 5 * f, left + length - f : left + length] = SCALE_BAR
        draw_text(img, _metres(self.bar_m), left + length + ADVANCE * f, top - f, TEXT, f)
        return img

    def _landmark_id(self, img: np.ndarray, lm: Landmark) -> None:
        """The landmark's id, just inside the arena from its marker."""
        f = self.font_scale
        text = str(lm.marker_id)
        tw, th = text_size(text, f)
        gap = 0.07 + (tw / 2 + 3 * f) / self.scale  # clear of the marker, whatever the text's width
        cx, cy = self.to_px(lm.x + gap * lm.nx, lm.y + gap * lm.ny)
        draw_text(img, text, round(cx - tw / 2), round(cy - th / 2), TEXT, f)

    # -- per frame -------------------------------------------------------------------------

    def to_px(self, x: float, y: float) -> tuple[float, float]:
        """(column, row) of arena point (x, y), as floats."""
        return BORDER + x * self.scale - 0.5, BORDER + (self.world.height - y) * self.scale - 0.5

    def _disc_px(self, img: np.ndarray, cx: float, cy: float, r: float, colour: tuple[int, int, int]) -> None:
        """Fill the disc of radius ``r`` px around pixel (cx, cy), touching only its bounding box."""
        h, w = img.shape[:2]
        c0, c1 = max(math.floor(cx - r), 0), min(math.ceil(cx + r) + 1, w)
        r0, r1 = max(math.floor(cy - r), 0), min(math.ceil(cy + r) + 1, h)
        if c0 >= c1 or r0 >= r1:
            return
        yy, xx = np.ogrid[r0:r1, c0:c1]
        img[r0:r1, c0:c1][(xx - cx) ** 2 + (yy - cy) ** 2 <= r * r] = colour

    def draw(self, sample: Sample | None = None) -> np.ndarray:
        """One picture: the sample's moment, or the world as it is now when ``sample`` is None."""
        world = self.world
        if sample is None:
            cue, xs, ys, ths = (world.cue.x, world.cue.y), world.xs, world.ys, world.ths
            states: tuple[str, ...] | None = None
        else:
            cue, xs, ys, ths, states = sample.cue, sample.x, sample.y, sample.theta, sample.state
        img = self._background(cue).copy()
        s = self.scale
        r = world.radius * s
        for i in range(len(xs)):
            cx, cy = self.to_px(float(xs[i]), float(ys[i]))
            colour = STATE_COLOURS.get(states[i], NO_STATE) if states is not None else NO_STATE
            self._disc_px(img, cx, cy, r, colour)
            c, sn = math.cos(float(ths[i])), math.sin(float(ths[i]))
            for k in range(1, 8):  # the heading: a line of dots from the centre to the rim
                self._disc_px(img, cx + r * k / 8 * c, cy - r * k / 8 * sn, max(0.1 * r, 0.8), HEADING)
        if sample is not None:
            f = self.font_scale
            text = f"t {sample.t:.1f} s   NAS {sample.nas:.4f}"
            draw_text(img, text, BORDER, self._row(0), TEXT, f)
        return img
