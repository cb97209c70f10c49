"""The world server: one simulated arena with N robot slots that robot processes join.

The arena is a :class:`~sim_hal.swarm.Swarm` (the same World, Senses and stepping as
``kobot-sim``) whose joined slots are its external robots: every tick the server senses each
joined robot's frame, sends it, and steps the swarm with the commands that came back.
Unjoined slots are idle (no body in the world) or, with ``peers``, plain simulated peers
running the scenario's method inside the swarm.  Stepping (docs/world-protocol.md#stepping):

- ``lockstep``: a tick is stepped once every connected robot has answered its frame (and, at a
  finite ``speed``, not before its wall-clock time): reproducible for a seed and a join order;
- ``realtime``: tick k is stepped at wall time start + (k + 1) dt / speed with whatever each
  robot sent last; a robot that has not answered this tick's frame keeps its last command and
  counts a late command.

The first tick waits until ``agents`` robots have joined.  A robot whose connection drops stops
in place and the world goes on; one that joins again with its id gets its slot back.  One
thread, one ``select`` loop; :meth:`WorldServer.request_stop` (signal-safe) ends the run.
"""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import math
import os
import select
import socket
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from hal.commands import STOP, MotionCommand
from hal.config import to_dict
from kobot_agent import __version__
from kobot_agent.config import ROBOT_ID
from sim_hal.recorder import mean_reward
from sim_hal.scenario import Scenario
from sim_hal.serve import wire
from sim_hal.serve.client import HEARTBEAT_S
from sim_hal.serve.connection import Connection
from sim_hal.serve.slots import OBSERVER, Slot, TickView, check_join
from sim_hal.swarm import Swarm

log = logging.getLogger("kobot_sim.serve")

STEPPINGS = ("lockstep", "realtime")
#: a connection that has not joined within this long is closed (s)
JOIN_TIMEOUT_S = 5.0
#: at most this many connections beyond the slots (joins in progress, refusals)
SPARE_CONNECTIONS = 16
#: in lock-step, a wait for robots longer than this is logged (once per tick)
SLOW_WAIT_S = 10.0
#: at most this many observers (joins of kind observer: the truth stream) at once
MAX_OBSERVERS = 8


