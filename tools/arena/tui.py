"""``TerminalView``: the live view for an SSH session (``kobot-arena watch --tui``), with rich.

It takes the same messages as the web view (tools/arena/web/messages.py) through the same
calls (``publish_scene``, ``publish``, ``event``), so a tool feeds either, or both, alike.
``publish`` only stores the newest update (O(1), never blocks); :meth:`start` redraws the
screen ``refresh_hz`` times a second from its own thread (rich's ``Live``), and
:meth:`render` builds the screen once, for a test or a one-shot print.  It shows NAS (tracked,
and ground truth or self-reported when the feeder gives them) with a sparkline of its recent
history, the steady-state time once found, one row per robot and the latest events.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from typing import Any

from rich.console import Console, Group, RenderableType
from rich.live import Live
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

#: behaviour state -> colour (Okabe & Ito's colour-blind-safe palette, as the page's)
COLOURS = {"WALK": "#0072B2", "TURN": "#E69F00", "WAIT": "#009E73", "DRIVE": "#CC79A7"}
SPARK = "▁▂▃▄▅▆▇█"
MODES = {"run": "live run", "watch": "watching", "rehearsal": "rehearsal", "replay": "replay"}


class TerminalView:
    """NAS, the robots table and the events in a terminal; fed like ``WebView``."""

    def __init__(
        self, console: Console | None = None, *, refresh_hz: float = 4.0, events: int = 8, spark: int = 48
    ) -> None:
        self.console = console or Console()
        self.refresh_hz = refresh_hz
        self._lock = threading.Lock()
        self._scene: dict[str, Any] | None = None
        self._update: dict[str, Any] | None = None
        self._events: deque[dict[str, Any]] = deque(maxlen=events)
        self._nas: deque[float | None] = deque(maxlen=spark)
        self._last_t: float | None = None
        self._t_steady: float | None = None
        self._live: Live | None = None

    # -- the feeder's side (any thread) ------------------------------------------------------

    def publish_scene(self, scene: dict) -> None:
        with self._lock:
            self._scene = scene
            self._nas.clear()
            self._t_steady = None

    def publish(self, update: dict) -> None:
        with self._lock:
            self._update = update
            t, nas = update.get("t"), update.get("nas")
            if self._last_t is not None and isinstance(t, int | float) and t < self._last_t:
                self._nas.clear()
            self._last_t = t if isinstance(t, int | float) else self._last_t
            self._nas.append(nas if _finite(nas) else None)
            if _finite(update.get("t_steady")):
                self._t_steady = update["t_steady"]

    def event(self, event: dict) -> None:
        with self._lock:
            self._events.append(event)

    def stats(self) -> dict[str, int]:
        return {"events": len(self._events)}

    # -- drawing -----------------------------------------------------------------------------

    def render(self) -> RenderableType:
        """The whole screen, from the newest scene, update and events."""
        with self._lock:
            scene, update = self._scene, self._update or {}
            events, nas = list(self._events), list(self._nas)
            t_steady = self._t_steady
        return Group(
            self._header(scene, update, nas, t_steady), self._robots(update), self._event_panel(events)
        )

    def _header(
        self, scene: dict | None, u: dict[str, Any], history: list[float | None], t_steady: float | None
    ) -> RenderableType:
        mode = MODES.get((scene or {}).get("mode", ""), "waiting for the station")
        title = (scene or {}).get("title") or ""
        line = Text()
        line.append(" kobot arena ", style="bold white on #18202c")
        line.append(f"  {mode}", style="bold")
        if title:
            line.append(f"  {title}", style="dim")
        t = u.get("t")
        line.append(f"   t {t:.1f} s" if _finite(t) else "   t –")
        nas = Text()
        nas.append("NAS ", style="bold")
        nas.append(_num(u.get("nas"), 3), style="bold #0072B2")
        for key, name in (("nas_truth", "ground truth"), ("nas_self", "self-reported")):
            if _finite(u.get(key)):
                nas.append(f"   {name} ", style="dim")
                nas.append(_num(u[key], 3))
        nas.append("   steady at ", style="dim")
        nas.append(f"{t_steady:.1f} s" if _finite(t_steady) else "not yet")
        spark = Text(sparkline(history), style="#0072B2")
        return Panel(Group(line, nas, spark), border_style="#6b7280", padding=(0, 1))

    def _robots(self, u: dict[str, Any]) -> RenderableType:
        table = Table(expand=True, header_style="bold", border_style="#6b7280", title_justify="left")
        for name, justify in (
            ("robot", "left"),
            ("method", "left"),
            ("state", "left"),
            ("behaviour", "left"),
            ("epsilon", "right"),
            ("actions", "right"),
            ("last reward", "right"),
            ("saved", "left"),
            ("faults", "right"),
            ("last seen", "right"),
        ):
            table.add_column(name, justify=justify, no_wrap=True)  # type: ignore[arg-type]
        for row in u.get("robots") or []:
            lost = row.get("tracked") is False or row.get("link_ok") is False
            behaviour = str(row.get("behaviour") or "–")
            saved = row.get("last_save_ok")
            table.add_row(
                Text(str(row.get("id")), style="bold"),
                str(row.get("method") or "–"),
                str(row.get("state") or "–"),
                Text(behaviour.lower(), style=COLOURS.get(behaviour.upper(), "")),
                _num(row.get("epsilon"), 3),
                _num(row.get("actions"), 0),
                _num(row.get("last_reward"), 2),
                "–" if saved is None else Text("ok") if saved else Text("FAILED", style="bold red"),
                _num(row.get("faults"), 0),
                f"{row['last_seen_s']:.1f} s" if _finite(row.get("last_seen_s")) else "–",
                style="dim" if lost else None,
            )
        return table

    def _event_panel(self, events: list[dict[str, Any]]) -> RenderableType:
        lines = Text()
        for e in reversed(events):
            t = e.get("t")
            lines.append(f"{t:8.1f} s " if _finite(t) else "         – ", style="dim")
            lines.append(f"{e.get('kind') or 'event'!s:<9}", style="bold")
            robot = e.get("robot")
            lines.append(f"{robot}: " if robot else "")
            lines.append(f"{e.get('message') or ''}\n")
        if not events:
            lines.append("no events yet", style="dim")
        lines.rstrip()
        return Panel(lines, title="events", title_align="left", border_style="#6b7280")

    # -- running -----------------------------------------------------------------------------

    def start(self) -> None:
        """Redraw the terminal ``refresh_hz`` times a second (rich's Live, its own thread)."""
        self._live = Live(
            console=self.console, refresh_per_second=self.refresh_hz, get_renderable=self.render
        )
        self._live.start()

    def close(self) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None
            if not self.console.is_terminal:  # (a terminal's Live ends its last line; a file's does not)
                self.console.line()


def sparkline(values: list[float | None]) -> str:
    """NAS values (0..1) as block characters; a missing value is a space."""
    out = []
    for v in values:
        if v is None or not _finite(v):
            out.append(" ")
        else:
            out.append(SPARK[min(len(SPARK) - 1, max(0, int(v * (len(SPARK) - 1) + 0.5)))])
    return "".join(out)


def _finite(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _num(v: Any, decimals: int) -> str:
    return f"{v:.{decimals}f}" if _finite(v) else "–"
