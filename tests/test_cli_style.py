"""One command-line style across every tool (issue 14, item 5): --version, defaults in --help,
missing optional modules and unwritable outputs refused in one line before any work, numbers
rounded to what they mean, and the agent's state directory for a user who is not root."""

from __future__ import annotations

import argparse
import ast
import importlib
import importlib.machinery
import importlib.util
import json
import os
import pwd
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from helpers import one_line_exit_2

from hal.cliutil import (
    DefaultsHelpFormatter,
    check_output_dir,
    check_output_file,
    csv_number,
    rounded,
    strict_json,
)
from hal.png import encode_png, write_png
from kobot_agent import __version__
from kobot_agent.config import SYSTEM_STATE_DIR, resolve_state_dir

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
#: every tool: its console script (or deploy/fleet, a script of its own) and the module behind it
TOOLS = {
    "kobot-agent": "kobot_agent.cli",
    "kobot-sim": "sim_hal.cli",
    "kobot-sim serve": "sim_hal.serve.cli",
    "kobot-hil": "sim_hal.hil.cli",
    "kobot-fleet": "tools.fleet",
    "kobot-experiments": "tools.experiments.cli",
    "kobot-markers": "tools.markers",
    "kobot-calibrate": "tools.calibrate",
    "kobot-arena": "tools.arena.cli",
    "kobot-deploy": "tools.deploy",
    "deploy/fleet": None,
}
#: the modules ``python -m`` runs for a tool
MAIN_MODULES = {"kobot-hil": "sim_hal.hil", "kobot-arena": "tools.arena"}


def command(tool: str) -> list[str]:
    if tool == "deploy/fleet":
        return [sys.executable, str(ROOT / "deploy" / "fleet")]
    if tool == "kobot-sim serve":  # a subcommand
        return [*command("kobot-sim"), "serve"]
    script = BIN / tool
    return [str(script)] if script.exists() else [sys.executable, "-m", MAIN_MODULES.get(tool, TOOLS[tool])]


# -- --version ----------------------------------------------------------------------------------


