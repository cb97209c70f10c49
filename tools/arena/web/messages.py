"""The views' message schema (docs/arena.md, "The live view"): scene, update and event dicts.

Whoever feeds a view (the station, the world server, a replay, tools/arena/web/demo.py) builds
these dicts, with the helpers below or by hand, and hands them to ``WebView`` or
``TerminalView``; both read the same dicts.  Stdlib only: no web library is needed to build a
message.

- ``scene``: the static world, sent to a viewer when it connects and again when it changes;
- ``update``: the live state at time ``t`` (poses, NAS, one row per robot);
- ``event``: one line of the event log.

Missing values are ``None`` (JSON null); a number that is not finite (NaN, inf) is bad input
and goes out as null too (:func:`encode`), never as a token a browser's JSON parser rejects.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sim_hal.scenario import Scenario

#: what a page shows: a live experiment, a watched one (no control), a rehearsal (ground truth
#: beside the tracked values), a recorded run (a time slider)
MODES = ("run", "watch", "rehearsal", "replay")
#: what an operator may ask for (``control(action, robot)``)
ACTIONS = ("start", "stop", "stop-all")
#: a robot row's keys, in the table's order
ROW_KEYS = (
    "id",
    "method",
    "state",
    "behaviour",
    "epsilon",
    "actions",
    "last_reward",
    "last_save_ok",
    "faults",
    "last_seen_s",
    "link_ok",
    "tracked",
)


def scene(
    mode: str,
    arena: Mapping[str, float],
    cue: Mapping[str, float],
    landmarks: Iterable[Mapping[str, float]],
    robots: Sequence[str],
    *,
    duration: float | None = None,
    control: bool = False,
    **extra: Any,
) -> dict[str, Any]:
    """A scene message; ``extra`` keys (a replay's ``series``, a ``title``) are passed through."""
    if mode not in MODES:
        raise ValueError(f"mode {mode!r}: expected one of {', '.join(MODES)}")
    return {
        "type": "scene",
        "mode": mode,
        "arena": {"width": float(arena["width"]), "height": float(arena["height"])},
        "cue": {k: float(cue[k]) for k in ("x", "y", "radius", "sigma_m", "peak")},
        "landmarks": [
            {"id": int(m["id"]), **{k: float(m[k]) for k in ("x", "y", "nx", "ny")}} for m in landmarks
        ],
        "robots": [str(r) for r in robots],
        "duration": duration,
        "control": bool(control),
        **extra,
    }


def scene_from_scenario(
    scenario: Scenario,
    robots: Sequence[str],
    mode: str,
    *,
    duration: float | None = None,
    control: bool = False,
    **extra: Any,
) -> dict[str, Any]:
    """The scene of a simulator scenario (sim_hal.scenario): its arena, cue and landmarks.

    The landmarks are placed by the simulator's own rule (sim_hal.world.place_landmarks), so
    the page draws them where the simulated robots (and, in a lab built by docs/arena.md, the
    real markers) are.
    """
    from sim_hal.world import place_landmarks

    a, c = scenario.arena, scenario.cue
    marks = place_landmarks(a.width, a.height, scenario.landmarks.per_wall)
    return scene(
        mode,
        {"width": a.width, "height": a.height},
        {"x": c.x, "y": c.y, "radius": c.radius, "sigma_m": c.sigma_fraction * c.radius, "peak": c.peak},
        [{"id": m.marker_id, "x": m.x, "y": m.y, "nx": m.nx, "ny": m.ny} for m in marks],
        robots,
        duration=duration,
        control=control,
        **extra,
    )


def pose(robot: str, x: float, y: float, theta: float, tracked: bool = True) -> dict[str, Any]:
    """One robot's pose in the arena frame (m, rad CCW from +x); ``tracked`` False: lost."""
    return {"id": robot, "x": x, "y": y, "theta": theta, "tracked": bool(tracked)}


def robot_row(robot: str, **fields: Any) -> dict[str, Any]:
    """A robot's row: every key of :data:`ROW_KEYS`, None where ``fields`` does not give it."""
    unknown = set(fields) - set(ROW_KEYS)
    if unknown:
        raise ValueError(f"unknown robot row keys: {', '.join(sorted(unknown))}")
    return {k: fields.get(k) for k in ROW_KEYS} | {"id": robot}


def row_from_status(
    robot: str,
    status: Mapping[str, Any] | None,
    *,
    last_seen_s: float | None,
    link_ok: bool,
    tracked: bool | None,
) -> dict[str, Any]:
    """A robot's row from its last STATUS reply (docs/link-protocol.md; None: never answered).

    ``faults`` adds up what the robot counts as going wrong: failed saves
    (``save_failures``) and microcontroller outages (``hal.mcu_faults``, the kobot backend).
    """
    s = status or {}
    hal = s.get("hal") if isinstance(s.get("hal"), Mapping) else {}
    counts = [s.get("save_failures"), hal.get("mcu_faults")]
    faults = sum(int(v) for v in counts if isinstance(v, int | float)) if status else None
    return robot_row(
        robot,
        method=s.get("method"),
        state=s.get("state"),
        behaviour=s.get("behaviour"),
        epsilon=s.get("epsilon"),
        actions=s.get("actions"),
        last_reward=s.get("last_reward"),
        last_save_ok=s.get("last_save_ok"),
        faults=faults,
        last_seen_s=last_seen_s,
        link_ok=link_ok,
        tracked=tracked,
    )


def update(
    t: float | None,
    poses: Iterable[Mapping[str, Any]],
    *,
    nas: float | None = None,
    nas_truth: float | None = None,
    nas_self: float | None = None,
    t_steady: float | None = None,
    cue: Mapping[str, float] | None = None,
    robots: Iterable[Mapping[str, Any]] = (),
    sent: float | None = None,
) -> dict[str, Any]:
    """An update message; ``sent`` (ms since the epoch) is stamped by ``WebView.publish`` if None.

    ``t`` is None before the experiment's time begins (the station before its run's first frame).
    """
    msg: dict[str, Any] = {
        "type": "update",
        "t": t,
        "poses": list(poses),
        "nas": nas,
        "nas_truth": nas_truth,
        "nas_self": nas_self,
        "t_steady": t_steady,
        "cue": dict(cue) if cue is not None else None,
        "robots": list(robots),
    }
    if sent is not None:
        msg["sent"] = sent
    return msg


def event(t: float | None, kind: str, message: str, robot: str | None = None) -> dict[str, Any]:
    """An event-log line: ``kind`` is a short word (start, stop, fault, tracking, link, operator...)."""
    return {"type": "event", "t": t, "kind": kind, "robot": robot, "message": message}


def now_ms() -> float:
    """The wall clock in ms since the epoch: an update's ``sent`` (the page compares its own clock)."""
    return time.time() * 1000.0


def clean(value: Any) -> Any:
    """``value`` as plain JSON data: non-finite numbers -> None, tuples -> lists, numpy scalars unwrapped."""
    if isinstance(value, bool) or value is None or isinstance(value, str | int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [clean(v) for v in value]
    item = getattr(value, "item", None)  # a numpy scalar
    if callable(item):
        return clean(item())
    raise TypeError(f"{type(value).__name__} is not JSON data")


def encode(msg: Mapping[str, Any]) -> tuple[str, bool]:
    """``msg`` as compact JSON text, and whether it had to be cleaned (a NaN, a numpy number...).

    The fast path (plain data) is one ``json.dumps``; only a message that it refuses is walked.
    """
    try:
        return json.dumps(msg, allow_nan=False, separators=(",", ":")), False
    except (ValueError, TypeError):
        return json.dumps(clean(msg), allow_nan=False, separators=(",", ":")), True
