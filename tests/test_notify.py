"""sd_notify over a real AF_UNIX datagram socket, the watchdog environment, journald detection."""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from kobot_agent import notify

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
