"""The world server in this process: stepping, slots, joins and refusals, the observer hook.

The robots here are threads running the controller a kobot-agent runs (tests/world_rig.py);
tests/test_world_agents.py does the same with real agent processes.
"""

from __future__ import annotations

import json
import socket
import struct
import time

import pytest
from helpers import wait_until
from world_rig import ServerThread, ThreadRobot

from hal.config import to_dict
from sim_hal.scenario import load_scenario
from sim_hal.serve import wire
from sim_hal.serve.client import JoinRefused, WorldClient
from sim_hal.swarm import Swarm


def scenario(robots: int = 4, method: str = "rla", duration: float = 200.0, **more: object):
    overrides = [("robots", robots), ("controller.method", method), ("duration", duration), *more.items()]
    return load_scenario("paper-static", overrides)


def test_lockstep_robots_from_tick_0_give_kobot_sims_run_bit_for_bit() -> None:
    sc = scenario(robots=5, duration=400.0)
    poses: list[tuple] = []
    with ServerThread(sc, 11, duration=sc.duration) as st:
        st.server.observers.append(lambda v: poses.append(v.poses))
        robots = [ThreadRobot(st.url, f"r{k}", sc) for k in range(5)]
        summary = st.join()
    for r in robots:
        r.join()
        assert r.ended and "end of run" in r.ended
    ref = Swarm(sc, 11)
    ref_poses = []
    while ref.ticks < ref.tick_at(sc.duration):
        ref_poses.append(tuple(ref.world.pose(i) for i in range(5)))
        ref.step()
    ref_poses.append(tuple(ref.world.pose(i) for i in range(5)))
    assert poses == ref_poses  # every robot's true pose at every tick, exactly
    assert st.server.swarm.samples == ref.samples
    for r in robots:  # each slot's controller learned what kobot-sim's robot slot - 1 learned
        mine = r.controller.method.learning_state().to_dict()
        assert mine == ref.controllers[r.slot - 1].method.learning_state().to_dict()
        assert r.recorder.chosen == ref.recorders[r.slot - 1].chosen
    assert sum(r.recorder.chosen for r in robots) > 0
    assert summary["ticks"] == ref.ticks and summary["late_commands"] == 0


def test_one_agent_among_peers_is_kobot_sims_run_and_takes_over_its_slot() -> None:
    sc = scenario(robots=4, duration=300.0)
    with ServerThread(sc, 5, duration=sc.duration, peers=True, agents=1) as st:
        robot = ThreadRobot(st.url, "only", sc)
        summary = st.join()
    robot.join()
    ref = Swarm(sc, 5)
    ref.run(sc.duration)
    assert robot.slot == 1 and st.server.swarm.samples == ref.samples
    assert robot.recorder.chosen == ref.recorders[0].chosen
    assert [s["kind"] for s in summary["slots"]] == ["agent", "peer", "peer", "peer"]
    assert summary["peer_actions"] == sum(r.chosen for r in ref.recorders[1:])
    assert "actions" not in summary


def test_idle_slots_have_no_body_and_nas_counts_the_robots_in_the_world() -> None:
    sc = scenario(robots=3, method="beeclust", duration=50.0)
    views = []
    with ServerThread(sc, 2, duration=sc.duration, agents=1) as st:
        st.server.observers.append(views.append)
        robot = ThreadRobot(st.url, "alone", sc)
        summary = st.join()
    robot.join()
    assert summary["robots_in_world"] == 1 and st.server.swarm.kernel is None
    assert all(v.poses[1] is None and v.poses[2] is None for v in views)
    from hal.frames import Kind

    assert all(r.kind is not Kind.ROBOT for _, f in robot.frames for r in f.proximity)  # nobody to see
    world = st.server.swarm.world
    on_cue = world.cue.contains(world.xs[0], world.ys[0])
    assert views[-1].nas == float(on_cue)  # over the one robot in the world, not over 3


def test_a_late_joiner_enters_an_idle_slot_at_a_free_place() -> None:
    sc = scenario(robots=2, method="beeclust", duration=30.0)
    with ServerThread(sc, 2, duration=sc.duration, agents=1, stepping="realtime", speed=50.0) as st:
        first = ThreadRobot(st.url, "first", sc)
        wait_until(lambda: st.server.swarm.ticks > 5, timeout=10)
        assert st.server.swarm.world.absent == {1}
        second = ThreadRobot(st.url, "second", sc)
        summary = st.join()
    first.join()
    second.join()
    assert second.slot == 2 and summary["robots_in_world"] == 2 and not st.server.swarm.world.absent
    assert second.frames and second.frames[0][0] > 5


