"""The terminal view (tools/arena/tui.py): the same messages as the web page, drawn by rich into a string."""

from __future__ import annotations

import math
import time

import pytest

pytest.importorskip("rich")

from rich.console import Console

from sim_hal.scenario import load_scenario
from tools.arena.tui import TerminalView, sparkline
from tools.arena.web import messages
from tools.arena.web.demo import SwarmFeeder


def screen(view: TerminalView, width: int = 120) -> str:
    console = Console(record=True, width=width, force_terminal=True, color_system="truecolor")
    console.print(view.render())
    return console.export_text()


def test_it_shows_nas_the_robots_and_the_events_of_a_simulated_swarm() -> None:
    view = TerminalView()
    feeder = SwarmFeeder(
        load_scenario("real-4", [("controller.method", "rla")]), [view], seed=2, mode="rehearsal"
    )
    view.publish_scene(feeder.scene())
    for _ in range(40):
        feeder.step_for(20.0)
        feeder.publish()
    last = feeder.last
    assert last is not None
    text = screen(view)
    assert "rehearsal" in text and "real-4 · rla · simulated" in text
    assert f"NAS {last['nas']:.3f}" in text and f"ground truth {last['nas_truth']:.3f}" in text
    assert f"t {last['t']:.1f} s" in text and "steady at not yet" in text
    for row in last["robots"]:
        line = next(ln for ln in text.splitlines() if row["id"] in ln)
        assert "rla" in line and row["behaviour"].lower() in line and f" {row['actions']} " in line
        if row["epsilon"] is not None:
            assert f"{row['epsilon']:.3f}" in line
    events = [ln for ln in text.splitlines() if "action" in ln and "landmark" in ln]
    assert len(events) == 8  # the newest eight, newest first
    times = [float(ln.split("│")[1].split()[0]) for ln in events]
    assert times == sorted(times, reverse=True)


def test_missing_values_lost_robots_and_the_steady_state() -> None:
    view = TerminalView()
    assert "waiting for the station" in screen(view) and "no events yet" in screen(view)
    rows = [
        messages.robot_row("kobot-01", state="RUNNING", behaviour="WAIT", last_save_ok=False, faults=2),
        messages.robot_row("kobot-02", link_ok=False),
    ]
    view.publish(messages.update(12.0, [], nas=math.nan, nas_self=0.5, t_steady=600.0, robots=rows))
    view.event(messages.event(11.0, "link", "no STATUS reply for 3 s", "kobot-02"))
    text = screen(view)
    assert "NAS –" in text and "self-reported 0.500" in text and "steady at 600.0 s" in text
    assert "FAILED" in next(ln for ln in text.splitlines() if "kobot-01" in ln)
    assert "link     kobot-02: no STATUS reply for 3 s" in text
    # a steady state once found stays, through updates that do not repeat it
    view.publish(messages.update(13.0, [], nas=0.25))
    assert "steady at 600.0 s" in screen(view)


def test_the_sparkline_scales_nas_and_leaves_gaps() -> None:
    assert sparkline([0.0, 0.5, 1.0, None, math.nan]) == "▁▅█  "


def test_started_it_redraws_the_terminal_until_closed() -> None:
    import io

    out = io.StringIO()
    view = TerminalView(Console(file=out, width=100, force_terminal=True), refresh_hz=20.0)
    view.start()
    try:
        view.publish(messages.update(3.0, [], nas=0.75, robots=[messages.robot_row("kobot-01")]))
        deadline = time.monotonic() + 5.0
        while "0.750" not in out.getvalue() and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        view.close()
    assert "0.750" in out.getvalue() and "kobot-01" in out.getvalue()
    size = len(out.getvalue())
    time.sleep(0.2)
    assert len(out.getvalue()) == size  # closed: nothing more is drawn
