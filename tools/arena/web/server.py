"""``WebView``: the live page's server, in its own thread with its own asyncio loop (aiohttp).

The station's thread calls :meth:`WebView.publish` (and ``publish_scene``, ``event``): each call
appends to a bounded deque (atomic: no lock is shared with the server's thread) and, at most
once per batch, schedules the loop; it never waits for a viewer and costs the same with 0 or
100 of them.  On the loop, updates are encoded once,
at most ``max_rate`` times a second (older ones are coalesced: a page shows the newest), and
handed to every viewer's bounded queue; a viewer whose queue is full loses its oldest frame
(``updates_dropped``), a viewer that takes longer than ``SEND_TIMEOUT_S`` to accept one is
disconnected.  Each viewer has its own sending task, so a slow viewer slows only itself.

Endpoints (docs/arena.md, "Endpoints"): ``GET /`` the page, ``GET /static/NAME`` its assets (package
data), ``GET /ws`` the message stream (read-only, no token), ``POST /api/operator`` and
``POST /api/control`` (token and origin checked by tools/arena/web/guard.py).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import mimetypes
import secrets
import socket
import sys
import threading
from collections import deque
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from importlib import resources
from typing import Any

from tools.arena.web.guard import TOKEN_HEADER, Guard, is_loopback, is_wildcard, url_host
from tools.arena.web.messages import ACTIONS, encode, now_ms

try:
    from aiohttp import WSMsgType, web
except ImportError as exc:  # pragma: no cover - exercised by a machine without the extra
    raise ImportError(
        "aiohttp (aiohttp) is not installed (the web view needs it): pip install 'kobot-agent[arena]'"
    ) from exc

log = logging.getLogger("kobot.arena.web")

#: a viewer that has not taken a frame for this long is gone (its connection is dropped)
SEND_TIMEOUT_S = 10.0
#: events kept for a viewer that connects late, and queued per viewer
EVENT_HISTORY = 200
#: NAS points kept for a late viewer's chart (halved, every other point, when full)
HISTORY_POINTS = 4000
#: the largest request body or viewer message accepted (bytes)
MAX_REQUEST = 16 * 1024
_HEADERS = {
    "Cache-Control": "no-store",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Content-Security-Policy": (
        "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
        "connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
    ),
}

Control = Callable[[str, str | None], dict]
Seek = Callable[[float], dict]


class _Viewer:
    """One connected page: its socket, its bounded queues and what it has lost."""

    __slots__ = (
        "events",
        "scene",
        "seek_busy",
        "seek_t",
        "sending_since",
        "transport",
        "updates",
        "wake",
        "ws",
    )

    def __init__(self, ws: web.WebSocketResponse, transport: Any, frames: int) -> None:
        self.ws = ws
        self.transport = transport
        self.updates: deque[str] = deque(maxlen=frames)
        self.events: deque[str] = deque(maxlen=EVENT_HISTORY)
        self.scene: str | None = None
        self.wake = asyncio.Event()
        self.seek_t: float | None = None
        self.seek_busy = False
        #: when the frame being sent now was handed to the socket (loop time), None when idle
        self.sending_since: float | None = None


class WebView:
    """The live web view: ``start()``, then feed it with ``publish_scene``, ``publish`` and ``event``.

    ``control(action, robot)`` (action in ``start``, ``stop``, ``stop-all``; robot an id or
    None) is called for an operator's request, in a worker thread, one at a time; without it
    the page is read-only.  ``token`` defaults to a fresh ``secrets.token_urlsafe(32)``.
    ``host`` must be a loopback address unless ``allow_remote``.  ``origins`` adds origins
    (``http://NAME:PORT``) that may steer besides this server's own, for a reverse proxy.
    ``max_rate`` caps the updates a viewer gets a second; ``send_timeout`` is how long a viewer
    may take to accept one frame before it is disconnected.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        allow_remote: bool = False,
        control: Control | None = None,
        token: str | None = None,
        queue_frames: int = 8,
        max_rate: float = 20.0,
        origins: Iterable[str] = (),
        send_timeout: float = SEND_TIMEOUT_S,
    ) -> None:
        if not is_loopback(host) and not allow_remote:
            raise ValueError(
                f"web view address {host}: not a loopback address; serving other machines needs "
                "allow_remote (the tools' explicit flag)"
            )
        if not 0 <= port <= 65535:
            raise ValueError(f"web view port {port}: expected 0..65535")
        if queue_frames < 1:
            raise ValueError(f"queue_frames {queue_frames}: expected >= 1")
        if not (math.isfinite(max_rate) and max_rate > 0):
            raise ValueError(f"max_rate {max_rate}: expected a positive number of updates a second")
        if token is not None and len(token) < 16:
            raise ValueError("token: expected at least 16 characters")
        self.host, self.port = host, port
        self.allow_remote = allow_remote
        self.token = token or secrets.token_urlsafe(32)
        self._control = control
        self._frames = queue_frames
        self._period = 1.0 / max_rate
        self._send_timeout = send_timeout
        self._extra_origins = tuple(origins)
        self._seek: Seek | None = None
        self.guard: Guard | None = None
        self._assets = _load_assets()
        # shared with the publishing threads without a lock: deques (append and popleft are atomic)
        # and a flag that only ever makes a drain redundant, never missed (see _drain)
        self._inbox: deque[dict[str, Any]] = deque(maxlen=queue_frames)
        self._inbox_events: deque[dict[str, Any]] = deque(maxlen=EVENT_HISTORY)
        self._inbox_scene: deque[dict[str, Any]] = deque(maxlen=1)
        self._scheduled = False
        # the loop's own
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stopped: asyncio.Event | None = None
        self._viewers: set[_Viewer] = set()
        self._tasks: set[asyncio.Future[None]] = set()
        self._scene_text: str | None = None
        self._robots: frozenset[str] | None = None
        self._latest: str | None = None
        self._events: deque[str] = deque(maxlen=EVENT_HISTORY)
        self._history: dict[str, list[float | None]] = _empty_history()
        self._history_step = 0.0
        self._t_steady: float | None = None
        self._next_fanout = 0.0
        self._workers = ThreadPoolExecutor(max_workers=1, thread_name_prefix="kobot-web-control")
        self._seekers = ThreadPoolExecutor(max_workers=1, thread_name_prefix="kobot-web-seek")
        self._stats: dict[str, int] = dict.fromkeys(
            (
                "viewers_total",
                "updates_published",
                "updates_sent",
                "updates_dropped",
                "updates_coalesced",
                "events",
                "control_accepted",
                "control_refused",
                "control_failed",
                "messages_cleaned",
                "viewer_messages_ignored",
                "seeks",
                "send_timeouts",
            ),
            0,
        )
        #: the web server thread's id (for a benchmark that reads its CPU time)
        self.native_id: int | None = None

    # -- the station's side (any thread) ---------------------------------------------------

    def start(self) -> str:
        """Listen (errors raise OSError here, in the caller), serve in a thread; the operator URL.

        The URL carries the token in its fragment (``#token=...``), which a browser never sends
        to a server: print it for the operator, as Jupyter does.
        """
        if self._thread is not None:
            raise RuntimeError("the web view is already started")
        sock = _listen(self.host, self.port)
        self.port = sock.getsockname()[1]
        self.guard = Guard(self.token, self.host, self.port, self._extra_origins)
        if not is_loopback(self.host):
            print(
                f"warning: the web view listens on {self.host}:{self.port}, reachable from other "
                "machines: anyone there can watch; whoever has the operator URL can steer",
                file=sys.stderr,
            )
        ready = threading.Event()
        failed: list[BaseException] = []
        self._thread = threading.Thread(
            target=self._serve, args=(sock, ready, failed), name="kobot-web", daemon=True
        )
        self._thread.start()
        ready.wait(30.0)
        if failed:
            raise OSError(f"the web view could not start: {failed[0]}")
        return f"{self.viewer_url}#token={self.token}"

    @property
    def viewer_url(self) -> str:
        """The read-only URL (no token)."""
        shown = socket.gethostname() if is_wildcard(self.host) else url_host(self.host)
        return f"http://{shown}:{self.port}/"

    def publish_scene(self, scene: dict) -> None:
        """The static world; sent to every viewer now and to each one that connects later."""
        self._inbox_scene.append(scene)
        self._schedule()

    def publish(self, update: dict) -> None:
        """An update (stamped with ``sent`` = now, ms since the epoch, unless it has one); never blocks."""
        if "sent" not in update:
            update = {**update, "sent": now_ms()}
        self._stats["updates_published"] += 1
        if len(self._inbox) == self._frames:  # the oldest unsent one is superseded
            self._stats["updates_coalesced"] += 1
        self._inbox.append(update)
        self._schedule()

    def event(self, event: dict) -> None:
        """An event-log line; kept (the last 200) for viewers that connect later."""
        self._inbox_events.append(event)
        self._schedule()

    def set_replay(self, seek: Callable[[float], dict]) -> None:
        """Replay mode: the slider asks for a time t, ``seek(t)`` (in a worker thread) gives its update."""
        self._seek = seek

    def stats(self) -> dict[str, int]:
        """Counters: viewers, updates dropped for slow viewers, controls accepted and refused, ..."""
        out = dict(self._stats)
        out["viewers"] = len(self._viewers)
        if self.guard is not None:
            out.update({f"refused_{k}": v for k, v in self.guard.refused.items()})
        return out

    def close(self) -> None:
        """Disconnect every viewer and stop the server thread (idempotent)."""
        loop, thread = self._loop, self._thread
        if loop is not None and self._stopped is not None and thread is not None and thread.is_alive():
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self._stopped.set)
            thread.join(10.0)
        self._workers.shutdown(wait=False, cancel_futures=True)
        self._seekers.shutdown(wait=False, cancel_futures=True)

    def __enter__(self) -> WebView:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _schedule(self) -> None:
        """Wake the loop once per batch of calls (O(1), never waits).

        Two threads may both see the flag down and both wake it: a drain with nothing to do.
        """
        loop = self._loop
        if self._scheduled or loop is None:
            return
        self._scheduled = True
        with contextlib.suppress(RuntimeError):  # closed: the view is gone, publishing is a no-op
            loop.call_soon_threadsafe(self._drain)

    # -- the loop --------------------------------------------------------------------------

    def _serve(self, sock: socket.socket, ready: threading.Event, failed: list[BaseException]) -> None:
        self.native_id = threading.get_native_id()
        loop = asyncio.new_event_loop()
        try:
            loop.run_until_complete(self._main(sock, ready))
        except BaseException as exc:
            if not ready.is_set():
                failed.append(exc)
            else:
                log.error("web view: the server stopped: %s", exc)
        finally:
            ready.set()
            loop.close()

    async def _main(self, sock: socket.socket, ready: threading.Event) -> None:
        app = web.Application(client_max_size=MAX_REQUEST)
        app.router.add_get("/", self._index)
        app.router.add_get("/static/{name}", self._static)
        app.router.add_get("/ws", self._ws)
        app.router.add_post("/api/operator", self._operator)
        app.router.add_post("/api/control", self._control_request)
        runner = web.AppRunner(app, access_log=None, handle_signals=False, shutdown_timeout=1.0)
        await runner.setup()
        site = web.SockSite(runner, sock)
        await site.start()
        self._stopped = asyncio.Event()
        self._scheduled = True  # before the loop is visible: publishers leave the first drain to us
        self._loop = asyncio.get_running_loop()
        self._loop.call_soon(self._drain)  # whatever was published before start
        watchdog = asyncio.ensure_future(self._watch_senders())
        ready.set()
        try:
            await self._stopped.wait()
        finally:
            watchdog.cancel()
            for viewer in list(self._viewers):
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(viewer.ws.close(code=1001, message=b"server closing"), 1.0)
            await runner.cleanup()

    def _drain(self) -> None:
        """Hand what was published to the viewers: the scene, events, the newest update."""
        loop = asyncio.get_running_loop()
        now = loop.time()
        wait = self._next_fanout - now if self._inbox else 0.0
        if wait > 0:  # the updates wait for their turn (max_rate); the flag stays up till then
            loop.call_later(wait, self._drain)
        else:
            # the flag goes down BEFORE the queues are emptied: whatever is published from now on
            # either is taken below or schedules another drain; nothing is left behind
            self._scheduled = False
        scene = None
        while self._inbox_scene:
            scene = self._inbox_scene.popleft()
        events = []
        while self._inbox_events:
            events.append(self._inbox_events.popleft())
        updates: list[dict[str, Any]] = []
        while wait <= 0 and self._inbox:
            updates.append(self._inbox.popleft())
        if scene is not None:
            self._set_scene(scene)
        for e in events:
            text = self._encode(e)
            self._events.append(text)
            self._stats["events"] += 1
            for v in self._viewers:
                v.events.append(text)
        if updates:
            self._next_fanout = now + self._period
            self._stats["updates_coalesced"] += len(updates) - 1
            for u in updates:
                self._record(u)
            text = self._encode(updates[-1])
            self._latest = text
            for v in self._viewers:
                if len(v.updates) == v.updates.maxlen:
                    self._stats["updates_dropped"] += 1
                v.updates.append(text)
        if scene is not None or events or updates:
            for v in self._viewers:
                v.wake.set()

    def _set_scene(self, scene: dict[str, Any]) -> None:
        text = self._encode(scene)
        self._scene_text = text
        robots = scene.get("robots")
        self._robots = frozenset(map(str, robots)) if isinstance(robots, list) else None
        series = scene.get("series")
        self._history = _empty_history()
        self._history_step = 0.0
        if isinstance(series, dict):  # a replay's whole series: the page draws it, no history
            self._history_step = math.inf
        for v in self._viewers:
            v.scene = text

    def _record(self, u: dict[str, Any]) -> None:
        """Keep the NAS series for late viewers: a point at least every ``_history_step`` s."""
        t = u.get("t")
        if not isinstance(t, int | float) or not math.isfinite(t) or self._history_step == math.inf:
            return
        h = self._history
        ts = h["t"]
        if ts and t < ts[-1]:  # time went back: a new run
            self._history = h = _empty_history()
            self._history_step = 0.0
            ts = h["t"]
        if isinstance(u.get("t_steady"), int | float):
            self._t_steady = u["t_steady"]
        if ts and t - ts[-1] < self._history_step:
            return
        for key in ("nas", "nas_truth", "nas_self"):
            value = u.get(key)
            h[key].append(value if isinstance(value, int | float) and math.isfinite(value) else None)
        ts.append(float(t))
        if len(ts) >= HISTORY_POINTS:
            for key in h:
                h[key] = h[key][::2]
            self._history_step = 2 * max(self._history_step, (ts[-1] - ts[0]) / HISTORY_POINTS)

    def _encode(self, msg: dict[str, Any]) -> str:
        text, cleaned = encode(msg)
        if cleaned:
            self._stats["messages_cleaned"] += 1
            if self._stats["messages_cleaned"] == 1:
                log.warning(
                    "web view: a %s message held values that are not JSON numbers (NaN, inf or "
                    "numpy types): sent as null/plain; further ones counted (stats messages_cleaned)",
                    msg.get("type"),
                )
        return text

    # -- endpoints -------------------------------------------------------------------------

    async def _index(self, request: web.Request) -> web.Response:
        body, ctype = self._assets["index.html"]
        return web.Response(body=body, content_type=ctype, charset="utf-8", headers=_HEADERS)

    async def _static(self, request: web.Request) -> web.Response:
        asset = self._assets.get(request.match_info["name"])
        if asset is None:
            raise web.HTTPNotFound()
        body, ctype = asset
        return web.Response(body=body, content_type=ctype, headers=_HEADERS)

    async def _ws(self, request: web.Request) -> web.StreamResponse:
        assert self.guard is not None
        if not self.guard.origin_ok(request.headers.get("Origin")):
            self.guard.refuse("viewer-bad-origin", "viewer connection")
            raise web.HTTPForbidden(text="another origin\n")
        ws = web.WebSocketResponse(heartbeat=20.0, compress=False, max_msg_size=MAX_REQUEST)
        await ws.prepare(request)
        viewer = _Viewer(ws, request.transport, self._frames)
        viewer.scene = self._scene_text
        viewer.events.extend(self._events)
        viewer.events.append(self._history_message())
        if self._latest is not None:
            viewer.updates.append(self._latest)
        self._viewers.add(viewer)
        self._stats["viewers_total"] += 1
        viewer.wake.set()
        sender = asyncio.ensure_future(self._send_loop(viewer))
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    self._viewer_message(viewer, msg.data)
                else:
                    self._stats["viewer_messages_ignored"] += 1
        finally:
            self._viewers.discard(viewer)
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await sender
        return ws

    def _history_message(self) -> str:
        return json.dumps(
            {"type": "history", **self._history, "t_steady": self._t_steady}, separators=(",", ":")
        )

    async def _send_loop(self, v: _Viewer) -> None:
        """Send a viewer its scene, events and updates (oldest first); ``_watch_senders`` times it."""
        ws = v.ws
        loop = asyncio.get_running_loop()
        try:
            while not ws.closed:
                await v.wake.wait()
                v.wake.clear()
                while True:
                    if v.scene is not None:
                        text, v.scene = v.scene, None
                    elif v.events:
                        text = v.events.popleft()
                    elif v.updates:
                        text = v.updates.popleft()
                        self._stats["updates_sent"] += 1
                    else:
                        break
                    v.sending_since = loop.time()
                    await ws.send_str(text)  # returns at once unless the socket's buffer is full
                    v.sending_since = None
        except (ConnectionError, RuntimeError):
            pass  # the viewer went away (or was cut off); its handler removes it

    async def _watch_senders(self) -> None:
        """Cut off a viewer whose frame has waited ``send_timeout`` s for its socket (one timer for all).

        A timeout per send (asyncio.wait_for) would cost a task per frame and viewer; this costs
        one pass over the viewers a few times a second.
        """
        loop = asyncio.get_running_loop()
        every = min(1.0, self._send_timeout / 4)
        while True:
            await asyncio.sleep(every)
            now = loop.time()
            for v in list(self._viewers):
                since = v.sending_since
                if since is None or now - since < self._send_timeout:
                    continue
                v.sending_since = None
                self._stats["send_timeouts"] += 1
                if self._stats["send_timeouts"] == 1:
                    log.warning(
                        "web view: a viewer took no frame for %.1f s: disconnected (further ones "
                        "counted, stats send_timeouts)",
                        self._send_timeout,
                    )
                if v.transport is not None:
                    v.transport.abort()

    def _viewer_message(self, v: _Viewer, data: str) -> None:
        """A page's message: only ``{"type": "seek", "t": T}`` (replay mode) means anything."""
        try:
            msg = json.loads(data)
            t = float(msg["t"]) if msg.get("type") == "seek" else math.nan
        except (ValueError, TypeError, KeyError, AttributeError):
            t = math.nan
        if self._seek is None or not math.isfinite(t):
            self._stats["viewer_messages_ignored"] += 1
            return
        v.seek_t = t  # only the newest position matters while a seek runs
        if not v.seek_busy:
            v.seek_busy = True
            task = asyncio.ensure_future(self._seek_for(v))
            self._tasks.add(task)  # the loop keeps only a weak reference to a task
            task.add_done_callback(self._tasks.discard)

    async def _seek_for(self, v: _Viewer) -> None:
        loop = asyncio.get_running_loop()
        try:
            while v.seek_t is not None and self._seek is not None:
                t, v.seek_t = v.seek_t, None
                self._stats["seeks"] += 1
                try:
                    update = await loop.run_in_executor(self._seekers, self._seek, t)
                except Exception as exc:
                    log.error("web view: seek to t=%.1f failed: %s", t, exc)
                    update = {"type": "event", "t": t, "kind": "replay", "robot": None, "message": str(exc)}
                v.updates.append(self._encode({**update, "sent": now_ms()}))
                v.wake.set()
        finally:
            v.seek_busy = False

    async def _authorised(self, request: web.Request) -> str | None:
        """None if the request may steer, else the refusal kind (counted, logged once)."""
        assert self.guard is not None
        kind = self.guard.check(request.headers.get("Origin"), request.headers.get(TOKEN_HEADER))
        if kind is not None:
            self.guard.refuse(kind)
            self._stats["control_refused"] += 1
        return kind

    async def _operator(self, request: web.Request) -> web.Response:
        """The page asks whether its token is good (so that it enables its buttons)."""
        kind = await self._authorised(request)
        if kind is not None:
            return _refusal(kind)
        return web.json_response({"operator": True, "control": self._control is not None})

    async def _control_request(self, request: web.Request) -> web.Response:
        kind = await self._authorised(request)
        if kind is None and self._control is None:
            kind = "no-control"
        if kind is None:
            action, robot, problem = await self._read_control(request)
            if problem:
                assert self.guard is not None
                self.guard.refuse("bad-request")
                self._stats["control_refused"] += 1
                return web.json_response({"ok": False, "error": problem}, status=400)
        elif kind == "no-control":
            assert self.guard is not None
            self.guard.refuse(kind)
            self._stats["control_refused"] += 1
        if kind is not None:
            return _refusal(kind)
        assert self._control is not None
        who = robot or "all robots"
        self.event(
            {"type": "event", "t": None, "kind": "operator", "robot": robot, "message": f"{action}: {who}"}
        )
        loop = asyncio.get_running_loop()
        try:
            result = await loop.run_in_executor(self._workers, self._control, action, robot)
        except Exception as exc:
            self._stats["control_failed"] += 1
            log.error("web view: control %s %s failed: %s", action, who, exc)
            return web.json_response({"ok": False, "error": str(exc)}, status=500)
        self._stats["control_accepted"] += 1
        text, _ = encode({"ok": True, "action": action, "robot": robot, "result": result})
        return web.Response(text=text, content_type="application/json")

    async def _read_control(self, request: web.Request) -> tuple[str, str | None, str]:
        """(action, robot, problem): problem is "" for a valid body."""
        try:
            body = await request.json()
        except (ValueError, UnicodeDecodeError, web.HTTPException):
            return "", None, "the body is not JSON"
        if not isinstance(body, dict):
            return "", None, "the body is not a JSON object"
        action, robot = body.get("action"), body.get("robot")
        if action not in ACTIONS:
            return "", None, f"action {action!r}: expected one of {', '.join(ACTIONS)}"
        if robot is not None and not isinstance(robot, str):
            return "", None, "robot: expected a robot id or null"
        if action == "stop-all" and robot is not None:
            return "", None, "stop-all takes no robot"
        if robot is not None and self._robots is not None and robot not in self._robots:
            return "", None, f"robot {robot!r} is not in this experiment"
        return action, robot, ""


