"""deploy/kobot-agent.service: required directives, systemd-analyze verify and security exposure.

``systemd-analyze verify`` on the unit as shipped fails off-robot only because
``/opt/kobot-agent/current/bin/kobot-agent`` does not exist here, so it is run on a copy
whose ExecStart= points at this Python.  Verify exits 0 even for unknown keys or bad
values, so any diagnostic it prints about the file counts as a failure.  The exposure
score with systemd 252 is 1.5 (the issue asks for 4.0 or less).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parents[1] / "deploy" / "kobot-agent.service"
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
def test_security_exposure_at_most_4(tmp_path: Path) -> None:
    help_text = analyze("security", "--help").stdout
    if "--offline" not in help_text:
        pytest.skip("systemd-analyze security has no --offline here")
    r = analyze("security", "--offline=yes", "--no-pager", str(UNIT))
    m = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", r.stdout + r.stderr)
    assert m, r.stdout + r.stderr
    assert float(m.group(1)) <= 4.0, r.stdout
