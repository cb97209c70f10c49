"""The learning state: everything a robot has learned, as one plain serialisable object.

Any method's state goes through the same functions here (:func:`load_state`,
:func:`check_payload`): the method's ``state_class`` (kobot_agent.methods.registry) reads
it back, and it carries the method's name and a fingerprint of what it was made for, so it
is never applied to another method or another action space.  A plugin may bring its own
class (docs/extending.md) with the members :class:`MethodState` lists.

:class:`LearningState` is the built-in methods' state.  One object serves both: RLA's
Q-table (landmark states x actions), its per-state epsilon (VDBE) and epoch counter, and
LBA's learned vectors and error counters.  ``to_dict`` / ``from_dict`` use plain JSON types,
carry a format version and a fingerprint of the action set and landmark ids,
so a stored table is never applied to a different action space.  The format is
documented in docs/learning-state.md.

The state keeps its own books: every change goes through one of its mutating
methods, which refuses a non-finite value on the spot and bumps :attr:`revision`,
so whoever saves it can tell "changed since the last save" without trusting the
methods to say so.  ``from_dict`` checks every field's type and range.
"""

from __future__ import annotations

import hashlib
import json
import math
import numbers
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

from hal.robot import MARKER_IDS
from kobot_agent.params import ACTION_ANGLES, ACTION_LENGTHS

if TYPE_CHECKING:
    from kobot_agent.params import ControllerParams

FORMAT = "kobot-learning-state"
FORMAT_VERSION = 1
#: the largest epoch a state may hold: every epoch stays an exact float in the schedules; the
#: count stops there (no run gets near it: 2^53 actions at one a second is 285 million years)
MAX_EPOCH = 2**53
#: marker ids are small non-negative integers (ArUco dictionaries hold at most a few thousand)
MAX_MARKER_ID = int(MARKER_IDS.hi)
#: the error counter's ceiling (LBA resets it after tau_e failures; a bigger one is corruption)
MAX_ERRORS = 2**31 - 1
#: a Q-value's magnitude: rewards are -1 (a wall) .. 255 (the cue's peak), so Eq. 2 keeps every
#: value learned from 0 within [-1, 255]; a bigger one would only come from a file, and is refused
MAX_Q = 1e6
#: an LBA vector's magnitude per axis (m): a displacement across an arena of at most 20 m plus
#: odometry drift is far below; a bigger one (1.7e308 once loaded, then made every target
#: infinite) is refused at load, and LBA does not learn one
MAX_VECTOR_M = 1e4
#: the most actions a state may have: RLA's lengths x angles at their limits (kobot_agent.params)
MAX_ACTIONS = ACTION_LENGTHS.items[1] * ACTION_ANGLES.items[1]
#: epsilon is a probability; VDBE's update may round a hair past 1
EPSILON_SLACK = 1e-9
_KEYS = frozenset(
    [
        "format",
        "version",
        "fingerprint",
        "method",
        "landmark_ids",
        "actions",
        "epoch",
        "q",
        "epsilon",
        "lba_vectors",
        "lba_errors",
    ]
)


class StateMismatch(ValueError):
    """A stored learning state does not fit this robot's action set or landmarks."""


class InvalidState(StateMismatch):
    """A stored learning state is malformed: a field of the wrong type or out of range."""


class InvalidUpdate(ValueError):
    """A method tried to store NaN, infinity or an out-of-range value (refused, nothing changed)."""


