"""Colours a colour-blind reader tells apart, and the check that they do.

The figures, snapshots and animations use the Okabe-Ito palette (Okabe and Ito 2008, *Color
Universal Design*), chosen so that the methods' and the behaviour states' colours stay apart
for a deuteranope: :func:`deuteranopia` simulates that vision on sRGB colours (Machado,
Oliveira and Fernandes 2009, severity 1, in linear RGB) and :func:`delta_e` measures what is
left of a difference (CIE76 in L*a*b*: about 2.3 is just noticeable; the red and green of
matplotlib's tab10 that the two RLA variants had came out 7.3 apart, these at least 55).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence

import numpy as np

#: Okabe and Ito's eight colours
OKABE_ITO = {
    "black": "#000000",
    "orange": "#E69F00",
    "sky blue": "#56B4E9",
    "bluish green": "#009E73",
    "yellow": "#F0E442",
    "blue": "#0072B2",
    "vermillion": "#D55E00",
    "reddish purple": "#CC79A7",
}
#: the paper's four methods (tools/experiments/figures.py): min. deuteranope CIE76 distance 55.7
METHOD_COLOURS = {
    "beeclust": OKABE_ITO["black"],
    "lba": OKABE_ITO["blue"],
    "rla-cyclical": OKABE_ITO["orange"],
    "rla-vdbe": OKABE_ITO["bluish green"],
}
#: further methods (plugins), in turn
OTHER_COLOURS = (OKABE_ITO["reddish purple"], OKABE_ITO["vermillion"], OKABE_ITO["sky blue"])
#: a robot's behaviour state in snapshots and animations: min. deuteranope distance 33.6
STATE_COLOURS = {
    "WALK": OKABE_ITO["blue"],
    "TURN": OKABE_ITO["yellow"],
    "WAIT": OKABE_ITO["vermillion"],
    "DRIVE": OKABE_ITO["bluish green"],
}

#: Machado et al. 2009, deuteranomaly at severity 1.0 (deuteranopia), on linear RGB
MACHADO_DEUTERANOPIA = np.array(
    [[0.367322, 0.860646, -0.227968], [0.280085, 0.672501, 0.047413], [-0.011820, 0.042940, 0.968881]]
)
_SRGB_TO_XYZ = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
_WHITE = np.array([0.95047, 1.0, 1.08883])


def rgb255(colour: str | Sequence[float]) -> np.ndarray:
    """A ``#RRGGBB`` colour (or 0-255 triple) as a float array of 0-255 values."""
    if isinstance(colour, str):
        return np.array([int(colour[i : i + 2], 16) for i in (1, 3, 5)], dtype=float)
    return np.asarray(colour, dtype=float)


def _linear(rgb: np.ndarray) -> np.ndarray:
    c = np.asarray(rgb, dtype=float) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _encoded(lin: np.ndarray) -> np.ndarray:
    lin = np.clip(lin, 0.0, 1.0)
    return 255.0 * np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)


def deuteranopia(rgb: np.ndarray) -> np.ndarray:
    """sRGB values (0-255, any shape ending in 3) as a deuteranope sees them (0-255 floats)."""
    return _encoded(_linear(rgb) @ MACHADO_DEUTERANOPIA.T)


def lab(rgb: np.ndarray) -> np.ndarray:
    """sRGB (0-255, ... x 3) to CIE L*a*b* (D65)."""
    xyz = (_linear(rgb) @ _SRGB_TO_XYZ.T) / _WHITE
    f = np.where(xyz > 0.008856, np.cbrt(xyz), 7.787 * xyz + 16 / 116)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], -1)


def delta_e(a: np.ndarray, b: np.ndarray) -> float:
    """CIE76 colour difference of two sRGB colours (0-255)."""
    return float(np.linalg.norm(lab(np.asarray(a, float)) - lab(np.asarray(b, float))))


def min_deuteranope_distance(colours: Iterable[str | Sequence[float]]) -> float:
    """The smallest CIE76 distance between any two of ``colours`` as a deuteranope sees them."""
    seen = [deuteranopia(rgb255(c)) for c in colours]
    return min(delta_e(a, b) for a, b in itertools.combinations(seen, 2))
