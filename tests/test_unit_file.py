"""deploy/kobot-agent.service: required directives, systemd-analyze verify and security exposure.

``systemd-analyze verify`` on the unit as shipped fails off-robot only because
``/opt/kobot-agent/current/bin/kobot-agent`` does not exist here, so it is run on a copy
whose ExecStart= points at this Python.  Verify exits 0 even for unknown keys or bad
values, so any diagnostic it prints about the file counts as a failure.  The exposure
score with systemd 252 is 1.4 (issue 12 asks for 2.0 or less).  The start limit and the
resource limits are checked against the agent itself: how fast a start-time fault exits, that
the motors stop without the agent, and what the agent's peak memory and task count are.
"""

from __future__ import annotations

import importlib.util
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from helpers import wait_until

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "deploy" / "kobot-agent.service"
ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze not installed")


def directives() -> dict[str, list[str]]:
    found: dict[str, list[str]] = {}
    for line in UNIT.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith(("#", ";", "[")):
            key, _, value = line.partition("=")
            found.setdefault(key.strip(), []).append(value.strip())
    return found


def test_required_directives() -> None:
    d = directives()
    expect = {
        "Type": "notify",
        "NotifyAccess": "main",
        "Restart": "on-failure",
        "User": "kobot",
        "StateDirectory": "kobot-agent",
        "ConfigurationDirectory": "kobot-agent",
        "ExecStart": "/opt/kobot-agent/current/bin/kobot-agent --config /etc/kobot-agent/config.yaml",
        "DevicePolicy": "closed",
        "ProtectSystem": "strict",
        "CapabilityBoundingSet": "",
        "UMask": "0077",
        "ProtectProc": "invisible",
        "ProcSubset": "pid",
    }
    for key, value in expect.items():
        assert d.get(key) == [value], key
    for key in ("WatchdogSec", "RestartSec"):
        assert len(d.get(key, [])) == 1 and d[key][0], key
    assert set(d["SupplementaryGroups"][0].split()) == {"dialout", "video"}
    assert set(d["RestrictAddressFamilies"][0].split()) == {"AF_UNIX", "AF_INET", "AF_INET6"}
    assert "@system-service" in d["SystemCallFilter"]
    for key in (
        "NoNewPrivileges",
        "ProtectHome",
        "PrivateTmp",
        "LockPersonality",
        "RestrictRealtime",
        "RestrictNamespaces",
        "MemoryDenyWriteExecute",
        "ProtectKernelTunables",
        "ProtectKernelModules",
        "ProtectKernelLogs",
        "ProtectControlGroups",
        "ProtectClock",
        "ProtectHostname",
    ):
        assert d.get(key) == ["yes"], key
    # hardening must not hide the serial link or the camera
    assert d.get("PrivateDevices", ["no"]) == ["no"]
    allowed = {v.split()[0] for v in d["DeviceAllow"]}
    for dev in ("char-ttyAMA", "/dev/ttyS0", "char-ttyACM", "char-ttyUSB", "char-video4linux"):
        assert dev in allowed, dev
    for dev in ("char-media", "char-dma_heap", "char-vchiq"):
        assert dev in allowed, dev
    assert all(v.split()[1] == "rw" for v in d["DeviceAllow"])


def seconds(value: str) -> float:
    """A systemd time span such as ``3s``, ``10min`` or ``90`` in seconds."""
    units = {"": 1, "s": 1, "sec": 1, "min": 60, "m": 60, "h": 3600}
    m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*([a-z]*)", value)
    assert m and m.group(2) in units, value
    return float(m.group(1)) * units[m.group(2)]


def test_the_link_socket_and_peers_are_restricted() -> None:
    from kobot_agent.link import DEFAULT_PORT

    d = directives()
    assert d["SocketBindAllow"] == [f"udp:{DEFAULT_PORT}"] and d["SocketBindDeny"] == ["any"]
    assert d["IPAddressDeny"] == ["any"]
    allowed = d["IPAddressAllow"][0].split()
    assert {"localhost", "10.0.0.0/8", "172.16.0.0/12", "192.168.0.0/16"} <= set(allowed)


def kobot_args(port: str) -> list[str]:
    """A calibrated kobot backend on ``port``, no camera (BEECLUST needs no landmarks)."""
    settings = {
        "serial": {"port": port, "start_timeout_s": 1.0},
        "camera": {"enabled": False},
        "odometry": {"ticks_per_rev": 1440},
        "floor": {"floor": [60, 70, 50, 65], "bright": [930, 900, 950, 940]},
    }
    return ["--hal", "kobot", "--set", f"hal.kobot={yaml.safe_dump(settings, default_flow_style=True)}"]


