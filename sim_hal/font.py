"""A 5 x 7 bitmap font for the labels on snapshots and animation frames (numpy, no font files).

Just the characters the pictures need: digits, capitals, the lower-case letters of units and
times (``c``, ``m``, ``s``, ``t``) and punctuation.  A lower-case letter without a glyph is drawn
as its capital, any other unknown character as a blank.  :func:`draw_text` paints into an RGB
image in place.
"""

from __future__ import annotations

import numpy as np

WIDTH, HEIGHT = 5, 7
#: pixels from one character's left edge to the next's, and from one line's top to the next's
ADVANCE, LINE = WIDTH + 1, HEIGHT + 3

# each glyph: 7 rows, top to bottom, 5 bits each (the most significant bit is the left column)
_ROWS = {
    "0": "0E 11 13 15 19 11 0E",
    "1": "04 0C 04 04 04 04 0E",
    "2": "0E 11 01 02 04 08 1F",
    "3": "1F 02 04 02 01 11 0E",
    "4": "02 06 0A 12 1F 02 02",
    "5": "1F 10 1E 01 01 11 0E",
    "6": "06 08 10 1E 11 11 0E",
    "7": "1F 01 02 04 08 08 08",
    "8": "0E 11 11 0E 11 11 0E",
    "9": "0E 11 11 0F 01 02 0C",
    "A": "0E 11 11 1F 11 11 11",
    "B": "1E 11 11 1E 11 11 1E",
    "C": "0E 11 10 10 10 11 0E",
    "D": "1C 12 11 11 11 12 1C",
    "E": "1F 10 10 1E 10 10 1F",
    "F": "1F 10 10 1E 10 10 10",
    "G": "0E 11 10 17 11 11 0F",
    "H": "11 11 11 1F 11 11 11",
    "I": "0E 04 04 04 04 04 0E",
    "J": "07 02 02 02 02 12 0C",
    "K": "11 12 14 18 14 12 11",
    "L": "10 10 10 10 10 10 1F",
    "M": "11 1B 15 15 11 11 11",
    "N": "11 11 19 15 13 11 11",
    "O": "0E 11 11 11 11 11 0E",
    "P": "1E 11 11 1E 10 10 10",
    "Q": "0E 11 11 11 15 12 0D",
    "R": "1E 11 11 1E 14 12 11",
    "S": "0F 10 10 0E 01 01 1E",
    "T": "1F 04 04 04 04 04 04",
    "U": "11 11 11 11 11 11 0E",
    "V": "11 11 11 11 11 0A 04",
    "W": "11 11 11 15 15 15 0A",
    "X": "11 11 0A 04 0A 11 11",
    "Y": "11 11 11 0A 04 04 04",
    "Z": "1F 01 02 04 08 10 1F",
    "c": "00 00 0E 10 10 11 0E",
    "m": "00 00 1A 15 15 11 11",
    "s": "00 00 0E 10 0E 01 1E",
    "t": "08 08 1C 08 08 09 06",
    " ": "00 00 00 00 00 00 00",
    ".": "00 00 00 00 00 0C 0C",
    ",": "00 00 00 00 0C 04 08",
    ":": "00 0C 0C 00 0C 0C 00",
    "=": "00 00 1F 00 1F 00 00",
    "-": "00 00 00 1F 00 00 00",
    "+": "00 04 04 1F 04 04 00",
    "/": "00 01 02 04 08 10 00",
    "(": "02 04 08 08 08 04 02",
    ")": "08 04 02 02 02 04 08",
    "%": "18 19 02 04 08 13 03",
}


def _bitmap(rows: str) -> np.ndarray:
    bits = [[(int(r, 16) >> (WIDTH - 1 - c)) & 1 for c in range(WIDTH)] for r in rows.split()]
    return np.array(bits, dtype=bool)


GLYPHS: dict[str, np.ndarray] = {ch: _bitmap(rows) for ch, rows in _ROWS.items()}


def glyph(ch: str) -> np.ndarray:
    """The (7, 5) boolean bitmap of ``ch`` (its capital if it has none of its own, else blank)."""
    return GLYPHS.get(ch, GLYPHS.get(ch.upper(), GLYPHS[" "]))


def text_size(text: str, scale: int = 1) -> tuple[int, int]:
    """(width, height) in pixels of one line of ``text`` drawn at ``scale``."""
    return (max(len(text) * ADVANCE - 1, 0) * scale, HEIGHT * scale)


def draw_text(
    img: np.ndarray, text: str, x: int, y: int, colour: tuple[int, int, int], scale: int = 1
) -> None:
    """Paint ``text`` into ``img`` with its top-left corner at column ``x``, row ``y`` (clipped)."""
    h, w = img.shape[:2]
    for k, ch in enumerate(text):
        bits = glyph(ch)
        if scale > 1:
            bits = bits.repeat(scale, axis=0).repeat(scale, axis=1)
        x0 = x + k * ADVANCE * scale
        r0, c0 = max(y, 0), max(x0, 0)
        r1, c1 = min(y + bits.shape[0], h), min(x0 + bits.shape[1], w)
        if r0 >= r1 or c0 >= c1:
            continue
        patch = bits[r0 - y : r1 - y, c0 - x0 : c1 - x0]
        img[r0:r1, c0:c1][patch] = colour
