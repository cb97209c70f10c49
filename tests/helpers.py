"""Small helpers shared by the tests."""

from __future__ import annotations

import argparse
import importlib
import importlib.machinery
import importlib.util
import os
import re
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from types import ModuleType
from typing import Any, TypeVar

T = TypeVar("T")


def provided(available: bool, reason: str, env: str) -> bool:
    """Whether an optional part of a test can run: False when not ``available`` (the test goes on
    without it), but a failure naming ``reason`` when ``env`` is "1" (.ci/run provides the thing)."""
    if not available and os.environ.get(env) == "1":
        import pytest

        pytest.fail(f"{reason}, but {env}=1 (.ci/run provides it)", pytrace=False)
    return available


#: A thread or process that did not run for this long is stalled (a blocked write, a deadlock),
#: not merely late: timing checks that add the measured lateness to their bound require less.
STALL_S = 0.5


class Lateness:
    """How late this process's threads run: a thread sleeping 1 ms at a time keeps its worst wake-up.

    A timing check on a shared machine adds :attr:`worst` to the bound its design gives, instead
    of a guess at how loaded the machine (CI's two cores) will be; at normal load it is ~1 ms.
    """

    def __init__(self) -> None:
        self.worst = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lateness", daemon=True)

    def _run(self) -> None:
        before = time.monotonic()
        while not self._stop.wait(0.001):
            now = time.monotonic()
            self.worst, before = max(self.worst, now - before - 0.001), now

    def __enter__(self) -> Lateness:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(1.0)


def wait_until(condition: Callable[[], T], timeout: float = 2.0, every: float = 0.005) -> T | None:
    """Poll ``condition`` every ``every`` s: its first truthy value, or None after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not (value := condition()):
        if time.monotonic() > deadline:
            return None
        time.sleep(every)
    return value


def one_line_exit_2(p: subprocess.CompletedProcess[str], *needles: str) -> str:
    """Assert a tool refused with exit 2 and one short stderr line (no traceback) holding every needle.

    Short: under 700 characters, so an error never echoes a huge value back (issue 12 item 5).
    """
    assert p.returncode == 2, p.stderr[-2000:]
    assert "Traceback" not in p.stderr, p.stderr[-2000:]
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr[-2000:]
    assert len(lines[0]) < 700, f"{len(lines[0])} characters"
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def lease_expiry(log: str) -> tuple[datetime, float]:
    """An agent log's one "lease expired" line: its time stamp (local) and how late past the lease's end."""
    lines = [line for line in log.splitlines() if "lease expired" in line]
    assert len(lines) == 1, log[-2000:]
    late = re.search(r"\(([0-9.]+) s past its end\)", lines[0])
    assert late is not None, lines[0]
    return datetime.fromisoformat(lines[0].split()[0]), float(late.group(1))


# -- the tools ----------------------------------------------------------------------------------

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
    """The command line that runs ``tool`` (its console script, else ``python -m``)."""
    if tool == "deploy/fleet":
        return [sys.executable, str(ROOT / "deploy" / "fleet")]
    if tool == "kobot-sim serve":  # a subcommand
        return [*command("kobot-sim"), "serve"]
    script = BIN / tool
    return [str(script)] if script.exists() else [sys.executable, "-m", MAIN_MODULES.get(tool, TOOLS[tool])]


def tool_module(tool: str, monkeypatch: Any) -> ModuleType:
    """The module whose ``main(argv)`` is ``tool`` (deploy/fleet loaded from its script)."""
    if tool != "deploy/fleet":
        return importlib.import_module(TOOLS[tool])
    loader = importlib.machinery.SourceFileLoader("deploy_fleet", str(ROOT / "deploy" / "fleet"))
    module = importlib.util.module_from_spec(importlib.util.spec_from_loader("deploy_fleet", loader))
    monkeypatch.setitem(sys.modules, "deploy_fleet", module)  # its dataclasses look it up
    loader.exec_module(module)  # a script without the .py suffix
    return module


class Captured(Exception):
    def __init__(self, parser: argparse.ArgumentParser) -> None:
        self.parser = parser


def parser_of(tool: str, monkeypatch: Any) -> argparse.ArgumentParser:
    """The parser a tool's main() builds (caught at parse_args, before anything runs)."""
    module = tool_module(tool, monkeypatch)

    def capture(self: argparse.ArgumentParser, *args: object, **kwargs: object) -> None:
        raise Captured(self)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", capture)
    try:
        module.main([])
    except Captured as caught:
        return caught.parser
    raise AssertionError(f"{tool}: main() did not parse its arguments")


def all_parsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """``parser`` and every subcommand's parser under it."""
    out = [parser]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                out += all_parsers(sub)
    return out


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A free port on 127.0.0.1 (UDP by default) for a process's config, which needs a number:
    bound to 0 and released at once."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