def test_a_crash_loop_hits_the_start_limit_and_leaves_the_motors_off(tmp_path: Path) -> None:
    """Issue 12 item 15: a persistent exit-1 fault is restarted a few times, then left failed."""
    pytest.importorskip("serial")
    from hal.kobot.mcu_emulator import McuEmulator

    d = directives()
    interval, burst = seconds(d["StartLimitIntervalSec"][0]), int(d["StartLimitBurst"][0])
    restart = seconds(d["RestartSec"][0])
    assert interval > 0 and 1 <= burst <= 10, "StartLimitIntervalSec=0 restarts a crash loop forever"
    # the fault: no microcontroller on the port; the agent exits 1 (restartable), not 2
    t0 = time.monotonic()
    missing = subprocess.run(
        [sys.executable, "-m", "kobot_agent.cli", *kobot_args(str(tmp_path / "no-mcu"))],
        capture_output=True,
        text=True,
        timeout=60,
    )
    cycle = time.monotonic() - t0 + restart
    assert missing.returncode == 1 and "Traceback" not in missing.stderr, missing.stderr
    assert burst * cycle < interval, f"{burst} starts of {cycle:.1f} s do not fit {interval:.0f} s"
    # while the unit sits failed nothing drives: a killed agent's wheels stop by the MCU's watchdog
    wheels: list[tuple[int, int]] = []
    with McuEmulator(on_wheels=lambda left, right: wheels.append((left, right))) as emu:
        argv = [sys.executable, "-m", "kobot_agent.cli", *kobot_args(emu.path)]
        proc = subprocess.Popen(argv, stderr=subprocess.DEVNULL)
        try:
            assert wait_until(lambda: bool(wheels) and wheels[-1] != (0, 0), 20), "the robot never drove"
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
            killed = len(wheels)
            assert wait_until(lambda: wheels[-1] == (0, 0) and len(wheels) > killed, 1.0), wheels[-3:]
        finally:
            proc.kill()
            proc.wait()


def _bench() -> object:
    spec = importlib.util.spec_from_file_location(
        "bench_agent_memory", ROOT / "benchmarks" / "bench_agent_memory.py"
    )
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def size(value: str) -> float:
    """A systemd size such as ``256M`` in MiB."""
    m = re.fullmatch(r"(\d+)([KMG])", value)
    assert m, value
    return int(m.group(1)) * {"K": 1 / 1024, "M": 1, "G": 1024}[m.group(2)]


def test_memory_and_task_limits_leave_headroom_over_the_measured_agent() -> None:
    """MemoryMax= and TasksMax= against the agent on the kobot backend, measured here and now."""
    pytest.importorskip("serial")
    pytest.importorskip("cv2")
    d = directives()
    memory_max, tasks_max = size(d["MemoryMax"][0]), int(d["TasksMax"][0])
    assert memory_max <= 512, "a Pi 3B+ has 1 GB for everything"
    measured = _bench().run(8.0)  # type: ignore[attr-defined]
    assert measured["exit"] == 0, measured
    assert memory_max >= 3 * measured["peak_rss_mb"], measured
    assert tasks_max >= 3 * measured["peak_threads"], measured


def adapted_copy(tmp_path: Path) -> Path:
    text = UNIT.read_text()
    text, n = re.subn(r"(?m)^ExecStart=\S+", f"ExecStart={sys.executable}", text)
    assert n == 1
    copy = tmp_path / UNIT.name
    copy.write_text(text)
    return copy


def analyze(*args: str) -> subprocess.CompletedProcess[str]:
    assert ANALYZE is not None
    return subprocess.run([ANALYZE, *args], capture_output=True, text=True, timeout=30)


@needs_analyze
def test_systemd_analyze_verify(tmp_path: Path) -> None:
    copy = adapted_copy(tmp_path)
    r = analyze("verify", str(copy))
    complaints = [line for line in (r.stdout + r.stderr).splitlines() if copy.name in line]
    assert r.returncode == 0 and complaints == [], r.stdout + r.stderr


@needs_analyze
def test_verify_catches_a_bad_unit(tmp_path: Path) -> None:
    """Guards the test above: a misspelt key must produce a complaint."""
    copy = adapted_copy(tmp_path)
    copy.write_text(copy.read_text().replace("ProtectClock=", "ProtectClok="))
    r = analyze("verify", str(copy))
    assert "ProtectClok" in r.stdout + r.stderr


@needs_analyze
def test_security_exposure_at_most_2(tmp_path: Path) -> None:
    help_text = analyze("security", "--help").stdout
    if "--offline" not in help_text:
        pytest.skip("systemd-analyze security has no --offline here")
    r = analyze("security", "--offline=yes", "--no-pager", str(UNIT))
    m = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", r.stdout + r.stderr)
    assert m, r.stdout + r.stderr
    assert float(m.group(1)) <= 2.0, r.stdout
