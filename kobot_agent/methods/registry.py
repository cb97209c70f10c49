"""Methods by name: the one registry of aggregation methods, built-in and installed.

The built-in ``beeclust``, ``lba`` and ``rla`` register here; any installed package adds
its own through the entry-point group ``kobot_agent.methods`` (name = the method's name,
value = ``"module:Class"``, a :class:`~kobot_agent.methods.base.Method` subclass).  Entry
points are read once, on the first question, so nothing is imported before a tool needs
its methods.  Each class brings its parameters dataclass (``params_class``: the config
section ``controller.<name>``) and its learning state's class (``state_class``).

A plugin that cannot be loaded (an import error, a name that does not fit, a class that is
not a method) is left out with one warning naming it and why; the other methods work.
docs/extending.md walks through writing one.
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
import re
import sys
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hal.config import show, unranged
from kobot_agent.methods.base import Method
from kobot_agent.params import CORE_FIELDS

if TYPE_CHECKING:
    from kobot_agent.params import ControllerParams

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "kobot_agent.methods"
#: the built-in methods in the order of their config sections (the default config's order)
BUILTIN = {
    "beeclust": "kobot_agent.methods.beeclust:Beeclust",
    "rla": "kobot_agent.methods.rla:Rla",
    "lba": "kobot_agent.methods.lba:Lba",
}
#: a method's name is a config key: lower case, digits and underscores, at most 32 characters
NAME = re.compile(r"[a-z][a-z0-9_]{0,31}")
#: ``controller.<x>`` keys that are not method sections, so no method may take these names
RESERVED = frozenset({"method", *(name for name, *_ in CORE_FIELDS)})


class UnknownMethod(ValueError):
    """No method is registered under that name (the message names the known ones)."""


@dataclass(frozen=True)
class MethodInfo:
    """One registered method: its class, its parameters dataclass (or None) and where it came from."""

    name: str
    cls: type[Method]
    params: type | None
    origin: str

    @property
    def learns(self) -> bool:
        """True when the method keeps a learning state (the agent then stores it)."""
        return self.cls.state_class is not None

    @property
    def builtin(self) -> bool:
        return self.name in BUILTIN


_registry: dict[str, MethodInfo] | None = None
_failed: dict[str, str] = {}


def _check(name: str, cls: Any, origin: str) -> MethodInfo:
    """The MethodInfo of ``cls`` registered as ``name``; ValueError saying what does not fit."""
    if not NAME.fullmatch(name) or name in RESERVED:
        raise ValueError(f"the name {name!r} is not a method name (a-z, 0-9, _, not {', '.join(RESERVED)})")
    if not (isinstance(cls, type) and issubclass(cls, Method)):
        raise ValueError(f"{origin} is not a kobot_agent.methods.Method subclass")
    if cls.name != name:
        raise ValueError(f"{origin}.name is {cls.name!r}, but it is registered as {name!r}")
    params = vars(cls).get("params_class")  # a class's own: a subclass does not inherit a section
    if params is not None:
        if not (dataclasses.is_dataclass(params) and params.__dataclass_params__.frozen):
            raise ValueError(f"{origin}.params_class is not a frozen dataclass")
        try:
            params()
        except Exception as exc:
            raise ValueError(f"{origin}.params_class() fails with its defaults ({exc})") from None
        bare = unranged(params)
        if bare:  # accepted means runnable: every number says what the method can honour
            raise ValueError(
                f"{origin}.params_class: {', '.join(bare)}: a number without a declared range "
                "(hal.config.ranged)"
            )
    state = cls.state_class
    if state is not None and not all(hasattr(state, a) for a in ("empty", "from_dict", "to_dict")):
        raise ValueError(f"{origin}.state_class lacks empty(), from_dict() or to_dict()")
    return MethodInfo(name, cls, params, origin)


def _load(target: str) -> Any:
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)


def _plugins() -> list[tuple[str, str, Any]]:
    """(name, value, entry point) of every installed entry point of the group, each once."""
    seen: dict[tuple[str, str], Any] = {}
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        seen.setdefault((ep.name, ep.value), ep)  # the same distribution found twice on sys.path
    return [(name, value, ep) for (name, value), ep in seen.items()]


def _build() -> dict[str, MethodInfo]:
    out: dict[str, MethodInfo] = {}
    for name, target in BUILTIN.items():
        out[name] = _check(name, _load(target), target)
    for name, value, ep in sorted(_plugins(), key=lambda p: p[:2]):
        try:
            if name in out:
                raise ValueError(f"the name {name!r} is taken by {out[name].origin}")
            out[name] = _check(name, ep.load(), value)
        except Exception as exc:  # a broken plugin must not take the other methods down
            reason = " ".join(f"{type(exc).__name__}: {exc}".split())[:300]
            _failed[name] = reason
            log.warning("method plugin %r (%s) is not loaded: %s", name, value, reason)
    return out


def registry() -> dict[str, MethodInfo]:
    """Every registered method by name: the built-ins first, then plugins by name."""
    global _registry
    if _registry is None:
        _registry = _build()
    return _registry


def names() -> tuple[str, ...]:
    """The registered method names, sorted (what ``controller.method`` accepts)."""
    return tuple(sorted(registry()))


def info(name: str) -> MethodInfo:
    """The registered method ``name``; :class:`UnknownMethod` naming the known ones otherwise."""
    found = registry().get(name)
    if found is None:
        why = f"; {name!r} is installed but failed to load: {_failed[name]}" if name in _failed else ""
        raise UnknownMethod(f"unknown method {show(name)} (known: {', '.join(names())}){why}")
    return found


def method_class(name: str) -> type[Method]:
    return info(name).cls


def learns(name: str) -> bool:
    """Whether method ``name`` keeps a learning state."""
    return info(name).learns


def plugin_sources() -> list[Path]:
    """The source files of every plugin's top-level package (or module), sorted: what its results
    depend on beyond this project (the experiments' cache key hashes them)."""
    files: set[Path] = set()
    for m in registry().values():
        if m.builtin:
            continue
        top = sys.modules.get(m.cls.__module__.partition(".")[0])
        where = getattr(top, "__file__", None)
        if where is None:
            continue
        path = Path(where)
        files.update(path.parent.rglob("*.py") if path.name == "__init__.py" else [path])
    return sorted(f for f in files if "__pycache__" not in f.parts)


def make_method(params: ControllerParams, state: Any = None) -> Method:
    """The method object for ``params.method``, with learning ``state`` (None: a fresh one)."""
    return method_class(params.method)(params, state)
