"""``kobot-sim serve --web HOST:PORT``: the world server's ground truth in the live views, read-only.

:class:`WorldFeed` is an observer of the world server's loop (``WorldServer.observers``,
docs/world-protocol.md#the-observer-hook): once per tick it is handed the tick's true poses and
NAS, and it publishes an update at most ``rate_hz`` times a wall second, however fast the world
runs.  It adds what the server itself knows of each slot (``server.slots``, read in the server's
own thread): the robot id holding it, whether that robot is connected, and for a simulated peer
its method, behaviour state and action counts.  What only a joined robot knows (its run state,
its behaviour, epsilon) is null here: the station shows it, from STATUS.  The world server has
no link, so the page cannot steer.  A robot is named by its id once it has joined, ``peer-N``
or ``slot-N`` before; the scene is published again when those names change.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

from tools.arena.web import messages

RATE_HZ = 10.0


class WorldFeed:
    """The world server's truth, published to ``views`` (module docstring)."""

    def __init__(
        self,
        server: Any,
        views: Sequence[Any],
        *,
        rate_hz: float = RATE_HZ,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.server = server
        self.views = list(views)
        self.period = 1.0 / rate_hz
        self._clock = clock
        self._next = 0.0
        self._names: list[str] = []
        self._last: Any = None  #: the latest tick seen, published or not
        self.published = 0
        self._scene()

    def names(self) -> list[str]:
        out = []
        for slot in self.server.slots:
            if slot.robot_id is not None:
                out.append(slot.robot_id)
            else:
                out.append(f"{'peer' if slot.kind == 'peer' else 'slot'}-{slot.number}")
        return out

    def _scene(self) -> None:
        scenario = self.server.scenario
        self._names = self.names()
        scene = messages.scene_from_scenario(
            scenario,
            self._names,
            "rehearsal",
            duration=self.server.end * scenario.dt if self.server.end is not None else None,
            control=False,
            robot_radius=scenario.robot.radius,
            nas_label="ground truth",
            title=f"kobot-sim serve · {scenario.name} · {scenario.controller.method} · the world's truth",
        )
        for view in self.views:
            view.publish_scene(scene)

    def __call__(self, view: Any) -> None:
        """The observer hook: a ``TickView`` of the tick that begins."""
        self._last = view
        now = self._clock()
        if now < self._next:
            return
        self._next += self.period
        if self._next <= now:  # behind (a slow turn, the first one): the next a period from now
            self._next = now + self.period
        self._publish(view)

    def _publish(self, view: Any) -> None:
        if self.names() != self._names:
            self._scene()
        msg = self.update(view)
        for v in self.views:
            v.publish(msg)
        self.published += 1

    def update(self, view: Any) -> dict[str, Any]:
        """The tick's truth as an update message (poses of the slots in the world, one row per slot)."""
        server = self.server
        swarm = server.swarm
        method = server.scenario.controller.method
        poses, rows = [], []
        for i, slot in enumerate(server.slots):
            name = self._names[i]
            pose = view.poses[i]
            if pose is not None:
                poses.append(messages.pose(name, pose.x, pose.y, pose.theta, True))
            if slot.kind == "peer":
                rec = swarm.recorders[i]
                last = rec.rows[-1] if rec.rows else None
                rows.append(
                    messages.robot_row(
                        name,
                        method=method,
                        state="RUNNING",
                        behaviour=view.states[i],
                        epsilon=_finite(last.epsilon) if last else None,
                        actions=rec.chosen,
                        last_reward=_finite(last.reward) if last else None,
                        link_ok=True,
                        tracked=pose is not None,
                    )
                )
            else:  # a joined robot (its own STATUS knows the rest) or an idle slot
                rows.append(messages.robot_row(name, link_ok=slot.conn is not None, tracked=pose is not None))
        cue = swarm.world.cue
        return messages.update(view.t, poses, nas=view.nas, cue={"x": cue.x, "y": cue.y}, robots=rows)

    def on_event(self, event: dict[str, Any]) -> None:
        """One of the server's events (``--json``'s lines) as an event-log line."""
        name = event.get("event")
        t = event.get("t")
        robot = event.get("id")
        if name == "joined":
            again = " again" if event.get("rejoin") else ""
            text = f"{event.get('kind')} joined{again}: slot {event.get('slot')}"
        elif name == "left":
            text = f"left slot {event.get('slot')}: {event.get('reason')}; it stops in place"
        elif name == "started":
            text, robot = "the world's clock starts", None
        elif name == "ended":
            text, robot = f"the run ends: {event.get('reason')}", None
            if self._last is not None:  # the final state, due or not
                self._publish(self._last)
        elif name in ("observer_joined", "observer_left"):
            text = f"an observer {'joined' if name == 'observer_joined' else 'left'}"
        else:
            return
        for v in self.views:
            v.event(messages.event(t if isinstance(t, int | float) else None, str(name), text, robot))

    def close(self) -> None:
        for v in self.views:
            v.close()


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None
