"""Input files a hostile environment hands the tools (issue 26 items 5 and 6), against the real processes.

A FIFO, a device or a symlink to one as a config, scenario, inventory, counter, key or state file
must not block or read forever: each is refused before it is opened, in one line (exit 2), or for
a learning-state file logged and passed over.  A YAML mapping that names a key twice is refused,
naming the key and both lines, instead of letting the second silently win.  Every subprocess runs
under a timeout well above what the refusal needs, so a hang fails the test instead of the suite.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from helpers import one_line_exit_2

from hal.config import ConfigError, parse_override, read_yaml_file
from hal.inputfile import InputFileError, read_input

ROOT = Path(__file__).resolve().parents[1]
#: a refusal takes well under a second; a hang runs into this
TIMEOUT = 30
KEY = b"0123456789abcdef0123456789abcdef"


def run(
    *argv: str, cwd: Path | None = None, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, *argv],
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        cwd=cwd or ROOT,
        env={**os.environ, **(env or {})},
        stdin=subprocess.DEVNULL,
    )


@pytest.fixture
def fifo(tmp_path: Path) -> Path:
    path = tmp_path / "input.yaml"  # a .yaml name, so kobot-sim takes it for a scenario file
    os.mkfifo(path)
    return path


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "fleet.key"
    path.write_bytes(KEY)
    path.chmod(0o600)
    return path


# -- item 5: special files ------------------------------------------------------------------------


def test_a_fifo_as_config_scenario_or_inventory_is_refused_at_once(fifo: Path, key_file: Path) -> None:
    agent = run("-m", "kobot_agent.cli", "--config", str(fifo), "--duration", "1")
    one_line_exit_2(agent, "config file", "a FIFO, not a regular file")
    sim = run("-m", "sim_hal.cli", "--scenario", str(fifo), "--duration", "10")
    one_line_exit_2(sim, "scenario file", "a FIFO")
    fleet = run("-m", "tools.fleet", "--key-file", str(key_file), "--inventory", str(fifo), "status")
    one_line_exit_2(fleet, "inventory", "a FIFO")
    scenario = run("-m", "kobot_agent.cli", "--set", f"hal.sim.scenario={fifo}", "--duration", "1")
    one_line_exit_2(scenario, "a FIFO")


def test_a_device_or_a_symlink_to_one_as_config_is_refused(tmp_path: Path) -> None:
    link = tmp_path / "config.yaml"
    link.symlink_to("/dev/zero")  # read as a file: a MemoryError after seconds
    for path in ("/dev/zero", str(link)):
        one_line_exit_2(run("-m", "kobot_agent.cli", "--config", path), "a character device")


def test_a_fifo_as_the_fleet_counter_or_key_file_is_refused(tmp_path: Path, key_file: Path) -> None:
    counter = tmp_path / "op.counter.json"
    os.mkfifo(counter)
    robot = ["--robot", "127.0.0.1:9", "--timeout", "0.2"]
    fleet = run(
        "-m", "tools.fleet", "--key-file", str(key_file), "--counter-file", str(counter), *robot, "status"
    )
    one_line_exit_2(fleet, "counter file", "a FIFO")
    key = tmp_path / "fifo.key"
    os.mkfifo(key, 0o600)
    one_line_exit_2(run("-m", "tools.fleet", "--key-file", str(key), *robot, "status"), "key file", "a FIFO")


@pytest.mark.parametrize("target", ["fifo", "/dev/zero"])
def test_a_state_file_that_is_a_symlink_to_a_fifo_or_dev_zero_is_passed_over(
    tmp_path: Path, target: str
) -> None:
    """state.json -> a FIFO blocked the agent's start for good; -> /dev/zero read until MemoryError."""
    state = tmp_path / "state"
    state.mkdir()
    if target == "fifo":
        os.mkfifo(tmp_path / "pipe")
        target = str(tmp_path / "pipe")
    (state / "state.json").symlink_to(target)
    common = ["--hal", "sim", "--set", "controller.method=rla", "--set", f"state.dir={state}"]
    agent = run("-m", "kobot_agent.cli", *common, "--speed", "max", "--duration", "20")
    assert agent.returncode == 0, agent.stderr[-2000:]
    assert "cannot read learning state file" in agent.stderr and "not a regular file" in agent.stderr
    assert "Traceback" not in agent.stderr
    saved = json.loads((state / "state.json").read_text())  # the next save put a real file there
    assert saved["format"] == "kobot-agent-state-file"
    assert any(p.name.startswith("state.json.corrupt-") for p in state.iterdir())  # the link, set aside
    assert Path(target).exists()  # never written through
    show = run("-m", "kobot_agent.cli", *common, "--show-state")
    assert show.returncode == 0 and json.loads(show.stdout)["status"] == "loaded", show.stderr


def test_read_input_bounds_every_read(tmp_path: Path) -> None:
    big = tmp_path / "big"
    big.write_bytes(b"x" * 5000)
    assert read_input(big, 5000) == b"x" * 5000
    with pytest.raises(InputFileError, match="larger than 4 KiB"):
        read_input(big, 4096)
    with pytest.raises(InputFileError, match="a directory"):
        read_input(tmp_path, 10)
    with pytest.raises(FileNotFoundError):
        read_input(tmp_path / "absent", 10)


# -- item 6: duplicate keys -----------------------------------------------------------------------

TWO_CONTROLLERS = """\
controller:
  method: rla
agent:
  tick_s: 0.5
controller:
  method: beeclust
"""


def test_a_second_controller_section_is_refused_naming_the_key_and_both_lines(tmp_path: Path) -> None:
    """Issue 26 item 6: the second section silently turned an RLA robot into a BEECLUST one, exit 0."""
    config = tmp_path / "config.yaml"
    config.write_text(TWO_CONTROLLERS)
    line = one_line_exit_2(run("-m", "kobot_agent.cli", "--config", str(config), "--duration", "1"))
    assert "'controller' appears twice, on lines 1 and 5" in line, line


def test_duplicate_keys_are_refused_in_every_yaml_the_project_reads(tmp_path: Path, key_file: Path) -> None:
    scenario = tmp_path / "arena.yaml"
    scenario.write_text("arena:\n  width: 2.0\n  height: 3.0\n  width: 4.0\n")
    sim = run("-m", "sim_hal.cli", "--scenario", str(scenario), "--duration", "10")
    assert "'width' appears twice, on lines 2 and 4" in one_line_exit_2(sim)
    inventory = tmp_path / "FLEET.yaml"
    inventory.write_text("robots:\n  - {id: a, host: h, id: b}\n")
    fleet = run("-m", "tools.fleet", "--key-file", str(key_file), "--inventory", str(inventory), "status")
    assert "'id' appears twice, on lines 2 and 2" in one_line_exit_2(fleet)
    with pytest.raises(ConfigError, match="'a' appears twice"):
        parse_override("hal.sim.set={a: 1, a: 2}")


def test_merge_keys_may_still_be_overridden(tmp_path: Path) -> None:
    """``<<: *base`` then a key of its own is YAML's way to override, not a duplicate."""
    path = tmp_path / "c.yaml"
    path.write_text("base: &b {x: 1, y: 2}\nother:\n  <<: *b\n  x: 3\n")
    assert read_yaml_file(path, "config")["other"] == {"x": 3, "y": 2}
    assert yaml.safe_load(path.read_text())["other"] == {"x": 3, "y": 2}
