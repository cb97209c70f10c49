"""Accepted means runnable (issue 26 items 3 and 4): every number has a documented range, checked at load.

Every number of the agent's config, the scenario, each backend's settings and each method's
parameters declares its range beside its field (``hal.config.ranged``), and every option of
every tool that takes a number declares one too (``hal.cliutil.number``): a key or option added
without one fails here, so keys added on other branches get their ranges at merge.  The values
the review found accepted and then crashing or hanging the run are performed against the real
tools: each is now one line naming the key or option, exit 2, at once.  The learning states
that validated and then crash-looped the agent are loaded by a real agent, which now runs on.
The property tests that draw whole configs and states from these ranges are in
tests/test_properties.py.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import typing
from pathlib import Path
from typing import Any

import pytest
from helpers import TOOLS, all_parsers, one_line_exit_2, parser_of

from hal.cliutil import number
from hal.config import ConfigError, Range, build, range_of, ranged, unranged
from hal.registry import BACKENDS, settings_class
from kobot_agent import store
from kobot_agent.config import AgentConfig
from kobot_agent.learning import MAX_EPOCH, LearningState
from kobot_agent.methods.registry import registry
from kobot_agent.params import ControllerParams
from sim_hal.scenario import Scenario

ROOT = Path(__file__).resolve().parents[1]
#: a refusal takes well under a second; a crash loop or a hang runs into this
TIMEOUT = 60
ROOTS = {
    "the agent's config": AgentConfig,
    "a scenario": Scenario,
    **{f"hal.{name}": settings_class(name) for name in BACKENDS},
    **{f"controller.{m.name}": m.params for m in registry().values() if m.params},
}


# -- the mechanism --------------------------------------------------------------------------------


@pytest.mark.parametrize("root", list(ROOTS))
def test_every_number_of_every_config_tree_declares_its_range(root: str) -> None:
    assert unranged(ROOTS[root]) == [], f"{root}: numbers without hal.config.ranged(...)"


def _ranged_defaults(obj: Any, prefix: str = "") -> list[tuple[str, Range, Any]]:
    out = []
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(hints[f.name]):
            out += _ranged_defaults(value, f"{prefix}{f.name}.")
        elif range_of(f) is not None:
            out.append((f"{prefix}{f.name}", range_of(f), value))
    return out


@pytest.mark.parametrize("root", list(ROOTS))
def test_every_default_lies_in_its_own_range(root: str) -> None:
    for key, rng, value in _ranged_defaults(ROOTS[root]()):
        rng.check(value, key)  # raises ConfigError naming the key


def test_a_config_class_with_a_number_but_no_range_is_refused_when_built() -> None:
    @dataclasses.dataclass(frozen=True)
    class Section:
        ok: float = ranged(1.0, 0, 2)
        bare: float = 1.0

    with pytest.raises(TypeError, match="bare: a number without a declared range"):
        build(Section, {})


def test_a_value_outside_its_range_names_the_key_and_the_range() -> None:
    with pytest.raises(
        ConfigError, match=r"^controller\.beeclust\.w_max: got 1e\+308, expected 0\.\.86400 s$"
    ):
        build(AgentConfig, {"controller": {"beeclust": {"w_max": 1e308}}})
    with pytest.raises(ConfigError, match=r"^rla\.actions\.lengths: 33 items, expected 1\.\.32"):
        build(ControllerParams, {"rla": {"actions": {"lengths": [1.0] * 33}}})
    with pytest.raises(ConfigError, match=r"lengths\[1\]: got 0\.0, expected \(0, 100\] m"):
        build(ControllerParams, {"rla": {"actions": {"lengths": [1.0, 0.0]}}})


def _numeric_actions(tool: str, monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, argparse.Action]]:
    out = []
    for parser in all_parsers(parser_of(tool, monkeypatch)):
        for action in parser._actions:
            numeric_default = isinstance(action.default, int | float) and not isinstance(action.default, bool)
            if action.type in (int, float) or (numeric_default and action.type is None and action.nargs != 0):
                out.append((parser.prog, action))
    return out


@pytest.mark.parametrize("tool", list(TOOLS))
def test_every_option_that_takes_a_number_declares_its_range(tool: str, monkeypatch) -> None:
    bare = [
        f"{prog} {'/'.join(a.option_strings) or a.dest}" for prog, a in _numeric_actions(tool, monkeypatch)
    ]
    assert bare == [], "options taking a number without hal.cliutil.number(...)"
    for parser in all_parsers(parser_of(tool, monkeypatch)):  # and --help shows each range
        text = " ".join(parser.format_help().split())
        for action in parser._actions:
            if hasattr(action.type, "range"):
                assert f"[{action.type.range.describe()}]" in text, (parser.prog, action.option_strings)


def test_a_cli_number_is_finite_in_range_and_one_line() -> None:
    seconds = number(float, 0, 60, "s", lo_open=True)
    assert seconds("2.5") == 2.5
    for bad in ("nan", "inf", "0", "61", "1e-320x", "", "9" * 5000):
        with pytest.raises(argparse.ArgumentTypeError) as exc:
            seconds(bad)
        assert "expected a number in (0, 60] s" in str(exc.value) and len(str(exc.value)) < 200
    count = number(int, 1, 10)
    for bad in ("10**23", "100000000000000000000000", "1.5", "-1"):
        with pytest.raises(argparse.ArgumentTypeError, match=r"expected an integer in 1\.\.10"):
            count(bad)


# -- item 4: what the review found accepted, then crashing or hanging --------------------------------

AGENT = [sys.executable, "-m", "kobot_agent.cli", "--hal", "sim", "--speed", "max", "--duration", "300"]
CASES = {
    "w_max 1e308 (an infinite wait)": (
        [*AGENT, "--set", "controller.beeclust.w_max=1e308"],
        "controller.beeclust.w_max: got 1e+308, expected 0..86400 s",
    ),
    "period 5e-324 (math domain error)": (
        [*AGENT, "--set", "controller.method=rla", "--set", "controller.rla.period=5e-324"],
        "controller.rla.period: got 5e-324, expected 0.001..1e9 epochs",
    ),
    "cue.radius 1e-300 (ZeroDivisionError)": (
        [*AGENT, "--set", "hal.sim.set={cue.radius: 1e-300}"],
        "cue.radius: got 1e-300, expected 0.001..100 m",
    ),
    "r_col 1e308 (OverflowError)": (
        [*AGENT, "--set", "hal.sim.set={sensing.r_col: 1e308}"],
        "sensing.r_col: got 1e+308, expected (0, 2] m",
    ),
    "--speed 1e-320 (OverflowError from select)": (
        [*AGENT, "--speed", "1e-320"],
        "--speed: got '1e-320', expected a number in 0.001..1e6 or 'max'",
    ),
    "--duration nan (runs forever)": ([*AGENT, "--duration", "nan"], "--duration: got 'nan'"),
    "kobot-sim --duration 1e308": (
        [sys.executable, "-m", "sim_hal.cli", "--duration", "1e308"],
        "--duration: got '1e308', expected a number in 0..1e7 s",
    ),
    "kobot-sim --fps 1e-320": (
        [sys.executable, "-m", "sim_hal.cli", "--duration", "5", "--animate", "x.gif", "--fps", "1e-320"],
        "--fps: got '1e-320'",
    ),
    "kobot-sim --set dt=1e-9 (hangs)": (
        [sys.executable, "-m", "sim_hal.cli", "--set", "dt=1e-9"],
        "dt: got 1e-09, expected 0.001..10 s",
    ),
    "kobot-sim arena.width=1e4 (MemoryError after 28 s)": (
        [sys.executable, "-m", "sim_hal.cli", "--duration", "5", "--set", "arena.width=1e4"],
        "arena.width: got 10000.0, expected 0.2..100 m",
    ),
    "kobot-sim a 100 x 100 m arena of small robots (the neighbour grid)": (
        [sys.executable, "-m", "sim_hal.cli", "--duration", "5", "--set", "arena={width: 100, height: 100}"],
        "arena: got (100.0, 100.0), expected at most 250000 neighbour-grid cells",
    ),
    "kobot-sim landmarks.per_wall=1000000 (hangs)": (
        [sys.executable, "-m", "sim_hal.cli", "--duration", "5", "--set", "landmarks.per_wall=1000000"],
        "landmarks.per_wall: got 1000000, expected 0..100",
    ),
    "kobot-sim a cue outside the arena (NAS 0)": (
        [sys.executable, "-m", "sim_hal.cli", "--duration", "5", "--set", "cue.x=5"],
        "cue: got (5.0, 1.41), expected a centre inside the 2.82 x 5.65 m arena",
    ),
    "kobot-experiments --workers 10**23": (
        [sys.executable, "-m", "tools.experiments.cli", "noise", "--workers", str(10**23)],
        "--workers: got '100000000000000000000000', expected an integer in 1..1024",
    ),
    "kobot-experiments --trials 10**23": (
        [sys.executable, "-m", "tools.experiments.cli", "noise", "--trials", str(10**23)],
        "--trials: got '100000000000000000000000', expected an integer in 1..10000",
    ),
    "deploy/fleet --connect-timeout nan": (
        [
            sys.executable,
            str(ROOT / "deploy" / "fleet"),
            "--inventory",
            "{inventory}",
            "status",
            "--dry-run",
            "--connect-timeout",
            "nan",
        ],
        "--connect-timeout: got 'nan'",
    ),
    "kobot-fleet --inventory '' (TypeError)": (
        [sys.executable, "-m", "tools.fleet", "--key-file", "{key}", "--inventory", "", "status"],
        "--inventory: got '', expected a file or folder name",
    ),
    "kobot-markers --out ''": (
        [sys.executable, "-m", "tools.markers", "--out", ""],
        "--out: got '', expected a file or folder name",
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_values_that_were_accepted_then_crashed_or_hung_are_one_line_exit_2(
    case: str, tmp_path: Path
) -> None:
    argv, needle = CASES[case]
    key, inventory = tmp_path / "fleet.key", tmp_path / "FLEET.yaml"
    key.write_text("k" * 32)
    key.chmod(0o600)
    inventory.write_text("robots:\n  - {id: r1, host: 127.0.0.1}\n")
    argv = [arg.replace("{key}", str(key)).replace("{inventory}", str(inventory)) for arg in argv]
    env = {**os.environ, "XDG_STATE_HOME": str(tmp_path / "xdg")}
    p = subprocess.run(argv, capture_output=True, text=True, timeout=TIMEOUT, cwd=tmp_path, env=env)
    one_line_exit_2(p, needle)


# -- item 3: learning states that validated, then crash-looped the agent -----------------------------


def _state_file(method: str, **fields: Any) -> bytes:
    state = LearningState.empty(ControllerParams(method=method))
    payload = {**state.to_dict(), **fields}
    return store.encode(payload, store.datetime.now(store.UTC))


def _run_agent(state_dir: Path, method: str, *extra: str) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, "-m", "kobot_agent.cli", "--hal", "sim", "--set", f"controller.method={method}"]
    argv += ["--set", f"state.dir={state_dir}", "--set", "hal.sim.seed=3", "--speed", "max", *extra]
    return subprocess.run(argv, capture_output=True, text=True, timeout=TIMEOUT)


def test_huge_lba_vectors_are_quarantined_not_followed_into_infinity(tmp_path: Path) -> None:
    """lba_vectors of 1.7e308 loaded, made the first target -inf, and the agent exited 1 on every
    restart (saving the bad vectors into the previous generation too)."""
    state = tmp_path / "state"
    state.mkdir()
    vectors = {str(i): [1.7e308, -1.7e308] for i in range(6)}
    bad = _state_file("lba", lba_vectors=vectors, lba_errors=dict.fromkeys(vectors, 0))
    (state / "state.json").write_bytes(bad)
    for _ in range(2):  # and again: no crash loop
        p = _run_agent(state, "lba", "--duration", "3000")
        assert p.returncode == 0, p.stderr[-3000:]
        assert "Traceback" not in p.stderr
    assert "lba_vectors[] x: got 1.7e+308" in p.stderr or any(state.glob("state.json.corrupt-*"))
    (quarantined,) = state.glob("state.json.corrupt-*")
    assert quarantined.read_bytes() == bad
    for name in ("state.json", "state.prev.json"):
        saved = json.loads((state / name).read_text())["payload"]
        assert all(abs(v) <= 1e4 for vec in saved["lba_vectors"].values() for v in vec), name


def test_an_epoch_at_the_maximum_loads_and_learning_goes_on(tmp_path: Path) -> None:
    """An epoch of 2^53 was accepted at load and refused by the first update: exit 1, every restart."""
    state = tmp_path / "state"
    state.mkdir()
    (state / "state.json").write_bytes(_state_file("rla", epoch=MAX_EPOCH))
    p = _run_agent(state, "rla", "--duration", "3000", "--set", "agent.status_every_s=100")
    assert p.returncode == 0, p.stderr[-3000:]
    saved = json.loads((state / "state.json").read_text())["payload"]
    assert saved["epoch"] == MAX_EPOCH and any(any(row) for row in saved["q"])  # it learned on
