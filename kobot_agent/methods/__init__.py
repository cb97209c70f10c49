"""Aggregation methods, chosen by name: ``beeclust``, ``lba``, ``rla``."""

from __future__ import annotations

from kobot_agent.methods.base import Decision, Method, Outcome, RandomTurn, Target
from kobot_agent.params import ControllerParams

METHODS = ("beeclust", "lba", "rla")


def make_method(params: ControllerParams) -> Method:
    """A fresh method object for ``params.method`` (its learning state empty)."""
    if params.method == "beeclust":
        return Method()
    raise ValueError(f"unknown method {params.method!r} (known: {', '.join(METHODS)})")


__all__ = ["METHODS", "Decision", "Method", "Outcome", "RandomTurn", "Target", "make_method"]