class MethodState(Protocol):
    """What the agent needs of a method's learning state (LearningState is one; a plugin may bring its own).

    The class also has ``empty(params)`` (nothing learned yet, for this configuration) and
    ``from_dict(data)`` (the state ``to_dict()`` wrote; a ValueError such as
    :class:`InvalidState` for a malformed document).
    """

    #: the method that owns it (stored; a state of another method is refused)
    method: str
    #: how many learning steps it has taken (what STATUS and the status line show)
    epoch: int
    #: bumped by every change, not stored: the agent saves when it moved since the last save
    revision: int

    @property
    def fingerprint(self) -> str:
        """What the state is valid for (its action space, its landmarks): compared at load."""
        ...

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types, with ``method`` and ``fingerprint`` among the keys."""
        ...


def load_state(data: Any, expect: ControllerParams | None = None) -> MethodState:
    """Any method's stored state, read back by its method's ``state_class``.

    Raises :class:`InvalidState` for a malformed document and :class:`StateMismatch` for a
    valid one that does not fit: with ``expect``, a state of another method or of another
    action space (fingerprint); without, a state of a method not installed here.
    """
    from kobot_agent.methods.registry import UnknownMethod, info

    method = data.get("method") if type(data) is dict else None
    if type(method) is not str or not 0 < len(method) <= 64 or not method.isprintable():
        raise InvalidState(f"not a learning state (method {_show(method)})")
    if expect is not None and method != expect.method:
        raise StateMismatch(
            f"stored learning state is for method {method!r}; this robot runs {expect.method!r}"
        )
    try:
        cls = info(method).cls.state_class
    except UnknownMethod:
        raise StateMismatch(f"stored learning state is for method {method!r}, not installed here") from None
    if cls is None:
        raise StateMismatch(f"stored learning state is for method {method!r}, which learns nothing")
    try:
        state = cls.from_dict(data)
    except (TypeError, AttributeError, KeyError, IndexError, OverflowError) as exc:
        raise InvalidState(f"malformed {method} learning state ({type(exc).__name__})") from None
    if expect is not None:
        want = cls.empty(expect).fingerprint
        if state.fingerprint != want:
            raise StateMismatch(
                f"stored {method} learning state is for another action space (fingerprint "
                f"{state.fingerprint}; this robot's is {want})"
            )
    return state


def check_payload(data: Any) -> None:
    """The state store's validator: InvalidState for a payload no installed method could load.

    A valid state of a method not installed here passes (it is not corrupt, and must not be
    quarantined); the agent refuses it at start, leaving the file in place.
    """
    try:
        load_state(data)
    except InvalidState:
        raise
    except StateMismatch:
        return


def fingerprint(landmark_ids: tuple[int, ...], actions: list[tuple[float, float]]) -> str:
    """SHA-256 (hex, first 16 chars) of the landmark ids and (length m, angle deg) actions."""
    canon = json.dumps({"landmarks": list(landmark_ids), "actions": [[l, a] for l, a in actions]})
    return hashlib.sha256(canon.encode()).hexdigest()[:16]


@dataclass
class LearningState:
    """A robot's learned knowledge; owned by the running method, changed only by the methods below."""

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
    #: bumped by every mutating method; not stored (a loaded state starts at 0)
    revision: int = field(default=0, compare=False, repr=False)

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

    # -- the only ways the state changes ------------------------------------------------------

    def next_epoch(self) -> int:
        """One more action chosen (RLA) or learned vector followed (LBA); the new epoch.

        The count stops at :data:`MAX_EPOCH` (every epoch a state may hold can go on learning).
        """
        if self.epoch < MAX_EPOCH:
            self.epoch += 1
        self.revision += 1
        return self.epoch

    def set_q(self, row: int, action: int, value: float) -> None:
        """Q(row, action) <- value (at most :data:`MAX_Q` in magnitude)."""
        value = _finite_update("q", value)
        if abs(value) > MAX_Q:
            raise InvalidUpdate(f"refused to store q = {value!r}: beyond +-{MAX_Q:g}")
        self.q[row][action] = value
        self.revision += 1

    def set_epsilon(self, row: int, value: float) -> None:
        """VDBE's epsilon for state ``row`` <- value (a probability)."""
        value = _finite_update("epsilon", value)
        if not -EPSILON_SLACK <= value <= 1.0 + EPSILON_SLACK:
            raise InvalidUpdate(f"epsilon {value!r} is not a probability")
        self.epsilon[row] = value
        self.revision += 1

    def learn_vector(self, marker: int, x: float, y: float) -> None:
        """LBA: landmark ``marker``'s vector to the cue <- (x, y); its error count restarts at 0."""
        vector = (_finite_update("lba vector x", x), _finite_update("lba vector y", y))
        if max(abs(vector[0]), abs(vector[1])) > MAX_VECTOR_M:
            raise InvalidUpdate(f"refused to store lba vector {vector!r}: beyond +-{MAX_VECTOR_M:g} m")
        self.lba_vectors[marker] = vector
        self.lba_errors[marker] = 0
        self.revision += 1

    def set_errors(self, marker: int, count: int) -> None:
        """LBA: landmark ``marker``'s failures since its vector last led to the cue <- count."""
        if isinstance(count, bool) or not isinstance(count, int) or not 0 <= count <= MAX_ERRORS:
            raise InvalidUpdate(f"lba error count {count!r} is not 0..{MAX_ERRORS}")
        self.lba_errors[marker] = count
        self.revision += 1

    def forget_vector(self, marker: int) -> None:
        """LBA: drop landmark ``marker``'s vector (too many fruitless trips); errors restart at 0."""
        self.lba_vectors.pop(marker, None)
        self.lba_errors[marker] = 0
        self.revision += 1

    # -- plain JSON ---------------------------------------------------------------------------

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
        """Rebuild a state, checking every field; with ``expect``, refuse another action space.

        Raises :class:`InvalidState` for a malformed document (a field missing, of the wrong
        type or out of range, a fingerprint that does not match the contents) and
        :class:`StateMismatch` for a valid state made for another action space.
        """
        try:
            state = _parse(data)
        except InvalidState:
            raise
        except (TypeError, ValueError, AttributeError, KeyError, IndexError, OverflowError) as exc:
            raise InvalidState(f"malformed learning state ({type(exc).__name__})") from None
        if expect is not None:
            want = cls.empty(expect)
            if want.fingerprint != state.fingerprint:
                m, n = state.shape
                raise StateMismatch(
                    f"stored learning state is for another action space (fingerprint {state.fingerprint}, "
                    f"{m} landmarks x {n} actions; this robot has {want.shape[0]} x {want.shape[1]}, "
                    f"fingerprint {want.fingerprint})"
                )
        return state


