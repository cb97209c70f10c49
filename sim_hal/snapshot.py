"""A picture of the world, drawn with matplotlib (the ``plot`` extra): arena, cue, landmarks with
their ids, robots with heading and a colour per behaviour state, and a title naming the run
(method, scenario, seed), the time and the NAS, with axes in metres and a legend of the states.

The arena is drawn at ``scale`` pixels per metre, y up as in the arena (docs/model.md §2); the
figure's text is 10 to 12 pt at 100 dpi, readable at the picture's size.  The animation
(sim_hal/animate.py) draws its frames with the same :class:`Painter`; the PNG goes through the
project's one PNG writer (hal/png.py).  Colours are colour-blind safe (sim_hal/palette.py).

- :func:`render`: the world now (or as a :class:`~sim_hal.record.Sample` says) as an RGB array;
- :func:`render_swarm`: a swarm now, titled with its run (what ``kobot-sim --snapshot`` writes).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hal.png import write_png
from sim_hal.palette import STATE_COLOURS, rgb255
from sim_hal.record import STATES, Sample, observe
from sim_hal.swarm import Swarm
from sim_hal.world import World

__all__ = ["STATE_COLOURS", "Painter", "render", "render_swarm", "run_label", "write_png"]

DPI = 100
#: a robot's colour when the picture has no states (the world as it is, no sample)
NO_STATE = "#999999"
LANDMARK = "#CC79A7"
#: margins around the arena (px): room for the title, the axes' labels and the legend
LEFT, RIGHT, TOP, BOTTOM, LEGEND = 64, 16, 64, 48, 124


def run_label(swarm: Swarm) -> str:
    """What a picture of ``swarm`` says it shows: method, scenario and seed."""
    sc = swarm.scenario
    return f"{sc.controller.method}, {sc.name}, seed {swarm.seed}"


def render(world: World, scale: float = 120.0, sample: Sample | None = None, label: str = "") -> np.ndarray:
    """The world as an RGB image (rows top to bottom = y from height down to 0).

    With a ``sample`` (:func:`sim_hal.record.observe`) the robots, cue, time, NAS and state
    colours are the sample's; without one, the world's robots as they are now, in one colour.
    ``label`` heads the title (:func:`run_label`).
    """
    painter = Painter(world, scale, label)
    try:
        return painter.draw(sample)
    finally:
        painter.close()


def render_swarm(swarm: Swarm, scale: float = 120.0) -> np.ndarray:
    """``swarm`` now: robots coloured by behaviour state, titled with the run, the time and NAS."""
    return render(swarm.world, scale, observe(swarm), run_label(swarm))


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


class Painter:
    """Draws frames of one world at one ``scale`` (px per m) on one matplotlib figure."""

    def __init__(self, world: World, scale: float = 120.0, label: str = "") -> None:
        from matplotlib.figure import Figure

        self.world, self.scale, self.label = world, float(scale), label
        aw, ah = world.width * self.scale, world.height * self.scale
        self.width = math.ceil(LEFT + aw + LEGEND + RIGHT)
        self.height = math.ceil(TOP + ah + BOTTOM)
        self.shape = (self.height, self.width, 3)
        self.fig = Figure(figsize=(self.width / DPI, self.height / DPI), dpi=DPI)
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes(
            (LEFT / self.width, BOTTOM / self.height, aw / self.width, ah / self.height)
        )
        self._draw_static()
        self._dynamic: list[Any] = []
        self._cue_at: tuple[float, float] | None = None
        self._cue_image: Any = None
        self._background: Any = None

    def _draw_static(self) -> None:
        from matplotlib.lines import Line2D
        from matplotlib.patches import Rectangle

        ax, world = self.ax, self.world
        ax.set_xlim(0, world.width)
        ax.set_ylim(0, world.height)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x (m)", fontsize=10)
        ax.set_ylabel("y (m)", fontsize=10)
        ax.tick_params(labelsize=9)
        for spine in ax.spines.values():
            spine.set_linewidth(2.0)
        for lm in world.landmarks:
            w, h = 0.1 * abs(lm.ny) + 0.04, 0.1 * abs(lm.nx) + 0.04
            ax.add_patch(
                Rectangle((lm.x - w / 2, lm.y - h / 2), w, h, color=LANDMARK, zorder=3, clip_on=False)
            )
            ax.annotate(
                str(lm.marker_id), (lm.x + 0.12 * lm.nx, lm.y + 0.12 * lm.ny), ha="center", va="center",
                fontsize=10, zorder=3,
            )  # fmt: skip
        handles = [
            Line2D([], [], ls="", marker="o", ms=9, mfc=STATE_COLOURS[s], mec="k", label=s) for s in STATES
        ]
        handles.append(Line2D([], [], ls="", marker="s", ms=8, color=LANDMARK, label="landmark (id)"))
        self.fig.legend(
            handles=handles, loc="upper left", fontsize=9, frameon=False, title="state", title_fontsize=9,
            bbox_to_anchor=((LEFT + self.world.width * self.scale + 8) / self.width, 1 - TOP / self.height),
        )  # fmt: skip
        self.title = self.fig.text(
            LEFT / self.width, 1 - 8 / self.height, "", ha="left", va="top", fontsize=11, linespacing=1.4
        )

    def _cue(self, at: tuple[float, float]) -> None:
        """The cue's intensity (darker is brighter light), centred at ``at``."""
        if self._cue_image is not None:
            self._cue_image.remove()
        cue = self.world.cue
        r = cue.radius
        n = 101
        axis = np.linspace(-r, r, n)
        dx, dy = np.meshgrid(axis, axis)
        inside = dx**2 + dy**2 <= cue.radius2
        level = np.vectorize(cue.intensity)(cue.x + dx, cue.y + dy) / 255.0
        rgba = np.ones((n, n, 4))
        rgba[..., :3] = (1.0 - 0.6 * level)[..., None] - 0.12
        rgba[..., 3] = inside
        self._cue_image = self.ax.imshow(
            rgba, extent=(at[0] - r, at[0] + r, at[1] - r, at[1] + r), origin="lower", zorder=1,
            interpolation="bilinear",
        )  # fmt: skip
        self._cue_at = at

    def to_px(self, x: float, y: float) -> tuple[float, float]:
        """(column, row) of arena point (x, y), as floats."""
        return LEFT + x * self.scale, self.height - BOTTOM - y * self.scale

    def draw(self, sample: Sample | None = None) -> np.ndarray:
        """One picture: the sample's moment, or the world as it is now when ``sample`` is None."""
        from matplotlib.collections import LineCollection, PatchCollection
        from matplotlib.patches import Circle

        world = self.world
        if sample is None:
            cue, xs, ys, ths = (world.cue.x, world.cue.y), world.xs, world.ys, world.ths
            states: tuple[str, ...] | None = None
        else:
            cue, xs, ys, ths, states = sample.cue, sample.x, sample.y, sample.theta, sample.state
        for artist in self._dynamic:
            artist.remove()
        self._dynamic = []
        at = (float(cue[0]), float(cue[1]))
        if self._background is None or self._cue_at != at:  # the static parts, drawn once per cue place
            self._cue(at)
            self.title.set_text("")
            self.fig.canvas.draw()
            self._background = self.fig.canvas.copy_from_bbox(self.fig.bbox)
        self.fig.canvas.restore_region(self._background)
        r = world.radius
        names = states if states is not None else ("",) * len(xs)
        colours = [STATE_COLOURS.get(s, NO_STATE) for s in names]
        bodies = PatchCollection(
            [Circle((float(x), float(y)), r) for x, y in zip(xs, ys, strict=True)],
            facecolors=colours, edgecolors="k", linewidths=0.8, zorder=4,
        )  # fmt: skip
        heads = LineCollection(
            [((x, y), (x + r * math.cos(t), y + r * math.sin(t))) for x, y, t in zip(xs, ys, ths, strict=True)],  # noqa: E501
            colors="k", linewidths=1.4, zorder=5,
        )  # fmt: skip
        self._dynamic = [self.ax.add_collection(bodies), self.ax.add_collection(heads)]
        head = self.label or "the world"
        if sample is not None:
            self.title.set_text(f"{head}\nt = {sample.t:.1f} s    NAS = {sample.nas:.2f}")
        else:
            self.title.set_text(head)
        for artist in self._dynamic:
            self.ax.draw_artist(artist)
        self.fig.draw_artist(self.title)
        buf = np.asarray(self.fig.canvas.buffer_rgba())
        return np.ascontiguousarray(buf[: self.height, : self.width, :3])

    def close(self) -> None:
        """Let the figure go (a Painter holds one matplotlib figure)."""
        self.fig.clear()

    def rgb(self, colour: str) -> tuple[int, int, int]:
        """A palette colour as the 0-255 triple the picture holds."""
        return tuple(int(v) for v in rgb255(colour))  # type: ignore[return-value]
