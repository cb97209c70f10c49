"""Figures for a paper (issue 27, finding 7): colour-blind safe, PNG at 300 dpi or PDF/SVG,
captions in the report instead of tiny footers, and fig10's paper marker hiding no point.

The deuteranopia check: a figure drawn by ``kobot-experiments`` is rendered to a PNG, the whole
picture is passed through the Machado et al. (2009) deuteranopia matrix (in linear RGB,
sim_hal/palette.py), and for each method the pixels of its line in the original picture are
looked up in the simulated one: their mean colours must be far apart in CIE L*a*b* (CIE76 at
least 20; 2.3 is just noticeable).  The old tab10 red and green of the two RLA variants are
checked to fail it.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")
from PIL import Image
from test_experiments import _synthetic

from sim_hal.palette import (
    METHOD_COLOURS,
    STATE_COLOURS,
    delta_e,
    deuteranopia,
    min_deuteranope_distance,
    rgb255,
)
from tools.experiments import figures, grids, report

MIN_DISTANCE = 20.0


def _results(exps):
    """Synthetic runs whose methods sit at different NAS levels (so every line shows)."""
    level = {"beeclust": 0.3, "lba": 0.45, "rla-cyclical": 0.6, "rla-vdbe": 0.75}
    return _synthetic(exps, lambda c: level.get(dict(c.tags).get("method"), 0.5))


def _method_pixels(img: np.ndarray, colour: str, tol: int = 6) -> np.ndarray:
    return np.abs(img.astype(int) - rgb255(colour)).max(axis=2) <= tol


def test_a_figure_still_tells_every_method_apart_for_a_deuteranope(tmp_path: Path) -> None:
    exp = grids.build(quick=True)["environment"]
    written = figures.draw_all(tmp_path, [exp], _results([exp]))
    (path,) = written
    img = np.asarray(Image.open(path).convert("RGB"))
    seen = deuteranopia(img.astype(float))
    means = {}
    for method in grids.METHODS:
        mask = _method_pixels(img, figures.color(method))
        assert mask.sum() > 500, f"{method}'s line is not in the picture"
        means[method] = seen[mask].mean(axis=0)
    for a, b in itertools.combinations(grids.METHODS, 2):
        assert delta_e(means[a], means[b]) >= MIN_DISTANCE, (a, b, delta_e(means[a], means[b]))


def test_the_palettes_hold_for_a_deuteranope_and_the_old_one_did_not() -> None:
    assert min_deuteranope_distance(METHOD_COLOURS.values()) >= 50
    assert min_deuteranope_distance(STATE_COLOURS.values()) >= 30
    tab_red, tab_green = "#d62728", "#2ca02c"  # the RLA cyclical and VDBE colours before
    assert min_deuteranope_distance([tab_red, tab_green]) < 10


@pytest.mark.parametrize("fmt", ["png", "pdf", "svg"])
def test_every_figure_in_each_format_with_its_caption_in_the_report(tmp_path: Path, fmt: str) -> None:
    exps = [grids.build(quick=True)[n] for n in ("noise", "real", "sensitivity")]
    results = _results(exps)
    written = figures.draw_all(tmp_path, exps, results, fmt)
    assert sorted(p.name for p in written) == sorted(
        f"{n}.{fmt}" for n in ("fig09_noise", "fig14_real", "fig10_sensitivity")
    )
    magic = {"png": b"\x89PNG", "pdf": b"%PDF", "svg": b"<?xml"}[fmt]
    for path, caption in written.items():
        assert path.read_bytes()[:5].startswith(magic)
        assert "trials (seeds 0..1)" in caption
    if fmt == "png":
        for path in written:
            dpi = Image.open(path).info["dpi"]
            assert round(dpi[0]) == 300
    text = report.render(exps, results, {"command": "test"}, written)
    for caption in written.values():
        assert caption in text  # the caption under its figure, in the report
    assert f"fig09_noise.{fmt}" in text


def test_captions_are_not_drawn_into_the_figure(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    seen = []
    real_save = figures.save
    monkeypatch.setattr(
        figures, "save", lambda fig, path: (seen.append(list(fig.texts)), real_save(fig, path))
    )
    exp = grids.build(quick=True)["noise"]
    figures.draw_all(tmp_path, [exp], _results([exp]))
    assert seen == [[]]  # no footer text on the figure


def test_fig10s_paper_marker_does_not_hide_the_sigma_50_point(tmp_path: Path, monkeypatch) -> None:
    figs = []
    real_save = figures.save
    monkeypatch.setattr(figures, "save", lambda fig, path: (figs.append(fig), real_save(fig, path)))
    exp = grids.build(quick=True)["sensitivity"]
    figures.draw_all(tmp_path, [exp], _results([exp]))
    (fig,) = figs
    sigma_axes = [ax for ax in fig.axes if "sigma" in (ax.get_title() + ax.get_xlabel())]
    assert len(sigma_axes) == 2
    for ax in sigma_axes:
        data = [ln for ln in ax.lines if ln.get_marker() == "o" and 50.0 in list(ln.get_xdata())]
        paper = [ln for ln in ax.lines if "paper" in str(ln.get_label())]
        assert data and paper
        for p in paper:  # no marker of the paper's sits on the point; the paper's line lies behind it
            assert p.get_marker() in ("None", "", None) and p.get_zorder() < data[0].get_zorder()
