"""Backends by name.  The runtime asks for ``"sim"`` or ``"kobot"`` and never imports
a backend module itself; the module is imported only when its backend is opened.
Every backend opened here sits behind the finite check (:mod:`hal.finite`)."""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

from hal.backend import Backend
from hal.finite import guard

#: name -> "module:factory"; each factory takes (settings mapping, **kwargs).
BACKENDS: dict[str, str] = {
    "sim": "sim_hal.backend:open_backend",
    "kobot": "hal.kobot.backend:open_backend",
}


class UnknownBackend(LookupError):
    """No backend is registered under that name."""


def open_backend(name: str, settings: Mapping[str, Any] | None = None, **kwargs: Any) -> Backend:
    """Open the backend registered as ``name`` with its settings."""
    try:
        target = BACKENDS[name]
    except KeyError:
        known = ", ".join(sorted(BACKENDS))
        raise UnknownBackend(f"unknown backend {name!r} (known: {known})") from None
    module_name, _, factory = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise UnknownBackend(f"backend {name!r} cannot be loaded here: {exc}") from None
    return guard(getattr(module, factory)(dict(settings or {}), **kwargs))
