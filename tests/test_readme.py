"""The README is true: its runnable command blocks run as written, and the figures it states hold.

A command block preceded by ``<!-- runnable -->`` is run line by line with bash (``pipefail``) in a
scratch folder, ``.venv/bin/`` being this test's own environment and the install lines
(``python3 -m venv``, ``pip install``) left out, since that environment is the install; what
the block says it prints is checked below.  A block marked ``<!-- runnable: dry-run -->`` runs
each ``kobot-experiments`` line with ``--dry-run`` and checks the run count its comment states.
Statements elsewhere (run counts of the timings, the CLI reference, the documentation list) are
checked against the code.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from helpers import provided

from sim_hal import kernel

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
BIN = Path(sys.executable).parent
INSTALL = re.compile(r"^(python3 -m venv|(\.venv/bin/)?pip install)")


def blocks(marker: str) -> list[str]:
    """The command blocks right after ``<!-- marker -->``."""
    pattern = re.compile(rf"<!-- {re.escape(marker)} -->\n```sh\n(.*?)```", re.S)
    return pattern.findall(README)


def lines(block: str) -> list[str]:
    """The block's commands (``\\`` continuations joined), install lines left out."""
    joined = block.replace("\\\n", " ")
    return [ln.strip() for ln in joined.splitlines() if ln.strip() and not INSTALL.match(ln.strip())]


def run(line: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", "XDG_STATE_HOME": str(cwd)}
    command = line.replace(".venv/bin/", f"{BIN}/")
    return subprocess.run(
        ["bash", "-c", f"set -o pipefail; {command}"],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_there_are_runnable_blocks() -> None:
    assert len(blocks("runnable")) >= 2 and len(blocks("runnable: dry-run")) >= 1


def test_the_quick_start_runs_and_prints_the_swarms_nas(tmp_path: Path) -> None:
    quick = README.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    (block,) = re.findall(r"<!-- runnable -->\n```sh\n(.*?)```", quick, re.S)
    (command,) = lines(block)
    assert command == ".venv/bin/kobot-agent --hal sim --speed max --duration 3600"
    p = run(command, tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    last = p.stdout.strip().splitlines()[-1]  # "its last line is the swarm's NAS"
    assert re.fullmatch(
        r"kobot-agent: simulated 3600 s of 10 robots: the swarm's NAS \d\.\d\d at the end, .*", last
    )


def test_the_kernel_block_names_the_kernel_and_gives_the_same_figures(tmp_path: Path) -> None:
    section = README.split("## The simulator's compiled kernel", 1)[1].split("\n## ", 1)[0]
    (block,) = re.findall(r"<!-- runnable -->\n```sh\n(.*?)```", section, re.S)
    compiled, python = (run(line, tmp_path) for line in lines(block))
    first, second = (json.loads(p.stdout.strip().splitlines()[-1]) for p in (compiled, python))
    if provided(kernel.available(), "the compiled kernel is not installed", "KOBOT_REQUIRE_KERNEL"):
        assert first["kernel"] == "compiled"
    assert second["kernel"] == "python"
    for key in ("nas_steady", "nas_tail_mean", "nas_mean", "robot_ticks", "actions", "blocked_s"):
        assert first[key] == second[key], key


@pytest.mark.parametrize("line", [ln for b in blocks("runnable: dry-run") for ln in lines(b)])
def test_every_experiments_command_runs_the_runs_it_states(line: str, tmp_path: Path) -> None:
    command, _, comment = line.partition("#")
    stated = re.search(r"(\d+) (?:short )?runs", comment)
    assert stated, f"no run count stated for {line!r}"
    p = run(f"{command.strip()} --dry-run", tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert re.search(rf": {stated.group(1)} runs \(", p.stdout), (line, p.stdout)


def test_the_run_counts_the_timings_give_are_the_grids() -> None:
    from tools.experiments import grids

    def count(trials: int, names: tuple[str, ...]) -> int:
        exps = grids.build(trials=trials)
        return len(grids.unique_runs([exps[n] for n in names]))

    timings = README.split("On this project's 2-core build machine", 1)[1].split("\n\n", 1)[0]
    assert f"({count(20, grids.PAPER)} runs" in timings
    assert f"({count(5, grids.PAPER)} runs)" in timings
    assert f"({count(20, ('fov',))} runs)" in timings
    assert "QUICK_TIMING" not in README and "SUITE_TIMING" not in README


def test_the_cli_reference_names_every_console_script_and_no_retired_install() -> None:
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    reference = README.split("## CLI reference", 1)[1].split("\n## Benchmarks", 1)[0]
    for name in scripts:
        assert re.search(rf"^(### .*{name}|{name} )", README, re.M), name  # a heading or a usage line
    numbers = ("zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten")
    assert f"the {numbers[len(scripts)]} console scripts" in reference
    assert "pip install ./simkernel" not in README


def test_the_documentation_list_names_each_document_once_and_they_exist() -> None:
    docs = README.split("## Documentation", 1)[1].split("\n## ", 1)[0]
    links = re.findall(r"^- \[[^\]]+\]\(([^)]+)\)", docs, re.M)
    assert len(links) == len(set(links)), [link for link in links if links.count(link) > 1]
    for link in re.findall(r"\]\((docs/[^)#]+)", docs):
        assert (ROOT / link).is_file(), link
