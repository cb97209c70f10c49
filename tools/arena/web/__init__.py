"""The live web view of an experiment (docs/arena.md, "The live view"): one page, many feeders.

``WebView`` (tools/arena/web/server.py) serves the page and the message stream; it needs
aiohttp (the ``arena`` extra), imported only when ``WebView`` is first looked up here, so that
``import tools.arena.web`` and the message builders (tools/arena/web/messages.py) cost nothing
on a machine without it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from tools.arena.web.server import WebView

__all__ = ["WebView"]


def __getattr__(name: str) -> Any:
    if name == "WebView":
        from tools.arena.web.server import WebView

        return WebView
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
