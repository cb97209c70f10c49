"""Controller parameters: the one place each behaviour default is defined (docs/model.md §4–6).

Scenario presets and the robot's config file only override these.  ``ControllerParams``
(the ``controller`` section) is assembled from the method registry on first use: the
controller's own keys plus one section per registered method, built-in or plugin.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

from hal.config import Range, ranged, require
from hal.robot import MARKER_IDS

PAPER_LENGTHS = (1.25, 2.5, 3.75, 5.0)
PAPER_ANGLES_DEG = tuple(float(a) for a in range(0, 181, 18))
#: RLA's action set: at most 32 lengths x 64 angles, so a learning state stays a few MB
ACTION_LENGTHS = Range(0, 100, "m", lo_open=True, items=(1, 32))
ACTION_ANGLES = Range(0, 180, "deg", items=(1, 64))
#: the longest time anything in the controller waits or rests (s): a day
LONGEST_S = 86400.0


@dataclass(frozen=True)
class BeeclustParams:
    """BEECLUST (docs/model.md §4): wait w = w_max I^2 / (I^2 + c), then escape for escape_s."""

    #: the longest wait w_max of Eq. 1 (s)
    w_max: float = ranged(120.0, 0, LONGEST_S, "s")
    #: Eq. 1's constant c: the wait is half of w_max at I = sqrt(c)
    c: float = ranged(5000.0, 0, 1e9, lo_open=True)
    #: after a wait, robots ahead are avoided instead of waited for, for this long (s)
    escape_s: float = ranged(5.0, 0, LONGEST_S, "s")
    #: a robot or obstacle seen strictly within this angle of the heading is "ahead" (deg)
    ahead_half_angle_deg: float = ranged(90.0, 0, 180, "deg", lo_open=True)
    #: a body closer than this (m) to a side sensor (+-90 deg) touches the robot and counts
    #: as ahead: at a sector's edge (67.5 deg) a gap under 2 r (1 / sin 67.5 deg - 1) = 9.9 mm
    #: blocks the way of a robot of radius r = 0.06 m (docs/model.md §4)
    touch_m: float = ranged(0.01, 0, 0.06, "m")

    def wait_s(self, intensity: float) -> float:
        """Eq. 1: the wait for an encounter at cue intensity ``intensity``."""
        i2 = intensity * intensity
        return self.w_max * i2 / (i2 + self.c)


@dataclass(frozen=True)
class ActionSet:
    """RLA's displacement vectors a = (l, psi), landmark frame: every length x every angle."""

    #: the vectors' lengths l (m)
    lengths: tuple[float, ...] = dataclasses.field(default=PAPER_LENGTHS, metadata={"range": ACTION_LENGTHS})
    #: the vectors' angles psi from the landmark's x axis (deg; 90 points straight into the arena)
    angles_deg: tuple[float, ...] = dataclasses.field(
        default=PAPER_ANGLES_DEG, metadata={"range": ACTION_ANGLES}
    )

    def __post_init__(self) -> None:
        require(bool(self.lengths), "lengths", self.lengths, "at least one length")
        require(bool(self.angles_deg), "angles_deg", self.angles_deg, "at least one angle")

    def vectors(self) -> list[tuple[float, float]]:
        """(l, psi_rad) per action, lengths outer, angles inner: index = li * n_angles + ai."""
        import math

        return [(l, math.radians(a)) for l in self.lengths for a in self.angles_deg]

    def __len__(self) -> int:
        return len(self.lengths) * len(self.angles_deg)


@dataclass(frozen=True)
class RlaParams:
    """RLA (docs/model.md §5): Q-learning per landmark, epsilon-greedy with a schedule."""

    #: learning rate of Eq. 2
    alpha: float = ranged(0.1, 0, 1, lo_open=True)
    #: epsilon schedule: cyclical (Eq. 5), vdbe (Eq. 3-4) or constant
    schedule: Literal["cyclical", "vdbe", "constant"] = "cyclical"
    #: cyclical amplitude AMP
    amp: float = ranged(1.0, 0, 1, lo_open=True)
    #: cyclical period p (epochs; the paper's Fig. 10 goes down to 0.01)
    period: float = ranged(100.0, 0.001, 1e9, "epochs")
    #: VDBE inverse sensitivity
    sigma: float = ranged(1.0, 0, 1e6, lo_open=True)
    #: the constant schedule's epsilon
    epsilon: float = ranged(0.1, 0, 1)
    #: an action another robot cuts short: ``no_update`` (no reward, Q and VDBE's epsilon
    #: unchanged: "without receiving any reward", paper §3.1) or ``zero_reward`` (a reward of 0,
    #: the Q update made and epsilon updated as the schedule defines); docs/model.md §5
    on_interrupt: Literal["no_update", "zero_reward"] = "no_update"
    actions: ActionSet = field(default_factory=ActionSet)


