"""The web view's server (tools/arena/web/server.py) on 127.0.0.1: stream, token, origin and queues.

The page itself is tested in a real browser by tests/test_web_browser.py; here the server is
spoken to as any client would: plain HTTP requests, WebSocket viewers and a raw socket that
stops reading.
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest

pytest.importorskip("aiohttp")

from helpers import STALL_S, Lateness, one_line_exit_2, wait_until
from hypothesis import given
from hypothesis import strategies as st
from web_rig import WsViewer, http, stalled_viewer

from tools.arena.web import messages
from tools.arena.web.guard import TOKEN_HEADER, parse_web_address
from tools.arena.web.server import WebView

ROBOTS = ["kobot-01", "kobot-02", "kobot-03"]


def a_scene(**extra: Any) -> dict[str, Any]:
    return messages.scene(
        "run",
        {"width": 2.8, "height": 1.4},
        {"x": 1.4, "y": 0.7, "radius": 0.3, "sigma_m": 0.1, "peak": 255},
        [{"id": 0, "x": 0.0, "y": 0.7, "nx": 1.0, "ny": 0.0}],
        ROBOTS,
        control=True,
        **extra,
    )


def an_update(t: float, nas: float | None = 0.5, pad: int = 0, **kw: Any) -> dict[str, Any]:
    poses = [messages.pose(r, 0.5 + 0.1 * i, 0.5, 0.0) for i, r in enumerate(ROBOTS)]
    rows = [messages.robot_row(r, method="rla", state="RUNNING", behaviour="WALK") for r in ROBOTS]
    msg = messages.update(t, poses, nas=nas, robots=rows, **kw)
    if pad:
        msg["pad"] = "x" * pad  # a big frame, to fill a stalled viewer's socket quickly
    return msg


class Calls:
    """A control callback that records its calls (the station's stand-in)."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, str | None, str]] = []

    def __call__(self, action: str, robot: str | None) -> dict[str, Any]:
        self.calls.append((action, robot, threading.current_thread().name))
        return {"message": f"{action} done"}


@pytest.fixture
def control() -> Calls:
    return Calls()


@pytest.fixture
def view(control: Calls) -> Iterator[WebView]:
    v = WebView(control=control)
    v.start()
    v.publish_scene(a_scene())
    yield v
    v.close()


def origin(v: WebView) -> str:
    return f"http://127.0.0.1:{v.port}"


def steer(v: WebView, body: Any, *, token: str | None = "GOOD", org: str | None = "OWN") -> tuple[int, Any]:
    headers = {"Content-Type": "application/json"}
    if token is not None:
        headers[TOKEN_HEADER] = v.token if token == "GOOD" else token
    if org is not None:
        headers["Origin"] = origin(v) if org == "OWN" else org
    return http("POST", f"http://127.0.0.1:{v.port}/api/control", headers=headers, body=body)


# -- the stream ------------------------------------------------------------------------------


def test_a_viewer_gets_the_scene_the_history_and_each_update_with_its_sent_stamp(view: WebView) -> None:
    for k in range(5):
        view.publish(an_update(float(k), nas=k / 4))
        time.sleep(0.05)  # slower than max_rate: none coalesced
    viewer = WsViewer(view.viewer_url)
    try:
        assert viewer.wait_for(lambda m: m["type"] == "scene")["robots"] == ROBOTS
        history = viewer.wait_for(lambda m: m["type"] == "history")
        assert history["t"] == [0.0, 1.0, 2.0, 3.0, 4.0] and history["nas"] == [0.0, 0.25, 0.5, 0.75, 1.0]
        assert viewer.wait_for(lambda m: m["type"] == "update")["t"] == 4.0  # the newest, at once
        before = messages.now_ms()
        view.publish(an_update(5.0, nas=0.25))
        got = viewer.wait_for(lambda m: m["type"] == "update" and m["t"] == 5.0)
        assert got is not None and got["nas"] == 0.25
        assert before <= got["sent"] <= messages.now_ms()
        view.event(messages.event(5.0, "fault", "link lost", "kobot-02"))
        e = viewer.wait_for(lambda m: m["type"] == "event" and m["kind"] == "fault")
        assert e == {"type": "event", "t": 5.0, "kind": "fault", "robot": "kobot-02", "message": "link lost"}
    finally:
        viewer.close()
    assert view.stats()["viewers_total"] == 1


def test_a_late_viewer_gets_the_events_it_missed(view: WebView) -> None:
    for k in range(3):
        view.event(messages.event(float(k), "start", f"event {k}"))
    viewer = WsViewer(view.viewer_url)
    try:
        assert wait_until(lambda: len(viewer.of("event")) == 3, 5.0)
        assert [e["message"] for e in viewer.of("event")] == ["event 0", "event 1", "event 2"]
    finally:
        viewer.close()


def test_not_a_number_goes_out_as_null_and_is_counted(
    view: WebView, caplog: pytest.LogCaptureFixture
) -> None:
    viewer = WsViewer(view.viewer_url)
    try:
        with caplog.at_level(logging.WARNING, "kobot.arena.web"):
            view.publish(an_update(1.0, nas=math.nan, nas_truth=math.inf))
            assert viewer.wait_for(lambda m: m["type"] == "update" and m["t"] == 1.0)
            view.publish(an_update(2.0, nas=math.nan))
            got = viewer.wait_for(lambda m: m["type"] == "update" and m["t"] == 2.0)
        assert got is not None and got["nas"] is None
        first = viewer.wait_for(lambda m: m["type"] == "update" and m["t"] == 1.0)
        assert first is not None and first["nas"] is None and first["nas_truth"] is None
        assert view.stats()["messages_cleaned"] == 2
        assert len([r for r in caplog.records if "not JSON numbers" in r.getMessage()]) == 1
    finally:
        viewer.close()


def test_updates_faster_than_max_rate_are_coalesced_to_the_newest() -> None:
    v = WebView(max_rate=5.0)
    v.start()
    viewer = WsViewer(v.viewer_url)
    try:
        for k in range(50):
            v.publish(an_update(float(k)))
        assert viewer.wait_for(lambda m: m["type"] == "update" and m["t"] == 49.0, 5.0)
        sent = [m["t"] for m in viewer.of("update")]
        assert len(sent) < 50 and sent == sorted(sent)  # the newest always, in order, not all
        stats = v.stats()
        assert stats["updates_published"] == 50 and stats["updates_coalesced"] >= 50 - len(sent) - 1
    finally:
        viewer.close()
        v.close()


def test_a_stalled_viewer_never_blocks_the_publisher_and_loses_only_its_own_frames() -> None:
    v = WebView(queue_frames=4, send_timeout=2.0, max_rate=1000.0)
    v.start()
    good = WsViewer(v.viewer_url)
    stuck = stalled_viewer(v.port)
    try:
        assert wait_until(lambda: v.stats()["viewers"] == 2, 5.0)
        worst = 0.0
        with Lateness() as late:
            for k in range(200):  # 200 frames of 64 kB: far more than the stalled socket holds
                start = time.monotonic()
                v.publish(an_update(float(k), pad=64_000))
                worst = max(worst, time.monotonic() - start)
                time.sleep(0.002)
        # publish() never waits for a viewer: a stall would be the 2 s send timeout, or forever
        assert worst < STALL_S + late.worst, worst
        assert good.wait_for(lambda m: m["type"] == "update" and m["t"] == 199.0, 10.0)
        stats = v.stats()
        assert stats["updates_dropped"] > 0  # the stalled viewer's queue lost its oldest frames
        # ... and after 2 s without taking a frame it is disconnected
        assert wait_until(lambda: v.stats()["viewers"] == 1, 10.0), v.stats()
        assert v.stats()["send_timeouts"] == 1
        v.publish(an_update(500.0))
        assert good.wait_for(lambda m: m["type"] == "update" and m["t"] == 500.0)
    finally:
        stuck.close()
        good.close()
        v.close()


def test_a_viewer_that_vanishes_is_forgotten(view: WebView) -> None:
    polite, rude, stays = WsViewer(view.viewer_url), stalled_viewer(view.port), WsViewer(view.viewer_url)
    assert wait_until(lambda: view.stats()["viewers"] == 3, 5.0)
    polite.close()  # a close handshake
    rude.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    rude.close()  # a reset: the page's machine went away
    assert wait_until(lambda: view.stats()["viewers"] == 1, 5.0)
    view.publish(an_update(7.0))
    assert stays.wait_for(lambda m: m["type"] == "update" and m["t"] == 7.0)
    stays.close()


def test_a_hundred_viewers_at_once_all_get_every_paced_update(view: WebView) -> None:
    viewers = [WsViewer(view.viewer_url) for _ in range(100)]
    try:
        assert wait_until(lambda: view.stats()["viewers"] == 100, 20.0)
        for k in range(10):
            view.publish(an_update(float(k)))
            time.sleep(0.1)
        assert wait_until(lambda: all(any(m.get("t") == 9.0 for m in w.of("update")) for w in viewers), 20.0)
        assert view.stats()["updates_dropped"] == 0
    finally:
        for w in viewers:
            w.close()


def test_replay_seek_asks_the_replay_for_that_time(view: WebView) -> None:
    asked: list[float] = []

    def seek(t: float) -> dict[str, Any]:
        asked.append(t)
        return an_update(t, nas=t / 100)

    view.set_replay(seek)
    viewer = WsViewer(view.viewer_url)
    try:
        viewer.send({"type": "seek", "t": 42.5})
        got = viewer.wait_for(lambda m: m["type"] == "update" and m["t"] == 42.5)
        assert got is not None and got["nas"] == 0.425 and asked == [42.5]
        viewer.send({"type": "seek", "t": "soon"})  # ignored, counted
        viewer.send({"type": "nonsense"})
        assert wait_until(lambda: view.stats()["viewer_messages_ignored"] == 2, 5.0)
        assert asked == [42.5]
    finally:
        viewer.close()


# -- the page's files ---------------------------------------------------------------------------


def test_the_page_and_its_assets_are_served_from_the_package_with_a_strict_policy(view: WebView) -> None:
    import urllib.request

    base = f"http://127.0.0.1:{view.port}"
    with urllib.request.urlopen(base + "/", timeout=10) as r:
        page = r.read().decode()
        assert r.headers["Content-Security-Policy"].startswith("default-src 'self'")
        assert r.headers["Referrer-Policy"] == "no-referrer"
    assert (
        "/static/app.js" in page
        and "/static/style.css" in page
        and "http" not in page.replace("http-equiv", "").replace("http://www.w3.org", "")
    )  # no CDN, nothing from elsewhere
    for name, ctype in (("app.js", "javascript"), ("style.css", "text/css")):
        with urllib.request.urlopen(f"{base}/static/{name}", timeout=10) as r:
            assert ctype in r.headers["Content-Type"]
    assert http("GET", f"{base}/static/..%2Fserver.py")[0] == 404
    assert http("GET", f"{base}/static/nothing.js")[0] == 404


# -- steering: the token and the origin -----------------------------------------------------------


def test_an_operator_with_the_token_from_this_origin_steers_in_a_worker_thread(
    view: WebView, control: Calls
) -> None:
    status, body = steer(view, {"action": "stop", "robot": "kobot-02"})
    assert status == 200 and body["ok"] and body["result"] == {"message": "stop done"}
    assert steer(view, {"action": "stop-all", "robot": None})[0] == 200
    assert steer(view, {"action": "start"})[0] == 200
    assert [c[:2] for c in control.calls] == [("stop", "kobot-02"), ("stop-all", None), ("start", None)]
    assert all(c[2].startswith("kobot-web-control") for c in control.calls)  # never on the event loop
    assert view.stats()["control_accepted"] == 3
    ok = http(
        "POST",
        f"http://127.0.0.1:{view.port}/api/operator",
        headers={TOKEN_HEADER: view.token, "Origin": origin(view)},
    )
    assert ok == (200, {"operator": True, "control": True})


@pytest.mark.parametrize(
    ("token", "org", "kind"),
    [
        (None, "OWN", "no-token"),
        ("wrong-token-of-the-right-length-xxxxxxxxxxxx", "OWN", "bad-token"),
        ("", "OWN", "no-token"),
        ("GOOD", "http://evil.example", "bad-origin"),
        ("GOOD", "http://127.0.0.1:1", "bad-origin"),
        ("GOOD", "null", "bad-origin"),
        ("GOOD", None, "no-origin"),
    ],
)
def test_a_request_without_the_token_with_a_wrong_one_or_from_elsewhere_is_refused(
    view: WebView,
    control: Calls,
    caplog: pytest.LogCaptureFixture,
    token: str | None,
    org: str | None,
    kind: str,
) -> None:
    with caplog.at_level(logging.INFO):
        for _ in range(5):
            status, body = steer(view, {"action": "stop-all"}, token=token, org=org)
            assert status == 403 and body == {"ok": False, "error": f"refused: {kind}"}
        operator = http(
            "POST",
            f"http://127.0.0.1:{view.port}/api/operator",
            headers={
                k: v for k, v in ((TOKEN_HEADER, token), ("Origin", org)) if v not in (None, "OWN", "GOOD")
            },
        )
        assert operator[0] == 403
    assert control.calls == []
    stats = view.stats()
    assert stats[f"refused_{kind}"] >= 5 and stats["control_refused"] >= 6 and stats["control_accepted"] == 0
    logged = [r.getMessage() for r in caplog.records if "refused" in r.getMessage()]
    assert len([m for m in logged if f"refused_{kind}" in m]) == 1  # once per kind, not once per request
    assert all(view.token not in r.getMessage() for r in caplog.records)


def test_bad_control_bodies_are_refused_with_the_reason(view: WebView, control: Calls) -> None:
    for body, needle in (
        ({"action": "explode"}, "action 'explode'"),
        ({"action": "stop", "robot": "kobot-99"}, "not in this experiment"),
        ({"action": "stop", "robot": 3}, "robot: expected"),
        ({"action": "stop-all", "robot": "kobot-01"}, "stop-all takes no robot"),
        ([1, 2], "not a JSON object"),
    ):
        status, reply = steer(view, body)
        assert status == 400 and needle in reply["error"], reply
    raw = http(
        "POST",
        f"http://127.0.0.1:{view.port}/api/control",
        headers={TOKEN_HEADER: view.token, "Origin": origin(view)},
        raw=b"\xff{not json",
    )
    assert raw[0] == 400
    assert control.calls == []


def test_a_view_without_control_refuses_even_the_operator() -> None:
    v = WebView()
    v.start()
    try:
        status, body = steer(v, {"action": "stop-all"})
        assert status == 403 and body["error"] == "refused: no-control"
    finally:
        v.close()


def test_a_failing_control_is_reported_not_raised(control: Calls) -> None:
    def broken(action: str, robot: str | None) -> dict:
        raise RuntimeError("link key rejected by kobot-01")

    v = WebView(control=broken)
    v.start()
    try:
        status, body = steer(v, {"action": "start"})
        assert status == 500 and body == {"ok": False, "error": "link key rejected by kobot-01"}
        assert v.stats()["control_failed"] == 1
    finally:
        v.close()


def test_a_viewer_from_another_origin_is_refused_and_one_without_origin_is_not(view: WebView) -> None:
    evil = WsViewer(view.viewer_url, origin="http://evil.example")
    assert evil.status == 403
    own = WsViewer(view.viewer_url, origin=origin(view))
    assert own.status == 101
    own.close()
    assert view.stats()["refused_viewer-bad-origin"] == 1


# -- addresses -----------------------------------------------------------------------------------


def test_only_loopback_unless_allowed() -> None:
    with pytest.raises(ValueError, match="allow_remote"):
        WebView("0.0.0.0")
    with pytest.raises(ValueError, match="allow_remote"):
        WebView("192.0.2.7")
    assert WebView("::1").viewer_url.startswith("http://[::1]:")
    with pytest.raises(ValueError, match="token"):
        WebView(token="short")


def test_an_address_in_use_is_one_clear_error(view: WebView) -> None:
    other = WebView(port=view.port)
    with pytest.raises(OSError, match=rf"cannot listen on 127.0.0.1:{view.port}"):
        other.start()


@given(st.text(max_size=30) | st.from_regex(r"\A(\[[0-9a-f:]{0,8}\]|[a-z0-9.-]{0,12}):[0-9]{1,6}\Z"))
def test_any_accepted_address_is_an_ip_address_or_host_name_and_a_port(text: str) -> None:
    try:
        host, port = parse_web_address(text)
    except ValueError as exc:
        assert "--web" in str(exc) and "\n" not in str(exc)
        return
    assert 0 <= port <= 65535 and str(port) in text
    assert host == "127.0.0.1" or host in text
    try:
        socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_NUMERICHOST)
    except socket.gaierror:  # not an address: then a host name, as the resolver takes it
        assert host.isascii() and all(c.isalnum() or c in "-." for c in host), host


