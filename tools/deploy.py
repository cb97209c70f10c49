"""kobot-deploy (deploy/fleet): install, inspect, restart, collect from, roll back kobot-agent over SSH.

    kobot-deploy --inventory FLEET.yaml deploy|status|restart|collect|rollback
                 [--limit IDS] [--parallel N] [--dry-run] [--force] [--key-file K]
                 [--wheel W | --source DIR] [--replace-config] [--ssh-option NAME=VALUE ...]
                 [--transfer auto|rsync|scp] [--health-timeout S] [--dest DIR] [--json]

``deploy`` first checks each robot's whole config against the agent's schema (backend keys
and required calibration included; ``hal.backend`` defaults to kobot), then builds the wheel
once, then for each robot in parallel: pre-check (ssh, free disk, the agent known not to be
RUNNING unless --force: no STATUS answer from an active service blocks it), copy (wheel,
install.sh, unit, the robot's rendered config, the fleet key), ``install.sh install`` (which
switches the release), restart, health check (service active and STATUS over the link
answering the new version and the backend the inventory asks for); a robot that fails after
its install is rolled back and restarted.  A summary table ends every command; the exit status
is 1 if any robot failed (or, in a dry run, has an invalid config), 2 for bad usage.
``--dry-run`` prints the plan and connects to nothing.  Standard library plus the system's ssh
and rsync or scp, and the project's inventory parser, config schema and link client.  The wheel
robots get is pure Python (``KOBOT_PURE_PYTHON=1``: no compiled simulator kernel, a robot is
another architecture).  ``deploy/fleet`` in a checkout is the same tool (it finds the checkout's
``.venv`` by itself); install.sh and the unit come from ``deploy/`` there and from the package's
copy (``tools/deploy_files``) when installed.  docs/deploy.md has the details.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from hal.cliutil import Parser, interruptible
from hal.config import ConfigError, apply_overrides, to_dict
from kobot_agent import __version__ as PROJECT_VERSION
from kobot_agent.config import SYSTEM_STATE_DIR, AgentConfig, load_config
from kobot_agent.link import (  # kobot-fleet's defaults too: one sender, one counter floor
    KeyFileError,
    LinkClient,
    LinkError,
    Target,
    default_counter_file,
    default_sender,
    load_key,
)
from tools.inventory import InventoryError, Robot, add_limit_option, limited, load_inventory

#: where this module sits: a checkout for an editable install, else the site-packages folder
ROOT = Path(__file__).resolve().parents[1]
PACKAGED = Path(__file__).resolve().parent / "deploy_files"  # setup.py copies deploy/ there


def is_checkout(path: Path) -> bool:
    """Whether ``path`` is a kobot-agent source tree (something to build the robots' wheel from)."""
    return (path / "pyproject.toml").is_file() and (path / "kobot_agent").is_dir()


def deploy_file(name: str, checkout: Path | None = None) -> Path:
    """A robot-side file of ``deploy/``: the checkout's, else the installed package's copy."""
    for root in (checkout, ROOT):
        if root is not None and (root / "deploy" / name).is_file():
            return root / "deploy" / name
    return PACKAGED / name


#: what every robot gets besides its wheel and config (main() points them at the checkout it runs from)
INSTALL_SH = deploy_file("install.sh")
UNIT_FILE = deploy_file("kobot-agent.service")
UNIT = "kobot-agent.service"
PROG = "kobot-deploy"
COMMANDS = ("deploy", "status", "restart", "collect", "rollback")
ACTIONS = ("start", "stop", "restart", "is-active", "logs")
REQUIRED_ACTIONS = ("restart", "is-active")
DEFAULT_ETC = "/etc/kobot-agent"
#: what a robot runs when its inventory entry does not say: the real robot, never a silent simulator
DEFAULT_BACKEND = "kobot"
#: STATUS requests (each with its own timeout) before a silent agent blocks a deploy
STATUS_TRIES = 3
BUILD_IGNORE = shutil.ignore_patterns(
    ".git", ".venv", "build", "dist", "collected", "*.egg-info", "__pycache__", ".*_cache", ".hypothesis"
)
COLUMNS = {
    "status": ("robot", "host", "result", "current", "previous", "service", "agent", "message"),
    "other": ("robot", "host", "result", "version", "seconds", "message"),
}


class UsageError(Exception):
    """Bad command line or inventory: one line on stderr, exit 2."""


class StepFailed(Exception):
    """One robot's step failed; the message goes into its summary row."""

    def __init__(self, message: str, result: str = "failed", changes: dict[str, str] | None = None) -> None:
        super().__init__(message)
        self.result = result
        #: what install.sh reported before it failed (so a half-done install can be undone)
        self.changes = changes or {}


class _Parser(Parser):
    def error(self, message: str) -> Any:
        raise UsageError(message)


# --- talking to one robot -------------------------------------------------------------------


@dataclass
class Remote:
    """ssh, rsync/scp and install.sh on one robot; every call is bounded by a timeout."""

    robot: Robot
    extra_options: Sequence[str] = ()
    connect_timeout: float = 10.0
    transfer: str = "rsync"

    @property
    def sudo(self) -> str:
        """Root work goes through ``sudo -n`` unless we log in as root."""
        return "" if self.robot.ssh_user == "root" else "sudo -n "

    def ssh_base(self) -> list[str]:
        argv = ["ssh", "-p", str(self.robot.ssh_port)]
        for option in self._options():
            argv += ["-o", option]
        return argv

    def _options(self) -> list[str]:
        own = ["BatchMode=yes", f"ConnectTimeout={max(1, round(self.connect_timeout))}"]
        return [*own, *self.robot.ssh_options, *self.extra_options]

    def login(self) -> str:
        return f"{self.robot.ssh_user}@{self.robot.host}"

    def _copy_login(self) -> str:
        host = self.robot.host
        return f"{self.robot.ssh_user}@{f'[{host}]' if ':' in host else host}"

    def ssh_command(self, command: str) -> list[str]:
        return [*self.ssh_base(), self.login(), command]

    def run(self, command: str, *, stdin: bytes | None = None, timeout: float = 120.0) -> Any:
        """Run a shell command on the robot; ssh's own failures (exit 255) raise StepFailed."""
        proc = _run(self.ssh_command(command), stdin=stdin, timeout=timeout)
        if proc.returncode == 255:
            raise StepFailed(f"ssh: {_last_line(proc.stderr) or 'connection failed'}", "unreachable")
        return proc

    def install_sh(self, args: str, *, script: str | None = None, timeout: float = 120.0) -> dict[str, str]:
        """Run install.sh (``script`` on the robot, else piped from here) and parse its key=value lines."""
        env = " ".join(f"{k}={shlex.quote(v)}" for k, v in sorted(self.robot.install_env.items()))
        if script is None:
            proc = self.run(f"{self.sudo}env {env} bash -s -- {args}", stdin=INSTALL_SH.read_bytes())
        else:
            proc = self.run(f"{self.sudo}env {env} bash {shlex.quote(script)} {args}", timeout=timeout)
        if proc.returncode != 0:
            message = f"install.sh {args.split()[0]}: {_last_line(proc.stderr) or 'failed'}"
            raise StepFailed(message, changes=_key_values(proc.stdout))
        return _key_values(proc.stdout)

    def push(self, files: Sequence[Path], remote_dir: str) -> None:
        """Copy local files into a directory on the robot."""
        target = f"{self._copy_login()}:{remote_dir}/"
        if self.transfer == "rsync":
            argv = ["rsync", "-a", "-e", shlex.join(self.ssh_base()), *map(str, files), target]
        else:
            argv = ["scp", "-q", "-p", *self._scp_options(), *map(str, files), target]
        proc = _run(argv, timeout=300)
        if proc.returncode != 0:
            raise StepFailed(f"copy: {_last_line(proc.stderr) or f'{argv[0]} failed'}")

    def pull(self, remote_dir: str, local_dir: Path) -> None:
        """Replace ``local_dir`` with a copy of a directory on the robot (read as root)."""
        source = f"{self._copy_login()}:{remote_dir.rstrip('/')}"
        if self.transfer == "rsync":
            local_dir.mkdir(parents=True, exist_ok=True)
            sudo = ["--rsync-path", "sudo -n rsync"] if self.sudo else []
            argv = ["rsync", "-a", "--delete", *sudo, "-e", shlex.join(self.ssh_base()), source + "/"]
            argv.append(f"{local_dir}/")
        else:  # scp cannot sudo: it needs a login that may read the state directory
            shutil.rmtree(local_dir, ignore_errors=True)
            argv = ["scp", "-q", "-p", "-r", *self._scp_options(), source, str(local_dir)]
        proc = _run(argv, timeout=300)
        if proc.returncode != 0:
            raise StepFailed(f"pull {remote_dir}: {_last_line(proc.stderr) or f'{argv[0]} failed'}")

    def _scp_options(self) -> list[str]:
        argv = ["-P", str(self.robot.ssh_port)]
        for option in self._options():
            argv += ["-o", option]
        return argv


def _run(
    argv: Sequence[str], *, stdin: bytes | None = None, timeout: float, env: dict[str, str] | None = None
) -> Any:
    # No input: /dev/null, so parallel ssh clients never read the terminal.
    feed: dict[str, Any] = {"input": stdin} if stdin is not None else {"stdin": subprocess.DEVNULL}
    try:
        proc = subprocess.run(argv, **feed, capture_output=True, timeout=timeout, check=False, env=env)
    except subprocess.TimeoutExpired:
        raise StepFailed(f"{argv[0]}: no answer within {timeout:g} s") from None
    except OSError as exc:
        raise StepFailed(f"{argv[0]}: {exc.strerror}") from None
    proc.stdout = proc.stdout.decode(errors="replace")
    proc.stderr = proc.stderr.decode(errors="replace")
    return proc


def _last_line(text: str) -> str:
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[-1] if lines else ""


def _key_values(text: str) -> dict[str, str]:
    out = {}
    for line in text.splitlines():
        key, sep, value = line.partition("=")
        if sep and key.isidentifier():
            out[key] = value.strip()
    return out


def service_commands(robot: Robot, sudo: str) -> dict[str, str]:
    """Shell commands per action: systemctl/journalctl, or the inventory's service_manager mapping."""
    if robot.service_manager == "systemd":
        return {
            "start": f"{sudo}systemctl start {UNIT}",
            "stop": f"{sudo}systemctl stop {UNIT}",
            "restart": f"{sudo}systemctl restart {UNIT}",
            "is-active": f"systemctl is-active --quiet {UNIT}",
            "logs": f"{sudo}journalctl -u {UNIT} --no-pager -o short-iso",
        }
    assert isinstance(robot.service_manager, dict)
    commands = {}
    for action, command in robot.service_manager.items():
        name = action.replace("_", "-")
        if name not in ACTIONS:
            raise UsageError(
                f"{robot.id}: service_manager.{action}: unknown action (known: {', '.join(ACTIONS)})"
            )
        commands[name] = command
    missing = [a for a in REQUIRED_ACTIONS if a not in commands]
    if missing:
        raise UsageError(f"{robot.id}: service_manager: no {missing[0]!r} command")
    return commands


def _base_overrides(robot: Robot) -> dict[str, Any]:
    etc = robot.install_env.get("KOBOT_ETC", DEFAULT_ETC)
    return {
        "hal.backend": DEFAULT_BACKEND,
        "link.enabled": True,
        "link.port": robot.link_port,
        "link.key_file": f"{etc}/fleet.key",
    }


def config_problems(robot: Robot) -> list[str]:
    """Every problem of the robot's config, not only the first: each inventory key checked on its
    own (a typo, a bad value), then the keys that passed together (a missing calibration key)."""
    base, problems, good = _base_overrides(robot), [], {}
    for key, value in robot.config.items():
        try:
            load_config(None, {**base, key: value}.items(), complete=False)
        except ConfigError as exc:
            problems.append(str(exc))
        else:
            good[key] = value
    try:
        load_config(None, {**base, **good}.items())
    except ConfigError as exc:
        if str(exc) not in problems:
            problems.append(str(exc))
    return problems


def robot_config(robot: Robot) -> AgentConfig:
    """The robot's full config, checked against the agent's schema as the agent would check it.

    The defaults, then ``hal.backend: kobot`` and the link settings, then the inventory's
    overrides.  Every key is typed (the backends' sections too), and the selected backend's
    required keys (the kobot backend's calibration) must be set: a typo or a missing key is a
    StepFailed naming it, before anything is copied.
    """
    overrides = {**_base_overrides(robot), **robot.config}
    try:
        return load_config(None, overrides.items())
    except ConfigError as exc:
        raise StepFailed(f"config: {exc}", "invalid") from None


def render_config(cfg: AgentConfig, robot: Robot) -> str:
    """The checked config as the YAML file the robot gets."""
    head = (
        f"# kobot-agent config for {robot.id}, rendered by deploy/fleet from the inventory:\n"
        "# the defaults (kobot-agent --print-default-config) with its config overrides applied.\n"
    )
    return head + yaml.safe_dump(to_dict(cfg), sort_keys=False, default_flow_style=None)


def wanted_backend(robot: Robot) -> str | None:
    """The backend the inventory asks this robot to run (kobot unless it says otherwise)."""
    try:
        data = apply_overrides({"hal": {"backend": DEFAULT_BACKEND}}, robot.config.items())
    except ConfigError:
        return None
    hal = data.get("hal")
    backend = hal.get("backend") if isinstance(hal, dict) else None
    return backend if isinstance(backend, str) else None


def configured_state_dir(robot: Robot) -> str:
    """``state.dir`` as the inventory configures it (where the learning state and counters live);
    unset, the unit's StateDirectory (the agent resolves a null state.dir to $STATE_DIRECTORY)."""
    try:
        return load_config(None, robot.config.items(), complete=False).state.dir or SYSTEM_STATE_DIR
    except ConfigError as exc:
        raise StepFailed(f"config: {exc}", "invalid") from None


def collect_dir(root: Path, robot: Robot) -> Path:
    """``root/<robot id>``, refused unless it stays under ``root`` (no .., no symlink out)."""
    base = root.resolve()
    path = base / robot.id
    if path.parent != base or robot.id in ("", ".", "..") or "/" in robot.id:
        raise StepFailed(f"collect: robot id {robot.id!r} is not a plain folder name", "invalid")
    if path.is_symlink() or not path.resolve().is_relative_to(base):
        raise StepFailed(f"collect: {path} leads outside {base}", "invalid")
    return path


# --- the steps --------------------------------------------------------------------------------


@dataclass
class Context:
    """Everything a per-robot step needs; shared read-only by the worker threads."""

    opts: argparse.Namespace
    client: LinkClient | None
    key_file: Path | None
    wheel: Path | None = None
    version: str | None = None
    log_lock: threading.Lock = field(default_factory=threading.Lock)
    started: float = field(default_factory=time.monotonic)

    def remote(self, robot: Robot) -> Remote:
        return Remote(robot, self.opts.ssh_option, self.opts.connect_timeout, self.opts.transfer)

    def log(self, robot: Robot, message: str) -> None:
        with self.log_lock:
            elapsed = time.monotonic() - self.started
            print(f"[{elapsed:5.1f}s {robot.id}] {message}", file=sys.stderr, flush=True)

    def link_status(self, robot: Robot, timeout: float = 1.0, tries: int = 1) -> dict[str, Any] | None:
        """The agent's STATUS reply, or None when it does not answer (or there is no key)."""
        if self.client is None:
            return None
        for _ in range(tries):
            (reply,) = self.client.request_many(
                [Target(robot.host, robot.link_port, robot.id)], "STATUS", timeout
            )
            if isinstance(reply, dict) and reply.get("ok"):
                return reply
        return None


def deploy_one(ctx: Context, robot: Robot) -> dict[str, Any]:
    """Pre-check, copy, install, restart and health-check one robot; undo the install on failure."""
    remote = ctx.remote(robot)
    svc = service_commands(robot, remote.sudo)
    cfg = robot_config(robot)
    config = render_config(cfg, robot)
    info = remote.install_sh("status")
    free_mb = int(info.get("free_kb") or 0) // 1024
    if free_mb < ctx.opts.min_free_mb:
        raise StepFailed(f"pre-check: {free_mb} MB free, need {ctx.opts.min_free_mb} MB")
    if not ctx.opts.force:
        not_running(ctx, remote, svc, robot)
    ctx.log(robot, f"pre-check ok: release {info.get('current') or 'none'}, {free_mb} MB free")
    try:
        changes = _copy_and_install(ctx, remote, robot, config)
    except StepFailed as exc:
        if not _undoable(exc.changes):
            raise
        result, note = undo(ctx, remote, svc, robot, exc.changes, restart=False)
        raise StepFailed(f"{exc}; {note}", result) from None
    ctx.log(robot, f"installed {ctx.version}: {', '.join(f'{k}={v}' for k, v in changes.items())}")
    try:
        _restart(remote, svc)
        state = wait_healthy(ctx, remote, svc, robot, ctx.version, cfg.hal.backend)
    except StepFailed as exc:
        ctx.log(robot, f"{exc}; rolling back")
        result, note = undo(ctx, remote, svc, robot, changes)
        raise StepFailed(f"{exc}; {note}", result) from None
    note = "" if changes.get("config") != "kept" else "; config differs, kept (--replace-config)"
    return {"version": ctx.version, "message": f"healthy, {state}{note}"}


def not_running(ctx: Context, remote: Remote, svc: dict[str, str], robot: Robot) -> None:
    """Refuse (StepFailed) unless the agent is known not to be RUNNING.

    No agent runs when the service is inactive.  An active service whose agent does not answer
    STATUS (a wrong fleet key, another link port, lost datagrams) might be driving: that blocks
    the deploy too, as an answer saying RUNNING does.
    """
    reply = ctx.link_status(robot, 1.0, STATUS_TRIES)
    if reply is not None:
        if reply.get("state") == "RUNNING":
            raise StepFailed(
                "pre-check: the agent is RUNNING (kobot-fleet stop first, or --force)", "refused"
            )
        return
    if remote.run(svc["is-active"], timeout=60).returncode != 0:
        return
    raise StepFailed(
        f"pre-check: the service is active but the agent does not answer STATUS on"
        f" {robot.host}:{robot.link_port} ({STATUS_TRIES} tries; a wrong fleet key, another link port or"
        " lost datagrams?), so it may be RUNNING: check with kobot-fleet status, or --force",
        "refused",
    )


def _copy_and_install(ctx: Context, remote: Remote, robot: Robot, config: str) -> dict[str, str]:
    assert ctx.wheel is not None and ctx.key_file is not None
    stage = remote.run('mktemp -d "${TMPDIR:-/tmp}/kobot-deploy.XXXXXX"').stdout.strip()
    if not stage.startswith("/"):
        raise StepFailed("copy: mktemp on the robot failed")
    try:
        with tempfile.TemporaryDirectory(prefix="kobot-deploy-") as tmp:
            local = Path(tmp)
            (local / "config.yaml").write_text(config, encoding="utf-8")
            key = local / "fleet.key"
            key.write_bytes(ctx.key_file.read_bytes())
            key.chmod(0o600)
            remote.push([ctx.wheel, INSTALL_SH, UNIT_FILE, local / "config.yaml", key], stage)
        args = (
            f"install --wheel {shlex.quote(f'{stage}/{ctx.wheel.name}')} --config {stage}/config.yaml"
            f" --key {stage}/fleet.key --unit {stage}/{UNIT} --link-port {robot.link_port}"
            + (" --replace-config" if ctx.opts.replace_config else "")
        )
        return remote.install_sh(args, script=f"{stage}/install.sh", timeout=900)
    finally:
        with contextlib.suppress(StepFailed):
            remote.run(f"rm -rf {shlex.quote(stage)}", timeout=60)


def _restart(remote: Remote, svc: dict[str, str]) -> None:
    proc = remote.run(svc["restart"], timeout=150)
    if proc.returncode != 0:
        raise StepFailed(f"restart: {_last_line(proc.stderr) or f'exit {proc.returncode}'}")


def wait_healthy(
    ctx: Context,
    remote: Remote,
    svc: dict[str, str],
    robot: Robot,
    version: str | None,
    backend: str | None = None,
    *,
    strict_backend: bool = True,
) -> str:
    """Wait until the service is active and the agent answers STATUS (with ``version``, if given).

    With ``backend``, the agent must run that backend: another one fails the check at once (a
    robot asked for kobot that runs the simulator is not healthy).  An agent that does not say
    (older than the ``backend`` key) passes unless ``strict_backend``.  Two inactive checks in a
    row fail at once: the agent exited.  Returns the agent's state.
    """
    deadline = time.monotonic() + ctx.opts.health_timeout
    problem, inactive = "no STATUS reply", 0
    while True:
        reply = ctx.link_status(robot, 0.5)
        active = remote.run(svc["is-active"], timeout=60).returncode == 0
        running = None if reply is None else reply.get("backend")
        if reply is not None and version is not None and reply.get("version") != version:
            problem = f"the agent answers version {reply.get('version')}, expected {version}"
        elif reply is not None and backend is not None and running != backend:
            if running is not None or strict_backend:
                raise StepFailed(
                    f"health check: the agent runs the {running or 'unknown'} backend, the inventory asks"
                    f" for {backend} (hal.backend)"
                )
            return f"{reply.get('state')} (backend not reported)"
        elif active and (reply is not None or ctx.client is None):
            if reply is None:
                return "service active"
            return f"{reply.get('state')} on {running}" if running else str(reply.get("state"))
        elif not active:
            problem = "the service is not active"
        inactive = 0 if active else inactive + 1
        if inactive >= 2:
            raise StepFailed("health check: the service is not active (the agent exited)")
        if time.monotonic() >= deadline:
            raise StepFailed(f"health check: {problem} within {ctx.opts.health_timeout:g} s")
        time.sleep(0.25)


def _undoable(changes: dict[str, str]) -> bool:
    return changes.get("switched_from", "none") != "none" or changes.get("config") == "replaced"


def undo(
    ctx: Context,
    remote: Remote,
    svc: dict[str, str],
    robot: Robot,
    changes: dict[str, str],
    *,
    restart: bool = True,
) -> tuple[str, str]:
    """Put back the release and config this deploy replaced and restart: (row result, what happened).

    The result is ``rolled-back`` only when every undo step worked, else ``failed``.
    """
    if not _undoable(changes):
        return "failed", "nothing to roll back to (first install, config not replaced)"
    done, version = [], None
    try:
        if changes.get("switched_from", "none") != "none":
            version = remote.install_sh("rollback").get("release")
            done.append(f"rolled back to {version}")
        if changes.get("config") == "replaced":
            remote.install_sh("restore-config")
            done.append("config restored")
        if restart:
            _restart(remote, svc)
            wait_healthy(ctx, remote, svc, robot, version)
            done.append("healthy again")
    except StepFailed as exc:
        done.append(f"rollback failed: {exc}")
        return "failed", ", ".join(done)
    return "rolled-back", ", ".join(done)


def status_one(ctx: Context, robot: Robot) -> dict[str, Any]:
    """Current and previous release, service state and (with a key) the agent's STATUS."""
    remote = ctx.remote(robot)
    svc = service_commands(robot, remote.sudo)
    info = remote.install_sh("status")
    active = remote.run(svc["is-active"], timeout=60).returncode == 0
    reply = ctx.link_status(robot, 2.0)
    agent = "-" if ctx.client is None else "no answer"
    if reply is not None:
        backend = reply.get("backend") or "?"
        agent = f"{reply.get('state')} {reply.get('version')} {backend} epoch {reply.get('epoch')}"
    return {
        "current": info.get("current") or "none",
        "previous": info.get("previous") or "none",
        "service": "active" if active else "inactive",
        "agent": agent,
        "version": info.get("current") or None,
        "message": f"{int(info.get('free_kb') or 0) // 1024} MB free, config {info.get('config')}",
    }


def restart_one(ctx: Context, robot: Robot) -> dict[str, Any]:
    """Restart the service and health-check it."""
    remote = ctx.remote(robot)
    svc = service_commands(robot, remote.sudo)
    version = remote.install_sh("status").get("current") or None
    _restart(remote, svc)
    state = wait_healthy(ctx, remote, svc, robot, version, wanted_backend(robot), strict_backend=False)
    return {"version": version, "message": f"restarted, {state}"}


def rollback_one(ctx: Context, robot: Robot) -> dict[str, Any]:
    """Switch to the previous release (the current one becomes the previous), restart, check."""
    remote = ctx.remote(robot)
    svc = service_commands(robot, remote.sudo)
    changes = remote.install_sh("rollback")
    version = changes.get("release")
    _restart(remote, svc)
    state = wait_healthy(ctx, remote, svc, robot, version, wanted_backend(robot), strict_backend=False)
    return {"version": version, "message": f"rolled back from {changes.get('switched_from')}, {state}"}


def collect_one(ctx: Context, robot: Robot) -> dict[str, Any]:
    """Pull the state directory (learning state, link counters, trace.csv and trace.csv.1) and the
    agent's log into DEST/<robot-id>/ (state/, agent.log)."""
    remote = ctx.remote(robot)
    svc = service_commands(robot, remote.sudo)
    state_dir = configured_state_dir(robot)
    dest = collect_dir(Path(ctx.opts.dest), robot)
    for name in ("state", "agent.log"):
        if (dest / name).is_symlink():
            raise StepFailed(f"collect: {dest / name} is a symlink; not written through", "invalid")
    dest.mkdir(parents=True, exist_ok=True)
    remote.pull(state_dir, dest / "state")
    files = sum(1 for p in (dest / "state").rglob("*") if p.is_file())
    message = f"{files} state files"
    traces = [p for p in (dest / "state" / "trace.csv", dest / "state" / "trace.csv.1") if p.is_file()]
    if traces:  # the on-robot trace: one row per finished action under a header line
        rows = sum(max(0, _count_lines(p) - 1) for p in traces)
        message += f" (trace: {rows} rows in {', '.join(p.name for p in traces)})"
    if "logs" in svc:
        proc = remote.run(svc["logs"], timeout=300)
        if proc.returncode != 0:
            raise StepFailed(f"logs: {_last_line(proc.stderr) or f'exit status {proc.returncode}'}")
        (dest / "agent.log").write_text(proc.stdout, encoding="utf-8")
        message += f", agent.log {len(proc.stdout)} bytes"
    else:
        message += ", no logs command"
    return {"message": f"{message} in {dest}"}


def _count_lines(path: Path) -> int:
    with path.open("rb") as fh:
        return sum(chunk.count(b"\n") for chunk in iter(lambda: fh.read(1 << 16), b""))


STEPS: dict[str, Callable[[Context, Robot], dict[str, Any]]] = {
    "deploy": deploy_one,
    "status": status_one,
    "restart": restart_one,
    "collect": collect_one,
    "rollback": rollback_one,
}


def run_one(ctx: Context, robot: Robot) -> dict[str, Any]:
    """One robot's row; a failure is caught here so it never stops the other robots."""
    start = time.monotonic()
    row: dict[str, Any] = {"robot": robot.id, "host": f"{robot.host}:{robot.ssh_port}", "result": "ok"}
    try:
        row.update(STEPS[ctx.opts.command](ctx, robot))
    except StepFailed as exc:
        row.update(result=exc.result, message=str(exc))
    except (LinkError, OSError) as exc:
        row.update(result="failed", message=str(exc))
    row["seconds"] = round(time.monotonic() - start, 1)
    ctx.log(robot, f"{row['result']}: {row.get('message', '')}")
    return row


# --- the plan (--dry-run) ---------------------------------------------------------------------


def plan(opts: argparse.Namespace, robots: Sequence[Robot], wheel: str) -> tuple[str, list[str]]:
    """What the command would do, robot by robot, computed without touching anything.

    Returns the plan and the ids of robots whose config is invalid (a dry run then fails).
    """
    lines = [f"{opts.prog} {opts.command}: dry run, nothing is built, copied or connected to"]
    if opts.command == "deploy":
        lines.append(f"  wheel: {wheel}")
        if opts.key_file is None:
            lines.append("  fleet key: none given (the real deploy needs --key-file K)")
    lines.append(f"  robots: {len(robots)}, {min(opts.parallel, len(robots))} at a time")
    invalid = []
    for robot in robots:
        remote = Remote(robot, opts.ssh_option, opts.connect_timeout, opts.transfer)
        svc = service_commands(robot, remote.sudo)
        env = " ".join(f"{k}={v}" for k, v in sorted(robot.install_env.items())) or "(default layout)"
        manager = "systemd" if robot.service_manager == "systemd" else "custom service_manager"
        lines += [
            f"{robot.id}  {robot.ssh_user}@{robot.host}:{robot.ssh_port}  link {robot.link_port}  {manager}",
            f"    ssh: {shlex.join(remote.ssh_base())} {remote.login()}",
            f"    install.sh env: {env}",
        ]
        problems = config_problems(robot) if opts.command == "deploy" else []
        try:
            if not problems:
                lines += [f"    {step}" for step in _plan_steps(opts, robot, svc)]
        except StepFailed as exc:
            problems = [str(exc).removeprefix("config: ")]
        if problems:
            lines += [f"    INVALID: config: {problem}" for problem in problems]
            lines.append("    (nothing would be done on this robot)")
            invalid.append(robot.id)
    return "\n".join(lines), invalid


def _plan_steps(opts: argparse.Namespace, robot: Robot, svc: dict[str, str]) -> list[str]:
    health = (
        f"health: service active ({svc['is-active']}) and STATUS answers within {opts.health_timeout:g} s"
    )
    if opts.command == "deploy":
        cfg = robot_config(robot)
        config = render_config(cfg, robot)
        keys = f"config.yaml ({len(robot.config)} keys from the inventory, {len(config)} bytes)"
        running = (
            "skipped (--force)"
            if opts.force
            else "agent not RUNNING (STATUS over the link; no answer from an active service blocks)"
        )
        replace = "replace if it differs" if opts.replace_config else "keep an existing one"
        return [
            f"1. pre-check: ssh, {opts.min_free_mb} MB free, {running}",
            f"2. copy ({opts.transfer}): wheel, install.sh, {UNIT}, {keys}, fleet.key",
            f"3. install: install.sh install (switch current, keep previous; config: {replace})",
            f"4. restart: {svc['restart']}",
            f"5. {health} with the new version, on the {cfg.hal.backend} backend",
            "   on failure: install.sh rollback (and restore-config), restart, health check",
        ]
    if opts.command == "status":
        return [
            "install.sh status; " + svc["is-active"] + ("; STATUS over the link" if opts.key_file else "")
        ]
    if opts.command == "restart":
        return [f"restart: {svc['restart']}", health]
    if opts.command == "rollback":
        return ["install.sh rollback (swap current and previous)", f"restart: {svc['restart']}", health]
    state_dir = configured_state_dir(robot)
    dest = collect_dir(Path(opts.dest), robot)
    logs = svc.get("logs", "(no logs command)")
    pull = f"pull {state_dir} (learning state, link counters, trace.csv*) -> {dest / 'state'}"
    return [pull, f"logs: {logs} > agent.log"]


# --- main -------------------------------------------------------------------------------------


def build_wheel(source: Path, out_dir: Path) -> Path:
    """``pip wheel --no-deps`` from a clean copy of ``source`` (no stale build/ leaks in), pure
    Python: ``KOBOT_PURE_PYTHON=1`` leaves the compiled simulator kernel out (setup.py)."""
    tree = out_dir / "src"
    shutil.copytree(source, tree, ignore=BUILD_IGNORE, symlinks=True)
    argv = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out_dir), str(tree)]
    proc = _run(argv, timeout=900, env={**os.environ, "KOBOT_PURE_PYTHON": "1"})
    wheels = sorted(out_dir.glob("kobot_agent-*.whl"))
    if proc.returncode != 0 or len(wheels) != 1:
        raise UsageError(f"building the wheel failed: {_last_line(proc.stderr) or 'no wheel'}")
    return wheels[0]


