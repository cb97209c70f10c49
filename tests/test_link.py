"""The authenticated UDP link over real sockets on 127.0.0.1 (ephemeral ports)."""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import json
import os
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kobot_agent import link
from kobot_agent.link import (
    COMMANDS,
    KIND_REPLY,
    KIND_REQUEST,
    STATE_CHANGING,
    KeyFileError,
    LinkClient,
    LinkServer,
    LinkStateError,
    LinkTimeout,
    decode_frame,
    encode_frame,
    load_key,
)

KEY = b"fleet-key-for-tests-0123456789ab"
OTHER_KEY = b"another-key-entirely-0123456789a"


class Robot:
    """A handler that records commands and answers like the agent's STATUS."""

    def __init__(self, robot_id: str = "kobot-01") -> None:
        self.robot_id = robot_id
        self.calls: list[tuple[str, dict[str, Any]]] = []
        self.state = "IDLE"

    def __call__(self, command: str, args: dict[str, Any]) -> dict[str, Any]:
        self.calls.append((command, args))
        self.state = {"START": "RUNNING", "STOP": "STOPPED"}.get(command, self.state)
        return {
            "robot_id": self.robot_id,
            "state": self.state,
            "method": "rla",
            "epoch": 7,
            "uptime_s": 12.5,
            "version": "0.1.0",
        }


@pytest.fixture
def robot() -> Robot:
    return Robot()


@pytest.fixture
def server(tmp_path: Path, robot: Robot) -> Iterator[LinkServer]:
    with LinkServer("127.0.0.1", 0, KEY, tmp_path / "link-counters.json", robot, robot_id="kobot-01") as srv:
        yield srv


@pytest.fixture
def sock() -> Iterator[socket.socket]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    yield s
    s.close()


@contextlib.contextmanager
def polling(*servers: LinkServer) -> Iterator[None]:
    """Poll the servers on a background thread, as the tick loop would."""
    stop = threading.Event()

    def run() -> None:
        while not stop.is_set():
            for srv in servers:
                srv.poll()
            stop.wait(0.002)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(2.0)


def drain(srv: LinkServer, expected: int, timeout: float = 2.0) -> int:
    """Poll until ``expected`` datagrams were handled (loopback delivery is near-instant)."""
    handled, deadline = 0, time.monotonic() + timeout
    while handled < expected and time.monotonic() < deadline:
        n = srv.poll()
        handled += n
        if not n:
            time.sleep(0.001)
    return handled


def request(
    counter: int, command: str = "STATUS", sender: str = "tester", key: bytes = KEY, **body: Any
) -> bytes:
    return encode_frame(
        key, KIND_REQUEST, sender, counter, {"cmd": command, "args": {}, "to": "kobot-01", **body}
    )


def send(s: socket.socket, srv: LinkServer, data: bytes) -> None:
    s.sendto(data, srv.address)


# -- round trips --------------------------------------------------------------------------


def test_each_command_round_trips(server: LinkServer, robot: Robot, tmp_path: Path) -> None:
    client = LinkClient(KEY, "op@bench", tmp_path / "client-counter.json")
    with polling(server):
        replies = {cmd: client.request(*server.address, cmd, timeout=2.0, to="kobot-01") for cmd in COMMANDS}
    assert [c for c, _ in robot.calls] == list(COMMANDS)
    assert all(r["ok"] is True for r in replies.values())
    status = replies["STATUS"]
    for field in ("robot_id", "state", "method", "epoch", "link_rejected", "uptime_s", "version"):
        assert field in status
    assert status["state"] == "STOPPED" and status["link_rejected"] == 0
    assert replies["START"]["state"] == "RUNNING"
    assert server.accepted == len(COMMANDS) and server.rejected == 0