class WorldServer:
    """One arena, N slots; :meth:`serve` runs it to the end and returns the summary."""

    def __init__(
        self,
        scenario: Scenario,
        seed: int,
        *,
        stepping: str = "lockstep",
        speed: float | None = None,
        duration: float | None = None,
        peers: bool = False,
        agents: int | None = None,
        ids: Sequence[str] = (),
        listen: tuple[str, int] = ("127.0.0.1", 0),
        allow_remote: bool = False,
        trace: bool = False,
        mocap: Any = None,
        events: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        """Bad arguments raise ValueError with one line (the CLI's exit 2)."""
        n = scenario.robots
        if stepping not in STEPPINGS:
            raise ValueError(f"stepping {stepping!r}: expected one of {', '.join(STEPPINGS)}")
        if stepping == "realtime" and speed is None:
            raise ValueError("realtime stepping needs a finite --speed (max is for lock-step)")
        if speed is not None and not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed {speed!r}: expected a positive number")
        agents = (0 if peers else n) if agents is None else agents
        if not 0 <= agents <= n:
            raise ValueError(f"agents {agents}: expected 0..{n} (the robots in the arena)")
        bad = [i for i in ids if not ROBOT_ID.fullmatch(i)]
        if bad or len(set(ids)) != len(ids) or len(ids) > n:
            raise ValueError(f"ids {list(ids)}: expected at most {n} distinct robot ids")
        host, port = listen
        if not allow_remote and not _loopback(host):
            raise ValueError(
                f"listen address {host}: not loopback; --allow-remote lets robots elsewhere join"
            )
        self.scenario = scenario
        self.seed = seed
        self.stepping = stepping
        self.speed = speed
        self.period = scenario.dt / speed if speed is not None else 0.0
        self.agents = agents
        self.ids = tuple(ids)
        self.swarm = Swarm(scenario, seed, external=() if peers else tuple(range(n)), trace=trace)
        self.end = self.swarm.tick_at(duration) if duration is not None else None
        self.slots = [Slot(i, "peer" if peers else "idle") for i in range(n)]
        self.by_id: dict[str, Slot] = {}
        self.conns: list[Connection] = []
        self.mocap = mocap
        self.events = events
        self.observers: list[Callable[[TickView], None]] = []
        #: the connections that joined as observers (WORLD messages every tick, through the hook)
        self.watchers: list[Connection] = []
        self.observer_joins = 0
        #: one row per NAS sample: (t, nas, in_world, connected, late_commands, overruns, wall_s)
        self.series: list[tuple[float, float, int, int, int, int, float]] = []
        self.started = False
        self.end_reason: str | None = None
        self.late = self.overruns = self.joins = self.leaves = 0
        self.refused: dict[str, int] = {}
        self.nonfinite_commands = 0
        self.max_lag_s = 0.0
        #: the slot numbers whose robot was still connected when the run ended
        self.connected_at_end: list[int] = []
        self._t0 = self._wall0 = self._started_wall = 0.0
        self._stop_reason: str | None = None
        self._wake_r, self._wake_w = os.pipe()
        for fd in (self._wake_r, self._wake_w):
            os.set_blocking(fd, False)
        self._rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0, 1)))
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise ValueError(f"cannot listen on {host}:{port} ({exc.strerror or exc})") from None
        self.sock.listen(64)
        self.sock.setblocking(False)
        if not _loopback(host):
            log.warning("listening on %s, beyond this machine (--allow-remote): anyone there may join", host)

    # -- the public face ----------------------------------------------------------------------

    @property
    def url(self) -> str:
        host, port = self.sock.getsockname()[:2]
        return f"tcp://[{host}]:{port}" if ":" in host else f"tcp://{host}:{port}"

    def request_stop(self, reason: str) -> None:
        """End the run at the next chance (signal-safe): the robots get a BYE, outputs are written."""
        if self._stop_reason is None:
            self._stop_reason = reason
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"\0")

    def serve(self) -> dict[str, Any]:
        """Wait for the agents, run to the end (duration or a stop request), return the summary."""
        try:
            while self._stop_reason is None and self._joined() < self.agents:
                self._pump(HEARTBEAT_S)
            if self._stop_reason is None:
                self._start()
            while self._stop_reason is None and (self.end is None or self.swarm.ticks < self.end):
                self._tick()
            self.end_reason = self._stop_reason or "end of run"
            self._finish()
        finally:
            self.close()
        return self.summary()

    def close(self) -> None:
        for conn in self.conns:
            conn.close()
        self.conns.clear()
        with contextlib.suppress(OSError):
            self.sock.close()
        if self.mocap is not None:
            self.mocap.close()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._wake_r = self._wake_w = -1

    # -- the run --------------------------------------------------------------------------------

    def _start(self) -> None:
        world = self.swarm.world
        for slot in self.slots:
            if slot.kind == "idle":
                world.remove(slot.index)
        if world.absent:
            self.swarm.kernel = None  # the compiled kernel knows no absent bodies
        self.started = True
        self._t0 = self._started_wall = time.monotonic()
        self._event("started", t=self.swarm.t)
        log.info("the run starts: %d of %d slots joined (%s)", self._joined(), len(self.slots), self.stepping)

    def _tick(self) -> None:
        swarm = self.swarm
        k = swarm.ticks
        swarm.begin_tick()
        self._observe(k)
        for slot in self.slots:
            if slot.conn is not None:
                self._send_frame(slot, k)
        deadline = self._t0 + (k + 1) * self.period if self.period else None
        waited = time.monotonic()
        pumped = False
        while self._stop_reason is None:
            now = time.monotonic()
            if deadline is not None and now < deadline:
                self._pump(deadline - now)
                pumped = True
                continue
            if self.stepping == "realtime":
                if not pumped:  # a tick already due: what has arrived counts, a due camera frame goes out
                    self._pump(0.0)
                break
            if all(s.answered >= k for s in self.slots if s.conn is not None):
                break
            if now - waited > SLOW_WAIT_S:
                waiting = [s.robot_id for s in self.slots if s.conn is not None and s.answered < k]
                log.warning("tick %d: waited %.0f s for %s", k, now - waited, ", ".join(map(str, waiting)))
                waited = now
            self._pump(HEARTBEAT_S)
        if self._stop_reason is not None:
            return
        if deadline is not None:
            lag = time.monotonic() - deadline
            self.max_lag_s = max(self.max_lag_s, lag)
            if lag > self.period:  # a whole tick behind its schedule: counted, and no catching up
                self.overruns += 1
                self._t0 += lag
        self._step(k)

    def _step(self, k: int) -> None:
        swarm = self.swarm
        external = {}
        for slot in self.slots:
            if slot.kind == "peer":
                continue
            if slot.conn is not None and slot.answered < k and self.stepping == "realtime":
                slot.late += 1
                self.late += 1
            external[slot.index] = slot.command
        samples = len(swarm.samples)
        swarm.step(external)
        if len(swarm.samples) > samples:
            t, nas = swarm.samples[-1]
            in_world = len(self.slots) - len(swarm.world.absent)
            connected = sum(s.conn is not None for s in self.slots)
            wall = time.monotonic() - self._started_wall
            self.series.append((t, nas, in_world, connected, self.late, self.overruns, wall))

    def _finish(self) -> None:
        """The final frame (after a full run), a BYE to everyone, and a lingering close."""
        t = self.swarm.t
        if self._stop_reason is None and self.started:
            self._observe(self.swarm.ticks)
            for slot in self.slots:
                if slot.conn is not None:
                    self._send_frame(slot, self.swarm.ticks)
        bye = wire.json_message(wire.BYE, {"reason": self.end_reason, "t": t})
        joined = [s.conn for s in self.slots if s.conn is not None] + self.watchers
        self.connected_at_end = [s.number for s in self.slots if s.conn is not None]
        for conn in joined:  # the run is over: closing now is no leaving
            if conn.slot is not None:
                conn.slot.conn = None
                conn.slot = None
        self.watchers.clear()
        for conn in list(self.conns):
            if conn.linger_until is None:
                conn.start_close(bye if conn in joined else b"")
        deadline = time.monotonic() + 1.5
        while self.conns and time.monotonic() < deadline:
            self._pump(0.05, accept=False)
        self._event("ended", reason=self.end_reason, t=t)

    def _send_frame(self, slot: Slot, k: int) -> None:
        i = slot.index
        frame = self.swarm.senses.frame(i, self.swarm.t)
        truth = self.swarm.world.pose(i) if slot.kind == "hil" else None
        conn = slot.conn
        assert conn is not None
        if not conn.send(wire.encode_frame(k, frame, truth)):
            self._drop(conn, "it does not read its frames")

    def _observe(self, k: int) -> None:
        if not self.observers:  # (observer connections are one of them: _stream_world)
            return
        world = self.swarm.world
        poses = tuple(None if i in world.absent else world.pose(i) for i in range(len(self.slots)))
        controllers = self.swarm.controllers
        states = tuple(controllers[s.index].state.name if s.kind == "peer" else None for s in self.slots)
        ids = tuple(s.robot_id for s in self.slots)
        view = TickView(k, self.swarm.t, time.monotonic(), poses, states, ids, world.nas())
        for observer in list(self.observers):
            try:
                observer(view)
            except Exception:
                log.exception("an observer failed and is removed; the run goes on")
                self.observers.remove(observer)

    # -- the loop -------------------------------------------------------------------------------

    def _pump(self, timeout: float, accept: bool = True) -> None:
        """Wait up to ``timeout`` for sockets (or a stop request) and handle what is ready."""
        now = time.monotonic()
        mocap = self.mocap
        if mocap is not None:
            if mocap.due(now) <= 0:
                world = self.swarm.world
                poses = [None if i in world.absent else world.pose(i) for i in range(len(self.slots))]
                mocap.publish(now, self.swarm.t, poses)
            timeout = min(timeout, max(0.0, mocap.due(now)))
        reads: list[Any] = [self._wake_r, *self.conns]
        if accept:
            reads.append(self.sock)
        if mocap is not None:
            reads.append(mocap)
        writes = [c for c in self.conns if c.out and not c.broken]
        try:
            ready, writable, _ = select.select(reads, writes, [], max(0.0, timeout))
        except InterruptedError:
            return
        for conn in writable:
            conn.flush()
        for item in ready:
            if item is self.sock:
                self._accept()
            elif item is mocap:
                mocap.poll()
            elif isinstance(item, Connection):
                self._readable(item)
            else:
                with contextlib.suppress(OSError):
                    os.read(self._wake_r, 64)
        self._housekeeping(time.monotonic())

    def _housekeeping(self, now: float) -> None:
        for conn in list(self.conns):
            joined = conn.slot is not None or conn.observer is not None
            if conn.linger_done(now):
                self._forget(conn)
            elif conn.linger_until is not None:
                continue
            elif conn.broken:
                self._drop(conn, "its connection broke")
            elif not joined and now - conn.opened > JOIN_TIMEOUT_S:
                self._refuse(conn, "timeout", f"no JOIN within {JOIN_TIMEOUT_S:g} s")
            elif joined and now - conn.last_sent >= HEARTBEAT_S:
                conn.send(wire.message(wire.HEARTBEAT))

    def _accept(self) -> None:
        try:
            sock, address = self.sock.accept()
        except OSError:
            return
        conn = Connection(sock, address)
        self.conns.append(conn)
        if len(self.conns) > len(self.slots) + SPARE_CONNECTIONS:
            self._refuse(conn, "busy", "too many connections")

    def _readable(self, conn: Connection) -> None:
        if not conn.read():
            if conn.linger_until is not None:
                self._forget(conn)
            else:
                self._drop(conn, "its connection closed")
            return
        if conn.linger_until is not None:
            return
        try:
            for kind, payload in conn.reader.messages():
                if conn.observer is not None:
                    if kind != wire.HEARTBEAT:
                        raise wire.WireError("unexpected", f"a {wire.NAMES[kind]} from an observer")
                elif conn.slot is None:
                    self._join_message(conn, kind, payload)
                else:
                    self._robot_message(conn, kind, payload)
                if conn.linger_until is not None:
                    return
        except wire.WireError as exc:
            self._refuse(conn, exc.code, str(exc))

    def _robot_message(self, conn: Connection, kind: int, payload: bytes) -> None:
        slot = conn.slot
        if kind == wire.COMMAND:
            tick, v, omega = wire.decode_command(payload)
            now = self.swarm.ticks
            if tick > now:
                raise wire.WireError(
                    "malformed", f"a COMMAND for tick {tick}, but the world is at tick {now}"
                )
            if not (math.isfinite(v) and math.isfinite(omega)):
                self.nonfinite_commands += 1
                if self.nonfinite_commands == 1:
                    log.warning(
                        "robot %s sent a non-finite command (v=%r omega=%r): a stop instead",
                        slot.robot_id,
                        v,
                        omega,
                    )
                v = omega = 0.0
            slot.command = MotionCommand(v, omega)
            slot.answered = max(slot.answered, tick)
        elif kind != wire.HEARTBEAT:
            raise wire.WireError("unexpected", f"a {wire.NAMES[kind]} from a robot that has joined")

    # -- joining --------------------------------------------------------------------------------

    def _join_message(self, conn: Connection, kind: int, payload: bytes) -> None:
        if kind != wire.JOIN:
            raise wire.WireError("unexpected", f"expected a JOIN first, got {wire.NAMES[kind]}")
        body = wire.decode_json(kind, payload)
        ended = self._stop_reason is not None or self.end_reason is not None
        problem = check_join(body, self.scenario, ended)
        if problem is not None:
            self._refuse(conn, *problem)
            return
        rid, join_kind = body["id"], body["kind"]
        if join_kind == OBSERVER:
            self._observer_join(conn, rid)
            return
        slot = self.by_id.get(rid)
        if slot is not None and slot.conn is not None:
            self._refuse(
                conn,
                "taken",
                f"robot id {rid} has already joined (slot {slot.number}, from {slot.conn.peer})",
            )
            return
        rejoin = slot is not None
        if slot is None:
            slot = self._free_slot(rid, conn)
            if slot is None:
                return
        absent = self.started and slot.index in self.swarm.world.absent
        if absent and not self.swarm.world.restore(slot.index, self._rng):
            self._refuse(conn, "no_room", f"no free place in the arena for robot {rid}")
            return
        if slot.kind == "peer":
            self.swarm.take_over(slot.index)
        slot.robot_id, slot.kind, slot.conn = rid, join_kind, conn
        slot.command, slot.joins = STOP, slot.joins + 1
        # lock-step waits for the newcomer's answer to this tick; real time counts it late from the next
        slot.answered = self.swarm.ticks - (1 if self.stepping == "lockstep" else 0)
        self.by_id[rid] = slot
        conn.slot = slot
        self.joins += 1
        if self.mocap is not None:  # the rigid body's name in the NatNet model: its robot's id
            self.mocap.set_name(slot.number, rid)
        conn.send(wire.json_message(wire.WELCOME, self._welcome(slot, rejoin)))
        self._event("joined", id=rid, slot=slot.number, kind=join_kind, rejoin=rejoin, t=self.swarm.t)
        log.info(
            "%s %s %s slot %d from %s at t = %.1f s",
            join_kind,
            rid,
            "rejoined" if rejoin else "joined",
            slot.number,
            conn.peer,
            self.swarm.t,
        )
        if self.started:
            self._send_frame(slot, self.swarm.ticks)

    # -- observers: the world's truth, every tick (docs/world-protocol.md#observers) ------------

    def _observer_join(self, conn: Connection, name: str) -> None:
        if len(self.watchers) >= MAX_OBSERVERS:
            self._refuse(conn, "busy", f"{MAX_OBSERVERS} observers are watching already")
            return
        if len(self.slots) > wire.MAX_WORLD_SLOTS:
            self._refuse(conn, "bad_join", f"{len(self.slots)} slots: more than a WORLD message carries")
            return
        conn.observer = name
        self.watchers.append(conn)
        self.observer_joins += 1
        if self._stream_world not in self.observers:
            self.observers.append(self._stream_world)
        cue = self.swarm.world.cue
        conn.send(
            wire.json_message(
                wire.WELCOME,
                {
                    "server": f"kobot-sim {__version__}",
                    "observer": True,
                    "robots": len(self.slots),
                    "dt": self.scenario.dt,
                    "t": self.swarm.t,
                    "tick": self.swarm.ticks,
                    "started": self.started,
                    "stepping": self.stepping,
                    "speed": self.speed,
                    "scenario": self.scenario.name,
                    "cue": {"x": cue.x, "y": cue.y, "radius": cue.radius},
                    "id_map": self.id_map(),
                },
            )
        )
        self._event("observer_joined", id=name, t=self.swarm.t)
        log.info("observer %s joined from %s at t = %.1f s", name, conn.peer, self.swarm.t)

    def _stream_world(self, view: TickView) -> None:
        """The observer hook that sends the truth of every tick to the observer connections."""
        slots = [
            wire.WorldSlot(pose, s.conn is not None, s.kind == "peer")
            for pose, s in zip(view.poses, self.slots, strict=True)
        ]
        data = wire.encode_world(view.tick, view.t, view.nas, slots)
        for conn in list(self.watchers):
            if not conn.send(data):
                self._drop(conn, "it does not read the truth stream")

    def _free_slot(self, rid: str, conn: Connection) -> Slot | None:
        """A slot for a robot id that has none yet (its --ids place, else the lowest free one)."""
        if self.ids:
            if rid not in self.ids:
                self._refuse(
                    conn,
                    "not_listed",
                    f"robot id {rid} is not one of the world's --ids ({', '.join(self.ids)})",
                )
                return None
            return self.slots[self.ids.index(rid)]
        for slot in self.slots:
            if slot.robot_id is None:
                return slot
        self._refuse(conn, "full", f"the arena is full: all {len(self.slots)} slots are taken")
        return None

    def _welcome(self, slot: Slot, rejoin: bool) -> dict[str, Any]:
        body: dict[str, Any] = {
            "server": f"kobot-sim {__version__}",
            "slot": slot.number,
            "robots": len(self.slots),
            "dt": self.scenario.dt,
            "t": self.swarm.t,
            "tick": self.swarm.ticks,
            "started": self.started,
            "rejoin": rejoin,
            "stepping": self.stepping,
            "speed": self.speed,
            "scenario": self.scenario.name,
            # robot i of kobot-sim's Swarm draws from SeedSequence(seed).spawn(...)[i + 1]
            "seed": {"entropy": self.seed, "spawn_key": [slot.number]},
            "controller": to_dict(self.swarm.controller_params),
        }
        if slot.kind == "hil":  # a rig emulating sensors: the scenario and the landmarks (ground truth)
            body["world"] = to_dict(self.scenario)
            body["landmarks"] = [lm._asdict() for lm in self.swarm.world.landmarks]
        return body

    # -- leaving --------------------------------------------------------------------------------

    def _refuse(self, conn: Connection, code: str, text: str) -> None:
        """Send an ERROR and close; a joined robot's slot is left (it stops in place)."""
        self.refused[code] = self.refused.get(code, 0) + 1
        if conn.slot is not None:
            self._leave(conn, f"{text} ({code})")
        elif conn.observer is not None:
            self._unwatch(conn, f"{text} ({code})")
        else:
            log.warning("refused %s: %s (%s)", conn.peer, text, code)
        conn.start_close(wire.error_message(code, text))

    def _drop(self, conn: Connection, reason: str) -> None:
        if conn.slot is not None:
            self._leave(conn, reason)
        self._unwatch(conn, reason)
        conn.start_close()
        conn.linger_until = 0.0  # nothing to say: close at once

    def _leave(self, conn: Connection, reason: str) -> None:
        slot = conn.slot
        conn.slot = None
        slot.conn = None
        slot.command = STOP
        slot.leaves += 1
        self.leaves += 1
        self._event("left", id=slot.robot_id, slot=slot.number, reason=reason, t=self.swarm.t)
        log.warning(
            "robot %s (slot %d) left at t = %.1f s: %s; it stops in place",
            slot.robot_id,
            slot.number,
            self.swarm.t,
            reason,
        )

    def _unwatch(self, conn: Connection, reason: str) -> None:
        if conn not in self.watchers:
            return
        self.watchers.remove(conn)
        if not self.watchers and self._stream_world in self.observers:
            self.observers.remove(self._stream_world)
        self._event("observer_left", id=conn.observer, reason=reason, t=self.swarm.t)
        log.info("observer %s left at t = %.1f s: %s", conn.observer, self.swarm.t, reason)

    def _forget(self, conn: Connection) -> None:
        if conn.slot is not None:
            self._leave(conn, "its connection closed")
        self._unwatch(conn, "its connection closed")
        conn.close()
        with contextlib.suppress(ValueError):
            self.conns.remove(conn)

    # -- figures --------------------------------------------------------------------------------

    def _joined(self) -> int:
        return sum(s.conn is not None for s in self.slots)

    def _event(self, name: str, **fields: Any) -> None:
        if self.events is not None:
            self.events({"event": name, **fields})

    def id_map(self) -> dict[str, int]:
        """Robot id -> slot number (the rigid-body id), for every robot that has joined."""
        return {s.robot_id: s.number for s in self.slots if s.robot_id is not None}

    def summary(self) -> dict[str, Any]:
        """kobot-sim's summary of the true poses, with the server's figures (docs/world-protocol.md)."""
        swarm = self.swarm
        out = swarm.summary()
        del out["actions"], out["mean_reward"]  # agents count their own (STATUS, learning state)
        peers = [s.index for s in self.slots if s.kind == "peer"]
        if peers:
            out["peer_actions"] = sum(swarm.recorders[i].chosen for i in peers)
            out["peer_mean_reward"] = mean_reward([swarm.recorders[i] for i in peers])
        wall = time.monotonic() - self._started_wall if self.started else 0.0
        out.update(
            stepping=self.stepping,
            speed=self.speed,
            ended=self.end_reason,
            ticks=swarm.ticks,
            robots_in_world=len(self.slots) - len(swarm.world.absent),
            late_commands=self.late,
            overruns=self.overruns,
            max_step_lag_s=round(self.max_lag_s, 4) if self.period else None,
            achieved_speed=round(swarm.t / wall, 3) if wall > 0 else None,
            joins=self.joins,
            leaves=self.leaves,
            refused=dict(sorted(self.refused.items())),
            nonfinite_commands=self.nonfinite_commands,
            observers=self.observer_joins,
            id_map=self.id_map(),
            slots=[
                {
                    "slot": s.number,
                    "id": s.robot_id,
                    "kind": s.kind,
                    "joins": s.joins,
                    "leaves": s.leaves,
                    "late_commands": s.late,
                    "connected_at_end": s.number in self.connected_at_end,
                }
                for s in self.slots
            ],
        )
        if self.mocap is not None:
            out["mocap"] = self.mocap.stats()
        return out


def _loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
