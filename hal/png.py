"""The project's one PNG writer: 8-bit grayscale or RGB from numpy, with zlib and nothing else.

Used by kobot-sim's ``--snapshot`` (sim_hal/snapshot.py) and by kobot-markers' printable
sheets, which record their resolution (``dpi``, the pHYs chunk) so viewers print them to size.
"""

from __future__ import annotations

import os
import struct
import zlib

import numpy as np

SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: the IHDR colour type of each image layout
_COLOUR_TYPE = {2: 0, 3: 2}  # ndim 2: grayscale, ndim 3 (h, w, 3): RGB


def _chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))


def encode_png(image: np.ndarray, dpi: float | None = None) -> bytes:
    """The PNG bytes of an (h, w) grayscale or (h, w, 3) RGB uint8 image; ``dpi`` adds pHYs."""
    image = np.ascontiguousarray(image)
    if image.dtype != np.uint8 or image.ndim not in _COLOUR_TYPE or (image.ndim == 3 and image.shape[2] != 3):
        raise ValueError(f"expected an (h, w) or (h, w, 3) uint8 image, got {image.dtype} {image.shape}")
    h, w = image.shape[:2]
    if h == 0 or w == 0:
        raise ValueError(f"an image needs pixels, got {w}x{h}")
    rows = image.reshape(h, -1)
    raw = np.hstack([np.zeros((h, 1), np.uint8), rows]).tobytes()  # filter type 0 (none) per row
    png = SIGNATURE + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, _COLOUR_TYPE[image.ndim], 0, 0, 0))
    if dpi is not None:
        ppm = round(dpi / 0.0254)  # pixels per metre
        png += _chunk(b"pHYs", struct.pack(">IIB", ppm, ppm, 1))
    return png + _chunk(b"IDAT", zlib.compress(raw, 6)) + _chunk(b"IEND", b"")


def write_png(path: str | os.PathLike[str], image: np.ndarray, dpi: float | None = None) -> None:
    """Write :func:`encode_png`'s bytes to ``path``."""
    with open(path, "wb") as fh:
        fh.write(encode_png(image, dpi))