def test_status_is_logged_at_debug_and_commands_that_change_state_at_info(
    server: LinkServer, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A station polls STATUS at 1 Hz: 3600 INFO lines an hour per robot would drown the journal."""
    client = LinkClient(KEY, "op@bench", tmp_path / "client-counter.json")
    commands = ("STATUS", "START", "STATUS", "STOP", "RESET-LEARNING", "STATUS")
    with polling(server), caplog.at_level("DEBUG", logger="kobot_agent.link"):
        for command in commands:
            client.request(*server.address, command, timeout=2.0, to="kobot-01")
    logged = [
        (r.levelname, r.getMessage().split()[1])
        for r in caplog.records
        if r.getMessage().startswith("link: ") and " from op@bench " in r.getMessage()
    ]
    assert logged == [("INFO" if c in STATE_CHANGING else "DEBUG", c) for c in commands]


def test_reply_is_signed_and_echoes_sender_and_counter(server: LinkServer, sock: socket.socket) -> None:
    send(sock, server, request(41, sender="echo-me"))
    assert drain(server, 1) == 1
    frame = decode_frame(KEY, sock.recv(2048))
    assert (frame.kind, frame.sender, frame.counter) == (KIND_REPLY, "echo-me", 41)
    assert frame.body["robot_id"] == "kobot-01"
    with pytest.raises(link.FrameError):
        decode_frame(OTHER_KEY, encode_frame(KEY, KIND_REPLY, "x", 1, frame.body))


def test_args_reach_the_handler(server: LinkServer, robot: Robot, sock: socket.socket) -> None:
    send(
        sock,
        server,
        encode_frame(
            KEY, KIND_REQUEST, "t", 3, {"cmd": "RESET-LEARNING", "args": {"why": "x"}, "to": "kobot-01"}
        ),
    )
    drain(server, 1)
    assert robot.calls == [("RESET-LEARNING", {"why": "x"})]


# -- authentication and replay ------------------------------------------------------------


def test_wrong_key_is_rejected_and_counted(server: LinkServer, robot: Robot, tmp_path: Path) -> None:
    client = LinkClient(OTHER_KEY, "intruder")
    with polling(server), pytest.raises(LinkTimeout):
        client.request(*server.address, "START", timeout=0.3)
    assert server.rejections["bad_mac"] == 1 and server.rejected == 1
    assert robot.calls == []


def test_replay_is_rejected_also_after_restart(
    tmp_path: Path, robot: Robot, server: LinkServer, sock: socket.socket
) -> None:
    captured = request(1000, "START")
    send(sock, server, captured)
    send(sock, server, captured)
    send(sock, server, request(999, "STOP"))  # older counter, never seen: still stale
    assert drain(server, 3) == 3
    assert [c for c, _ in robot.calls] == ["START"]
    assert server.rejections["replayed"] == 2
    server.close()

    restarted = LinkServer("127.0.0.1", 0, KEY, tmp_path / "link-counters.json", robot, robot_id="kobot-01")
    with restarted:
        send(sock, restarted, captured)
        assert drain(restarted, 1) == 1
        assert restarted.rejections["replayed"] == 1 and len(robot.calls) == 1
        send(sock, restarted, request(1001, "STOP"))
        drain(restarted, 1)
    assert [c for c, _ in robot.calls] == ["START", "STOP"]
    saved = json.loads((tmp_path / "link-counters.json").read_text())
    assert saved["senders"] == {"tester": 1001}


def test_counters_are_per_sender(server: LinkServer, robot: Robot, sock: socket.socket) -> None:
    send(sock, server, request(50, sender="a"))
    send(sock, server, request(10, sender="b"))
    drain(server, 2)
    assert len(robot.calls) == 2 and server.rejected == 0


def test_corrupt_counter_state_is_refused(tmp_path: Path, robot: Robot) -> None:
    state = tmp_path / "link-counters.json"
    state.write_text('{"format": "kobot-link-counters", "senders": {"a": 5')
    with pytest.raises(LinkStateError, match="move it aside"):
        LinkServer("127.0.0.1", 0, KEY, state, robot, robot_id="kobot-01")


def test_authentic_but_refused_requests_get_a_signed_error(
    tmp_path: Path, robot: Robot, sock: socket.socket
) -> None:
    with LinkServer("127.0.0.1", 0, KEY, tmp_path / "c.json", robot, robot_id="kobot-01") as srv:
        send(sock, srv, request(1, "STATUS", to="kobot-02"))
        send(sock, srv, request(2, "DANCE"))
        send(sock, srv, encode_frame(KEY, KIND_REPLY, "tester", 3, {"ok": True}))
        send(sock, srv, request(4, "STATUS", to="kobot-01"))
        assert drain(srv, 4) == 4
        bodies = [decode_frame(KEY, sock.recv(2048)).body for _ in range(3)]
    assert bodies[0]["ok"] is False and "kobot-02" in bodies[0]["error"]
    assert bodies[1]["ok"] is False and "DANCE" in bodies[1]["error"]
    assert bodies[2]["ok"] is True and bodies[2]["link_rejected"] == 3
    assert (
        srv.rejections["wrong_target"] == srv.rejections["bad_command"] == srv.rejections["not_request"] == 1
    )
    assert [c for c, _ in robot.calls] == ["STATUS"]


def test_client_ignores_forged_stale_and_reflected_replies(sock: socket.socket) -> None:
    """A fake robot answers with three bad replies before the good one."""
    client = LinkClient(KEY, "op")

    def fake_robot() -> None:
        data, addr = sock.recvfrom(2048)
        req = decode_frame(KEY, data)
        good = {"ok": True, "state": "IDLE"}
        sock.sendto(encode_frame(OTHER_KEY, KIND_REPLY, req.sender, req.counter, {"ok": True}), addr)
        sock.sendto(encode_frame(KEY, KIND_REPLY, req.sender, req.counter - 1, {"ok": True}), addr)
        sock.sendto(data, addr)  # the request reflected back
        sock.sendto(encode_frame(KEY, KIND_REPLY, req.sender, req.counter, good), addr)

    thread = threading.Thread(target=fake_robot)
    thread.start()
    reply = client.request(*sock.getsockname(), "status", timeout=2.0)
    thread.join(2.0)
    assert reply == {"ok": True, "state": "IDLE"}
    assert client.ignored_replies == 3


def test_client_counters_rise_across_restarts(tmp_path: Path) -> None:
    path = tmp_path / "state" / "op.counter.json"
    first = LinkClient(KEY, "op", path).next_counters(3)
    assert list(first) == sorted(first) and len(set(first)) == 3
    # A floor far ahead of the clock (as after the wall clock stepped back) still wins.
    ahead = time.time_ns() + 10**15
    path.write_text(json.dumps({"sender": "op", "counter": ahead}))
    second = LinkClient(KEY, "op", path).next_counters(1)
    assert second[0] == ahead + 1
    assert json.loads(path.read_text())["counter"] == ahead + 1


# -- junk, fuzz, limits -------------------------------------------------------------------

BASE = request(77, "START", sender="victim")

mutations = st.one_of(
    st.dictionaries(st.integers(0, len(BASE) - 1), st.integers(1, 255), min_size=1, max_size=8).map(
        lambda flips: bytes(b ^ flips.get(i, 0) for i, b in enumerate(BASE))
    ),
    st.integers(0, len(BASE) - 1).map(lambda n: BASE[:n]),
    st.binary(min_size=1, max_size=64).map(lambda extra: BASE + extra),
    st.binary(min_size=0, max_size=1100),
)


def test_mutated_and_random_datagrams_never_crash_and_are_counted(
    tmp_path: Path, robot: Robot, sock: socket.socket
) -> None:
    with LinkServer("127.0.0.1", 0, KEY, tmp_path / "c.json", robot, robot_id="kobot-01") as srv:

        @settings(
            max_examples=250, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
        )
        @given(data=mutations)
        def check(data: bytes) -> None:
            before = srv.rejected
            send(sock, srv, data)
            assert drain(srv, 1) == 1
            assert srv.rejected == before + 1

        check()
        assert robot.calls == [] and srv.accepted == 0


@settings(max_examples=500, deadline=None)
@given(data=st.binary(max_size=1200))
def test_decode_frame_only_raises_frame_error(data: bytes) -> None:
    with pytest.raises(link.FrameError) as exc:
        decode_frame(KEY, data)
    assert exc.value.reason in link.REJECT_REASONS


def test_oversized_is_dropped_even_when_authentic(
    server: LinkServer, robot: Robot, sock: socket.socket
) -> None:
    head = b"KL" + bytes((1, KIND_REQUEST, 1)) + b"t" + (5).to_bytes(8, "big")
    signed = head + json.dumps({"cmd": "START", "args": {"pad": "x" * 1200}}).encode()
    send(sock, server, signed + hmac.new(KEY, signed, hashlib.sha256).digest())
    send(sock, server, b"\0" * 60000)
    assert drain(server, 2) == 2
    assert server.rejections["oversized"] == 2 and robot.calls == []
    with pytest.raises(ValueError, match="exceeds"):
        encode_frame(KEY, KIND_REQUEST, "t", 5, {"pad": "x" * 1200})


def test_junk_flood_poll_is_bounded(server: LinkServer, sock: socket.socket) -> None:
    sent = 150
    for i in range(sent):
        send(sock, server, os.urandom(64) + bytes([i % 256]))
    time.sleep(0.05)
    t0 = time.perf_counter()
    first = server.poll(max_datagrams=10)
    elapsed = time.perf_counter() - t0
    assert first == 10
    assert elapsed < 0.05
    handled = first
    for _ in range(100):
        n = server.poll(max_datagrams=10)
        assert n <= 10
        handled += n
        if n == 0:
            break
    assert handled >= 10 and server.rejected == handled <= sent
    t0 = time.perf_counter()
    assert server.poll() == 0  # empty queue: returns at once, never blocks
    assert time.perf_counter() - t0 < 0.05


# -- key file -----------------------------------------------------------------------------


def write_key(path: Path, text: str, mode: int) -> Path:
    path.write_text(text)
    os.chmod(path, mode)
    return path


def test_key_file_0600_loads_stripped(tmp_path: Path) -> None:
    path = write_key(tmp_path / "fleet.key", "  " + "ab" * 16 + "\n", 0o600)
    assert load_key(path) == b"ab" * 16


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o620, 0o602])
def test_key_file_open_to_group_or_others_is_refused(tmp_path: Path, mode: int) -> None:
    path = write_key(tmp_path / "fleet.key", "ab" * 16, mode)
    with pytest.raises(KeyFileError, match=f"{mode:04o}.*chmod 600"):
        load_key(path)


@pytest.mark.parametrize(("text", "match"), [("", "empty"), ("\n  \n", "empty"), ("short", "at least")])
def test_key_file_empty_or_short_is_refused(tmp_path: Path, text: str, match: str) -> None:
    with pytest.raises(KeyFileError, match=match):
        load_key(write_key(tmp_path / "fleet.key", text, 0o600))


def test_missing_key_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(KeyFileError, match="No such file"):
        load_key(tmp_path / "absent.key")


def test_key_file_0700_and_0400_load(tmp_path: Path) -> None:
    """The rule is "no group or other bits": the owner's own bits are the owner's business."""
    for mode in (0o700, 0o400):
        assert load_key(write_key(tmp_path / f"k{mode:o}", "ab" * 16, mode)) == b"ab" * 16


def test_key_path_that_is_a_directory_is_refused_in_one_line(tmp_path: Path) -> None:
    with pytest.raises(KeyFileError, match="a directory") as exc:
        load_key(tmp_path)
    assert "Errno" not in str(exc.value)


@pytest.mark.skipif(os.geteuid() != 0, reason="chown to another user needs root")
def test_key_file_owned_by_another_user_is_refused(tmp_path: Path) -> None:
    path = write_key(tmp_path / "fleet.key", "ab" * 16, 0o600)
    os.chown(path, 4242, 4242)
    with pytest.raises(KeyFileError, match="owned by uid 4242"):
        load_key(path)


# -- durability, addressing and the sender table ----------------------------------------------


def test_a_request_whose_counter_cannot_be_persisted_is_refused_once_and_its_replays_are_dead(
    tmp_path: Path, robot: Robot, sock: socket.socket, monkeypatch: pytest.MonkeyPatch, caplog
) -> None:
    from kobot_agent.link import server as server_module

    real = server_module.write_json_atomic

    def full(*_a: object) -> None:
        raise OSError(28, "No space left on device")

    with LinkServer("127.0.0.1", 0, KEY, tmp_path / "c.json", robot, robot_id="kobot-01") as srv:
        monkeypatch.setattr(server_module, "write_json_atomic", full)
        captured = request(10, "RESET-LEARNING")
        for _ in range(50):
            send(sock, srv, captured)
        send(sock, srv, request(11, "STATUS"))  # changes nothing: answered all the same
        assert drain(srv, 51) == 51
        bodies = [decode_frame(KEY, sock.recv(2048)).body for _ in range(2)]
        assert bodies[0]["ok"] is False and "persist" in bodies[0]["error"]
        assert bodies[1]["ok"] is True
        assert [c for c, _ in robot.calls] == ["STATUS"]
        assert srv.rejections["replayed"] == 49 and srv.unpersisted
        monkeypatch.setattr(server_module, "write_json_atomic", real)
        srv._retry_at = 0.0  # the backoff has passed
        srv.poll()
        assert not srv.unpersisted
        send(sock, srv, captured)
        assert drain(srv, 1) == 1 and srv.rejections["replayed"] == 50
    assert json.loads((tmp_path / "c.json").read_text())["senders"] == {"tester": 11}
    assert sum("cannot persist" in r.getMessage() for r in caplog.records) == 1
    assert robot.calls == [("STATUS", {})]


@pytest.mark.parametrize("command", ["START", "STOP", "RESET-LEARNING"])
def test_a_state_changing_request_to_any_robot_is_refused(
    server: LinkServer, robot: Robot, sock: socket.socket, command: str
) -> None:
    send(sock, server, request(5, command, to="*"))
    send(sock, server, request(6, command, to="kobot-02"))
    send(sock, server, encode_frame(KEY, KIND_REQUEST, "tester", 7, {"cmd": command}))  # no "to"
    assert drain(server, 3) == 3
    bodies = [decode_frame(KEY, sock.recv(2048)).body for _ in range(3)]
    assert all(b["ok"] is False and "kobot-01" in b["error"] for b in bodies)
    assert robot.calls == [] and server.rejections["wrong_target"] == 3


def test_the_client_names_an_unnamed_robot_before_changing_it(server: LinkServer, robot: Robot) -> None:
    client = LinkClient(KEY, "op")
    with polling(server):
        reply = client.request(*server.address, "START", timeout=2.0)
    assert reply["ok"] is True and [c for c, _ in robot.calls] == ["STATUS", "START"]


def test_a_full_sender_table_forgets_the_lowest_counter_behind_a_floor(
    tmp_path: Path, robot: Robot, sock: socket.socket, monkeypatch: pytest.MonkeyPatch
) -> None:
    from kobot_agent.link import server as server_module

    monkeypatch.setattr(server_module, "MAX_SENDERS", 4)
    path = tmp_path / "c.json"
    with LinkServer("127.0.0.1", 0, KEY, path, robot, robot_id="kobot-01") as srv:
        for i in range(6):  # six senders, counters 100, 200, ...
            send(sock, srv, request(100 * (i + 1), sender=f"s{i}"))
        assert drain(srv, 6) == 6 and len(robot.calls) == 6 and srv.evicted == 2
        send(sock, srv, request(100, sender="s0"))  # forgotten, but its old counter is still dead
        send(sock, srv, request(150, sender="newcomer"))  # below the floor: a replay for all we know
        send(sock, srv, request(10**18, sender="newcomer"))  # a fresh clock-based counter gets in
        assert drain(srv, 3) == 3
    assert len(robot.calls) == 7 and srv.rejections["replayed"] == 2
    saved = json.loads(path.read_text())
    assert saved["floor"] == 300 and sorted(saved["senders"]) == ["newcomer", "s3", "s4", "s5"]
    with LinkServer("127.0.0.1", 0, KEY, path, robot, robot_id="kobot-01") as again:  # the floor persists
        send(sock, again, request(199, sender="s1"))
        assert drain(again, 1) == 1 and again.rejections["replayed"] == 1


@pytest.mark.parametrize(
    "doc",
    [
        {"format": "kobot-link-counters", "version": 1, "senders": {"a": 2**64}},
        {"format": "kobot-link-counters", "version": 1, "senders": {"a": 5}, "floor": -1},
        {"format": "kobot-link-counters", "version": 1, "senders": {"bad id": 5}},
        {"format": "kobot-link-counters", "version": 2, "senders": {}},
    ],
)
def test_a_counter_file_with_impossible_values_is_refused(tmp_path: Path, robot: Robot, doc: dict) -> None:
    state = tmp_path / "c.json"
    state.write_text(json.dumps(doc))
    with pytest.raises(LinkStateError, match="move it aside"):
        LinkServer("127.0.0.1", 0, KEY, state, robot, robot_id="kobot-01")


def test_client_counters_stop_at_the_wire_limit(tmp_path: Path) -> None:
    path = tmp_path / "op.counter.json"
    path.write_text(json.dumps({"sender": "op", "counter": 2**64 - 2}))
    client = LinkClient(KEY, "op", path)
    assert list(client.next_counters(1)) == [2**64 - 1]
    with pytest.raises(link.CounterError, match="--sender"):
        client.next_counters(1)
    path.write_text(json.dumps({"sender": "op", "counter": 2**64}))
    with pytest.raises(link.CounterError, match="beyond 2\\*\\*64 - 1"):
        LinkClient(KEY, "op", path).next_counters(1)


def test_a_reply_too_large_for_a_datagram_is_shortened_not_lost(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A STATUS after a long fault message once exceeded 1024 bytes and became a bare error."""
    fault = "could not open port /dev/serial/by-id/usb-Arduino_0043_95735353130351F0E1C1-if00: " * 3

    def handler(command: str, args: dict[str, Any]) -> dict[str, Any]:
        hal = {"mcu_state": "fault", "last_fault": fault, "serial": {f"c{i}": 10**9 for i in range(60)}}
        return {"ok": True, "state": "RUNNING", "epoch": 7, "hal": hal, "wheels": [0, 0]}

    client = LinkClient(KEY, "op@bench", tmp_path / "client-counter.json")
    srv = LinkServer("127.0.0.1", 0, KEY, tmp_path / "c.json", handler, robot_id="kobot-01")
    with srv, polling(srv), caplog.at_level("DEBUG", logger="kobot_agent.link.server"):
        replies = [client.request(*srv.address, "STATUS", timeout=2.0, to="kobot-01") for _ in range(3)]
    first = replies[0]
    assert (first["ok"], first["state"], first["epoch"], first["wheels"]) == (True, "RUNNING", 7, [0, 0])
    assert first["hal"] == {"mcu_state": "fault", "last_fault": fault}
    assert first["shortened"] == ["hal.serial"]
    assert srv.shortened == 3
    assert sum(r.levelname == "ERROR" and "shortened" in r.getMessage() for r in caplog.records) == 1
