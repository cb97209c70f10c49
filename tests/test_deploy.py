"""deploy/install.sh and deploy/fleet, the fleet side against real OpenSSH servers on 127.0.0.1.

Two ``sshd -D`` instances on free loopback ports are the "robots" (keys generated in a
temporary folder; the ssh user is the current user).  Each robot has its own install
prefix, etc dir, state dir and link port, and, as CI has no systemd, a ``service_manager``
from the inventory: a small script that runs ``<prefix>/current/bin/kobot-agent`` in the
background with a pid file, on the sim backend with the link enabled.  A third inventory
entry points at a port where nothing listens.

Test shortcut (docs/deploy.md): the wheels are installed with ``--no-deps --no-index`` into
venvs made with ``--system-site-packages``, and the agents get numpy and PyYAML from this
interpreter's site through a PYTHONPATH folder that links only those two (the project's own
installed copy must not shadow the deployed release).  A real robot installs deps normally.

The ssh tests share one rig and run in file order: each one starts from where the previous
one left the robots (robot-a and robot-b on 9.0.1 after the first, and so on).
"""

from __future__ import annotations

import contextlib
import ctypes
import getpass
import hashlib
import json
import os
import re
import shutil
import signal
import socket
import stat
import subprocess
import sys
import time
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy
import pytest
import yaml

from kobot_agent.methods.base import Outcome
from kobot_agent.trace import TraceFile, TraceRow
from tools.fleet import main as kobot_fleet

ROOT = Path(__file__).resolve().parents[1]
FLEET = ROOT / "deploy" / "fleet"
INSTALL = ROOT / "deploy" / "install.sh"
SSHD = Path("/usr/sbin/sshd")
V1, V2 = "9.0.1", "9.0.2"
BUILD_IGNORE = shutil.ignore_patterns(
    ".git", ".venv", "build", "dist", "collected", "*.egg-info", "__pycache__", ".*cache", ".hypothesis"
)

needs_ssh = pytest.mark.needs(
    bool(SSHD.exists() and shutil.which("ssh") and shutil.which("ssh-keygen") and shutil.which("rsync")),
    "needs openssh-server, openssh-client and rsync (.ci/run installs them)",
    "KOBOT_REQUIRE_SSHD",
)
needs_root = pytest.mark.skipif(
    os.geteuid() != 0, reason="deploy/fleet runs install.sh with sudo for non-root logins"
)


# --- wheels -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def trees(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Copies of this checkout whose kobot_agent.__version__ is 9.0.1 and 9.0.2."""
    out = {}
    for version in (V1, V2):
        tree = tmp_path_factory.mktemp(f"src-{version}") / "kobot-agent"
        shutil.copytree(ROOT, tree, ignore=BUILD_IGNORE)
        init = tree / "kobot_agent" / "__init__.py"
        text, n = re.subn(r'__version__ = "[^"]*"', f'__version__ = "{version}"', init.read_text())
        assert n == 1
        init.write_text(text)
        out[version] = tree
    return out


