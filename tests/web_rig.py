"""Helpers for the web view's tests: WebSocket viewers, plain HTTP requests, a stalled viewer, a browser.

Everything talks to 127.0.0.1 on ephemeral ports and every wait is bounded.
"""

from __future__ import annotations

import asyncio
import base64
import json
import os
import socket
import threading
import urllib.error
import urllib.request
from collections.abc import Callable
from typing import Any

import pytest
from helpers import wait_until


class WsViewer:
    """A read-only viewer (aiohttp's client, in its own thread): every message it gets, parsed."""

    def __init__(self, url: str, origin: str | None = None) -> None:
        self.url = url.replace("http://", "ws://").split("#")[0].rstrip("/") + "/ws"
        self.origin = origin
        self.messages: list[dict[str, Any]] = []
        self.status: int | None = None
        self.closed = threading.Event()
        self._loop = asyncio.new_event_loop()
        self._ws: Any = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        self._ready.wait(10.0)

    def _run(self) -> None:
        self._loop.run_until_complete(self._main())

    async def _main(self) -> None:
        import aiohttp

        headers = {"Origin": self.origin} if self.origin else {}
        async with aiohttp.ClientSession() as session:
            try:
                async with session.ws_connect(
                    self.url, headers=headers, timeout=aiohttp.ClientWSTimeout(10)
                ) as ws:
                    self.status = 101
                    self._ws = ws
                    self._ready.set()
                    async for msg in ws:
                        if msg.type == aiohttp.WSMsgType.TEXT:
                            self.messages.append(json.loads(msg.data))
            except aiohttp.WSServerHandshakeError as exc:
                self.status = exc.status
            finally:
                self._ready.set()
                self.closed.set()

    def of(self, kind: str) -> list[dict[str, Any]]:
        return [m for m in list(self.messages) if m.get("type") == kind]

    def wait_for(self, predicate: Callable[[dict[str, Any]], bool], timeout: float = 5.0) -> dict | None:
        """The first message (so far or within ``timeout``) that satisfies ``predicate``."""
        return wait_until(lambda: next((m for m in list(self.messages) if predicate(m)), None), timeout)

    def send(self, msg: dict[str, Any]) -> None:
        asyncio.run_coroutine_threadsafe(self._ws.send_str(json.dumps(msg)), self._loop).result(5.0)

    def close(self) -> None:
        if self._ws is not None and not self.closed.is_set():
            asyncio.run_coroutine_threadsafe(self._ws.close(), self._loop).result(5.0)
        self._thread.join(5.0)


def http(
    method: str,
    url: str,
    *,
    headers: dict[str, str] | None = None,
    body: Any = None,
    raw: bytes | None = None,
) -> tuple[int, dict[str, Any] | str]:
    """(status, parsed JSON or text) of one request; an HTTP error status is returned, not raised."""
    data = raw if raw is not None else (json.dumps(body).encode() if body is not None else None)
    req = urllib.request.Request(url, data=data, method=method, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            status, text = r.status, r.read().decode()
    except urllib.error.HTTPError as exc:
        status, text = exc.code, exc.read().decode()
    try:
        return status, json.loads(text)
    except ValueError:
        return status, text


def stalled_viewer(port: int) -> socket.socket:
    """A viewer that completes the WebSocket handshake and then never reads (tiny receive buffer)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.settimeout(5.0)
    s.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        head += s.recv(1)
    assert head.startswith(b"HTTP/1.1 101"), head
    return s


def require_browser() -> None:
    """Skip (or, with KOBOT_REQUIRE_BROWSER=1 as .ci/run sets, fail) when no browser can be driven."""
    from tools.arena.web.browser import unavailable

    problem = unavailable()
    if problem is None:
        return
    if os.environ.get("KOBOT_REQUIRE_BROWSER") == "1":
        pytest.fail(f"no headless browser here, and KOBOT_REQUIRE_BROWSER=1: {problem}")
    pytest.skip(f"no headless browser here: {problem}")