def test_every_loopback_form_is_listened_on() -> None:
    for text in ("127.0.0.1:0", ":0", "0", "localhost:0", "[::1]:0", "127.0.0.2:0"):
        host, port = parse_web_address(text)
        v = WebView(host, port)
        try:
            assert v.start().startswith(v.viewer_url)
            assert http("GET", v.viewer_url)[0] == 200
        finally:
            v.close()


def test_the_address_forms() -> None:
    assert parse_web_address("127.0.0.1:8080") == ("127.0.0.1", 8080)
    assert parse_web_address(":0") == ("127.0.0.1", 0)
    assert parse_web_address("8080") == ("127.0.0.1", 8080)
    assert parse_web_address("[::1]:9000") == ("::1", 9000)
    for bad in ("::1:9000", "host:", "host:99999", "host:x"):
        with pytest.raises(ValueError):
            parse_web_address(bad)


def test_the_demo_refuses_a_remote_address_without_the_flag_in_one_line() -> None:
    for address, needle in (("192.0.2.7:0", "--allow-remote"), ("127.0.0.1:99999", "PORT 0..65535")):
        p = subprocess.run(
            [sys.executable, "-m", "tools.arena.web.demo", "--web", address],
            capture_output=True,
            text=True,
            timeout=60,
        )
        one_line_exit_2(p, needle)


