"""Raw sensor values to the HAL vocabulary: floor IR to 0..255, range-and-bearing to metres.

Floor IR (docs/model.md §1, §8): each of the four sensors is calibrated on its own, from the raw value
it reads on the plain floor (-> 0) and at the brightest spot of the cue (-> 255), linearly and
clipped; the cue intensity I is the mean of the four.  ``bright`` may be below ``floor`` (a
sensor whose reading falls with reflectance).  Range-and-bearing: a reading becomes a
:class:`~hal.frames.ProximityReading` in metres; anything farther than ``max_range_m`` is
NONE, because the controller reacts to every reading it gets (the paper's r_col).
"""

from __future__ import annotations

from collections.abc import Sequence

from hal.frames import CLEAR, NOTHING, Kind, ProximityReading
from hal.kobot.protocol import RabReading

FULL_SCALE = 255.0


class FloorCalibration:
    """Per-sensor linear maps raw -> 0..255 from two reference readings each."""

    def __init__(self, floor: Sequence[float], bright: Sequence[float]) -> None:
        if len(floor) != 4 or len(bright) != 4:
            raise ValueError("floor and bright need one value per floor sensor (4)")
        if any(f == b for f, b in zip(floor, bright, strict=True)):
            raise ValueError("each sensor's bright value must differ from its floor value")
        self.floor = tuple(float(v) for v in floor)
        self.bright = tuple(float(v) for v in bright)
        self._span = tuple(b - f for f, b in zip(self.floor, self.bright, strict=True))

    def calibrate(self, raw: Sequence[float]) -> tuple[float, float, float, float]:
        """The four raw readings (front, back, left, right) as 0..255."""
        out = []
        for r, f, span in zip(raw, self.floor, self._span, strict=True):
            v = (r - f) / span * FULL_SCALE  # exact at both ends
            out.append(0.0 if v < 0.0 else FULL_SCALE if v > FULL_SCALE else v)
        return out[0], out[1], out[2], out[3]

    def raw_for(self, values: Sequence[float]) -> tuple[int, int, int, int]:
        """Raw readings (rounded) that calibrate to ``values`` (0..255): for emulators and tests."""
        out = [
            round(f + v / FULL_SCALE * span)
            for v, f, span in zip(values, self.floor, self._span, strict=True)
        ]
        return out[0], out[1], out[2], out[3]


def intensity(values: Sequence[float]) -> float:
    """The cue intensity I: the mean of the four calibrated floor values."""
    return (values[0] + values[1] + values[2] + values[3]) * 0.25


def rab_to_proximity(readings: Sequence[RabReading], max_range_m: float) -> tuple[ProximityReading, ...]:
    """The eight range-and-bearing readings (kind, mm) as HAL readings in metres.

    NONE, and anything beyond ``max_range_m``, is :data:`~hal.frames.NOTHING`; a ring that sees
    nothing is the shared :data:`~hal.frames.CLEAR` tuple.
    """
    out = None
    for k, (kind, range_mm) in enumerate(readings):
        if kind == Kind.NONE:
            continue
        range_m = range_mm * 0.001
        if range_m > max_range_m:
            continue
        if out is None:
            out = [NOTHING] * len(readings)
        out[k] = ProximityReading(Kind(kind), range_m)
    if out is None:
        return CLEAR if len(readings) == len(CLEAR) else (NOTHING,) * len(readings)
    return tuple(out)
