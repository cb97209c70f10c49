"""The authenticated UDP link (protocol 2: sessions) over real sockets on 127.0.0.1 (ephemeral ports)."""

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
    HELLO,
    KIND_REPLY,
    KIND_REQUEST,
    STATE_CHANGING,
    KeyFileError,
    LinkClient,
    LinkServer,
    LinkTimeout,
    decode_frame,
    encode_frame,
    load_key,
)
from kobot_agent.link.client import RESEND_S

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
def server(robot: Robot) -> Iterator[LinkServer]:
    with LinkServer("127.0.0.1", 0, KEY, robot, robot_id="kobot-01") as srv:
        yield srv


@pytest.fixture
def sock() -> Iterator[socket.socket]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    yield s
    s.close()


@contextlib.contextmanager
def polling(*servers: LinkServer, batch: int = 16) -> Iterator[None]:
    """Poll the servers on a background thread, as the tick loop would (``batch`` per poll)."""
    stop = threading.Event()

    def run() -> None:
        while not stop.is_set():
            if not sum(srv.poll(batch) for srv in servers):
                stop.wait(0.0005 if batch > 16 else 0.002)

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
    srv: LinkServer | None,
    counter: int,
    command: str = "STATUS",
    sender: str = "tester",
    key: bytes = KEY,
    session: int | None = None,
    **body: Any,
) -> bytes:
    """A request in ``srv``'s current session (or ``session``)."""
    session = srv.session if session is None else session
    body = {"cmd": command, "args": {}, "to": "kobot-01", **body}
    return encode_frame(key, KIND_REQUEST, sender, counter, body, session)


def send(s: socket.socket, srv: LinkServer, data: bytes) -> None:
    s.sendto(data, srv.address)


def replies(s: socket.socket, n: int) -> list[Any]:
    return [decode_frame(KEY, s.recv(2048)) for _ in range(n)]


# -- the documented layout, decoded independently ------------------------------------------------------

DOC = Path(__file__).resolve().parents[1] / "docs" / "link-protocol.md"


def test_the_documented_example_decodes_by_the_documented_table() -> None:
    """docs/link-protocol.md's hex dump, read field by field as its table says (hashlib and
    int.from_bytes, not decode_frame), and the project's encoder makes the same bytes."""
    text = DOC.read_text()
    dump = text[text.index("### Example") :].split("```")[1]
    data = bytes(int(h, 16) for line in dump.strip().splitlines() for h in line[6:53].split())
    key = b"0123456789abcdef0123456789abcdef"
    assert len(data) == 101 and data[:2] == b"KL" and data[2] == 2 and data[3] == ord("Q")
    n = data[4]
    sender = data[5 : 5 + n].decode("ascii")
    session = int.from_bytes(data[5 + n : 13 + n], "big")
    counter = int.from_bytes(data[13 + n : 21 + n], "big")
    body = json.loads(data[21 + n : -32])
    assert (sender, session, counter) == ("op@lab", 0x1D0C5E55A0B1C2D3, 1765500000000000000)
    assert body == {"cmd": "STATUS", "args": {}, "to": "kobot-01"}
    assert hmac.compare_digest(hmac.new(key, data[:-32], hashlib.sha256).digest(), data[-32:])
    assert data[-32:].hex().startswith("4dd79128") and "4dd79128" in text
    assert encode_frame(key, KIND_REQUEST, sender, counter, body, session) == data


# -- round trips --------------------------------------------------------------------------


def test_each_command_round_trips(server: LinkServer, robot: Robot, tmp_path: Path) -> None:
    client = LinkClient(KEY, "op@bench", tmp_path / "client-counter.json")
    with polling(server):
        answers = {cmd: client.request(*server.address, cmd, timeout=2.0, to="kobot-01") for cmd in COMMANDS}
    assert [c for c, _ in robot.calls] == list(COMMANDS)
    assert all(r["ok"] is True for r in answers.values())
    status = answers["STATUS"]
    for field in ("robot_id", "state", "method", "epoch", "link_rejected", "uptime_s", "version"):
        assert field in status
    assert status["state"] == "STOPPED" and status["link_rejected"] == 0
    assert answers["START"]["state"] == "RUNNING"
    assert server.accepted == len(COMMANDS) and server.rejected == 0
    assert server.hellos == len(COMMANDS)  # each request asked the session first
    assert client.last_session == server.session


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


