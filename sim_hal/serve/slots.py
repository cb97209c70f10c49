"""A world server's slots, what its observers see, and the rules a JOIN must meet.

A slot is one robot place in the arena, numbered from 1 (its robot's rigid-body id).  A JOIN
(docs/world-protocol.md) names its kind, a robot id, the robot's tick and body; the tick and the
body must be the world's exactly (a HIL rig may leave both out and take the world's).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

from hal.commands import STOP, MotionCommand
from hal.config import to_dict
from hal.frames import Pose
from kobot_agent.config import ROBOT_ID
from sim_hal.scenario import Scenario

if TYPE_CHECKING:
    from sim_hal.serve.connection import Connection

#: join kinds: an agent gets sensor frames only; a HIL rig (part of the simulator) also its
#: robot's true pose and the scenario it needs to emulate sensors; an observer holds no slot and
#: gets the world's truth every tick (WORLD messages: a rehearsal's ground truth for the station)
KINDS = ("agent", "hil", "observer")
OBSERVER = "observer"


class Slot:
    """One robot place in the arena: number (1-based, the rigid-body id), who holds it, its command."""

    def __init__(self, index: int, kind: str) -> None:
        self.index = index
        self.number = index + 1
        self.robot_id: str | None = None
        #: idle (nobody), peer (simulated in the swarm), agent or hil (a joined robot)
        self.kind = kind
        self.conn: Connection | None = None
        self.command: MotionCommand = STOP
        #: the tick of the last frame this robot answered (-1: none)
        self.answered = -1
        self.late = 0
        self.joins = 0
        self.leaves = 0

    @property
    def connected(self) -> bool:
        return self.conn is not None


class TickView(NamedTuple):
    """What an observer sees once per tick, before the robots sense it (ground truth)."""

    tick: int
    t: float
    #: time.monotonic() when the tick began
    wall: float
    #: per slot (index = slot number - 1): its true pose, None while it has no body in the world
    poses: tuple[Pose | None, ...]
    #: per slot: a peer's behaviour state (WALK, WAIT, ...); None for joined robots and idle slots
    states: tuple[str | None, ...]
    #: per slot: the robot id holding it (None: idle or peer)
    ids: tuple[str | None, ...]
    nas: float


def check_join(body: dict[str, Any], scenario: Scenario, ended: bool) -> tuple[str, str] | None:
    """(code, message) when a JOIN cannot be accepted, else None."""
    kind, rid, tick_s, spec = body.get("kind"), body.get("id"), body.get("tick_s"), body.get("body")
    if kind not in KINDS:
        return "bad_join", f"join kind {kind!r}: expected one of {', '.join(KINDS)}"
    if not isinstance(rid, str) or not ROBOT_ID.fullmatch(rid):
        return "bad_join", f"robot id {str(rid)[:70]!r} is not a robot id"
    if kind == OBSERVER:  # no robot: no tick, no body to agree on (``id`` names it in the logs)
        return ("ended", "the run is over") if ended else None
    dt = scenario.dt
    adopts = kind == "hil"  # a HIL rig may leave both out: it takes the world's
    number = isinstance(tick_s, int | float) and not isinstance(tick_s, bool)
    if not (adopts and tick_s is None) and not (number and tick_s == dt):
        return "tick", f"the robot's tick {tick_s!r} s is not the world's dt {dt!r} s (set agent.tick_s)"
    world_body = to_dict(scenario.robot)
    if not (adopts and spec is None) and spec != world_body:
        return "body", f"robot.body {spec!r} is not the world's {world_body!r} (set robot.body to it)"
    if ended:
        return "ended", "the run is over"
    return None