@pytest.fixture(scope="module")
def wheels(trees: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Both versions built at once with ``pip wheel --no-deps`` (as deploy/fleet builds)."""
    out_dir = tmp_path_factory.mktemp("wheels")
    builds = [
        subprocess.Popen(
            [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out_dir / v), str(tree)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        for v, tree in trees.items()
    ]
    for proc in builds:
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err.decode()
    return {v: next((out_dir / v).glob(f"kobot_agent-{v}-*.whl")) for v in trees}


# --- install.sh on this machine (no ssh) --------------------------------------------------------


def install_env(root: Path) -> dict[str, str]:
    recorder = root / "systemctl"
    recorder.write_text(  # records its calls; "enabled" once enable ran
        '#!/bin/sh\nd=$(dirname "$0")\necho "$@" >>"$d/systemctl.log"\n'
        'case $1 in is-enabled) [ -f "$d/enabled" ] ;; enable) touch "$d/enabled" ;; esac\n'
    )
    recorder.chmod(0o755)
    return {
        **os.environ,
        "KOBOT_PREFIX": str(root / "opt"),
        "KOBOT_ETC": str(root / "etc"),
        "KOBOT_UNIT_DIR": str(root / "unit"),
        "KOBOT_SKIP_USER": "1",
        "KOBOT_SYSTEMCTL": str(recorder),
        "KOBOT_PYTHON": sys.executable,
        "KOBOT_PIP_ARGS": "--no-deps --no-index",
    }


def install_sh(env: dict[str, str], *args: str | Path, ok: bool = True) -> dict[str, str]:
    proc = subprocess.run(
        ["bash", str(INSTALL), *map(str, args)], env=env, capture_output=True, text=True, timeout=120
    )
    assert (proc.returncode == 0) == ok, proc.stderr
    return {**dict(line.split("=", 1) for line in proc.stdout.splitlines()), "stderr": proc.stderr}


def snapshot(*roots: Path) -> dict[str, tuple[Any, ...]]:
    """Every path under ``roots``: type, mode, mtime, symlink target or content hash."""
    out: dict[str, tuple[Any, ...]] = {}
    for root in roots:
        for path in sorted(root.rglob("*")):
            st = path.lstat()
            if stat.S_ISLNK(st.st_mode):
                out[str(path)] = ("link", os.readlink(path), st.st_mtime_ns)
            elif stat.S_ISREG(st.st_mode):
                digest = hashlib.sha256(path.read_bytes()).hexdigest()
                out[str(path)] = ("file", st.st_mode, st.st_mtime_ns, digest)
            else:
                out[str(path)] = ("dir", st.st_mode, st.st_mtime_ns)
    return out


def installed_version(release: Path) -> str:
    """The kobot-agent version importlib.metadata sees in a release venv."""
    code = "import importlib.metadata as m; print(m.version('kobot-agent'))"
    argv = [release / "bin" / "python", "-I", "-c", code]  # -I: not this checkout's egg-info
    return subprocess.check_output(argv, text=True, timeout=30).strip()


def test_install_sh_is_idempotent_keeps_the_config_and_the_previous_release(
    tmp_path: Path, wheels: dict[str, Path]
) -> None:
    env = install_env(tmp_path)
    opt, etc = tmp_path / "opt", tmp_path / "etc"
    etc.mkdir()
    (etc / "config.yaml").write_text("robot: {id: hand-edited}\n")
    new_config = tmp_path / "new-config.yaml"
    new_config.write_text("robot: {id: from-the-fleet}\n")
    unit = ROOT / "deploy" / "kobot-agent.service"

    first = install_sh(env, "install", "--wheel", wheels[V1], "--config", new_config, "--unit", unit)
    assert (first["installed"], first["switched_from"], first["config"], first["unit"]) == (
        "yes",
        "none",
        "kept",
        "installed",
    )
    assert os.readlink(opt / "current") == f"releases/{V1}"
    assert installed_version(opt / "current") == V1
    assert (etc / "config.yaml").read_text() == "robot: {id: hand-edited}\n"  # never overwritten
    assert (etc / "config.yaml.new").read_text() == new_config.read_text()
    exec_start = re.search(r"^ExecStart=.*$", (tmp_path / "unit" / "kobot-agent.service").read_text(), re.M)
    assert (
        exec_start and exec_start[0] == f"ExecStart={opt}/current/bin/kobot-agent --config {etc}/config.yaml"
    )
    calls = (tmp_path / "systemctl.log").read_text().splitlines()
    assert calls == [
        "daemon-reload",
        "is-enabled --quiet kobot-agent.service",
        "enable --quiet kobot-agent.service",
    ]

    before = snapshot(opt, etc, tmp_path / "unit")
    again = install_sh(env, "install", "--wheel", wheels[V1], "--config", new_config, "--unit", unit)
    assert (again["installed"], again["config"], again["unit"]) == ("no", "kept", "unchanged")
    assert "switched_from" not in again
    assert snapshot(opt, etc, tmp_path / "unit") == before
    assert "daemon-reload" not in (tmp_path / "systemctl.log").read_text().splitlines()[3:]

    stale = opt / "releases" / "0.0.1"  # an old release, neither current nor previous
    stale.mkdir()
    (stale / ".kobot-release").write_text("old\n")
    second = install_sh(env, "install", "--wheel", wheels[V2], "--unit", unit)
    assert second["switched_from"] == V1 and second["installed"] == "yes"
    assert (os.readlink(opt / "current"), os.readlink(opt / "previous")) == (
        f"releases/{V2}",
        f"releases/{V1}",
    )
    assert sorted(p.name for p in (opt / "releases").iterdir()) == [V1, V2]
    assert installed_version(opt / "current") == V2

    back = install_sh(env, "rollback")
    assert (back["release"], back["switched_from"]) == (V1, V2)
    assert (os.readlink(opt / "current"), os.readlink(opt / "previous")) == (
        f"releases/{V1}",
        f"releases/{V2}",
    )
    status = install_sh(env, "status")
    assert (status["current"], status["previous"], status["releases"], status["config"]) == (
        V1,
        V2,
        f"{V1},{V2}",
        "present",
    )
    assert int(status["free_kb"]) > 0

    # Same version, other content, while it is current: refused instead of changing a live release.
    forged = tmp_path / "forged" / wheels[V1].name
    forged.parent.mkdir()
    with zipfile.ZipFile(wheels[V1]) as src, zipfile.ZipFile(forged, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            dst.writestr(item, data + b"x,,\n" if item.filename.endswith("RECORD") else data)
    refused = install_sh(env, "install", "--wheel", forged, "--unit", unit, ok=False)
    assert "bump the version" in refused["stderr"]
    assert installed_version(opt / "current") == V1

    replaced = install_sh(env, "install", "--wheel", wheels[V1], "--config", new_config, "--replace-config")
    assert replaced["config"] == "replaced"
    assert (etc / "config.yaml").read_text() == new_config.read_text()
    assert (etc / "config.yaml.prev").read_text() == "robot: {id: hand-edited}\n"
    assert install_sh(env, "restore-config")["config"] == "restored"
    assert (etc / "config.yaml").read_text() == "robot: {id: hand-edited}\n"


@pytest.fixture(scope="module")
def deps(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A PYTHONPATH folder with numpy, PyYAML and pyserial only (see the module docstring)."""
    return _deps_dir(tmp_path_factory.mktemp("deps") / "site")


def _fresh(root: Path, **env: str) -> dict[str, str]:
    return {**install_env(root), **env}


@pytest.mark.parametrize("bad", ["pre&fix", "pre%nfix", 'pre"fix', "pre$HOME", "pre fix", "pre\\fix"])
@pytest.mark.parametrize("variable", ["KOBOT_PREFIX", "KOBOT_ETC"])
def test_install_sh_refuses_a_path_the_unit_would_misread(
    tmp_path: Path, wheels: dict[str, Path], variable: str, bad: str
) -> None:
    """Issue 12 item 8: & (sed), % (specifier), " and $ (systemd quoting and variables), spaces."""
    root = tmp_path / "r"
    root.mkdir()
    env = _fresh(root, **{variable: str(root / bad)})
    unit = ROOT / "deploy" / "kobot-agent.service"
    out = install_sh(env, "install", "--wheel", wheels[V1], "--unit", unit, ok=False)
    assert f"{variable}=" in out["stderr"] and "only letters, digits" in out["stderr"], out["stderr"]
    assert len(out["stderr"].strip().splitlines()) == 1
    assert not (root / bad).exists() and not (root / "unit").exists()


def test_install_sh_keeps_the_service_user_key_owner_and_unit_consistent(
    tmp_path: Path, wheels: dict[str, Path]
) -> None:
    """Issue 12 item 8: KOBOT_USER other than kobot reaches the unit's User=/Group= and the key."""
    unit, key = ROOT / "deploy" / "kobot-agent.service", tmp_path / "fleet.key"
    key.write_bytes(os.urandom(32))
    key.chmod(0o600)
    (tmp_path / "a").mkdir()
    skip = _fresh(tmp_path / "a", KOBOT_USER="lab-robot")
    install_sh(skip, "install", "--wheel", wheels[V1], "--key", key, "--unit", unit, "--link-port", "47999")
    rendered = (tmp_path / "a" / "unit" / "kobot-agent.service").read_text()
    assert re.search(r"^User=lab-robot$", rendered, re.M) and re.search(r"^Group=lab-robot$", rendered, re.M)
    assert re.search(r"^SocketBindAllow=udp:47999$", rendered, re.M)
    for port in ("0", "70000", "4x"):
        refused = install_sh(skip, "install", "--wheel", wheels[V1], "--link-port", port, ok=False)
        assert f"--link-port {port}: expected a port" in refused["stderr"]
    for bad in ("Kobot", "ko bot", "$(id)", "x" * 40):
        out = install_sh({**skip, "KOBOT_USER": bad}, "install", "--wheel", wheels[V1], ok=False)
        assert "KOBOT_USER" in out["stderr"], out["stderr"]
    if os.geteuid() != 0 or not shutil.which("useradd"):
        pytest.skip("creating a real service user needs root and useradd")
    name = f"kobot-t{os.getpid() % 100000}"
    (tmp_path / "b").mkdir()
    real = {**_fresh(tmp_path / "b", KOBOT_USER=name), "KOBOT_SKIP_USER": "0"}
    config = tmp_path / "config.yaml"
    config.write_text("robot: {id: r1}\n")
    try:
        out = install_sh(
            real, "install", "--wheel", wheels[V1], "--config", config, "--key", key, "--unit", unit
        )
        assert out["user"] == "created"
        import grp
        import pwd

        user = pwd.getpwnam(name)
        group = grp.getgrgid(user.pw_gid).gr_name
        installed_key = (tmp_path / "b" / "etc" / "fleet.key").stat()
        assert (installed_key.st_uid, installed_key.st_gid) == (user.pw_uid, user.pw_gid)
        assert (tmp_path / "b" / "etc" / "config.yaml").stat().st_gid == user.pw_gid
        rendered = (tmp_path / "b" / "unit" / "kobot-agent.service").read_text()
        assert f"\nUser={name}\n" in rendered and f"\nGroup={group}\n" in rendered
    finally:
        subprocess.run(["userdel", name], capture_output=True, timeout=30)
        subprocess.run(["groupdel", name], capture_output=True, timeout=30)


def test_install_sh_without_a_config_installs_the_kobot_backend(
    tmp_path: Path, wheels: dict[str, Path], deps: Path
) -> None:
    """Issue 11 item 3: a fresh robot's default config runs the real robot, never the simulator."""
    env = {**install_env(tmp_path), "PYTHONPATH": str(deps)}
    out = install_sh(env, "install", "--wheel", wheels[V1], "--unit", ROOT / "deploy" / "kobot-agent.service")
    assert out["config"] == "installed"
    config = tmp_path / "etc" / "config.yaml"
    assert yaml.safe_load(config.read_text())["hal"]["backend"] == "kobot"
    agent = tmp_path / "opt" / "current" / "bin" / "kobot-agent"
    proc = subprocess.run([agent, "--config", config], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "hal.kobot.odometry.ticks_per_rev: missing" in proc.stderr, proc.stderr


# --- deploy/fleet --dry-run ---------------------------------------------------------------------


def test_dry_run_prints_the_plan_and_connects_to_nothing(tmp_path: Path) -> None:
    fake_bin = tmp_path / "bin"
    fake_bin.mkdir()
    calls = tmp_path / "calls.log"
    for tool in ("ssh", "scp", "rsync"):
        script = fake_bin / tool
        script.write_text(f'#!/bin/sh\necho "{tool} $*" >>{calls}\nexit 255\n')
        script.chmod(0o755)
    key = tmp_path / "fleet.key"
    key.write_bytes(os.urandom(32).hex().encode())
    key.chmod(0o600)
    inventory = tmp_path / "FLEET.yaml"
    inventory.write_text(
        yaml.safe_dump(
            {
                "defaults": {
                    "ssh_options": ["ConnectTimeout=1"],
                    "config": {"controller.method": "rla", "hal.backend": "sim"},
                },
                "robots": [
                    {"id": "kobot-01", "host": "192.0.2.1"},  # TEST-NET-1: never routed
                    {"id": "kobot-02", "host": "192.0.2.2", "ssh_port": 2222, "link_port": 47801},
                    {"id": "kobot-03", "host": "127.0.0.1", "ssh_port": free_port("tcp")},
                ],
            }
        )
    )
    env = {**os.environ, "PATH": f"{fake_bin}{os.pathsep}{os.environ['PATH']}"}
    dest = tmp_path / "collected"
    source = tmp_path / "src"
    shutil.copytree(ROOT, source, ignore=BUILD_IGNORE)
    runs = {
        "deploy": ["--key-file", str(key), "--source", str(source)],
        "status": ["--key-file", str(key)],
        "restart": [],
        "collect": ["--dest", str(dest)],
        "rollback": ["--limit", "kobot-02"],
    }
    outputs = {}
    for command, extra in runs.items():
        proc = subprocess.run(
            [sys.executable, str(FLEET), "--inventory", str(inventory), command, "--dry-run", *extra],
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert proc.returncode == 0, proc.stderr
        outputs[command] = proc.stdout
    plan = outputs["deploy"]
    assert f"wheel: built from {source}" in plan
    assert all(f"kobot-0{i}" in plan for i in (1, 2, 3))
    assert "ssh -p 2222 -o BatchMode=yes -o ConnectTimeout=10 -o ConnectTimeout=1" in plan
    for step in ("pre-check", "copy", "install", "restart: sudo -n systemctl restart", "health", "rollback"):
        assert step in plan
    assert "kobot-01" not in outputs["rollback"] and "kobot-02" in outputs["rollback"]
    assert f"-> {dest}/kobot-01/state" in outputs["collect"]
    # the acceptance's exact form: no key file needed to look at the plan
    bare = subprocess.run(
        [sys.executable, str(FLEET), "--inventory", str(inventory), "deploy", "--dry-run"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bare.returncode == 0 and "fleet key: none given" in bare.stdout, bare.stderr
    assert not calls.exists(), calls.read_text()  # ssh, scp and rsync were never run
    assert not dest.exists()
    assert not (source / "build").exists() and not list(source.glob("*.egg-info"))


CALIBRATION = {
    "hal.kobot.odometry.ticks_per_rev": 1440,
    "hal.kobot.floor.floor": [61.0, 74.0, 52.0, 68.0],
    "hal.kobot.floor.bright": [931.0, 902.0, 957.0, 944.0],
}


def dry_run(inventory: Path, *args: str) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, str(FLEET), "--inventory", str(inventory), "deploy", "--dry-run", *args]
    return subprocess.run(argv, capture_output=True, text=True, timeout=60)


def test_dry_run_reports_every_problem_of_a_robot_not_only_the_first(tmp_path: Path) -> None:
    """Issue 27 finding 6: a robot with a typo, a bad value and a missing calibration key: all three."""
    broken = {k: v for k, v in CALIBRATION.items() if "ticks" not in k}
    broken |= {"hal.kobot.serial.prot": "/dev/serial0", "hal.kobot.floor.bright": "bright"}
    inventory = tmp_path / "FLEET.yaml"
    inventory.write_text(
        yaml.safe_dump({"robots": [{"id": "kobot-01", "host": "192.0.2.1", "config": broken}]})
    )
    proc = dry_run(inventory)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    invalid = [line.strip() for line in proc.stdout.splitlines() if "INVALID" in line]
    assert len(invalid) == 3, proc.stdout
    assert any("hal.kobot.serial.prot: unknown key" in line for line in invalid)
    assert any("hal.kobot.floor.bright" in line for line in invalid)
    assert any("hal.kobot.odometry.ticks_per_rev: missing" in line for line in invalid)


def test_dry_run_names_every_robot_with_an_invalid_config_and_exits_non_zero(tmp_path: Path) -> None:
    """Issue 11 item 4: the whole config, backend keys and calibration, is checked before copying."""
    no_ticks = {k: v for k, v in CALIBRATION.items() if "ticks" not in k}
    robots = {
        "good": CALIBRATION,
        "typo": {**CALIBRATION, "hal.kobot.serial.prot": "/dev/serial0"},
        "uncalibrated": no_ticks,
        "lots": {**CALIBRATION, "hal.kobot.odometry.ticks_per_rev": "lots"},
        "sim-typo": {"hal.backend": "sim", "hal.sim.robts": 3},
        "sim-ok": {"hal.backend": "sim"},
    }
    inventory = tmp_path / "FLEET.yaml"
    entries = [{"id": rid, "host": "192.0.2.1", "config": cfg} for rid, cfg in robots.items()]
    inventory.write_text(yaml.safe_dump({"robots": entries}))
    proc = dry_run(inventory)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    sections = dict(re.findall(r"^(\S+)  .*\n((?:    .*\n)+)", proc.stdout, re.M))
    assert "INVALID" not in sections["good"] and "on the kobot backend" in sections["good"]
    assert "INVALID: config: hal.kobot.serial.prot: unknown key" in sections["typo"]
    assert "INVALID: config: hal.kobot.odometry.ticks_per_rev: missing" in sections["uncalibrated"]
    assert "INVALID: config: hal.kobot.odometry.ticks_per_rev: got 'lots'" in sections["lots"]
    assert "INVALID: config: hal.sim.robts: unknown key" in sections["sim-typo"]
    assert "INVALID" not in sections["sim-ok"] and "on the sim backend" in sections["sim-ok"]
    assert "invalid config for typo, uncalibrated, lots, sim-typo" in proc.stderr
    # the real deploy stops those robots the same way, before building or connecting to anything
    key = tmp_path / "fleet.key"
    key.write_bytes(os.urandom(32))
    key.chmod(0o600)
    wheel = tmp_path / "kobot_agent-9.9.9-py3-none-any.whl"
    wheel.write_bytes(b"not used")
    argv = [sys.executable, str(FLEET), "--inventory", str(inventory), "deploy", "--key-file", str(key)]
    real = subprocess.run(
        [*argv, "--wheel", str(wheel), "--limit", "typo,uncalibrated", "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    rows = json.loads(real.stdout.strip().splitlines()[-1])
    assert real.returncode == 1 and [(r["robot"], r["result"]) for r in rows] == [
        ("typo", "invalid"),
        ("uncalibrated", "invalid"),
    ], real.stdout + real.stderr
    assert "hal.kobot.serial.prot" in rows[0]["message"] and "ticks_per_rev" in rows[1]["message"]


def test_the_example_inventory_is_valid_calibrated_and_uses_the_walkthrough_serial_port() -> None:
    example = ROOT / "deploy" / "FLEET.example.yaml"
    proc = dry_run(example)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.count("on the kobot backend") == 3
    text = example.read_text()
    for key in ("hal.kobot.odometry.ticks_per_rev", "hal.kobot.floor.floor", "hal.kobot.floor.bright"):
        assert key in text
    assert "hal.kobot.serial.port: /dev/serial0" in text and "kobot-calibrate" in text
    readme = (ROOT / "README.md").read_text().split("## Deploying to robots", 1)[1].split("\n## ", 1)[0]
    assert "/dev/serial0" in readme and "kobot-calibrate ir" in readme
    steps = [readme.index(word) for word in ("sudo apt install", "kobot-calibrate ir", "deploy --key-file")]
    assert steps == sorted(steps), "install, calibrate, then deploy"


# --- the rig: sshd "robots" on 127.0.0.1 --------------------------------------------------------


def free_port(kind: str) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


SERVICE_SCRIPT = """#!/bin/sh
# Stands in for systemd (CI has none): one agent in the background, a pid file.
run={run}
pid_file=$run/agent.pid
alive() {{
    [ -f "$pid_file" ] || return 1
    state=$(sed -n 's/^State:[[:space:]]*//p' "/proc/$(cat "$pid_file")/status" 2>/dev/null)
    [ -n "$state" ] && [ "${{state%% *}}" != Z ]  # a zombie is dead
}}
case $1 in
start)
    cd "$run"
    PYTHONPATH={deps} nohup {prefix}/current/bin/kobot-agent --config {etc}/config.yaml \\
        >>"$run/agent.log" 2>&1 </dev/null &
    echo $! >"$pid_file"
    echo $! >>"$run/all.pids"
    ;;
stop)
    if alive; then
        pid=$(cat "$pid_file")
        kill "$pid"
        i=0
        while alive && [ $i -lt 50 ]; do sleep 0.1; i=$((i + 1)); done
        if alive; then kill -9 "$pid"; fi
    fi
    rm -f "$pid_file"
    ;;
restart) sh "$0" stop; sh "$0" start ;;
is-active) alive ;;
logs) cat "$run/agent.log" ;;
*) exit 2 ;;
esac
"""


@dataclass
class RigRobot:
    """One sshd "robot": its ports and its own folders (prefix, etc, state, run)."""

    id: str
    ssh_port: int
    link_port: int
    root: Path

    @property
    def prefix(self) -> Path:
        return self.root / "opt"

    @property
    def etc(self) -> Path:
        return self.root / "etc"

    @property
    def state(self) -> Path:
        return self.root / "state"

    @property
    def run(self) -> Path:
        return self.root / "run"

    def current(self) -> tuple[str, str | None]:
        previous = self.prefix / "previous"
        return (
            os.readlink(self.prefix / "current"),
            os.readlink(previous) if previous.is_symlink() else None,
        )


@dataclass
class Rig:
    tmp: Path
    key_file: Path
    identity: Path
    deps: Path
    robots: dict[str, RigRobot] = field(default_factory=dict)
    unreachable_port: int = 0

    def inventory(
        self,
        ids: list[str],
        config: dict[str, dict[str, Any]] | None = None,
        backend: str | None = "sim",
        ids_as: dict[str, str] | None = None,
    ) -> Path:
        """A FLEET.yaml for these robots (``robot-c`` is the one where no sshd listens).

        ``backend`` goes into the defaults as ``hal.backend`` (None: left out, so deploy/fleet's
        default, kobot, applies); ``ids_as`` gives a robot another id in the file.
        """
        entries = []
        for rid in ids:
            if rid == "robot-c":
                entries.append({"id": rid, "host": "127.0.0.1", "ssh_port": self.unreachable_port})
                continue
            r = self.robots[rid]
            svc = f"sh {r.run}/service.sh"
            entries.append(
                {
                    "id": (ids_as or {}).get(rid, rid),
                    "host": "127.0.0.1",
                    "ssh_port": r.ssh_port,
                    "link_port": r.link_port,
                    "install_env": {
                        "KOBOT_PREFIX": str(r.prefix),
                        "KOBOT_ETC": str(r.etc),
                        "KOBOT_UNIT_DIR": str(r.root / "unit"),
                    },
                    "config": {"state.dir": str(r.state), **(config or {}).get(rid, {})},
                    "service_manager": {
                        a: f"{svc} {a}" for a in ("start", "stop", "restart", "is-active", "logs")
                    },
                }
            )
        data = {
            "defaults": {
                "ssh_user": getpass.getuser(),
                "ssh_options": [
                    f"IdentityFile={self.identity}",
                    "IdentitiesOnly=yes",
                    "StrictHostKeyChecking=no",
                    "UserKnownHostsFile=/dev/null",
                    "LogLevel=ERROR",
                ],
                "install_env": {
                    "KOBOT_SKIP_USER": 1,
                    "KOBOT_SYSTEMCTL": "true",
                    "KOBOT_PYTHON": sys.executable,
                    "KOBOT_PIP_ARGS": "--no-deps --no-index",
                },
                "config": {
                    "agent.autostart": False,
                    "controller.method": "rla",
                    "link.bind": "127.0.0.1",
                    "state.save_every_s": 1.0,
                    **({"hal.backend": backend} if backend else {}),
                },
            },
            "robots": entries,
        }
        path = self.tmp / f"FLEET-{len(list(self.tmp.glob('FLEET-*')))}.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        return path

    def fleet(self, inventory: Path, *args: str | Path) -> tuple[int, list[dict[str, Any]], str]:
        """Run deploy/fleet with --json: (exit status, summary rows, stdout + stderr)."""
        proc = subprocess.run(
            [sys.executable, str(FLEET), "--inventory", str(inventory), *map(str, args), "--json"],
            env={**os.environ, "XDG_STATE_HOME": str(self.tmp / "xdg")},
            capture_output=True,
            text=True,
            timeout=180,
        )
        lines = proc.stdout.strip().splitlines()
        rows = json.loads(lines[-1]) if lines and lines[-1].startswith("[") else []
        return proc.returncode, rows, proc.stdout + proc.stderr

    def link_status(self, capsys: pytest.CaptureFixture[str], *ids: str) -> dict[str, dict[str, Any]]:
        """kobot-fleet --json status for these robots, by robot id."""
        capsys.readouterr()
        args = ["--key-file", str(self.key_file), "--sender", "pytest@rig", "--timeout", "3", "--json"]
        args += ["--counter-file", str(self.tmp / "pytest.counter.json")]
        for rid in ids:
            args += ["--robot", f"127.0.0.1:{self.robots[rid].link_port}"]
        kobot_fleet([*args, "status"])
        rows = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        return {row.get("robot_id") or row["port"]: row for row in rows}


def _subreaper(on: bool) -> None:
    """Adopt orphaned agents (PID 1 here never reaps them), so teardown can reap them."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(36, int(on), 0, 0, 0)  # PR_SET_CHILD_SUBREAPER


def _start_sshd(tmp: Path, robot: RigRobot, authorized: Path, host_key: Path) -> subprocess.Popen:
    config = tmp / f"sshd-{robot.id}.conf"
    config.write_text(
        "\n".join(
            [
                f"Port {robot.ssh_port}",
                "ListenAddress 127.0.0.1",
                f"HostKey {host_key}",
                f"PidFile {tmp}/sshd-{robot.id}.pid",
                f"AuthorizedKeysFile {authorized}",
                "StrictModes no",
                "UsePAM no",
                "PubkeyAuthentication yes",
                "PasswordAuthentication no",
                "KbdInteractiveAuthentication no",
                "PermitRootLogin prohibit-password",
                "Subsystem sftp internal-sftp",
                "LogLevel ERROR",
                "",
            ]
        )
    )
    log = open(tmp / f"sshd-{robot.id}.log", "wb")  # noqa: SIM115  (closed with the process)
    proc = subprocess.Popen([str(SSHD), "-D", "-e", "-f", str(config)], stdout=log, stderr=log)
    log.close()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        with socket.socket() as s, contextlib.suppress(OSError):
            s.connect(("127.0.0.1", robot.ssh_port))
            return proc
        assert proc.poll() is None, (tmp / f"sshd-{robot.id}.log").read_text()
        time.sleep(0.05)
    proc.kill()
    raise AssertionError(f"sshd for {robot.id} did not listen within 10 s")


def _stop_agents(robot: RigRobot) -> None:
    """Kill every agent this robot started (checked by command line: pids get reused), reap it."""
    pids = robot.run / "all.pids"
    for pid in map(int, pids.read_text().split()) if pids.exists() else []:
        with contextlib.suppress(OSError):
            if str(robot.prefix).encode() in Path(f"/proc/{pid}/cmdline").read_bytes():
                os.kill(pid, signal.SIGKILL)
        for _ in range(100):  # adopted through the subreaper, so ours to reap
            try:
                if os.waitpid(pid, os.WNOHANG)[0]:
                    break
            except ChildProcessError:
                break
            time.sleep(0.02)


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    if os.geteuid() == 0:
        Path("/run/sshd").mkdir(mode=0o755, exist_ok=True)  # sshd's privilege-separation directory
    tmp = tmp_path_factory.mktemp("rig")
    for name in ("host", "user"):
        subprocess.run(
            [
                "ssh-keygen",
                "-q",
                "-t",
                "ed25519",
                "-N",
                "",
                "-C",
                f"kobot-test-{name}",
                "-f",
                str(tmp / name),
            ],
            check=True,
            timeout=30,
        )
    authorized = tmp / "authorized_keys"
    shutil.copy(tmp / "user.pub", authorized)
    key_file = tmp / "fleet.key"
    key_file.write_text(os.urandom(32).hex())
    key_file.chmod(0o600)
    rig = Rig(tmp, key_file, tmp / "user", _deps_dir(tmp / "deps"), unreachable_port=free_port("tcp"))
    sshds = []
    _subreaper(True)
    try:
        for rid in ("robot-a", "robot-b"):
            robot = RigRobot(rid, free_port("tcp"), free_port("udp"), tmp / rid)
            robot.run.mkdir(parents=True)
            (robot.run / "service.sh").write_text(
                SERVICE_SCRIPT.format(run=robot.run, deps=rig.deps, prefix=robot.prefix, etc=robot.etc)
            )
            rig.robots[rid] = robot
            sshds.append(_start_sshd(tmp, robot, authorized, tmp / "host"))
        yield rig
    finally:
        for robot in rig.robots.values():
            _stop_agents(robot)
        for proc in sshds:
            proc.terminate()
        for proc in sshds:
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        _subreaper(False)


def _deps_dir(path: Path) -> Path:
    """numpy, PyYAML and pyserial from this interpreter's site, nothing else (the module docstring)."""
    path.mkdir()
    modules = [numpy, yaml]
    with contextlib.suppress(ImportError):
        import serial

        modules.append(serial)
    for module in modules:
        site = Path(module.__file__).resolve().parents[1]
        for entry in site.iterdir():
            top = entry.name.split("-")[0].split(".")[0].lower()
            wanted = {"numpy", "yaml", "_yaml", "pyyaml", "serial", "pyserial"}
            if top in wanted and not (path / entry.name).exists():
                (path / entry.name).symlink_to(entry)
    return path


def by_robot(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    return {row["robot"]: row for row in rows}


# --- deploy/fleet against the rig (in file order) ----------------------------------------------


@needs_ssh
@needs_root
def test_deploy_two_robots_and_both_answer_status(
    rig: Rig, trees: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    inventory = rig.inventory(["robot-a", "robot-b"])
    code, rows, out = rig.fleet(
        inventory, "deploy", "--key-file", rig.key_file, "--source", trees[V1], "--health-timeout", 20
    )
    assert code == 0, out
    assert re.search(r"^ROBOT\s+HOST\s+RESULT\s+VERSION\s+SECONDS\s+MESSAGE$", out, re.M)
    assert [(r["robot"], r["result"], r["version"]) for r in rows] == [
        ("robot-a", "ok", V1),
        ("robot-b", "ok", V1),
    ]
    for rid, robot in rig.robots.items():
        assert robot.current() == (f"releases/{V1}", None)
        config = yaml.safe_load((robot.etc / "config.yaml").read_text())
        assert (config["robot"]["id"], config["link"]["port"]) == (rid, robot.link_port)
        assert stat.S_IMODE((robot.etc / "fleet.key").stat().st_mode) == 0o600
    answers = rig.link_status(capsys, "robot-a", "robot-b")
    assert {rid: (a["ok"], a["version"], a["state"]) for rid, a in answers.items()} == {
        "robot-a": (True, V1, "IDLE"),
        "robot-b": (True, V1, "IDLE"),
    }
    code, rows, out = rig.fleet(inventory, "status", "--key-file", rig.key_file)
    assert code == 0, out
    assert [(r["current"], r["previous"], r["service"], r["agent"].split()[:2]) for r in rows] == [
        (V1, "none", "active", ["IDLE", V1]),
        (V1, "none", "active", ["IDLE", V1]),
    ]


@needs_ssh
@needs_root
def test_new_version_switches_keeps_previous_and_an_unreachable_robot_is_reported(
    rig: Rig, wheels: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    inventory = rig.inventory(["robot-a", "robot-b", "robot-c"])
    code, rows, out = rig.fleet(
        inventory, "deploy", "--key-file", rig.key_file, "--wheel", wheels[V2], "--limit", "robot-a,robot-c"
    )
    assert code == 1, out
    rows_by = by_robot(rows)
    assert set(rows_by) == {"robot-a", "robot-c"}  # --limit: robot-b is left alone
    assert (rows_by["robot-a"]["result"], rows_by["robot-a"]["version"]) == ("ok", V2)
    assert rows_by["robot-c"]["result"] == "unreachable" and "ssh" in rows_by["robot-c"]["message"]
    assert rig.robots["robot-a"].current() == (f"releases/{V2}", f"releases/{V1}")
    assert (rig.robots["robot-a"].prefix / "releases" / V1 / ".kobot-release").exists()
    assert rig.robots["robot-b"].current() == (f"releases/{V1}", None)
    answers = rig.link_status(capsys, "robot-a", "robot-b")
    assert (answers["robot-a"]["version"], answers["robot-b"]["version"]) == (V2, V1)


@needs_ssh
@needs_root
def test_failed_health_check_rolls_that_robot_back_while_the_other_succeeds(
    rig: Rig, wheels: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    # robot-b's new config names a key file that does not exist: its agent exits at start.
    inventory = rig.inventory(
        ["robot-a", "robot-b"], {"robot-b": {"link.key_file": "/nonexistent/fleet.key"}}
    )
    args = ["--key-file", rig.key_file, "--wheel", wheels[V2], "--replace-config", "--transfer", "scp"]
    code, rows, out = rig.fleet(inventory, "deploy", *args, "--health-timeout", 15, "--parallel", 2)
    assert code == 1, out
    a, b = by_robot(rows)["robot-a"], by_robot(rows)["robot-b"]
    assert (a["result"], a["version"]) == ("ok", V2)
    assert b["result"] == "rolled-back", b
    assert "health check" in b["message"]
    assert f"rolled back to {V1}, config restored, healthy again" in b["message"]
    robot_b = rig.robots["robot-b"]
    assert robot_b.current() == (f"releases/{V1}", f"releases/{V2}")
    assert "/nonexistent" not in (robot_b.etc / "config.yaml").read_text()
    assert "/nonexistent" in (robot_b.run / "agent.log").read_text()  # it did start, and failed
    answers = rig.link_status(capsys, "robot-a", "robot-b")
    assert (answers["robot-a"]["version"], answers["robot-b"]["version"]) == (V2, V1)


@needs_ssh
@needs_root
def test_a_running_agent_blocks_the_deploy_unless_forced(
    rig: Rig, wheels: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    port = rig.robots["robot-a"].link_port
    counter = ["--counter-file", str(rig.tmp / "pytest.counter.json")]
    kobot_fleet(
        [
            "--key-file",
            str(rig.key_file),
            "--sender",
            "pytest@rig",
            *counter,
            "--robot",
            f"127.0.0.1:{port}",
            "start",
        ]
    )
    assert rig.link_status(capsys, "robot-a")["robot-a"]["state"] == "RUNNING"
    inventory = rig.inventory(["robot-a"])
    code, rows, out = rig.fleet(inventory, "deploy", "--key-file", rig.key_file, "--wheel", wheels[V2])
    assert code == 1 and rows[0]["result"] == "refused" and "RUNNING" in rows[0]["message"], out
    assert rig.link_status(capsys, "robot-a")["robot-a"]["state"] == "RUNNING"  # untouched
    code, rows, out = rig.fleet(
        inventory, "deploy", "--key-file", rig.key_file, "--wheel", wheels[V2], "--force"
    )
    assert code == 0 and rows[0]["result"] == "ok", out
    assert rig.link_status(capsys, "robot-a")["robot-a"]["state"] == "IDLE"  # restarted, autostart off


@needs_ssh
@needs_root
def test_an_active_agent_that_does_not_answer_status_blocks_the_deploy_unless_forced(
    rig: Rig, wheels: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 12 item 7: no STATUS answer (here: the operator's key is another one) is not "idle"."""
    port = rig.robots["robot-a"].link_port
    counter = ["--counter-file", str(rig.tmp / "pytest.counter.json"), "--sender", "pytest@rig"]
    kobot_fleet(["--key-file", str(rig.key_file), *counter, "--robot", f"127.0.0.1:{port}", "start"])
    assert rig.link_status(capsys, "robot-a")["robot-a"]["state"] == "RUNNING"
    before = rig.robots["robot-a"].current()
    wrong = tmp_path / "other.key"
    wrong.write_text(os.urandom(32).hex())
    wrong.chmod(0o600)
    inventory = rig.inventory(["robot-a"])
    code, rows, out = rig.fleet(inventory, "deploy", "--key-file", wrong, "--wheel", wheels[V1])
    assert code == 1 and rows[0]["result"] == "refused", out
    assert "does not answer STATUS" in rows[0]["message"] and "--force" in rows[0]["message"], rows
    assert rig.robots["robot-a"].current() == before  # nothing installed, not restarted
    assert rig.link_status(capsys, "robot-a")["robot-a"]["state"] == "RUNNING"
    kobot_fleet(["--key-file", str(rig.key_file), *counter, "--robot", f"127.0.0.1:{port}", "stop"])


@needs_ssh
@needs_root
def test_restart_then_collect_pulls_state_and_logs(rig: Rig, tmp_path: Path) -> None:
    inventory = rig.inventory(["robot-a", "robot-b"])
    code, rows, out = rig.fleet(inventory, "restart", "--key-file", rig.key_file)
    assert code == 0 and [r["version"] for r in rows] == [V2, V1], out
    # robot-a's runs left a rotated trace, written by the agent's own writer (the rig's agents
    # idle at real-time speed, where an RLA robot takes a minute or more per action)
    trace = TraceFile(rig.robots["robot-a"].state / "trace.csv", 4096, "robot-a")
    for i in range(150):
        assert trace.append(TraceRow(float(i), i + 1, 3, i % 44, 0.5, Outcome.WALL, -1.0))
    trace.close()
    dest = tmp_path / "collected"
    code, rows, out = rig.fleet(inventory, "collect", "--dest", dest)
    assert code == 0, out
    for rid in ("robot-a", "robot-b"):
        state = dest / rid / "state"
        learning = json.loads((state / "state.json").read_text())
        assert learning["format"] == "kobot-agent-state-file"
        counters = json.loads((state / "link-counters.json").read_text())
        assert counters["format"] == "kobot-link-counters" and counters["senders"]
        assert f"robot={rid}" in (dest / rid / "agent.log").read_text()
    collected, messages = dest / "robot-a" / "state", {r["robot"]: r["message"] for r in rows}
    names = ("trace.csv", "trace.csv.1")
    for name in names:
        assert (collected / name).read_bytes() == (rig.robots["robot-a"].state / name).read_bytes()
    lines = sum(len((collected / name).read_text().splitlines()) - 1 for name in names)
    assert f"trace: {lines} rows in trace.csv, trace.csv.1" in messages["robot-a"], rows
    assert ("trace:" in messages["robot-b"]) == (dest / "robot-b" / "state" / "trace.csv").exists()


@needs_ssh
@needs_root
@pytest.mark.parametrize("rid", ["..", ".", "-rf"])
def test_collect_refuses_an_id_that_is_not_a_plain_folder_name(rig: Rig, tmp_path: Path, rid: str) -> None:
    """Issue 12 item 6: an inventory id of ".." made collect delete and write beside --dest."""
    dest = tmp_path / "collected"
    sentinel = tmp_path / "state" / "keep.txt"  # what DEST/../state would have replaced
    sentinel.parent.mkdir()
    sentinel.write_text("mine")
    inventory = rig.inventory(["robot-a"], ids_as={"robot-a": rid})
    code, rows, out = rig.fleet(inventory, "collect", "--dest", dest)
    assert code == 2 and rows == [] and "id: got" in out, out
    assert sentinel.read_text() == "mine" and sorted(p.name for p in tmp_path.iterdir()) == ["state"]


@needs_ssh
@needs_root
def test_collect_does_not_write_through_a_symlink_out_of_dest(rig: Rig, tmp_path: Path) -> None:
    dest, outside = tmp_path / "collected", tmp_path / "outside"
    dest.mkdir()
    outside.mkdir()
    (dest / "robot-a").symlink_to(outside)
    code, rows, out = rig.fleet(rig.inventory(["robot-a"]), "collect", "--dest", dest)
    assert code == 1 and rows[0]["result"] == "invalid" and "leads outside" in rows[0]["message"], out
    assert list(outside.iterdir()) == []


@needs_ssh
@needs_root
@pytest.mark.parametrize("transfer", ["rsync", "scp"])
def test_collect_does_not_write_through_a_state_symlink(rig: Rig, tmp_path: Path, transfer: str) -> None:
    """DEST/<id>/state as a symlink: rsync --delete would have written and deleted through it."""
    dest, outside = tmp_path / "collected", tmp_path / "outside"
    (dest / "robot-a").mkdir(parents=True)
    outside.mkdir()
    (outside / "keep.txt").write_text("mine")
    (dest / "robot-a" / "state").symlink_to(outside)
    code, rows, out = rig.fleet(rig.inventory(["robot-a"]), "collect", "--dest", dest, "--transfer", transfer)
    assert code == 1 and rows[0]["result"] == "invalid" and "symlink" in rows[0]["message"], out
    assert [p.name for p in outside.iterdir()] == ["keep.txt"]


@needs_ssh
@needs_root
def test_collect_over_scp_into_a_fresh_dest_and_a_failing_log_command_fails(rig: Rig, tmp_path: Path) -> None:
    """scp once copied into a DEST/<id> that nobody had made; a failing log command was reported ok."""
    inventory = rig.inventory(["robot-a"])
    dest = tmp_path / "fresh" / "collected"
    code, rows, out = rig.fleet(inventory, "collect", "--dest", dest, "--transfer", "scp")
    assert code == 0 and rows[0]["result"] == "ok", out
    learning = json.loads((dest / "robot-a" / "state" / "state.json").read_text())
    assert learning["format"] == "kobot-agent-state-file"
    log = rig.robots["robot-a"].run / "agent.log"
    moved = log.rename(log.with_name("agent.log.moved"))  # the rig's logs command is `cat agent.log`
    try:
        code, rows, out = rig.fleet(inventory, "collect", "--dest", dest)
    finally:
        moved.rename(log)
    assert code == 1 and rows[0]["result"] == "failed" and rows[0]["message"].startswith("logs:"), out


@needs_ssh
@needs_root
def test_rollback_switches_back_to_the_previous_release(rig: Rig, capsys: pytest.CaptureFixture[str]) -> None:
    inventory = rig.inventory(["robot-a"])
    code, rows, out = rig.fleet(inventory, "rollback", "--key-file", rig.key_file)
    assert code == 0 and (rows[0]["result"], rows[0]["version"]) == ("ok", V1), out
    assert rig.robots["robot-a"].current() == (f"releases/{V1}", f"releases/{V2}")
    assert rig.link_status(capsys, "robot-a")["robot-a"]["version"] == V1


@needs_ssh
@needs_root
def test_a_robot_asked_for_kobot_that_runs_sim_fails_its_health_check_and_is_rolled_back(
    rig: Rig, wheels: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 11 items 3 and 4: its kept config still says sim, so the new release runs the simulator."""
    robot = rig.robots["robot-a"]
    assert robot.current() == (f"releases/{V1}", f"releases/{V2}")
    assert yaml.safe_load((robot.etc / "config.yaml").read_text())["hal"]["backend"] == "sim"
    kobot = {**CALIBRATION, "hal.kobot.serial.port": "/dev/null", "hal.kobot.camera.enabled": False}
    inventory = rig.inventory(["robot-a"], {"robot-a": kobot}, backend=None)  # kobot: the default
    code, rows, out = rig.fleet(inventory, "deploy", "--key-file", rig.key_file, "--wheel", wheels[V2])
    assert code == 1 and rows[0]["result"] == "rolled-back", out
    message = rows[0]["message"]
    assert "the agent runs the sim backend, the inventory asks for kobot" in message, message
    assert f"rolled back to {V1}" in message and "healthy again" in message, message
    assert robot.current() == (f"releases/{V1}", f"releases/{V2}")
    answer = rig.link_status(capsys, "robot-a")["robot-a"]
    assert (answer["version"], answer["backend"]) == (V1, "sim")


@needs_ssh
@needs_root
def test_a_robot_deployed_without_hal_backend_runs_the_kobot_backend(
    rig: Rig, wheels: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 11 item 4: no hal.backend in the inventory: the real robot's backend, here against an
    emulated microcontroller on a pty that the deployed agent opens as its serial port."""
    pytest.importorskip("serial")
    from hal.kobot.mcu_emulator import McuEmulator

    robot = rig.robots["robot-b"]
    with McuEmulator() as emu:
        kobot = {**CALIBRATION, "hal.kobot.serial.port": emu.path, "hal.kobot.camera.enabled": False}
        inventory = rig.inventory(["robot-b"], {"robot-b": kobot}, backend=None)
        args = ["--key-file", rig.key_file, "--wheel", wheels[V2], "--replace-config"]
        code, rows, out = rig.fleet(inventory, "deploy", *args)
        assert code == 0 and rows[0]["result"] == "ok", out
        assert "IDLE on kobot" in rows[0]["message"], rows
        config = yaml.safe_load((robot.etc / "config.yaml").read_text())
        assert config["hal"]["backend"] == "kobot"
        unit = (robot.root / "unit" / "kobot-agent.service").read_text()
        assert f"\nSocketBindAllow=udp:{robot.link_port}\n" in unit
        answer = rig.link_status(capsys, "robot-b")["robot-b"]
        assert (answer["version"], answer["backend"], answer["state"]) == (V2, "kobot", "IDLE")
        code, rows, out = rig.fleet(inventory, "status", "--key-file", rig.key_file)
        assert code == 0 and " kobot " in rows[0]["agent"], out


@needs_ssh
@needs_root
def test_the_rehearsal_pages_deploy_puts_the_robots_in_one_world(rig: Rig, tmp_path: Path) -> None:
    """docs/rehearsal.md's last section, its commands as written: deploy/fleet deploys this checkout
    to the sshd robots with hal.sim.world in their config; they join one world server (whose first
    tick waits for both, while each answers the health check's STATUS) and kobot-fleet runs them."""
    from world_rig import ServerProcess

    text = (ROOT / "docs" / "rehearsal.md").read_text().split("## Deploying to the same robots")[1]
    (block,) = re.findall(r"```sh\n(.*?)```", text, re.S)
    server = ServerProcess("--robots", "2", "--method", "rla", "--speed", "10")
    try:
        config = {rid: {"hal.sim.world": server.url} for rid in ("robot-a", "robot-b")}
        inventory = rig.inventory(["robot-a", "robot-b"], config)
        lines = [line for line in block.strip().splitlines() if line.strip()]
        assert [line.split()[0] for line in lines] == ["deploy/fleet", "kobot-fleet", "kobot-fleet"]
        env = {**os.environ, "XDG_STATE_HOME": str(rig.tmp / "xdg")}
        env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env['PATH']}"
        outputs = []
        for line in lines:
            line = line.replace("FLEET-ssh.yaml", str(inventory)).replace("fleet.key", str(rig.key_file))
            if line.startswith("deploy/fleet"):
                line = line.replace("deploy/fleet", f"{sys.executable} deploy/fleet", 1)
            p = subprocess.run(
                ["bash", "-c", line], cwd=ROOT, env=env, capture_output=True, text=True, timeout=240
            )
            assert p.returncode == 0, (line, p.stdout[-3000:], p.stderr[-3000:])
            outputs.append(p.stdout)
        joined = {server.wait_event("joined")["id"] for _ in range(2)}
        assert joined == {"robot-a", "robot-b"}
        server.wait_event("started")
        status = outputs[-1]
        assert status.count("RUNNING") == 2, status
    finally:
        server.stop()