def test_realtime_counts_exactly_the_frames_a_robot_did_not_answer_in_time() -> None:
    sc = scenario(robots=2, method="beeclust", duration=40.0)
    skipped = []

    def every_fourth_unanswered(tick: int, frame: object) -> bool:
        if tick % 4 == 1:
            skipped.append(tick)
            return False
        return True

    with ServerThread(sc, 3, duration=sc.duration, stepping="realtime", speed=20.0) as st:
        steady = ThreadRobot(st.url, "steady", sc)
        sloppy = ThreadRobot(st.url, "sloppy", sc, answer=every_fourth_unanswered)
        summary = st.join()
    steady.join()
    sloppy.join()
    by_id = {s["id"]: s for s in summary["slots"]}
    # the steady robot answers within microseconds of a 25.6 ms tick: never late, however loaded
    assert by_id["sloppy"]["late_commands"] >= len(skipped) - 1 > 10
    assert summary["late_commands"] == by_id["sloppy"]["late_commands"] + by_id["steady"]["late_commands"]
    assert summary["achieved_speed"] > 5


def test_a_robot_that_leaves_stops_in_place_and_lockstep_does_not_wait_for_it() -> None:
    sc = scenario(robots=2, method="beeclust", duration=60.0)
    with ServerThread(sc, 4, duration=sc.duration) as st:
        stays = ThreadRobot(st.url, "stays", sc)
        leaves = ThreadRobot(st.url, "leaves", sc)
        wait_until(lambda: st.server.swarm.ticks >= 20, timeout=10)
        leaves.leave()
        leaves.join()
        wait_until(lambda: st.server.leaves == 1, timeout=10)
        slot = leaves.slot - 1
        at = st.server.swarm.world.pose(slot)
        summary = st.join()
    stays.join()
    assert summary["ended"] == "end of run" and summary["leaves"] == 1
    assert st.server.swarm.world.pose(slot) == at  # stopped where it was
    assert summary["slots"][slot]["connected_at_end"] is False


def test_a_rejoining_robot_gets_its_slot_back_and_a_taken_id_is_refused() -> None:
    sc = scenario(robots=3, method="beeclust", duration=40.0)
    with ServerThread(sc, 4, duration=sc.duration, stepping="realtime", speed=20.0) as st:
        robots = [ThreadRobot(st.url, f"k{i}", sc) for i in range(3)]
        with pytest.raises(JoinRefused) as taken:
            ThreadRobot(st.url, "k1", sc)
        assert taken.value.code == "taken" and "k1 has already joined" in str(taken.value)
        slot = robots[1].slot
        robots[1].leave()
        robots[1].join()
        wait_until(lambda: st.server.leaves == 1, timeout=10)
        again = ThreadRobot(st.url, "k1", sc)
        with pytest.raises(JoinRefused) as full:
            ThreadRobot(st.url, "k9", sc)
        summary = st.join()
    assert again.slot == slot and full.value.code == "full"
    assert summary["refused"] == {"full": 1, "taken": 1} and summary["joins"] == 4


def test_ids_fix_the_slots_and_refuse_others() -> None:
    sc = scenario(robots=2, method="beeclust", duration=5.0)
    with ServerThread(sc, 1, duration=sc.duration, ids=("b", "a")) as st:
        with pytest.raises(JoinRefused) as caught:
            ThreadRobot(st.url, "c", sc)
        a, b = ThreadRobot(st.url, "a", sc), ThreadRobot(st.url, "b", sc)
        summary = st.join()
    assert (a.slot, b.slot, caught.value.code) == (2, 1, "not_listed")
    assert summary["id_map"] == {"b": 1, "a": 2}


def join_raw(url: str, body: dict, version: int = 1) -> dict:
    """One JOIN by hand; the server's answer (WELCOME or ERROR) as (type, JSON)."""
    host, port = wire.parse_world_url(url)
    with socket.create_connection((host, port), timeout=5) as s:
        payload = json.dumps(body).encode()
        s.sendall(b"KW" + bytes([version, 1]) + len(payload).to_bytes(2, "little") + payload)
        reader = wire.Reader()
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            data = s.recv(65536)
            assert data, "closed without an answer"
            reader.feed(data)
            for kind, p in reader.messages():
                return {"type": kind, **wire.decode_json(kind, p)}
    raise AssertionError("no answer")


@pytest.mark.parametrize(
    "change, code",
    [
        ({"tick_s": 0.256}, "tick"),
        ({"tick_s": "0.512"}, "tick"),
        ({"body": {"radius": 0.07, "max_speed": 0.14, "max_turn_rate": 6.283185307179586}}, "body"),
        ({"id": "../etc"}, "bad_join"),
        ({"kind": "ghost"}, "bad_join"),
    ],
)
def test_a_join_that_does_not_fit_the_world_is_refused_by_name(change: dict, code: str) -> None:
    sc = scenario(robots=1, method="beeclust", duration=5.0)
    good = {"kind": "agent", "id": "r1", "tick_s": sc.dt, "body": to_dict(sc.robot)}
    with ServerThread(sc, 1, duration=sc.duration) as st:
        answer = join_raw(st.url, {**good, **change})
        assert answer["type"] == wire.ERROR and answer["code"] == code, answer
        assert len(answer["message"]) < 300
        assert join_raw(st.url, good)["type"] == wire.WELCOME  # what was wrong was that field


