"""Aggregation methods, chosen by name through the registry: ``beeclust``, ``lba``, ``rla`` and plugins.

A plugin imports what it needs from here: the :class:`Method` base with its hooks, the
decisions it may return (:class:`Target`, :class:`RandomTurn`) and the :class:`Outcome` of an
action.  docs/extending.md shows a complete one.
"""

from __future__ import annotations

from kobot_agent.methods.base import Decision, Method, Outcome, RandomTurn, Target
from kobot_agent.methods.registry import (
    ENTRY_POINT_GROUP,
    MethodInfo,
    UnknownMethod,
    info,
    learns,
    make_method,
    method_class,
    names,
)

__all__ = [
    "ENTRY_POINT_GROUP",
    "Decision",
    "Method",
    "MethodInfo",
    "Outcome",
    "RandomTurn",
    "Target",
    "UnknownMethod",
    "info",
    "learns",
    "make_method",
    "method_class",
    "names",
]