def test_a_hello_hands_out_the_session_and_changes_nothing(
    server: LinkServer, robot: Robot, sock: socket.socket
) -> None:
    send(sock, server, request(server, 5, "START", session=HELLO))
    assert drain(server, 1) == 1
    (frame,) = replies(sock, 1)
    assert (frame.kind, frame.sender, frame.counter, frame.session) == (
        KIND_REPLY,
        "tester",
        5,
        server.session,
    )
    assert frame.body["ok"] is True and frame.body["hello"] is True and frame.body["robot_id"] == "kobot-01"
    assert robot.calls == []  # a hello runs nothing, whatever its body says
    send(sock, server, request(server, 5, "START", session=HELLO))  # its replay: no second answer
    assert drain(server, 1) == 1 and server.duplicates == 1


def test_reply_is_signed_and_echoes_sender_counter_and_session(
    server: LinkServer, sock: socket.socket
) -> None:
    send(sock, server, request(server, 41, sender="echo-me"))
    assert drain(server, 1) == 1
    frame = decode_frame(KEY, sock.recv(2048))
    assert (frame.kind, frame.sender, frame.counter) == (KIND_REPLY, "echo-me", 41)
    assert frame.session == server.session and frame.body["robot_id"] == "kobot-01"
    with pytest.raises(link.FrameError):
        decode_frame(OTHER_KEY, encode_frame(KEY, KIND_REPLY, "x", 1, frame.body))


def test_args_reach_the_handler(server: LinkServer, robot: Robot, sock: socket.socket) -> None:
    send(sock, server, request(server, 3, "RESET-LEARNING", args={"why": "x"}))
    drain(server, 1)
    assert robot.calls == [("RESET-LEARNING", {"why": "x"})]


# -- authentication and replay ------------------------------------------------------------


def test_wrong_key_is_rejected_and_counted(server: LinkServer, robot: Robot, tmp_path: Path) -> None:
    client = LinkClient(OTHER_KEY, "intruder")
    with polling(server), pytest.raises(LinkTimeout):
        client.request(*server.address, "START", timeout=0.3)
    assert server.rejections["bad_mac"] >= 1 and server.rejected == server.rejections["bad_mac"]
    assert robot.calls == []


def test_replay_is_rejected_also_after_restart(robot: Robot, server: LinkServer, sock: socket.socket) -> None:
    captured = request(server, 1000, "START")
    send(sock, server, captured)
    send(sock, server, captured)  # an exact repeat: a retransmission for all the robot knows
    send(sock, server, request(server, 999, "STOP"))  # older counter, never seen: still stale
    assert drain(server, 3) == 3
    assert [c for c, _ in robot.calls] == ["START"]
    assert server.rejections["replayed"] == 1 and server.duplicates == 1
    server.close()
    with LinkServer("127.0.0.1", 0, KEY, robot, robot_id="kobot-01") as restarted:
        assert restarted.session != server.session  # a new session: the old one's requests are dead
        send(sock, restarted, captured)
        assert drain(restarted, 1) == 1
        assert restarted.rejections["stale_session"] == 1 and len(robot.calls) == 1
        send(sock, restarted, request(restarted, 5, "STOP"))  # the new session starts from scratch
        drain(restarted, 1)
    assert [c for c, _ in robot.calls] == ["START", "STOP"]


def test_nothing_is_written_to_disk(tmp_path: Path, robot: Robot, sock: socket.socket, monkeypatch) -> None:
    """Protocol 2 keeps its counters in memory: a full disk cannot refuse a STOP."""
    monkeypatch.chdir(tmp_path)
    with LinkServer("127.0.0.1", 0, KEY, tmp_path / "ignored.json", robot, robot_id="kobot-01") as srv:
        send(sock, srv, request(srv, 7, "STOP"))
        assert drain(srv, 1) == 1
    assert [c for c, _ in robot.calls] == ["STOP"] and list(tmp_path.iterdir()) == []


def test_counters_are_per_sender(server: LinkServer, robot: Robot, sock: socket.socket) -> None:
    send(sock, server, request(server, 50, sender="a"))
    send(sock, server, request(server, 10, sender="b"))
    drain(server, 2)
    assert len(robot.calls) == 2 and server.rejected == 0


