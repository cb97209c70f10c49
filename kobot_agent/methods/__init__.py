"""Aggregation methods, chosen by name: ``beeclust``, ``lba``, ``rla``."""

from __future__ import annotations

from kobot_agent.learning import LearningState
from kobot_agent.methods.base import Decision, Method, Outcome, RandomTurn, Target
from kobot_agent.params import ControllerParams

METHODS = ("beeclust", "lba", "rla")


def make_method(params: ControllerParams, state: LearningState | None = None) -> Method:
    """The method object for ``params.method``, with ``state`` (or an empty one)."""
    if params.method == "beeclust":
        return Method()
    if params.method == "rla":
        from kobot_agent.methods.rla import Rla

        return Rla(params, state)
    if params.method == "lba":
        from kobot_agent.methods.lba import Lba

        return Lba(params, state)
    raise ValueError(f"unknown method {params.method!r} (known: {', '.join(METHODS)})")


__all__ = ["METHODS", "Decision", "Method", "Outcome", "RandomTurn", "Target", "make_method"]
