"""Backends by name: each registers its factory and its settings dataclass side by side.

The runtime asks for ``"sim"`` or ``"kobot"`` and never imports a backend module itself: the
factory's module (cv2, serial, the simulator) is imported only when its backend is opened.
The settings class lives in a light module of its own, imported to build the agent's config
tree (``hal.<name>``), so every backend's keys are typed, documented and checked whichever
backend is selected.  A settings class may define ``check()``: what must hold only when that
backend runs (required calibration, a loadable scenario); it raises ConfigError.  Every
backend opened here sits behind the finite check (:mod:`hal.finite`).
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

from hal.backend import Backend
from hal.config import build
from hal.finite import guard

#: name -> "module:factory"; each factory takes (settings object, **kwargs) and returns a Backend;
#: the agent passes ``controller`` (ControllerParams), ``tick_s`` and ``robot`` (its robot section)
BACKENDS: dict[str, str] = {
    "sim": "sim_hal.backend:open_backend",
    "kobot": "hal.kobot.backend:open_backend",
}
#: name -> "module:Class", the backend's settings dataclass (the ``hal.<name>`` config section),
#: in a module that imports no cv2, serial or simulator
SETTINGS: dict[str, str] = {
    "sim": "sim_hal.settings:SimSettings",
    "kobot": "hal.kobot.settings:KobotSettings",
}


class UnknownBackend(LookupError):
    """No backend is registered under that name, or it cannot be loaded here."""


def _resolve(target: str, name: str) -> Any:
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise UnknownBackend(f"backend {name!r} cannot be loaded here: {exc}") from None
    return getattr(module, attr)


def _known(name: str) -> None:
    if name not in BACKENDS or name not in SETTINGS:
        known = ", ".join(sorted(BACKENDS))
        raise UnknownBackend(f"unknown backend {name!r} (known: {known})")


def settings_class(name: str) -> type:
    """The settings dataclass of backend ``name`` (its module imports no heavy package)."""
    _known(name)
    return _resolve(SETTINGS[name], name)


def open_backend(name: str, settings: Any = None, **kwargs: Any) -> Backend:
    """Open backend ``name`` with its settings (its dataclass, or a plain mapping to build it from).

    The settings' ``check()`` runs first, so a missing required key is a ConfigError before
    any device is touched.
    """
    cls = settings_class(name)
    if settings is None or isinstance(settings, Mapping):
        settings = build(cls, settings, f"hal.{name}.")
    if hasattr(settings, "check"):
        settings.check()
    return guard(_resolve(BACKENDS[name], name)(settings, **kwargs))
