"""sd_notify over a real AF_UNIX datagram socket, the watchdog environment, journald detection."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from hal.config import range_at
from kobot_agent import notify
from kobot_agent.config import AgentConfig

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def listener(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[socket.socket]:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    path = tmp_path / "notify.sock"
    sock.bind(str(path))
    sock.settimeout(2)
    monkeypatch.setenv("NOTIFY_SOCKET", str(path))
    yield sock
    sock.close()


def test_ready_watchdog_stopping_status_arrive(listener: socket.socket) -> None:
    assert notify.ready()
    assert listener.recv(4096) == b"READY=1"
    assert notify.watchdog()
    assert listener.recv(4096) == b"WATCHDOG=1"
    assert notify.status("RUNNING\nepoch 3")
    assert listener.recv(4096) == b"STATUS=RUNNING epoch 3"  # one assignment, not two
    assert notify.stopping()
    assert listener.recv(4096) == b"STOPPING=1"


def test_abstract_socket(monkeypatch: pytest.MonkeyPatch) -> None:
    name = f"kobot-agent-test-{os.getpid()}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind("\0" + name)
        sock.settimeout(2)
        monkeypatch.setenv("NOTIFY_SOCKET", "@" + name)
        assert notify.notify("READY=1\nSTATUS=up")
        assert sock.recv(4096) == b"READY=1\nSTATUS=up"


def test_no_socket_is_a_no_op(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    assert notify.ready() is False
    monkeypatch.setenv("NOTIFY_SOCKET", "")
    assert notify.watchdog() is False
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "nobody-listens.sock"))
    assert notify.ready() is False  # send fails: reported, never raised
    monkeypatch.setenv("NOTIFY_SOCKET", "vsock:2:1234")
    assert notify.ready() is False


def test_watchdog_interval(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    monkeypatch.delenv("WATCHDOG_USEC", raising=False)
    assert notify.watchdog_interval() is None
    monkeypatch.setenv("WATCHDOG_USEC", "10000000")
    assert notify.watchdog_interval() == 10.0
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    assert notify.watchdog_interval() == 10.0
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid() + 1))  # meant for another process
    assert notify.watchdog_interval() is None
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    for bad in ("0", "-5", "ten", ""):
        monkeypatch.setenv("WATCHDOG_USEC", bad)
        assert notify.watchdog_interval() is None


def unit_watchdog_s() -> float:
    """The unit's WatchdogSec= (deploy/kobot-agent.service), in seconds."""
    text = (ROOT / "deploy" / "kobot-agent.service").read_text()
    (value,) = re.findall(r"^WatchdogSec=(\d+)s$", text, re.M)
    return float(value)


def test_the_watchdog_is_fed_while_a_long_tick_waits(tmp_path: Path) -> None:
    """Issue 26 item 8: with the longest tick the config allows and the unit's WatchdogSec, the
    agent fed the watchdog once per tick, so systemd would have killed a healthy agent; it is now
    fed every third of WatchdogSec while the loop waits."""
    watchdog = unit_watchdog_s()
    tick = range_at(AgentConfig, "agent.tick_s").hi
    assert tick >= watchdog  # the case of the issue: a tick as long as the watchdog or longer
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(1.0)
    env = {**os.environ, "NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": str(int(watchdog * 1e6))}
    env.pop("WATCHDOG_PID", None)
    argv = [sys.executable, "-m", "kobot_agent.cli", "--hal", "sim", "--set", f"agent.tick_s={tick}"]
    proc = subprocess.Popen(argv, env=env, stderr=subprocess.DEVNULL)
    fed: list[float] = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                message = sock.recv(4096).decode()
            except TimeoutError:
                continue
            if message == "READY=1":
                ready = time.monotonic()
                deadline = ready + 1.3 * watchdog  # past the first watchdog timeout
            elif message == "WATCHDOG=1":
                fed.append(time.monotonic())
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        sock.close()
    gaps = [b - a for a, b in zip([ready, *fed], [*fed, deadline], strict=True)]
    # every third of WatchdogSec by design; half of it leaves room for a loaded machine
    assert len(fed) >= 3 and max(gaps) < watchdog / 2, (watchdog, [round(g, 2) for g in gaps])


LOGGER = """
import logging
from kobot_agent.logsetup import setup_logging, journald_on_stderr
setup_logging("info")
log = logging.getLogger("kobot_agent.x")
log.debug("hidden")
log.info("journald=%s", journald_on_stderr())
log.warning("two\\nlines")
try:
    1 / 0
except ZeroDivisionError:
    log.exception("boom")
"""


def run_logger(tmp_path: Path, journal_stream: str | None) -> list[str]:
    err = tmp_path / "stderr.txt"
    env = {k: v for k, v in os.environ.items() if k != "JOURNAL_STREAM"}
    env["PYTHONPATH"] = str(ROOT)
    with err.open("wb") as f:
        st = os.fstat(f.fileno())
        if journal_stream == "match":
            env["JOURNAL_STREAM"] = f"{st.st_dev}:{st.st_ino}"
        elif journal_stream == "other":
            env["JOURNAL_STREAM"] = f"{st.st_dev}:{st.st_ino + 1}"
        elif journal_stream is not None:
            env["JOURNAL_STREAM"] = journal_stream
        subprocess.run([sys.executable, "-c", LOGGER], stderr=f, env=env, check=True, timeout=20)
    return err.read_text().splitlines()


STAMP = r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3} "


def test_plain_stderr_has_timestamps_one_line_per_event(tmp_path: Path) -> None:
    lines = run_logger(tmp_path, None)
    assert len(lines) == 3, lines
    assert re.fullmatch(STAMP + r"INFO kobot_agent\.x: journald=False", lines[0])
    assert re.fullmatch(STAMP + r"WARNING kobot_agent\.x: two \| lines", lines[1])
    assert re.match(STAMP + r"ERROR kobot_agent\.x: boom \| Traceback", lines[2])
    assert lines[2].endswith("ZeroDivisionError: division by zero")


def test_journald_on_stderr_drops_timestamps_adds_priority(tmp_path: Path) -> None:
    lines = run_logger(tmp_path, "match")
    assert lines[0] == "<6>INFO kobot_agent.x: journald=True"
    assert lines[1] == "<4>WARNING kobot_agent.x: two | lines"
    assert lines[2].startswith("<3>ERROR kobot_agent.x: boom | Traceback") and len(lines) == 3


@pytest.mark.parametrize("value", ["other", "garbage", "12"])
def test_journal_stream_for_another_file_is_ignored(tmp_path: Path, value: str) -> None:
    lines = run_logger(tmp_path, value)
    assert re.fullmatch(STAMP + r"INFO kobot_agent\.x: journald=False", lines[0])
