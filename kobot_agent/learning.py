"""The learning state: everything a robot has learned, as one plain serialisable object.

One object serves both learning methods: RLA's Q-table (landmark states x
actions), its per-state epsilon (VDBE) and epoch counter, and LBA's learned
vectors and error counters.  ``to_dict`` / ``from_dict`` use plain JSON types,
carry a format version and a fingerprint of the action set and landmark ids,
so a stored table is never applied to a different action space.  The format is
documented in docs/learning-state.md.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Any

from kobot_agent.params import ControllerParams

FORMAT = "kobot-learning-state"
FORMAT_VERSION = 1


class StateMismatch(ValueError):
    """A stored learning state does not fit this robot's action set or landmarks."""


def fingerprint(landmark_ids: tuple[int, ...], actions: list[tuple[float, float]]) -> str:
    """SHA-256 (hex, first 16 chars) of the landmark ids and (length m, angle deg) actions."""
    canon = json.dumps({"landmarks": list(landmark_ids), "actions": [[l, a] for l, a in actions]})
    return hashlib.sha256(canon.encode()).hexdigest()[:16]


@dataclass
class LearningState:
    """A robot's learned knowledge; mutable, owned by the running method."""

    method: str
    landmark_ids: tuple[int, ...]
    #: (length m, angle deg) per action, in Q-table column order
    actions: list[tuple[float, float]]
    q: list[list[float]]
    epsilon: list[float]
    epoch: int = 0
    #: LBA: landmark id -> learned vector (odometry frame, m)
    lba_vectors: dict[int, tuple[float, float]] = field(default_factory=dict)
    #: LBA: landmark id -> failures since the vector last led to the cue
    lba_errors: dict[int, int] = field(default_factory=dict)

    @classmethod
    def empty(cls, params: ControllerParams) -> LearningState:
        """Nothing learned yet: Q = 0, VDBE epsilon = 1 per state."""
        acts = params.rla.actions
        actions = [(float(l), float(a)) for l in acts.lengths for a in acts.angles_deg]
        m = len(params.landmark_ids)
        return cls(
            method=params.method,
            landmark_ids=tuple(params.landmark_ids),
            actions=actions,
            q=[[0.0] * len(actions) for _ in range(m)],
            epsilon=[1.0] * m,
        )

    @property
    def fingerprint(self) -> str:
        return fingerprint(self.landmark_ids, self.actions)

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.q), len(self.actions)

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "fingerprint": self.fingerprint,
            "method": self.method,
            "landmark_ids": list(self.landmark_ids),
            "actions": [[l, a] for l, a in self.actions],
            "epoch": self.epoch,
            "q": [list(row) for row in self.q],
            "epsilon": list(self.epsilon),
            "lba_vectors": {str(k): list(v) for k, v in sorted(self.lba_vectors.items())},
            "lba_errors": {str(k): v for k, v in sorted(self.lba_errors.items())},
        }

    @classmethod
    def from_dict(cls, data: Any, expect: ControllerParams | None = None) -> LearningState:
        """Rebuild a state; with ``expect``, refuse one made for another action space."""
        try:
            if data.get("format") != FORMAT:
                raise StateMismatch(f"not a learning state (format {data.get('format')!r})")
            if data.get("version") != FORMAT_VERSION:
                raise StateMismatch(
                    f"learning state version {data.get('version')!r}, this agent reads {FORMAT_VERSION}"
                )
            state = cls(
                method=str(data["method"]),
                landmark_ids=tuple(int(v) for v in data["landmark_ids"]),
                actions=[(float(l), float(a)) for l, a in data["actions"]],
                q=[[float(v) for v in row] for row in data["q"]],
                epsilon=[float(v) for v in data["epsilon"]],
                epoch=int(data["epoch"]),
                lba_vectors={int(k): (float(v[0]), float(v[1])) for k, v in data["lba_vectors"].items()},
                lba_errors={int(k): int(v) for k, v in data["lba_errors"].items()},
            )
        except StateMismatch:
            raise
        except (AttributeError, KeyError, TypeError, ValueError, IndexError) as exc:
            raise StateMismatch(f"malformed learning state ({type(exc).__name__}: {exc})") from None
        m, n = len(state.landmark_ids), len(state.actions)
        if len(state.q) != m or any(len(row) != n for row in state.q) or len(state.epsilon) != m:
            raise StateMismatch(f"learning state's table is not {m} x {n}")
        if not all(math.isfinite(v) for row in state.q for v in row):
            raise StateMismatch("learning state's table holds non-finite values")
        if data.get("fingerprint") != state.fingerprint:
            raise StateMismatch("learning state's fingerprint does not match its contents")
        if expect is not None:
            want = cls.empty(expect)
            if want.fingerprint != state.fingerprint:
                raise StateMismatch(
                    f"stored learning state is for another action space (fingerprint {state.fingerprint}, "
                    f"{m} landmarks x {n} actions; this robot has {want.shape[0]} x {want.shape[1]}, "
                    f"fingerprint {want.fingerprint})"
                )
        return state
