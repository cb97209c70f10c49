"""A simulated swarm feeding the views: the web view's demo, its tests' feeder and the world server's adapter.

    python -m tools.arena.web.demo [--scenario real-4] [--robots N] [--seed 1] [--speed 10]
        [--rate 10] [--mode run|watch|rehearsal] [--web HOST:PORT] [--allow-remote] [--tui]
        [--screenshot FILE.png --after S]

:class:`SwarmFeeder` steps a :class:`~sim_hal.swarm.Swarm` in its own thread at ``speed`` times
real time and, ``rate`` times a wall second, publishes what a perfect tracker would see (the
true poses, the world's NAS) and each robot's row (method, behaviour state, epsilon, actions,
last reward) in the views' schema (tools/arena/web/messages.py), plus an event per finished
landmark action.  Its ``control`` is the station's stand-in: ``start``/``stop`` a robot (or
all) makes it run its controller or stand still with its motors off, and every call is kept
in ``calls``.  Ground truth is the point here: the station (kobot-arena) sees only tracked
poses, and a world server publishes its truth as ``nas_truth`` beside them.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any, Protocol

from hal.cliutil import Parser, fail
from hal.commands import STOP, MotionCommand
from hal.config import ConfigError
from kobot_agent import __version__
from sim_hal.scenario import PRESETS, Scenario, load_scenario
from sim_hal.swarm import Swarm
from tools.arena.web import messages

PROG = "kobot-web-demo"


class View(Protocol):
    """What a feeder needs of a view (WebView and TerminalView both are one)."""

    def publish_scene(self, scene: dict) -> None: ...
    def publish(self, update: dict) -> None: ...
    def event(self, event: dict) -> None: ...


class SwarmFeeder:
    """A swarm simulation stepped in a thread, publishing to ``views`` ``rate`` times a wall second."""

    def __init__(
        self,
        scenario: Scenario,
        views: Sequence[View] = (),
        *,
        seed: int = 1,
        speed: float = 10.0,
        rate: float = 10.0,
        mode: str = "run",
        names: Sequence[str] | None = None,
    ) -> None:
        if not (math.isfinite(speed) and speed > 0 and math.isfinite(rate) and rate > 0):
            raise ValueError("speed and rate must be positive numbers")
        # the controllers are stepped here (a stopped robot gets STOP): Python stepping, every tick
        scenario = dataclasses.replace(scenario, sim=dataclasses.replace(scenario.sim, kernel="python"))
        n = scenario.robots
        self.scenario = scenario
        self.swarm = Swarm(scenario, seed, external=tuple(range(n)), trace=True)
        self.ids = list(names) if names is not None else [f"kobot-{i + 1:02d}" for i in range(n)]
        if len(self.ids) != n:
            raise ValueError(f"{len(self.ids)} names for {n} robots")
        self.views = list(views)
        self.speed, self.rate, self.mode = speed, rate, mode
        self.running = [True] * n
        self.calls: list[tuple[str, str | None]] = []
        self.updates = 0
        self._seen_rows = [0] * n
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.last: dict[str, Any] | None = None
        #: the steady-state time once a rule (the station's) has found it; sent in every update
        self.t_steady: float | None = None

    # -- messages ----------------------------------------------------------------------------

    def scene(self) -> dict[str, Any]:
        return messages.scene_from_scenario(
            self.scenario,
            self.ids,
            self.mode,
            duration=self.scenario.duration if self.mode == "replay" else None,
            control=self.mode == "run",
            robot_radius=self.scenario.robot.radius,
            title=f"{self.scenario.name} · {self.scenario.controller.method} · simulated",
        )

    def update(self) -> dict[str, Any]:
        """The swarm's state now, as an update message (poses and NAS from ground truth)."""
        sw, w = self.swarm, self.swarm.world
        nas = w.nas()
        poses = [messages.pose(self.ids[i], w.xs[i], w.ys[i], w.ths[i]) for i in range(w.n)]
        rows = []
        for i, (controller, rec) in enumerate(zip(sw.controllers, sw.recorders, strict=True)):
            last = rec.rows[-1] if rec.rows else None
            rows.append(
                messages.robot_row(
                    self.ids[i],
                    method=self.scenario.controller.method,
                    state="RUNNING" if self.running[i] else "STOPPED",
                    behaviour=controller.state.name,
                    epsilon=_number(last.epsilon) if last else None,
                    actions=rec.chosen,
                    last_reward=_number(last.reward) if last else None,
                    faults=0,
                    last_seen_s=0.0,
                    link_ok=True,
                    tracked=True,
                )
            )
        return messages.update(
            sw.t,
            poses,
            nas=nas,
            nas_truth=nas if self.mode == "rehearsal" else None,
            t_steady=self.t_steady,
            cue={"x": w.cue.x, "y": w.cue.y},
            robots=rows,
        )

    def _action_events(self) -> list[dict[str, Any]]:
        """An event per landmark action finished since the last call."""
        out = []
        for i, rec in enumerate(self.swarm.recorders):
            rows = rec.rows or []
            for row in rows[self._seen_rows[i] :]:
                reward = "no reward" if math.isnan(row.reward) else f"reward {row.reward:.2f}"
                text = f"action {row.action} at landmark {row.landmark}: {row.outcome.name.lower()}, {reward}"
                out.append(messages.event(row.t, "action", text, self.ids[i]))
            self._seen_rows[i] = len(rows)
        return sorted(out, key=lambda e: e["t"])

    # -- the station's stand-in ------------------------------------------------------------------

    def control(self, action: str, robot: str | None) -> dict[str, Any]:
        """Start or stop one robot (or all): it runs its controller, or stands still, motors off."""
        with self._lock:
            self.calls.append((action, robot))
            targets = range(len(self.ids)) if robot is None else [self.ids.index(robot)]
            for i in targets:
                self.running[i] = action == "start"
            t = self.swarm.t
        who = robot or "all robots"
        for view in self.views:
            view.event(
                messages.event(t, action if action != "stop-all" else "stop", f"{action}: {who}", robot)
            )
        return {"message": f"{action} {who}: done (simulated)", "running": sum(self.running)}

    # -- stepping ----------------------------------------------------------------------------

    def step_for(self, seconds: float) -> None:
        """Advance the simulation by ``seconds`` simulated seconds (whole ticks)."""
        sw = self.swarm
        end = sw.tick_at(sw.t + seconds)
        frame, controllers, rngs = sw.senses.frame, sw.controllers, sw.rngs
        while sw.ticks < end:
            t = sw.t
            with self._lock:
                running = list(self.running)
            commands: dict[int, MotionCommand] = {}
            for i, on in enumerate(running):
                commands[i] = controllers[i].step(frame(i, t), t, rngs[i]) if on else STOP
            sw.step(commands)

    def publish(self) -> None:
        update = self.update()
        events = self._action_events()
        for view in self.views:
            for e in events:
                view.event(e)
            view.publish(update)
        self.last = update
        self.updates += 1

    def start(self) -> None:
        for view in self.views:
            view.publish_scene(self.scene())
            view.event(
                messages.event(0.0, "start", f"simulated {self.scenario.name}, {len(self.ids)} robots")
            )
        self.publish()
        self._thread = threading.Thread(target=self._run, name="kobot-web-feeder", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        period = 1.0 / self.rate
        next_at = time.monotonic()
        while not self._stop.is_set():
            next_at += period
            self.step_for(self.speed * period)
            self.publish()
            delay = next_at - time.monotonic()
            if delay < -period:  # fell behind (a loaded machine): no catching up in a burst
                next_at = time.monotonic()
            self._stop.wait(max(0.0, delay))

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)

    def __enter__(self) -> SwarmFeeder:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _number(value: float) -> float | None:
    return value if math.isfinite(value) else None