def _refusal(kind: str) -> web.Response:
    return web.json_response({"ok": False, "error": f"refused: {kind}"}, status=403)


def _empty_history() -> dict[str, list[float | None]]:
    return {"t": [], "nas": [], "nas_truth": [], "nas_self": []}


def _listen(host: str, port: int) -> socket.socket:
    """A listening TCP socket on (host, port); OSError with a one-line reason if it cannot be."""
    bind_host = host.strip("[]")
    family = socket.AF_INET6 if ":" in bind_host else socket.AF_INET
    if bind_host == "localhost":
        bind_host = "127.0.0.1"
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((bind_host or "0.0.0.0", port))
        sock.listen(128)
    except OSError as exc:
        sock.close()
        raise OSError(
            f"the web view cannot listen on {url_host(host)}:{port}: {exc.strerror or exc}"
        ) from None
    sock.setblocking(False)
    return sock


def _load_assets() -> dict[str, tuple[bytes, str]]:
    """The page's files (package data), read once: name -> (bytes, content type)."""
    folder = resources.files("tools.arena.web").joinpath("static")
    assets = {}
    for entry in folder.iterdir():
        if entry.is_file() and not entry.name.startswith("."):
            ctype = mimetypes.guess_type(entry.name)[0] or "application/octet-stream"
            assets[entry.name] = (entry.read_bytes(), ctype)
    if "index.html" not in assets:
        raise FileNotFoundError("the web view's page (tools/arena/web/static/index.html) is not installed")
    return assets