def test_authentic_but_refused_requests_get_a_signed_error(robot: Robot, sock: socket.socket) -> None:
    with LinkServer("127.0.0.1", 0, KEY, robot, robot_id="kobot-01") as srv:
        send(sock, srv, request(srv, 1, "STATUS", to="kobot-02"))
        send(sock, srv, request(srv, 2, "DANCE"))
        send(sock, srv, encode_frame(KEY, KIND_REPLY, "tester", 3, {"ok": True}, srv.session))
        send(sock, srv, request(srv, 4, "STATUS", to="kobot-01"))
        assert drain(srv, 4) == 4
        bodies = [f.body for f in replies(sock, 3)]
    assert bodies[0]["ok"] is False and "kobot-02" in bodies[0]["error"]
    assert bodies[1]["ok"] is False and "DANCE" in bodies[1]["error"]
    assert bodies[2]["ok"] is True and bodies[2]["link_rejected"] == 3
    assert (
        srv.rejections["wrong_target"] == srv.rejections["bad_command"] == srv.rejections["not_request"] == 1
    )
    assert [c for c, _ in robot.calls] == ["STATUS"]


def test_a_version_1_client_gets_one_clear_error(robot: Robot, sock: socket.socket) -> None:
    """An old kobot-fleet (link protocol 1) is told to upgrade instead of timing out in silence.

    The request is built by hand from protocol 1's documented layout (no session field), and
    the answer is read the same way.
    """
    sender = b"op@lab"
    signed = b"KL\x01Q" + bytes([len(sender)]) + sender + (77).to_bytes(8, "big")
    signed += b'{"cmd":"STOP","args":{},"to":"kobot-01"}'
    old = signed + hmac.new(KEY, signed, hashlib.sha256).digest()
    with LinkServer("127.0.0.1", 0, KEY, robot, robot_id="kobot-01") as srv:
        send(sock, srv, old)
        send(sock, srv, old)  # at most one answer a second: never an amplifier for replays
        assert drain(srv, 2) == 2
        data = sock.recv(2048)
        with pytest.raises(TimeoutError):
            sock.settimeout(0.2)
            sock.recv(2048)
    assert data[:4] == b"KLR"[:2] + b"\x01R" and data[5 : 5 + len(sender)] == sender
    assert int.from_bytes(data[5 + len(sender) : 13 + len(sender)], "big") == 77
    assert hmac.compare_digest(hmac.new(KEY, data[:-32], hashlib.sha256).digest(), data[-32:])
    body = json.loads(data[13 + len(sender) : -32])
    assert body["ok"] is False and "link protocol 2" in body["error"] and "upgrade" in body["error"]
    assert robot.calls == [] and srv.rejections["old_version"] == 2


def test_client_ignores_forged_stale_and_reflected_replies(sock: socket.socket) -> None:
    """A fake robot answers the hello, then sends three bad replies before the good one."""
    client = LinkClient(KEY, "op")

    def fake_robot() -> None:
        data, addr = sock.recvfrom(2048)
        hello = decode_frame(KEY, data)
        sock.sendto(
            encode_frame(KEY, KIND_REPLY, hello.sender, hello.counter, {"ok": True, "hello": True}, 9), addr
        )
        data, addr = sock.recvfrom(2048)
        req = decode_frame(KEY, data)
        assert req.session == 9
        good = {"ok": True, "state": "IDLE"}
        sock.sendto(encode_frame(OTHER_KEY, KIND_REPLY, req.sender, req.counter, {"ok": True}, 9), addr)
        sock.sendto(encode_frame(KEY, KIND_REPLY, req.sender, req.counter - 1, {"ok": True}, 9), addr)
        sock.sendto(data, addr)  # the request reflected back
        sock.sendto(encode_frame(KEY, KIND_REPLY, req.sender, req.counter, good, 9), addr)

    thread = threading.Thread(target=fake_robot)
    thread.start()
    reply = client.request(*sock.getsockname(), "status", timeout=2.0)
    thread.join(2.0)
    assert reply == {"ok": True, "state": "IDLE"}
    assert client.ignored_replies == 3


