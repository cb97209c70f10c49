"""The agent around the controller: run state, learning persistence and the link's commands.

States: IDLE (motors off, waiting for START), RUNNING (the controller drives),
STOPPED (motors off after STOP).  ``agent.autostart`` starts in RUNNING.  The
learning state is loaded from ``state.dir`` at start and saved there by the
runtime; a stored state for another action space is refused, never applied.
The agent's :class:`~kobot_agent.trace.RunMeter` observes the controller's events:
the run's action and reward counters in STATUS, and one trace row per finished action
(to ``trace``, the state directory's trace.csv, when given).
"""

from __future__ import annotations

import logging
import math
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from hal.commands import STOP, MotionCommand
from hal.frames import SensorFrame
from kobot_agent import __version__
from kobot_agent.config import AgentConfig
from kobot_agent.controller import Controller, make_controller
from kobot_agent.learning import MethodState, StateMismatch, check_payload, load_state
from kobot_agent.store import LoadResult, LoadStatus, StateStore
from kobot_agent.trace import RunMeter, TraceFile

log = logging.getLogger("kobot_agent")


class RunState(Enum):
    IDLE = "IDLE"
    RUNNING = "RUNNING"
    STOPPED = "STOPPED"


class StartupError(RuntimeError):
    """The agent cannot start with what is on disk (one-line reason)."""


def load_learning(store: StateStore, cfg: AgentConfig) -> tuple[MethodState | None, LoadResult]:
    """The stored learning state for this config, or None when there is none.

    Corrupt or invalid files are moved aside by the store (and the previous generation
    used); a valid state of another method, action set or landmark set raises StartupError.
    """
    result = store.load()
    for path in result.moved_aside:
        log.error("learning state file %s was corrupt: moved aside", path)
    if result.status is LoadStatus.NONE:
        return None, result
    if result.status is LoadStatus.UNLOADABLE:
        log.error("no loadable learning state in %s: starting from scratch", store.directory)
        return None, result
    try:
        state = load_state(result.payload, expect=cfg.controller)
    except StateMismatch as exc:
        raise StartupError(f"{result.path}: {exc}; move it aside to start learning afresh") from None
    if result.from_previous:
        log.warning("loaded the previous generation %s", result.path)
    log.info("learning state loaded from %s (epoch %d)", result.path, state.epoch)
    return state, result


class Agent:
    """One robot's agent; the runtime ticks it and the link commands it."""

    def __init__(
        self, cfg: AgentConfig, learning: MethodState | None = None, trace: TraceFile | None = None
    ) -> None:
        self.cfg = cfg
        self.trace = trace
        #: the run's measurements, from the controller's events (restarted by START)
        self.meter = RunMeter(self._epoch, trace.append if trace is not None else None)
        self.controller: Controller = make_controller(
            cfg.controller, cfg.robot.body, cfg.agent.tick_s, learning, observer=self.meter
        )
        self.state = RunState.RUNNING if cfg.agent.autostart else RunState.IDLE
        #: the learning state object and its revision last written to disk (None: never)
        self._saved: tuple[MethodState, int] | None = (
            (learning, learning.revision) if learning is not None else None
        )

    @property
    def learning(self) -> MethodState | None:
        return self.controller.method.learning_state()

    def _epoch(self) -> int:
        learning = self.learning
        return learning.epoch if learning is not None else 0

    @property
    def unsaved(self) -> bool:
        """True when the learning state changed since it was last saved (the state counts its changes)."""
        learning = self.learning
        if learning is None:
            return False
        saved = self._saved
        return saved is None or saved[0] is not learning or saved[1] != learning.revision

    def mark_saved(self, learning: MethodState, revision: int) -> None:
        """``learning`` at ``revision`` (read before it was serialised) is now on disk."""
        self._saved = (learning, revision)

    def tick(self, frame: SensorFrame, rng: np.random.Generator) -> MotionCommand:
        """This tick's command: the controller's while RUNNING, motors off otherwise."""
        if self.state is RunState.RUNNING:
            return self.controller.step(frame, frame.t, rng)
        return STOP

    def stop(self) -> bool:
        """RUNNING -> STOPPED (the motors go off at the next tick); False when it was not running."""
        if self.state is not RunState.RUNNING:
            return False
        self.state = RunState.STOPPED
        return True

    def command(self, name: str) -> dict[str, Any]:
        """START, STOP, STATUS or RESET-LEARNING; returns the reply body."""
        if name == "START":
            if self.state is not RunState.RUNNING:
                self.controller.reset()
                self.meter.restart()
                self.state = RunState.RUNNING
                log.info("START: running")
        elif name == "STOP":
            if self.stop():
                log.info("STOP: motors off")
        elif name == "RESET-LEARNING":
            if self.learning is not None:  # a new controller: its method starts from an empty state
                self.controller = make_controller(
                    self.cfg.controller, self.cfg.robot.body, self.cfg.agent.tick_s, observer=self.meter
                )
                log.warning("RESET-LEARNING: learning state cleared")
        elif name != "STATUS":
            return {"ok": False, "error": f"unknown command {name!r}"}
        return self.status()

    def status(self) -> dict[str, Any]:
        """The agent's part of a STATUS reply (the runtime adds its own figures)."""
        learning = self.learning
        meter = self.meter
        epsilon, last = meter.epsilon, meter.last_reward
        body = {
            "robot_id": self.cfg.robot.id,
            "backend": self.cfg.hal.backend,
            "state": self.state.value,
            "method": self.cfg.controller.method,
            "epoch": learning.epoch if learning is not None else 0,
            "behaviour": self.controller.state.name,
            "version": __version__,
            "actions": meter.actions,
            "rewards": round(meter.rewards, 3),
            "last_reward": None if last is None else round(last, 3),
            "epsilon": None if math.isnan(epsilon) else round(epsilon, 4),
            "trace_rows": meter.trace_rows,
        }
        # only while trace.csv cannot be written: a kobot robot's STATUS is close to the
        # datagram's 1024 bytes (docs/link-protocol.md), so nothing is sent that says nothing
        if self.trace is not None and self.trace.error is not None:
            body["trace_error"] = self.trace.error
        return body


def state_store(cfg: AgentConfig) -> StateStore:
    """The learning-state store under ``state.dir``; a payload that is not a valid learning
    state (checked field by field by its method's state class) is quarantined like a file with a
    bad checksum."""
    return StateStore(Path(cfg.state.dir), validate=check_payload)
