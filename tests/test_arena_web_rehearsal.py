"""Issue 24's acceptance in a real browser against a real rehearsal (docs/arena.md "The live view").

A world server (``kobot-sim serve``, real-4, real time at 20 times the real speed, NatNet out)
with 4 real ``kobot-agent`` processes (RLA, their links on 127.0.0.1), and ``kobot-arena run
--web 127.0.0.1:0 --truth ...`` tracking them over the NatNet stream; the page opened in Debian's
headless Chromium (Selenium, chromium-driver).  The page shows 4 robots that move; ``#nas`` is
the station's own value (one of the updates it published, and the NAS of the poses on the
page); the ground truth is beside it.  Without the token the buttons are off and the server
refuses a control request; with it, a row's Stop stops that robot, Stop stops every robot
(the run goes on), Start starts them again under the run's lease, and Stop all ends the run:
each checked on the agents themselves, over the link, with the test's own sender.

Bounded: about 30 s of wall time on an idle machine; every wait has a bound.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("aiohttp")

from helpers import wait_until
from rehearsal_rig import Rehearsal
from web_rig import WsViewer, require_browser

from hal.nas import nas as nas_of
from sim_hal.scenario import load_scenario

ROBOTS = 4
#: a screenshot of the page for the docs: KOBOT_SCREENSHOT=docs/figures/arena-web.png, after
#: KOBOT_SCREENSHOT_AFTER wall seconds of the run, the world at KOBOT_SCREENSHOT_SPEED, the run's
#: --until KOBOT_SCREENSHOT_UNTIL (docs/arena.md's figure was taken so)
SCREENSHOT = os.environ.get("KOBOT_SCREENSHOT")


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    require_browser()
    from tools.arena.web.browser import Browser

    b = Browser(1440, 1000, scale=2.0 if SCREENSHOT else 1.0)
    yield b.driver
    b.close()


@pytest.fixture
def rehearsal(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Rehearsal]:
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "xdg"))
    speed = float(os.environ.get("KOBOT_SCREENSHOT_SPEED", "20")) if SCREENSHOT else 20.0
    with Rehearsal(tmp_path, robots=ROBOTS, speed=speed) as r:
        yield r


def page(driver: Any) -> dict[str, Any]:
    """What the page shows now, read in one go: positions, the update on screen, #nas, #nas-truth."""
    return driver.execute_script(
        "const pos = {}; for (const e of document.querySelectorAll('#arena [data-robot]'))"
        " pos[e.dataset.robot] = [Number(e.dataset.x), Number(e.dataset.y), e.dataset.lost];"
        "return {pos, t: window.kobot.lastUpdate, nas: document.getElementById('nas').textContent,"
        " truth: document.getElementById('nas-truth').textContent};"
    )


def click(driver: Any, selector: str) -> None:
    driver.find_element("css selector", selector).click()


def fetch_status(driver: Any, body: dict[str, Any]) -> int:
    """POST /api/control from the page itself (its own origin), without a token: the HTTP status."""
    return driver.execute_async_script(
        "const [body, done] = arguments;"
        "fetch('/api/control', {method: 'POST', headers: {'Content-Type': 'application/json'},"
        " body: JSON.stringify(body)}).then(r => done(r.status), e => done(String(e)));",
        body,
    )


def test_the_page_of_a_real_rehearsal_shows_it_and_the_operator_steers_it(
    browser: Any, rehearsal: Any
) -> None:
    r = rehearsal
    out = r.tmp / "run"
    until = os.environ.get("KOBOT_SCREENSHOT_UNTIL", "6000") if SCREENSHOT else "6000"
    station = r.arena("--until", until, "--web", "127.0.0.1:0", "--out", str(out), "--quiet", "--json")
    try:
        url = station.operator_url()
        viewer_url = url.split("#", 1)[0]
        assert wait_until(lambda: set(r.state_map().values()) == {"RUNNING"}, 60.0, 0.2), (
            r.state_map(),
            station.stderr()[-3000:],
        )
        # a read-only program watching the stream: the station's own updates, by time
        ws = WsViewer(viewer_url)
        try:
            _without_the_token(browser, viewer_url, r)
            browser.get(url)
            assert "token" not in browser.current_url
            assert wait_until(lambda: len(page(browser)["pos"]) == ROBOTS, 30.0, 0.1), page(browser)
            first = page(browser)["pos"]
            moved: set[str] = set()

            def all_moved() -> bool:
                now = page(browser)["pos"]
                moved.update(k for k in now if now[k][:2] != first[k][:2])
                return len(moved) == ROBOTS

            assert wait_until(all_moved, 30.0, 0.2), moved
            _nas_is_the_stations(browser, ws)
            if SCREENSHOT:
                _screenshot(browser, float(os.environ.get("KOBOT_SCREENSHOT_AFTER", "60")))
            _the_operator_steers(browser, r)
        finally:
            ws.close()
        # Stop all ended the run, as --until would have: exit 0, every robot stopped
        code = station.wait(30)
        assert code == 0, station.stderr()[-3000:]
    finally:
        station.close()
    assert set(r.state_map().values()) == {"STOPPED"}
    summary = json.loads(station.out[-1])
    assert summary["ended"] == "operator" and summary["robots"] == ROBOTS
    assert summary["nas_truth_samples"] >= 1 and summary["nas_truth_mean_abs_diff"] <= 0.01
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    kinds = [(e["kind"], e.get("robot"), e.get("by")) for e in events]
    assert ("stop", "kobot-02", "operator") in kinds and ("start", "kobot-02", "operator") in kinds
    assert not [k for k in kinds if k[0] == "robot_fault"], kinds
    header = (out / "series.csv").read_text().splitlines()[0].split(",")
    assert header[-1] == "nas_truth"