def test_a_lost_datagram_is_sent_again_and_the_request_still_answered(sock: socket.socket) -> None:
    """A robot that drops the first copy of each request (a flood filled its buffer) still answers."""
    client = LinkClient(KEY, "op")
    seen: list[int] = []

    def lossy_robot() -> None:
        for _ in range(4):  # hello, its retransmission, request, its retransmission
            data, addr = sock.recvfrom(2048)
            frame = decode_frame(KEY, data)
            seen.append(frame.counter)
            if seen.count(frame.counter) == 2:
                body = {"ok": True, "hello": True} if frame.session == HELLO else {"ok": True}
                sock.sendto(encode_frame(KEY, KIND_REPLY, frame.sender, frame.counter, body, 3), addr)

    thread = threading.Thread(target=lossy_robot)
    thread.start()
    t0 = time.monotonic()
    assert client.request(*sock.getsockname(), "STATUS", timeout=3.0) == {"ok": True}
    thread.join(2.0)
    assert len(seen) == 4 and len(set(seen)) == 2  # the same two datagrams, each sent twice
    assert time.monotonic() - t0 >= 2 * RESEND_S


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

SESSION = 0x0123456789ABCDEF
BASE = request(None, 77, "START", sender="victim", session=SESSION)

mutations = st.one_of(
    st.dictionaries(st.integers(0, len(BASE) - 1), st.integers(1, 255), min_size=1, max_size=8).map(
        lambda flips: bytes(b ^ flips.get(i, 0) for i, b in enumerate(BASE))
    ),
    st.integers(0, len(BASE) - 1).map(lambda n: BASE[:n]),
    st.binary(min_size=1, max_size=64).map(lambda extra: BASE + extra),
    st.binary(min_size=0, max_size=1100),
)


def test_mutated_and_random_datagrams_never_crash_and_are_counted(robot: Robot, sock: socket.socket) -> None:
    with LinkServer("127.0.0.1", 0, KEY, robot, robot_id="kobot-01") as srv:
        srv.session = SESSION  # the session BASE was made in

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


@settings(max_examples=200, deadline=None, derandomize=True)
@given(key=st.binary(min_size=1, max_size=200), data=st.binary(max_size=1100))
def test_the_servers_hmac_is_hmac_sha256(key: bytes, data: bytes) -> None:
    """The server's precomputed-pad HMAC (wire.Mac) against the standard library's."""
    from kobot_agent.link.wire import Mac

    assert Mac(key).tag(data) == hmac.new(key, data, hashlib.sha256).digest()


@settings(max_examples=500, deadline=None)
@given(data=st.binary(max_size=1200))
def test_decode_frame_only_raises_frame_error(data: bytes) -> None:
    with pytest.raises(link.FrameError) as exc:
        decode_frame(KEY, data)
    assert exc.value.reason in link.REJECT_REASONS


def test_oversized_is_dropped_even_when_authentic(
    server: LinkServer, robot: Robot, sock: socket.socket
) -> None:
    head = (
        b"KL"
        + bytes((2, KIND_REQUEST, 1))
        + b"t"
        + server.session.to_bytes(8, "big")
        + (5).to_bytes(8, "big")
    )
    signed = head + json.dumps({"cmd": "START", "args": {"pad": "x" * 2100}}).encode()
    send(sock, server, signed + hmac.new(KEY, signed, hashlib.sha256).digest())
    send(sock, server, b"\0" * 60000)
    assert drain(server, 2) == 2
    assert server.rejections["oversized"] == 2 and robot.calls == []
    with pytest.raises(ValueError, match="exceeds"):
        encode_frame(KEY, KIND_REQUEST, "t", 5, {"pad": "x" * 2100})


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


