"""The live page in a real browser: Debian's headless Chromium driven by Selenium (chromium-driver).

The page is fed by a real simulation (tools/arena/web/demo.py's SwarmFeeder: a sim_hal Swarm
stepped in a thread, publishing true poses, NAS and behaviour states) and steered through a
control callback that records its calls.  Without a browser these tests skip, saying why;
``.ci/run`` installs one and sets KOBOT_REQUIRE_BROWSER=1, which makes its absence a failure.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import pytest

pytest.importorskip("aiohttp")

from helpers import wait_until
from web_rig import http, require_browser

from sim_hal.scenario import load_scenario
from tools.arena.web import messages
from tools.arena.web.demo import SwarmFeeder
from tools.arena.web.guard import TOKEN_HEADER
from tools.arena.web.server import WebView

ROBOTS = 4


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    require_browser()
    from tools.arena.web.browser import Browser

    b = Browser(1400, 1000)
    yield b.driver
    b.close()


class Recorded(SwarmFeeder):
    """The demo's feeder, remembering the NAS of every update it published, by time."""

    def __init__(self, *args: Any, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.nas_at: dict[float, float] = {}

    def publish(self) -> None:
        super().publish()
        assert self.last is not None
        self.nas_at[self.last["t"]] = self.last["nas"]


@pytest.fixture
def live() -> Iterator[tuple[WebView, Recorded]]:
    holder: list[Recorded] = []
    view = WebView(control=lambda action, robot: holder[0].control(action, robot))
    view.start()
    scenario = load_scenario("real-4", [("controller.method", "rla")])
    feeder = Recorded(scenario, [view], seed=3, speed=10.0, rate=10.0, mode="run")
    holder.append(feeder)
    feeder.start()
    yield view, feeder
    feeder.close()
    view.close()


def positions(driver: Any) -> dict[str, tuple[str, str]]:
    return driver.execute_script(
        "const out = {}; for (const e of document.querySelectorAll('[data-robot]'))"
        " out[e.dataset.robot] = [e.dataset.x, e.dataset.y]; return out;"
    )


def fetch(driver: Any, path: str, headers: dict[str, str], body: Any) -> int:
    """POST from the page itself (its own origin), as its buttons do: the HTTP status."""
    return driver.execute_async_script(
        "const [path, headers, body, done] = arguments;"
        "fetch(path, {method: 'POST', headers, body: JSON.stringify(body)})"
        ".then(r => done(r.status), e => done(String(e)));",
        path,
        headers,
        body,
    )


def test_the_page_shows_the_swarm_moving_and_the_operator_stops_it(browser: Any, live: Any) -> None:
    view, feeder = live
    browser.get(view.viewer_url + f"#token={view.token}")
    # the token moved into memory: not in the address bar, not in anything the page logged
    assert "token" not in browser.current_url
    assert wait_until(lambda: len(positions(browser)) == ROBOTS, 15.0), positions(browser)
    first = positions(browser)
    moved: set[str] = set()

    def all_moved() -> bool:
        now = positions(browser)
        moved.update(r for r in now if now[r] != first[r])
        return len(moved) == ROBOTS

    assert wait_until(all_moved, 20.0, every=0.2), moved
    # #nas is the NAS of the update the page drew, exactly as published
    for _ in range(5):
        t, text = browser.execute_script(
            "return [window.kobot.lastUpdate, document.getElementById('nas').textContent]"
        )
        assert t in feeder.nas_at and text == f"{feeder.nas_at[t]:.3f}", (t, text)
    # the operator's buttons are live (the server said the token is good)
    assert wait_until(lambda: browser.find_element("id", "role").text == "operator", 10.0)
    assert wait_until(lambda: browser.find_element("id", "btn-stop-all").is_enabled(), 5.0)
    browser.find_element("css selector", 'button[data-stop="kobot-02"]').click()
    assert wait_until(lambda: ("stop", "kobot-02") in feeder.calls, 10.0), feeder.calls
    msg = browser.find_element("id", "control-msg")
    assert wait_until(lambda: "stop kobot-02" in msg.text and "done" in msg.text, 10.0), msg.text
    assert wait_until(
        lambda: (
            browser.find_element("css selector", 'tr[data-row="kobot-02"] td[data-col="state"]').text
            == "STOPPED"
        ),
        10.0,
    )
    browser.find_element("id", "btn-stop-all").click()
    assert wait_until(lambda: ("stop-all", None) in feeder.calls, 10.0), feeder.calls
    browser.find_element("id", "btn-start").click()
    assert wait_until(lambda: ("start", None) in feeder.calls, 10.0), feeder.calls
    # the steady-state time, once found, is the text of #t-steady (and stays)
    assert browser.find_element("id", "t-steady").text == ""
    feeder.t_steady = 321.5  # as the station's steady-state rule would, in every update from now on
    assert wait_until(lambda: browser.find_element("id", "t-steady").text == "321.5", 10.0)
    logged = " ".join(entry["message"] for entry in browser.get_log("browser"))
    assert view.token not in logged and "token=" not in browser.current_url
    # every request the page made (the document, its assets, the socket, the API): no token in a URL
    requests = [json.loads(e["message"])["message"] for e in browser.get_log("performance")]
    urls = [m["params"]["request"]["url"] for m in requests if m["method"] == "Network.requestWillBeSent"]
    assert any(u.endswith("/api/control") for u in urls) and all(view.token not in u for u in urls), urls


def test_without_the_token_the_buttons_are_off_and_the_server_refuses_anyway(browser: Any, live: Any) -> None:
    view, feeder = live
    browser.get(view.viewer_url)
    assert wait_until(lambda: len(positions(browser)) == ROBOTS, 15.0)
    assert browser.find_element("id", "role").text == "read-only viewer"
    for button in ("btn-start", "btn-stop", "btn-stop-all"):
        assert not browser.find_element("id", button).is_enabled()
    # pressing anyway (the page's own request, from its own origin): refused by the server
    body = {"action": "stop-all", "robot": None}
    assert fetch(browser, "/api/control", {"Content-Type": "application/json"}, body) == 403
    wrong = {"Content-Type": "application/json", TOKEN_HEADER: "x" * 43}
    assert fetch(browser, "/api/control", wrong, body) == 403
    assert feeder.calls == []
    stats = view.stats()
    assert stats["refused_no-token"] == 1 and stats["refused_bad-token"] == 1
    # a page with the wrong token in its URL says so and stays read-only
    browser.get(view.viewer_url + "#token=" + "y" * 43)
    assert wait_until(lambda: "refused" in browser.find_element("id", "control-note").text, 10.0)
    assert not browser.find_element("id", "btn-stop-all").is_enabled()
    assert feeder.calls == []


def test_a_page_from_another_origin_cannot_steer_even_with_the_token(browser: Any, live: Any) -> None:
    view, feeder = live
    target = f"http://127.0.0.1:{view.port}/api/control"

    class Evil(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            page = b"<!doctype html><title>elsewhere</title><p>another site"
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.end_headers()
            self.wfile.write(page)

        def log_message(self, *args: Any) -> None:
            pass

    evil = ThreadingHTTPServer(("127.0.0.1", 0), Evil)
    threading.Thread(target=evil.serve_forever, daemon=True).start()
    try:
        browser.get(f"http://127.0.0.1:{evil.server_address[1]}/")
        # a simple cross-site request (no preflight) does reach the server: refused on its Origin
        result = browser.execute_async_script(
            "const [url, done] = arguments;"
            "fetch(url, {method: 'POST', mode: 'no-cors', body: '{\"action\": \"stop-all\"}'})"
            ".then(() => done('sent'), e => done(String(e)));",
            target,
        )
        assert result == "sent"
        assert wait_until(lambda: view.stats().get("refused_bad-origin", 0) == 1, 10.0), view.stats()
        # with the token in a header it is not even sent: the browser's CORS preflight fails
        result = browser.execute_async_script(
            "const [url, token, done] = arguments;"
            "const headers = {'X-Kobot-Token': token, 'Content-Type': 'application/json'};"
            "fetch(url, {method: 'POST', headers, body: '{\"action\": \"stop-all\"}'})"
            ".then(r => done(r.status), e => done('blocked'));",
            target,
            view.token,
        )
        assert result == "blocked"
    finally:
        evil.shutdown()
        evil.server_close()
    assert feeder.calls == []
    # and checked directly: the right token from another origin is 403
    headers = {TOKEN_HEADER: view.token, "Origin": f"http://127.0.0.1:{evil.server_address[1]}"}
    assert http("POST", target, headers=headers, body={"action": "stop-all"})[0] == 403
    assert feeder.calls == []


def test_a_lost_robot_is_greyed_and_a_replay_scrubs_with_its_slider(browser: Any) -> None:
    robots = ["kobot-01", "kobot-02"]
    series = {"t": [0.0, 50.0, 100.0], "nas": [0.0, 0.5, 1.0]}

    def seek(t: float) -> dict[str, Any]:
        poses = [
            messages.pose("kobot-01", 0.5 + t / 100, 0.7, 0.0),
            messages.pose("kobot-02", 2.0, 0.7, 1.0, False),
        ]
        rows = [
            messages.robot_row("kobot-01", behaviour="WAIT"),
            messages.robot_row("kobot-02", tracked=False),
        ]
        return messages.update(t, poses, nas=round(t / 100, 3), robots=rows)

    view = WebView()
    view.set_replay(seek)
    view.start()
    try:
        scenario = load_scenario("real-4")
        view.publish_scene(
            messages.scene_from_scenario(scenario, robots, "replay", duration=100.0, series=series)
        )
        view.publish(seek(0.0))
        browser.get(view.viewer_url)
        assert wait_until(lambda: len(positions(browser)) == 2, 15.0)
        assert browser.find_element("id", "replay").is_displayed()
        browser.execute_script(
            "const s = document.getElementById('slider'); s.value = 62.5;s.dispatchEvent(new Event('input'));"
        )
        assert wait_until(lambda: browser.find_element("id", "nas").text == "0.625", 10.0)
        assert positions(browser)["kobot-01"] == ["1.1250", "0.7000"]
        lost = browser.find_element("css selector", '[data-robot="kobot-02"]')
        assert lost.get_attribute("data-lost") == "true"
        fill = browser.execute_script(
            "return getComputedStyle(document.querySelector('[data-robot=\"kobot-02\"] .body')).fill"
        )
        assert fill == "rgb(184, 188, 196)"  # the lost grey, whatever its behaviour
        waiting = browser.execute_script(
            "return getComputedStyle(document.querySelector('[data-robot=\"kobot-01\"] .body')).fill"
        )
        assert waiting == "rgb(0, 158, 115)"  # waiting: bluish green
        assert view.stats()["seeks"] >= 1
    finally:
        view.close()