def test_garbage_unknown_versions_and_silence_are_refused_and_the_world_goes_on() -> None:
    sc = scenario(robots=1, method="beeclust", duration=20.0)
    with ServerThread(sc, 1, duration=sc.duration, stepping="realtime", speed=40.0) as st:
        host, port = wire.parse_world_url(st.url)
        answers = {}
        for name, data in {
            "garbage": b"GET / HTTP/1.1\r\nHost: x\r\n\r\n",
            "version": b"KW\x07\x01\x02\x00{}",
            "too_long": b"KW\x01\x01\xff\xff",
            "unexpected": b"KW\x01\x05\x18\x00" + bytes(24),
        }.items():
            with socket.create_connection((host, port), timeout=5) as s:
                s.sendall(data)
                answers[name] = s.recv(4096)
                assert s.recv(4096) == b""  # and closed
        robot = ThreadRobot(st.url, "fine", sc)  # the world still takes robots, and runs
        summary = st.join()
    robot.join()
    for code, data in answers.items():
        assert data[:4] == b"KW\x01\x03", data
        assert json.loads(data[6:])["code"] == code
    assert summary["ended"] == "end of run" and summary["ticks"] == st.server.end
    assert summary["refused"] == dict.fromkeys(sorted(answers), 1)


def test_a_joined_robot_that_sends_garbage_is_dropped_and_stops() -> None:
    sc = scenario(robots=2, method="beeclust", duration=20.0)
    with ServerThread(sc, 1, duration=sc.duration) as st:
        good = ThreadRobot(st.url, "good", sc)
        bad = WorldClient(st.url, kind="agent", robot_id="bad", tick_s=sc.dt, body=to_dict(sc.robot))
        bad.next_frame(-1)
        bad.sock.sendall(b"\x00garbage\xff" * 10)
        summary = st.join()
        bad.close()
    good.join()
    assert summary["refused"] == {"garbage": 1} and summary["leaves"] == 1
    assert summary["ended"] == "end of run"


def test_nonfinite_commands_are_stops_and_counted() -> None:
    sc = scenario(robots=1, method="beeclust", duration=3.0)
    with ServerThread(sc, 1, duration=sc.duration) as st:
        c = WorldClient(st.url, kind="agent", robot_id="nan", tick_s=sc.dt, body=to_dict(sc.robot))
        tick = -1
        pose = st.server.swarm.world.pose(0)
        while True:
            try:
                got = c.next_frame(tick)
            except Exception:
                break
            tick = got.tick
            c.sock.sendall(wire.message(wire.COMMAND, struct.pack("<Qdd", tick, float("nan"), float("inf"))))
        summary = st.join()
        c.close()
    assert summary["nonfinite_commands"] == summary["ticks"] > 0
    assert st.server.swarm.world.pose(0) == pose  # it never moved


def test_a_failing_observer_is_removed_and_the_run_goes_on() -> None:
    sc = scenario(robots=1, method="beeclust", duration=10.0)
    calls = []

    def broken(view: object) -> None:
        calls.append(view)
        raise RuntimeError("a web view bug")

    with ServerThread(sc, 1, duration=sc.duration) as st:
        st.server.observers.append(broken)
        ThreadRobot(st.url, "r", sc)
        summary = st.join()
    assert len(calls) == 1 and summary["ended"] == "end of run"


def test_a_stop_request_ends_the_run_with_a_bye() -> None:
    sc = scenario(robots=1, method="beeclust", duration=1e6)
    with ServerThread(sc, 1, duration=sc.duration, stepping="realtime", speed=10.0) as st:
        robot = ThreadRobot(st.url, "r", sc)
        wait_until(lambda: st.server.swarm.ticks > 3, timeout=10)
        st.server.request_stop("stopped by SIGTERM")
        summary = st.join()
    robot.join()
    assert summary["ended"] == "stopped by SIGTERM" and "stopped by SIGTERM" in (robot.ended or "")


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"stepping": "realtime"}, "needs a finite --speed"),
        ({"agents": 5}, "agents 5"),
        ({"ids": ("a", "a")}, "distinct"),
        ({"listen": ("0.0.0.0", 0)}, "--allow-remote"),
        ({"stepping": "sideways"}, "stepping"),
    ],
)
def test_bad_server_arguments_are_one_line_errors(kwargs: dict, needle: str) -> None:
    from sim_hal.serve.server import WorldServer

    with pytest.raises(ValueError) as caught:
        WorldServer(scenario(robots=2), 1, **kwargs)
    assert needle in str(caught.value) and "\n" not in str(caught.value)