def test_the_views_import_nothing_heavy_until_asked() -> None:
    code = (
        "import sys; sys.modules['aiohttp'] = None\n"
        "import tools.arena.web, tools.arena.web.messages, tools.arena.web.cli\n"
        "assert 'rich' not in sys.modules\n"
        "try:\n    tools.arena.web.WebView\nexcept ImportError as e:\n    print(e)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "pip install 'kobot-agent[arena]'" in p.stdout
    p = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; sys.modules['aiohttp'] = None\n"
            "from tools.arena.web.demo import main\nmain(['--web', '127.0.0.1:0'])",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    one_line_exit_2(p, "aiohttp", "kobot-agent[arena]")


def test_a_robot_row_from_its_status_reply() -> None:
    status = {
        "state": "RUNNING",
        "method": "rla",
        "behaviour": "WAIT",
        "epsilon": 0.25,
        "actions": 12,
        "last_reward": -1.0,
        "last_save_ok": False,
        "save_failures": 2,
        "hal": {"mcu_faults": 1},
    }
    row = messages.row_from_status("kobot-03", status, last_seen_s=0.7, link_ok=True, tracked=False)
    assert row == {
        "id": "kobot-03",
        "method": "rla",
        "state": "RUNNING",
        "behaviour": "WAIT",
        "epsilon": 0.25,
        "actions": 12,
        "last_reward": -1.0,
        "last_save_ok": False,
        "faults": 3,
        "last_seen_s": 0.7,
        "link_ok": True,
        "tracked": False,
    }
    never = messages.row_from_status("kobot-04", None, last_seen_s=None, link_ok=False, tracked=None)
    assert never["faults"] is None and never["state"] is None and never["link_ok"] is False
    with pytest.raises(ValueError, match="unknown robot row keys: colour"):
        messages.robot_row("kobot-01", colour="red")
    with pytest.raises(ValueError, match="mode 'live'"):
        messages.scene(
            "live", {"width": 1, "height": 1}, {"x": 0, "y": 0, "radius": 1, "sigma_m": 1, "peak": 1}, [], []
        )