# -- the command line --------------------------------------------------------------------------


def build_parser() -> Parser:
    from tools.arena.web.cli import add_view_options

    p = Parser(prog=PROG, description="Watch a simulated swarm in the live views.", version=__version__)
    p.add_argument("--scenario", default="real-4", help=f"preset ({', '.join(PRESETS)}) or a YAML file")
    p.add_argument("--robots", type=int, help="robots (default: the scenario's)")
    p.add_argument("--method", help="aggregation method (default: the scenario's)")
    p.add_argument("--seed", type=int, default=1, help="the simulation's seed")
    p.add_argument("--speed", type=float, default=10.0, help="simulated seconds per wall second")
    p.add_argument("--rate", type=float, default=10.0, help="updates per wall second")
    p.add_argument("--mode", choices=("run", "watch", "rehearsal"), default="run", help="what the page shows")
    p.add_argument("--screenshot", metavar="FILE.png", help="save the page (headless Chromium) and exit")
    p.add_argument("--after", type=float, default=20.0, help="wall seconds to run before --screenshot")
    add_view_options(p)
    return p


def main(argv: list[str] | None = None) -> int:
    from tools.arena.web.cli import open_views

    args = build_parser().parse_args(argv)
    overrides = [
        (k, v) for k, v in (("robots", args.robots), ("controller.method", args.method)) if v is not None
    ]
    try:
        scenario = load_scenario(args.scenario, overrides)
    except (ConfigError, OSError) as exc:
        fail(str(exc), PROG)
    if args.screenshot and not args.web:
        args.web = "127.0.0.1:0"
    feeder: SwarmFeeder | None = None
    views = open_views(args, PROG, control=lambda a, r: feeder.control(a, r) if feeder else {})
    try:
        feeder = SwarmFeeder(
            scenario, views, seed=args.seed, speed=args.speed, rate=args.rate, mode=args.mode
        )
    except ValueError as exc:
        fail(str(exc), PROG)
    try:
        feeder.start()
        if args.screenshot:
            time.sleep(args.after)
            screenshot(views[0], args.screenshot)
        else:
            while True:
                time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        feeder.close()
        for view in views:
            view.close()
    return 0


def screenshot(view: Any, path: str, width: int = 1440, height: int = 1000) -> None:
    """Open the operator page in headless Chromium and save a PNG of it (2x: sharp in docs)."""
    from tools.arena.web.browser import Browser, unavailable

    problem = unavailable()
    if problem:
        fail(f"--screenshot: {problem}", PROG)
    with Browser(width, height, scale=2.0) as b:
        b.driver.get(f"{view.viewer_url}#token={view.token}")
        time.sleep(3.0)
        b.driver.execute_script("document.querySelector('.foot').hidden = true")  # its counters
        height = b.driver.execute_script("return document.documentElement.scrollHeight")
        b.driver.set_window_size(width, height + 120)  # window chrome: the page's height fits
        time.sleep(1.0)
        b.driver.save_screenshot(path)
    print(f"{PROG}: wrote {path}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