def wheel_version(wheel: Path) -> str:
    """The version field of a wheel's file name (``kobot_agent-<version>-py3-none-any.whl``)."""
    parts = wheel.name.split("-")
    if len(parts) < 5 or parts[0] != "kobot_agent" or wheel.suffix != ".whl":
        raise UsageError(f"--wheel {wheel}: expected a kobot_agent-<version>-...whl file")
    return parts[1]


def table(rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> str:
    """Rows as aligned text columns, ``-`` for missing values."""
    cells = [[c.upper() for c in columns]]
    cells += [["-" if row.get(c) is None else str(row[c]) for c in columns] for row in rows]
    widths = [max(len(line[i]) for line in cells) for i in range(len(columns))]
    return "\n".join(
        "  ".join(v.ljust(w) for v, w in zip(line, widths, strict=True)).rstrip() for line in cells
    )


def parser(prog: str = PROG, checkout: Path | None = None) -> argparse.ArgumentParser:
    p = _Parser(
        prog=prog,
        description="Deploy and manage kobot-agent on robots over SSH.",
        version=PROJECT_VERSION,
    )
    p.add_argument("--inventory", required=True, metavar="FLEET.yaml", help="the fleet inventory")
    p.add_argument("command", choices=COMMANDS, help="what to do on every selected robot")
    add_limit_option(p)
    p.add_argument("--parallel", type=int, default=4, metavar="N", help="robots at a time")
    p.add_argument("--dry-run", action="store_true", help="print the plan; build, copy and connect nothing")
    p.add_argument("--force", action="store_true", help="deploy even where the agent is RUNNING")
    p.add_argument("--key-file", type=Path, metavar="K", help="fleet key (required for deploy)")
    what = p.add_mutually_exclusive_group()
    what.add_argument("--wheel", type=Path, help="deploy this wheel instead of building one")
    what.add_argument(
        "--source",
        type=Path,
        default=checkout,
        help="build the wheel from this tree (default: the checkout; installed, give this or --wheel)",
    )
    p.add_argument("--replace-config", action="store_true", help="replace a robot's differing config")
    p.add_argument("--ssh-option", action="append", default=[], metavar="NAME=VALUE", help="ssh -o option")
    p.add_argument(
        "--transfer", choices=("auto", "rsync", "scp"), default="auto", help="copy with (auto: rsync if any)"
    )
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S", help="ssh connect timeout")
    p.add_argument("--health-timeout", type=float, default=30.0, metavar="S", help="wait for a healthy agent")
    p.add_argument("--min-free-mb", type=int, default=200, metavar="MB", help="free disk a robot needs")
    p.add_argument("--dest", default="collected", help="collect: local folder")
    p.add_argument("--json", action="store_true", help="also one JSON list of the rows on the last line")
    return p


@interruptible("kobot-deploy")
def main(argv: Sequence[str] | None = None, prog: str = PROG, checkout: Path | None = None) -> int:
    """Parse, plan or run the command on every selected robot; 0 if all ok, 1 if any failed, 2 usage.

    ``prog`` names the tool in its messages and ``checkout`` is the source tree it runs from
    (``deploy/fleet`` passes its own; by default this module's, when it is one)."""
    global INSTALL_SH, UNIT_FILE  # the checkout's own files, when run from one
    checkout = checkout if checkout is not None else (ROOT if is_checkout(ROOT) else None)
    INSTALL_SH, UNIT_FILE = deploy_file("install.sh", checkout), deploy_file("kobot-agent.service", checkout)
    try:
        opts = parser(prog, checkout).parse_args(argv)
        opts.prog = prog
        robots = load_inventory(opts.inventory)
        robots = limited(robots, opts.limit)
        if opts.parallel < 1 or opts.health_timeout <= 0:
            raise UsageError("--parallel and --health-timeout must be positive")
        if opts.transfer == "auto":
            opts.transfer = "rsync" if shutil.which("rsync") else "scp"
        for robot in robots:
            service_commands(robot, "")
        if opts.command == "deploy" and opts.key_file is None and not opts.dry_run:
            raise UsageError("deploy needs --key-file (robots get the key; the health check uses it)")
        key = load_key(opts.key_file) if opts.key_file else None
        if opts.wheel is not None:
            wheel_version(opts.wheel)
        elif opts.command == "deploy" and opts.source is None:
            raise UsageError("no source tree to build the robots' wheel from: give --wheel W or --source DIR")
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    except (UsageError, InventoryError, KeyFileError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    if opts.dry_run:
        wheel = str(opts.wheel) if opts.wheel else f"built from {opts.source} (pip wheel --no-deps)"
        text, invalid = plan(opts, robots, wheel)
        print(text)
        if invalid:
            print(f"{prog}: invalid config for {', '.join(invalid)}", file=sys.stderr)
        return 1 if invalid else 0
    sender = default_sender()
    client = LinkClient(key, sender, default_counter_file(sender)) if key else None
    ctx = Context(opts, client, opts.key_file)
    with tempfile.TemporaryDirectory(prefix="kobot-wheel-") as tmp:
        if opts.command == "deploy":
            try:
                ctx.wheel = opts.wheel.resolve() if opts.wheel else build_wheel(opts.source, Path(tmp))
            except UsageError as exc:
                print(f"{prog}: error: {exc}", file=sys.stderr)
                return 1
            ctx.version = wheel_version(ctx.wheel)
            print(f"{prog}: deploying {ctx.wheel.name} to {len(robots)} robots", file=sys.stderr)
            if ctx.version != PROJECT_VERSION:
                print(
                    f"{prog}: warning: configs are checked against kobot-agent {PROJECT_VERSION}"
                    f" (installed here), the robots get {ctx.version}",
                    file=sys.stderr,
                )
        with ThreadPoolExecutor(max_workers=opts.parallel) as pool:
            rows = list(pool.map(lambda r: run_one(ctx, r), robots))
    print(table(rows, COLUMNS["status" if opts.command == "status" else "other"]))
    if opts.json:
        print(json.dumps(rows))
    failed = sum(row["result"] != "ok" for row in rows)
    if failed:
        print(f"{prog}: {failed} of {len(rows)} robots failed", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