def test_junk_is_refused_by_its_header_before_any_hmac(
    server: LinkServer, sock: socket.socket, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Random bytes, another session, a replayed counter: refused without computing a tag."""
    from kobot_agent.link.wire import Mac

    send(sock, server, request(server, 10, sender="known"))
    assert drain(server, 1) == 1
    calls = []
    real = Mac.verify
    monkeypatch.setattr(Mac, "verify", lambda *a: calls.append(1) or real(*a))
    junk = [
        os.urandom(100),
        b"KL\x07" + os.urandom(90),
        request(server, 11, session=server.session ^ 1),  # an earlier session's request
        request(server, 9, sender="known"),  # below the known sender's counter
        encode_frame(KEY, KIND_REPLY, "known", 12, {}, server.session),
    ]
    for data in junk:
        send(sock, server, data)
    assert drain(server, len(junk)) == len(junk)
    assert calls == [] and server.rejected == len(junk)
    assert (server.rejections["stale_session"], server.rejections["replayed"]) == (1, 1)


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


# -- addressing and the sender table ---------------------------------------------------------------


@pytest.mark.parametrize("command", ["START", "STOP", "RESET-LEARNING"])
def test_a_state_changing_request_to_any_robot_is_refused(
    server: LinkServer, robot: Robot, sock: socket.socket, command: str
) -> None:
    send(sock, server, request(server, 5, command, to="*"))
    send(sock, server, request(server, 6, command, to="kobot-02"))
    send(
        sock, server, encode_frame(KEY, KIND_REQUEST, "tester", 7, {"cmd": command}, server.session)
    )  # no "to"
    assert drain(server, 3) == 3
    bodies = [f.body for f in replies(sock, 3)]
    assert all(b["ok"] is False and "kobot-01" in b["error"] for b in bodies)
    assert robot.calls == [] and server.rejections["wrong_target"] == 3


def test_the_client_names_an_unnamed_robot_by_its_hello(server: LinkServer, robot: Robot) -> None:
    client = LinkClient(KEY, "op")
    with polling(server):
        reply = client.request(*server.address, "START", timeout=2.0)
    assert reply["ok"] is True and [c for c, _ in robot.calls] == ["START"]


def test_a_full_sender_table_starts_a_new_session_and_shuts_nobody_out(
    robot: Robot, sock: socket.socket, monkeypatch: pytest.MonkeyPatch
) -> None:
    from kobot_agent.link import server as server_module

    monkeypatch.setattr(server_module, "MAX_SENDERS", 4)
    top = 2**64 - 1
    with LinkServer("127.0.0.1", 0, KEY, robot, robot_id="kobot-01") as srv:
        first = srv.session
        captured = [request(srv, top, sender=f"s{i}") for i in range(4)]  # four senders at the top
        for data in captured:
            send(sock, srv, data)
        assert drain(srv, 4) == 4 and len(robot.calls) == 4
        replies(sock, 4)
        send(sock, srv, request(srv, top, "STOP", sender="s4"))  # a fifth: the table is full
        assert drain(srv, 1) == 1
        (changed,) = replies(sock, 1)
        assert changed.body["session_changed"] is True and changed.session == srv.session != first
        assert len(robot.calls) == 4 and srv.rotations == 1  # the STOP of the old session did not run
        for data in captured:  # every request of the old session is dead
            send(sock, srv, data)
        assert drain(srv, 4) == 4 and srv.rejections["stale_session"] == 4 and len(robot.calls) == 4
        with polling(srv):  # a newcomer, and s0 itself, get in with any counter
            assert LinkClient(KEY, "newcomer").request(*srv.address, "STOP", timeout=2.0, to="kobot-01")["ok"]
            assert LinkClient(KEY, "s0").request(*srv.address, "STATUS", timeout=2.0)["ok"]
    assert [c for c, _ in robot.calls][-2:] == ["STOP", "STATUS"]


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
    """A STATUS after a long fault message once exceeded the datagram and became a bare error."""
    fault = "could not open port /dev/serial/by-id/usb-Arduino_0043_95735353130351F0E1C1-if00: " * 3

    def handler(command: str, args: dict[str, Any]) -> dict[str, Any]:
        hal = {"mcu_state": "fault", "last_fault": fault, "serial": {f"c{i}": 10**9 for i in range(120)}}
        return {"ok": True, "state": "RUNNING", "epoch": 7, "hal": hal, "wheels": [0, 0]}

    client = LinkClient(KEY, "op@bench", tmp_path / "client-counter.json")
    srv = LinkServer("127.0.0.1", 0, KEY, handler, robot_id="kobot-01")
    with srv, polling(srv), caplog.at_level("DEBUG", logger="kobot_agent.link.server"):
        replies = [client.request(*srv.address, "STATUS", timeout=2.0, to="kobot-01") for _ in range(3)]
    first = replies[0]
    assert (first["ok"], first["state"], first["epoch"], first["wheels"]) == (True, "RUNNING", 7, [0, 0])
    assert first["hal"] == {"mcu_state": "fault", "last_fault": fault}
    assert first["shortened"] == ["hal.serial"]
    assert srv.shortened == 3
    assert sum(r.levelname == "ERROR" and "shortened" in r.getMessage() for r in caplog.records) == 1