def _finite_update(what: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise InvalidUpdate(f"refused to store {what} = {value!r} in the learning state")
    return float(value)


# -- strict parsing ---------------------------------------------------------------------------


def _show(value: Any) -> str:
    """A short rendering of a bad value for an error message (never thousands of digits)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**18:
        return f"an integer of {value.bit_length()} bits"
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _int(value: Any, what: str, lo: int, hi: int) -> int:
    if type(value) is not int:
        raise InvalidState(f"{what}: got {_show(value)}, expected an integer")
    if not lo <= value <= hi:
        raise InvalidState(f"{what}: got {_show(value)}, expected {lo}..{hi}")
    return value


def _num(value: Any, what: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    if type(value) not in (int, float):
        raise InvalidState(f"{what}: got {_show(value)}, expected a number")
    if isinstance(value, int) and abs(value) > 2**53:
        raise InvalidState(f"{what}: got {_show(value)}, out of range")
    number = float(value)
    if not math.isfinite(number) or not lo <= number <= hi:
        expected = "a finite number" if math.isinf(lo) and math.isinf(hi) else f"a number in {lo:g}..{hi:g}"
        raise InvalidState(f"{what}: got {_show(value)}, expected {expected}")
    return number


def _list(value: Any, what: str, length: int | None = None) -> list[Any]:
    if type(value) is not list:
        raise InvalidState(f"{what}: got {_show(value)}, expected a list")
    if length is not None and len(value) != length:
        raise InvalidState(f"{what}: {len(value)} entries, expected {length}")
    return value


def _marker_keys(value: Any, what: str, ids: frozenset[int]) -> list[tuple[int, Any]]:
    if type(value) is not dict:
        raise InvalidState(f"{what}: got {_show(value)}, expected an object")
    out = []
    for key, item in value.items():
        canonical = isinstance(key, str) and 0 < len(key) <= 10 and key.isdigit() and key == str(int(key))
        if not (canonical and int(key) in ids):
            raise InvalidState(f"{what}: key {_show(key)} is not one of the landmark ids")
        out.append((int(key), item))
    return out


def _parse(data: Any) -> LearningState:
    if type(data) is not dict:
        raise InvalidState(f"not a learning state (got {type(data).__name__})")
    if data.get("format") != FORMAT:
        raise InvalidState(f"not a learning state (format {_show(data.get('format'))})")
    if type(data.get("version")) is not int or data["version"] != FORMAT_VERSION:
        raise InvalidState(f"learning state version {_show(data.get('version'))}, this agent reads 1")
    missing = sorted(_KEYS - set(data))
    if missing:
        raise InvalidState(f"malformed learning state: {missing[0]} missing")
    unknown = sorted(str(k) for k in set(data) - _KEYS)
    if unknown:
        raise InvalidState(f"malformed learning state: unknown key {_show(unknown[0])}")
    method = data["method"]
    if type(method) is not str or not 0 < len(method) <= 64 or not method.isprintable():
        raise InvalidState(f"method: got {_show(method)}, expected a method name")
    id_list = _list(data["landmark_ids"], "landmark_ids")
    if len(id_list) > MARKER_IDS.items[1]:
        raise InvalidState(f"landmark_ids: {len(id_list)} ids, expected at most {MARKER_IDS.items[1]}")
    ids = tuple(_int(v, "landmark_ids[]", 0, MAX_MARKER_ID) for v in id_list)
    if len(set(ids)) != len(ids):
        raise InvalidState("landmark_ids: an id appears twice")
    pairs = _list(data["actions"], "actions")
    if not 1 <= len(pairs) <= MAX_ACTIONS:
        raise InvalidState(f"actions: {len(pairs)} actions, expected 1..{MAX_ACTIONS}")
    actions = []
    for pair in pairs:
        length, angle = _list(pair, "actions[]", 2)
        length = _num(length, "actions[] length", ACTION_LENGTHS.lo, ACTION_LENGTHS.hi)
        if length <= ACTION_LENGTHS.lo:
            raise InvalidState(f"actions[] length: got {_show(length)}, expected a length > 0")
        actions.append((length, _num(angle, "actions[] angle", ACTION_ANGLES.lo, ACTION_ANGLES.hi)))
    m, n = len(ids), len(actions)
    rows = _list(data["q"], "q")
    if len(rows) != m or any(type(row) is not list or len(row) != n for row in rows):
        raise InvalidState(f"learning state's table is not {m} x {n}")
    q = [[_num(v, "q[][]", -MAX_Q, MAX_Q) for v in row] for row in rows]
    epsilon = [_num(v, "epsilon[]", 0.0, 1.0 + EPSILON_SLACK) for v in _list(data["epsilon"], "epsilon", m)]
    epoch = _int(data["epoch"], "epoch", 0, MAX_EPOCH)
    known = frozenset(ids)
    vectors = {}
    for marker, v in _marker_keys(data["lba_vectors"], "lba_vectors", known):
        x, y = _list(v, "lba_vectors[]", 2)
        vectors[marker] = (
            _num(x, "lba_vectors[] x", -MAX_VECTOR_M, MAX_VECTOR_M),
            _num(y, "lba_vectors[] y", -MAX_VECTOR_M, MAX_VECTOR_M),
        )
    errors = {
        marker: _int(v, "lba_errors[]", 0, MAX_ERRORS)
        for marker, v in _marker_keys(data["lba_errors"], "lba_errors", known)
    }
    fp = data["fingerprint"]
    state = LearningState(method, ids, actions, q, epsilon, epoch, vectors, errors)
    if fp != state.fingerprint:
        raise InvalidState("learning state's fingerprint does not match its contents")
    return state
