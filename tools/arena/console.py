"""The station on a terminal: one status line per STATUS round and one line per event, on stderr.

A :class:`~tools.arena.station.StationObserver` like any other view: it only reads the station.
"""

from __future__ import annotations

import sys
from typing import IO

from tools.arena.station import Event, Station, StationObserver

#: events worth a line of their own (the others go to events.jsonl only)
SHOWN = frozenset(
    {
        "start",
        "stop",
        "steady",
        "cue_moved",
        "tracking_lost",
        "tracking_back",
        "never_tracked",
        "robot_fault",
        "robot_state",
        "link_lost",
        "link_back",
        "source_silent",
        "source_back",
        "source_problem",
        "warning",
        "error",
        "end",
    }
)


def fmt(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


class ConsoleView(StationObserver):
    """Prints to ``stream`` (stderr by default); ``quiet`` keeps only events."""

    def __init__(self, prog: str = "kobot-arena", stream: IO[str] | None = None, quiet: bool = False) -> None:
        self.prog = prog
        self.stream = stream or sys.stderr
        self.quiet = quiet

    def line(self, text: str) -> None:
        print(f"{self.prog}: {text}", file=self.stream, flush=True)

    def on_event(self, station: Station, event: Event) -> None:
        if event.kind in SHOWN:
            when = f"t {event.t:7.1f} s " if event.t is not None else ""
            who = f"{event.robot}: " if event.robot else ""
            self.line(f"{when}{event.kind}: {who}{event.message}")

    def on_status(self, station: Station) -> None:
        if self.quiet or not station.running:
            return
        self.line(status_line(station))


def status_line(station: Station) -> str:
    """``t 120.0 s  NAS 0.50 (self 0.25, window 0.41)  counted 4/4  steady -  kobot-01 RUNNING ...``."""
    last = station.samples[-1] if station.samples else None
    counted = sum(tr.counted for tr in station.tracks.values())
    steady = "-" if station.t_steady is None else f"{station.t_steady:.0f} s"
    states = " ".join(
        f"{rid} {rs.fields.get('state', '?') if rs.ok else 'NO-LINK'}" for rid, rs in station.status.items()
    )
    return (
        f"t {station.t:7.1f} s  NAS {fmt(station.nas_now())} (sample {fmt(last.nas if last else None)}, "
        f"self {fmt(station.nas_self)}, window {fmt(last.nas_window if last else None)})  "
        f"counted {counted}/{len(station.tracks)}  steady {steady}  {states}"
    )