def _without_the_token(browser: Any, viewer_url: str, r: Rehearsal) -> None:
    """A read-only page: the buttons are off, and pressing anyway is refused by the server."""
    browser.get(viewer_url)
    assert wait_until(lambda: len(page(browser)["pos"]) == ROBOTS, 30.0, 0.1), page(browser)
    assert browser.find_element("id", "role").text == "read-only viewer"
    for button in ("btn-start", "btn-stop", "btn-stop-all"):
        assert not browser.find_element("id", button).is_enabled()
    assert not browser.find_element("css selector", 'button[data-stop="kobot-02"]').is_enabled()
    assert fetch_status(browser, {"action": "stop-all", "robot": None}) == 403
    assert fetch_status(browser, {"action": "stop", "robot": "kobot-02"}) == 403
    assert set(r.state_map().values()) == {"RUNNING"}


def _nas_is_the_stations(browser: Any, ws: WsViewer) -> None:
    """#nas is what the station published for the update on screen, and the NAS of the poses shown."""
    cue = load_scenario("real-4").cue
    checked = truth_seen = 0
    for _ in range(40):
        if checked >= 5:
            break
        now = page(browser)
        published = {
            m["t"]: m for m in ws.of("update") if isinstance(m.get("t"), float | int) and m["t"] == now["t"]
        }
        if now["t"] not in published or not now["nas"]:
            wait_until(lambda: False, 0.25)
            continue
        msg = published[now["t"]]
        assert now["nas"] == f"{msg['nas']:.3f}", (now, msg["nas"])
        xs = [p[0] for p in now["pos"].values()]
        ys = [p[1] for p in now["pos"].values()]
        assert now["nas"] == f"{nas_of(xs, ys, cue.x, cue.y, cue.radius**2):.3f}", now
        if now["truth"]:
            truth_seen += 1
            assert abs(float(now["truth"]) - float(now["nas"])) <= 0.25 + 1e-9, now  # at most one robot apart
        checked += 1
        wait_until(lambda: False, 0.3)
    assert checked >= 5, f"only {checked} updates on screen were found among the station's"
    assert truth_seen >= 1, "the ground truth was never shown beside the tracked NAS"


def _state_cell(browser: Any, rid: str) -> str:
    return browser.find_element("css selector", f'tr[data-row="{rid}"] td[data-col="state"]').text


def _the_operator_steers(browser: Any, r: Rehearsal) -> None:
    assert wait_until(lambda: browser.find_element("id", "role").text == "operator", 15.0)
    assert wait_until(lambda: browser.find_element("id", "btn-stop-all").is_enabled(), 10.0)
    others = [rid for rid in r.ids if rid != "kobot-02"]
    # a row's Stop: that robot alone
    click(browser, 'button[data-stop="kobot-02"]')
    assert wait_until(lambda: r.state_map()["kobot-02"] == "STOPPED", 20.0, 0.2), r.state_map()
    assert all(r.state_map()[rid] == "RUNNING" for rid in others), r.state_map()
    assert wait_until(lambda: _state_cell(browser, "kobot-02") == "STOPPED", 15.0, 0.2)
    msg = browser.find_element("id", "control-msg")
    assert "kobot-02 STOPPED" in msg.text, msg.text
    # Stop: every robot; the run goes on (its page keeps updating)
    click(browser, "#btn-stop")
    assert wait_until(lambda: set(r.state_map().values()) == {"STOPPED"}, 20.0, 0.2), r.state_map()
    before = page(browser)["t"]
    assert wait_until(lambda: page(browser)["t"] != before, 15.0, 0.2), "the run did not go on"
    # Start: the robots that are not running, under the run's lease
    click(browser, "#btn-start")
    assert wait_until(lambda: set(r.state_map().values()) == {"RUNNING"}, 20.0, 0.2), r.state_map()
    assert all((r.status(rid) or {}).get("lease_remaining_s") for rid in r.ids)
    # Stop all: the run ends
    click(browser, "#btn-stop-all")
    assert wait_until(lambda: "the run ends" in msg.text, 30.0, 0.2), msg.text
    assert set(r.state_map().values()) == {"STOPPED"}


def _screenshot(browser: Any, after: float) -> None:
    """The page for the docs, after ``after`` s of the run (the footer's counters hidden)."""
    assert SCREENSHOT is not None
    wait_until(lambda: False, after)
    browser.execute_script("document.querySelector('.foot').hidden = true")
    height = browser.execute_script("return document.documentElement.scrollHeight")
    browser.set_window_size(1440, height + 120)
    wait_until(lambda: False, 1.5)
    browser.save_screenshot(SCREENSHOT)
    browser.execute_script("document.querySelector('.foot').hidden = false")