@dataclass(frozen=True)
class LbaParams:
    """LBA (docs/model.md §6): forget a learned vector after more than tau_e failures."""

    #: error threshold: failures tolerated before a vector is forgotten
    tau_e: int = ranged(4, 0, 1_000_000)
    #: end a trip once the target's distance is driven (true), instead of driving on towards
    #: it until a robot or an obstacle stops the robot (false: the paper's §4.1)
    stop_at_target: bool = False


#: the controller's own keys (every other ``controller.<x>`` is a method's section): name, type,
#: default, range and meaning
CORE_FIELDS: tuple[tuple[str, Any, Any, Range, str], ...] = (
    ("landmark_ids", tuple[int, ...], (0, 1, 2, 3, 4, 5), MARKER_IDS,
     "the marker ids that are landmarks (RLA's states), in Q-table row order"),
    ("turn_tolerance_deg", float, 0.5, Range(0, 10, "deg", lo_open=True),
     "a turn is done when odometry's heading is this close to its goal (deg); a real drive cannot "
     "finish a turn exactly (whole mm/s wheel speeds leave up to 0.3 deg)"),
    ("drive_tolerance_m", float, 0.002, Range(0, 0.1, "m", lo_open=True),
     "a drive is done when this little of it is left (m)"),
    ("action_rest_s", float, 5.0, Range(0, LONGEST_S, "s"),
     "after a landmark action a robot interrupted, the robot walks on this long (after its wait, if "
     "it waits) before it takes another landmark action (s); without it robots jammed at a landmark "
     "retake an action into the jam every few ticks (docs/model.md §5)"),
)  # fmt: skip


def _check_core(self: Any) -> None:
    ids = self.landmark_ids
    require(len(set(ids)) == len(ids), "landmark_ids", ids, "distinct ids")


def _controller_params() -> type:
    """``ControllerParams``: which method runs, the controller's own keys and one section per method.

    Built on first use from the method registry (kobot_agent.methods.registry), so an
    installed plugin's parameters dataclass becomes ``controller.<name>``, typed, checked and
    documented like the built-ins' ``controller.beeclust``, ``controller.rla`` and
    ``controller.lba``; ``controller.method`` accepts exactly the registered names.
    """
    from kobot_agent.methods.registry import names, registry

    doc = "the aggregation method: beeclust, lba or rla, or an installed plugin's name (docs/extending.md)"
    fields: list[Any] = [("method", Literal[names()], field(default="beeclust", metadata={"doc": doc}))]
    fields += [
        (n, tp, field(default=d, metadata={"doc": note, "range": rng})) for n, tp, d, rng, note in CORE_FIELDS
    ]
    fields += [(m.name, m.params, field(default_factory=m.params)) for m in registry().values() if m.params]
    cls = dataclasses.make_dataclass(
        "ControllerParams", fields, frozen=True, namespace={"__post_init__": _check_core}
    )
    cls.__doc__ = "Which method runs, and every method's parameters."
    cls.__module__ = __name__
    return cls


_building = False


def __getattr__(name: str) -> Any:
    """``ControllerParams`` is built on first access (PEP 562), once the methods are known."""
    global _building
    if name != "ControllerParams":
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    if _building:
        raise ImportError(
            "kobot_agent.params.ControllerParams was used while the method plugins were being "
            "loaded: a plugin module may import it only under TYPE_CHECKING"
        )
    _building = True
    try:
        cls = _controller_params()
    finally:
        _building = False
    globals()["ControllerParams"] = cls
    return cls


if TYPE_CHECKING:

    @dataclass(frozen=True)
    class ControllerParams:
        """What type checkers see; the real class has one section per registered method."""

        method: str = "beeclust"
        landmark_ids: tuple[int, ...] = (0, 1, 2, 3, 4, 5)
        turn_tolerance_deg: float = 0.5
        drive_tolerance_m: float = 0.002
        action_rest_s: float = 5.0
        beeclust: BeeclustParams = field(default_factory=BeeclustParams)
        rla: RlaParams = field(default_factory=RlaParams)
        lba: LbaParams = field(default_factory=LbaParams)

        def __getattr__(self, name: str) -> Any: ...