@pytest.mark.parametrize("tool", list(TOOLS))
def test_every_tool_answers_version_with_the_package_version(tool: str) -> None:
    p = subprocess.run([*command(tool), "--version"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == f"{tool} {__version__}"


# -- defaults in --help -------------------------------------------------------------------------


class Captured(Exception):
    def __init__(self, parser: argparse.ArgumentParser) -> None:
        self.parser = parser


def parser_of(tool: str, monkeypatch: pytest.MonkeyPatch) -> argparse.ArgumentParser:
    """The parser a tool's main() builds (caught at parse_args, before anything runs)."""

    def capture(self: argparse.ArgumentParser, *args: object, **kwargs: object) -> None:
        raise Captured(self)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", capture)
    if tool == "deploy/fleet":
        loader = importlib.machinery.SourceFileLoader("deploy_fleet", str(ROOT / "deploy" / "fleet"))
        module = importlib.util.module_from_spec(importlib.util.spec_from_loader("deploy_fleet", loader))
        monkeypatch.setitem(sys.modules, "deploy_fleet", module)  # its dataclasses look it up
        loader.exec_module(module)  # a script without the .py suffix
    else:
        module = importlib.import_module(TOOLS[tool])
    with pytest.raises(Captured) as caught:
        module.main([])
    return caught.value.parser


def all_parsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    out = [parser]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                out += all_parsers(sub)
    return out


@pytest.mark.parametrize("tool", list(TOOLS))
def test_every_option_has_help_and_shows_its_default(tool: str, monkeypatch: pytest.MonkeyPatch) -> None:
    shown = 0
    for parser in all_parsers(parser_of(tool, monkeypatch)):
        assert issubclass(parser.formatter_class, DefaultsHelpFormatter), parser.prog
        formatter = parser._get_formatter()
        for action in parser._actions:
            if not action.option_strings or isinstance(
                action, (argparse._HelpAction, argparse._VersionAction)
            ):
                continue
            assert action.help, f"{parser.prog} {action.option_strings[0]}: no help"
            text = formatter._expand_help(action)
            default = action.default
            if default not in (None, False, [], argparse.SUPPRESS):
                assert "default" in text, f"{parser.prog} {action.option_strings[0]}: {text!r}"
                shown += 1
    assert shown >= 1


def test_help_prints_the_defaults() -> None:
    p = subprocess.run([*command("kobot-sim"), "--help"], capture_output=True, text=True, timeout=60)
    text = " ".join(p.stdout.split())
    assert "(default: paper-static)" in text and "random seed (same seed, same run) (default: 1)" in text
    assert "(sets controller.rla.amp; default: the scenario's)" in text
    p = subprocess.run(
        [*command("kobot-calibrate"), "ir", "--help"], capture_output=True, text=True, timeout=60
    )
    assert "(default: /dev/ttyACM0)" in " ".join(p.stdout.split())


# -- missing optional modules --------------------------------------------------------------------


def run_without(hidden: str, module: str, *args: str, **kwargs: object) -> subprocess.CompletedProcess[str]:
    """``python -m module args`` in a real subprocess in which ``import hidden`` fails."""
    code = (
        "import runpy, sys\n"
        f"sys.modules[{hidden!r}] = None  # import {hidden} raises ImportError, as when not installed\n"
        f"sys.argv = [{module!r}, *sys.argv[1:]]\n"
        f"runpy.run_module({module!r}, run_name='__main__', alter_sys=True)\n"
    )
    return subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=60, **kwargs
    )


def test_markers_without_opencv_names_the_fix_and_writes_nothing(tmp_path: Path) -> None:
    p = run_without("cv2", "tools.markers", "--out", str(tmp_path / "sheet"))
    line = one_line_exit_2(p, "OpenCV (cv2) is not installed", "sudo apt install python3-opencv")
    assert "pip install 'kobot-agent[kobot]'" in line
    assert list(tmp_path.iterdir()) == []


def test_calibrate_camera_without_opencv_is_refused_before_reading_images(tmp_path: Path) -> None:
    images = tmp_path / "images"
    images.mkdir()  # empty: were the images read first, the error would be "no images"
    p = run_without("cv2", "tools.calibrate", "camera", str(images), "--out", str(tmp_path / "k.yaml"))
    one_line_exit_2(p, "OpenCV (cv2) is not installed", "python3-opencv")


def test_calibrate_ir_without_pyserial_names_the_fix() -> None:
    p = run_without("serial", "tools.calibrate", "ir", "--port", "/dev/null", "--non-interactive")
    one_line_exit_2(p, "pyserial (serial) is not installed", "sudo apt install python3-serial")


KOBOT_CALIBRATION = [
    "--set",
    "hal.kobot.odometry.ticks_per_rev=1000",
    "--set",
    "hal.kobot.floor.floor=[10, 10, 10, 10]",
    "--set",
    "hal.kobot.floor.bright=[900, 900, 900, 900]",
]


@pytest.mark.parametrize(
    ("hidden", "extra", "needle"),
    [
        ("serial", ["--set", "hal.kobot.camera.enabled=false"], "sudo apt install python3-serial"),
        ("cv2", [], "sudo apt install python3-opencv"),
    ],
)
def test_agent_kobot_backend_without_its_module_names_the_fix(
    hidden: str, extra: list[str], needle: str, tmp_path: Path
) -> None:
    args = ["--hal", "kobot", *KOBOT_CALIBRATION, *extra, "--set", "hal.kobot.serial.port=/nonexistent"]
    p = run_without(hidden, "kobot_agent.cli", *args, "--duration", "1", cwd=tmp_path)
    one_line_exit_2(p, "is not installed (the kobot backend needs it)", needle, "pip install")


# -- unwritable outputs ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("flag", "name", "needle"),
    [("--out", "o", "--out"), ("--snapshot", "end.png", "--snapshot")],
)
def test_sim_refuses_an_unwritable_output_before_the_run(
    a_file: Path, flag: str, name: str, needle: str
) -> None:
    p = subprocess.run(
        [*command("kobot-sim"), "--duration", "100000", flag, str(a_file / name)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    one_line_exit_2(p, f"{needle} {a_file / name}", "not writable")
    assert "kobot-sim: t" not in p.stderr  # no progress line: the run never started


def test_sim_refuses_a_snapshot_that_is_a_directory(tmp_path: Path) -> None:
    (tmp_path / "d.png").mkdir()
    p = subprocess.run(
        [*command("kobot-sim"), "--duration", "10", "--snapshot", str(tmp_path / "d.png")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    one_line_exit_2(p, "is a directory")


@pytest.mark.robot
def test_markers_refuse_an_unwritable_out(a_file: Path) -> None:
    pytest.importorskip("cv2")
    p = subprocess.run(
        [*command("kobot-markers"), "--out", str(a_file / "sheet")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    one_line_exit_2(p, "--out", "not writable")


@pytest.mark.robot
def test_calibrate_refuses_an_unwritable_out_before_reading_images(a_file: Path, tmp_path: Path) -> None:
    pytest.importorskip("cv2")
    images = tmp_path / "images"
    images.mkdir()
    p = subprocess.run(
        [*command("kobot-calibrate"), "camera", str(images), "--out", str(a_file / "k.yaml")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    one_line_exit_2(p, "--out", "not writable")


def test_output_checks_make_the_folder_and_nothing_else(tmp_path: Path, a_file: Path) -> None:
    target = tmp_path / "new" / "deeper" / "out.png"
    check_output_file(target, "--x", "prog")
    assert target.parent.is_dir() and list(target.parent.iterdir()) == []
    check_output_dir(tmp_path / "dir", "--x", "prog")
    assert list((tmp_path / "dir").iterdir()) == []
    for check in (check_output_file, check_output_dir):
        with pytest.raises(SystemExit) as exc:
            check(a_file / "x", "--x", "prog")
        assert exc.value.code == 2


# -- rounding -------------------------------------------------------------------------------------


def test_numbers_are_rounded_to_what_they_mean() -> None:
    data = {
        "nas_steady": 0.4440000000000001,
        "nas_tail_mean_after_change": 0.27959183673469395,
        "sim_seconds": 2000.3840000000002,
        "uptime_s": 73.20000000000001,
        "hil_tick_ms": 8.123456,
        "landmark_range_err_m": 0.001234567,
        "mean_reward": 5.116485835926536,
        "epsilon": 0.99901345,
        "ratio": 0.1 + 0.2,
        "big": 1234567.891,
        "tiny": 1.23456789e-9,
        "load": [0.5200000000000001, 1.0],
        "hal": {"swarm_nas": 0.30000000000000004, "count": 3, "ok": True},
        "negative_zero_s": -0.0001,
    }
    assert rounded(data) == {
        "nas_steady": 0.444,
        "nas_tail_mean_after_change": 0.2796,
        "sim_seconds": 2000.384,
        "uptime_s": 73.2,
        "hil_tick_ms": 8.12,
        "landmark_range_err_m": 0.0012,
        "mean_reward": 5.116,
        "epsilon": 0.999,
        "ratio": 0.3,
        "big": 1234568.0,
        "tiny": 1.23457e-9,
        "load": [0.52, 1.0],
        "hal": {"swarm_nas": 0.3, "count": 3, "ok": True},
        "negative_zero_s": 0.0,
    }
    text = strict_json({"nas": np.float64(0.1) + np.float64(0.2), "t": float("nan")})
    assert json.loads(text) == {"nas": 0.3, "t": None}
    assert strict_json({"x": 0.1 + 0.2}, rounding=False) == '{"x": 0.30000000000000004}'
    assert [csv_number("t", 10.24), csv_number("nas", 0.3), csv_number("robot", 3)] == [
        "10.240",
        "0.3000",
        "3",
    ]


LONG_FLOAT = re.compile(r"\d\.\d{7,}|\d{7,}\.\d")  # float noise: 7+ decimals, or 7+ digits of a large number


def test_sim_summary_and_csvs_carry_no_float_noise(tmp_path: Path) -> None:
    out = tmp_path / "o"
    args = ["--scenario", "paper-dynamic", "--method", "rla", "--duration", "2000", "--out", str(out)]
    p = subprocess.run(
        [*command("kobot-sim"), *args, "--json", "--quiet"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    for key, value in summary.items():
        if isinstance(value, float) and key.startswith("nas"):
            assert value == round(value, 4), (key, value)
        elif isinstance(value, float) and key.endswith(("seconds", "_s", "time")):
            assert value == round(value, 3), (key, value)
    for name in ("summary.json", "nas.csv", "trace.csv", "world.json"):
        text = (out / name).read_text()
        assert not LONG_FLOAT.search(text), (name, LONG_FLOAT.search(text).group(0))
    assert not LONG_FLOAT.search(p.stdout)
    nas_rows = (out / "nas.csv").read_text().splitlines()[1:]
    assert all(re.fullmatch(r"\d+\.\d{3},[01]\.\d{4}", row) for row in nas_rows)
    trace = (out / "trace.csv").read_text().splitlines()
    assert trace[0] == "robot,t,epoch,landmark,action,epsilon,outcome,reward" and len(trace) > 10
    assert all(re.fullmatch(r"\d\.\d{4}", row.split(",")[5]) for row in trace[1:])
    text = subprocess.run(
        [*command("kobot-sim"), "--duration", "300", "--quiet"], capture_output=True, text=True, timeout=60
    ).stdout
    assert "nas_steady: " in text and not LONG_FLOAT.search(text)


@pytest.mark.robot
def test_hil_json_summary_carries_no_float_noise() -> None:
    pytest.importorskip("cv2")
    pytest.importorskip("serial")
    argv = [*command("kobot-hil"), "--duration", "120", "--method", "rla", "--json", "--quiet"]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    line = p.stdout.strip().splitlines()[-1]
    summary = json.loads(line)
    assert summary["hil_ticks"] > 0 and not LONG_FLOAT.search(line), line
    assert all(v == round(v, 4) for k, v in summary.items() if k.startswith("nas") and isinstance(v, float))


def test_hil_summary_is_printed_rounded(capsys: pytest.CaptureFixture[str]) -> None:
    from sim_hal.cli import print_summary  # kobot-hil prints its summary with it

    summary = {"nas_steady": 0.1 + 0.2, "hil_tick_ms": 7.777777777, "landmark_bearing_err_deg": 0.12345678}
    print_summary(summary, True)
    print_summary(summary, False)
    out = capsys.readouterr().out
    assert json.loads(out.splitlines()[0]) == {
        "nas_steady": 0.3,
        "hil_tick_ms": 7.78,
        "landmark_bearing_err_deg": 0.12,
    }
    assert "nas_steady: 0.3" in out and "0.30000000000000004" not in out and not LONG_FLOAT.search(out)


# -- the agent's state directory ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("configured", "environ", "euid", "expected"),
    [
        ("/srv/kobot", {"STATE_DIRECTORY": "/var/lib/kobot-agent"}, 1000, ("/srv/kobot", "state.dir")),
        ("~/kobot", {"HOME": "/home/u"}, 1000, ("/home/u/kobot", "state.dir")),
        (
            None,
            {"STATE_DIRECTORY": "/var/lib/a:/var/lib/b", "HOME": "/h"},
            0,
            ("/var/lib/a", "$STATE_DIRECTORY"),
        ),
        (
            None,
            {"STATE_DIRECTORY": "/var/lib/kobot-agent"},
            1000,
            ("/var/lib/kobot-agent", "$STATE_DIRECTORY"),
        ),
        (None, {"XDG_STATE_HOME": "/x", "HOME": "/root"}, 0, (SYSTEM_STATE_DIR, "root")),
        (
            None,
            {"XDG_STATE_HOME": "/x/state", "HOME": "/h"},
            1000,
            ("/x/state/kobot-agent", "$XDG_STATE_HOME"),
        ),
        (
            None,
            {"XDG_STATE_HOME": "relative", "HOME": "/h"},
            1000,
            ("/h/.local/state/kobot-agent", "~/.local/state"),
        ),
        (None, {"HOME": "/h"}, 1000, ("/h/.local/state/kobot-agent", "~/.local/state")),
    ],
)
def test_state_directory_precedence(configured, environ, euid, expected) -> None:
    assert resolve_state_dir(configured, environ, euid) == expected


def user_env(home: Path, **extra: str) -> dict[str, str]:
    """A clean environment for a user: no XDG_STATE_HOME, no STATE_DIRECTORY."""
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": str(home), "LANG": "C.UTF-8"}
    return {**env, **extra}


def as_non_root() -> tuple[list[str], int]:
    """(command prefix, uid) to run a process as a user who is not root: nobody, through setpriv,
    when the tests run as root; ourselves otherwise."""
    if os.geteuid() != 0:
        return [], os.geteuid()
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        pytest.skip("running as root without setpriv (util-linux): cannot drop to a non-root user")
    nobody = pwd.getpwnam("nobody")
    prefix = [setpriv, f"--reuid={nobody.pw_uid}", f"--regid={nobody.pw_gid}", "--clear-groups"]
    probe = subprocess.run(
        [*prefix, sys.executable, "-c", "import kobot_agent.cli"], capture_output=True, text=True, timeout=60
    )
    if probe.returncode != 0:
        pytest.skip(f"nobody cannot import the project from this checkout: {probe.stderr.strip()[-200:]}")
    return prefix, nobody.pw_uid


@pytest.fixture
def user_home() -> tuple[list[str], int, Path]:
    """A fresh home directory owned by the non-root user (outside pytest's root-only tmp_path)."""
    prefix, uid = as_non_root()
    home = Path(tempfile.mkdtemp(prefix="kobot-home-", dir="/tmp"))
    if uid != os.geteuid():
        os.chown(home, uid, pwd.getpwuid(uid).pw_gid)
    yield prefix, uid, home
    shutil.rmtree(home, ignore_errors=True)


def test_rla_runs_as_a_non_root_user_with_no_config(user_home) -> None:
    """The issue's command, as a user who is not root (nobody via setpriv when the tests run as root)."""
    if Path("/etc/kobot-agent/config.yaml").exists():
        pytest.skip("this machine has /etc/kobot-agent/config.yaml: not a run 'with no config'")
    prefix, uid, home = user_home
    agent = command("kobot-agent")
    args = ["--hal", "sim", "--set", "controller.method=rla", "--duration", "600", "--speed", "max"]
    p = subprocess.run(
        [*prefix, *agent, *args], capture_output=True, text=True, timeout=120, env=user_env(home), cwd=home
    )
    assert p.returncode == 0, p.stderr[-2000:]
    state_dir = home / ".local" / "state" / "kobot-agent"
    assert f"state_dir={state_dir} (~/.local/state)" in p.stderr
    state = state_dir / "state.json"
    assert state.is_file() and state.stat().st_uid == uid
    assert state_dir.stat().st_mode & 0o777 == 0o700
    shown = subprocess.run(
        [*prefix, *agent, "--set", "controller.method=rla", "--show-state"],
        capture_output=True,
        text=True,
        timeout=60,
        env=user_env(home),
        cwd=home,
    )
    summary = json.loads(shown.stdout)
    assert shown.returncode == 0, shown.stderr
    assert summary["dir"] == str(state_dir) and summary["method"] == "rla" and summary["epoch"] > 0


def test_systemd_state_directory_wins_over_the_user_default(tmp_path: Path) -> None:
    service_dir = tmp_path / "var-lib-kobot-agent"
    service_dir.mkdir(mode=0o700)
    env = user_env(tmp_path / "home", STATE_DIRECTORY=str(service_dir), XDG_STATE_HOME=str(tmp_path / "xdg"))
    args = ["--hal", "sim", "--set", "controller.method=lba", "--duration", "60", "--speed", "max"]
    p = subprocess.run([*command("kobot-agent"), *args], capture_output=True, text=True, timeout=60, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    assert (service_dir / "state.json").is_file()
    assert not (tmp_path / "xdg").exists() and not (tmp_path / "home").exists()


def test_an_unusable_state_directory_says_where_it_came_from(user_home) -> None:
    prefix, _, home = user_home
    blocker = home / "not-a-directory"
    blocker.write_text("x")  # where the state home should be, a file: nobody can create under it
    env = user_env(home, XDG_STATE_HOME=str(blocker))
    args = ["--hal", "sim", "--set", "controller.method=rla", "--duration", "1"]
    argv = [*prefix, *command("kobot-agent"), *args]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=60, env=env, cwd=home)
    one_line_exit_2(p, "state.dir:", "from $XDG_STATE_HOME; set state.dir to choose another")


# -- seams: one PNG writer, public imports in deploy/fleet, ruff in CI, the README ---------------


def test_one_png_writer_round_trips_through_opencv(tmp_path: Path) -> None:
    cv2 = pytest.importorskip("cv2")
    rng = np.random.default_rng(3)
    gray = rng.integers(0, 256, (37, 53), dtype=np.uint8)
    rgb = rng.integers(0, 256, (20, 31, 3), dtype=np.uint8)
    write_png(tmp_path / "g.png", gray, dpi=300)
    write_png(tmp_path / "c.png", rgb)
    assert np.array_equal(cv2.imread(str(tmp_path / "g.png"), cv2.IMREAD_UNCHANGED), gray)
    assert np.array_equal(cv2.imread(str(tmp_path / "c.png"), cv2.IMREAD_UNCHANGED)[..., ::-1], rgb)
    assert b"pHYs" in encode_png(gray, dpi=300) and b"pHYs" not in encode_png(gray)
    for bad in (np.zeros((4, 4), np.float32), np.zeros((4, 4, 4), np.uint8), np.zeros((0, 3), np.uint8)):
        with pytest.raises(ValueError):
            encode_png(bad)


def test_the_project_has_one_png_encoder() -> None:
    writers = {
        str(path.relative_to(ROOT))
        for folder in ("hal", "sim_hal", "kobot_agent", "tools", "benchmarks")
        for path in (ROOT / folder).rglob("*.py")
        if 'b"IHDR"' in path.read_text()
    }
    assert writers == {"hal/png.py"}


def test_deploy_fleet_imports_only_public_names_of_the_project() -> None:
    tree = ast.parse((ROOT / "deploy" / "fleet").read_text())
    project = ("hal", "kobot_agent", "sim_hal", "tools")
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in project:
            private = [a.name for a in node.names if a.name.startswith("_") and not a.name.endswith("__")]
            assert not private, f"from {node.module} import {', '.join(private)}"
        if isinstance(node, ast.Attribute) and node.attr == "path" and getattr(node.value, "id", "") == "sys":
            raise AssertionError("deploy/fleet changes sys.path")


def test_ci_lints_with_ruff_and_the_readme_says_how() -> None:
    ci = (ROOT / ".ci" / "run").read_text()
    check = ".venv/bin/ruff check . deploy/fleet && .venv/bin/ruff format --check . deploy/fleet"
    assert check in ci and ci.index(check) < ci.index(".venv/bin/python -m pytest")
    readme = (ROOT / "README.md").read_text()
    development = readme.split("## Development", 1)[1].split("\n## ", 1)[0]
    assert re.search(r"pip install (-q )?-e '\.\[test\]'", development), development
    assert "ruff check . deploy/fleet" in development and "ruff format --check . deploy/fleet" in development


def test_the_link_defaults_are_public(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from kobot_agent.link import SENDER_RE, default_counter_file, default_sender

    sender = default_sender()
    assert SENDER_RE.fullmatch(sender) and "@" in sender
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))
    assert default_counter_file("op@lab") == tmp_path / "kobot-fleet" / "op@lab.counter.json"
    monkeypatch.setenv("XDG_STATE_HOME", "relative/ignored")  # the XDG spec: only absolute paths
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    expected = tmp_path / "home" / ".local" / "state" / "kobot-fleet" / "op.counter.json"
    assert default_counter_file("op") == expected
