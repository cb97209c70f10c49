"""docs/python-api.md is a working notebook: its Python blocks run in order, as they are, and
print what their comments say (so the document cannot fall behind the API)."""

from __future__ import annotations

import csv
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "python-api.md"
#: a line that prints and says what it prints: ``print(...)  # expected output``
PRINTS = re.compile(r"^\s*print\(.*\)\s+#\s+(?P<expected>.+)$")


def python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def test_the_python_api_document_runs_and_prints_what_it_says(tmp_path: Path) -> None:
    blocks = python_blocks(DOC.read_text())
    assert len(blocks) >= 6
    script = tmp_path / "notebook.py"
    script.write_text("\n\n".join(blocks))
    env = {**os.environ, "MPLBACKEND": "Agg"}
    p = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=300, env=env
    )
    assert p.returncode == 0, p.stderr[-3000:]
    out = p.stdout.splitlines()
    expected = [m["expected"] for b in blocks for line in b.splitlines() if (m := PRINTS.match(line))]
    assert len(expected) >= 4
    at = 0
    for want in expected:  # in order, each on a line of its own
        assert want in out[at:], f"{want!r} not printed after line {at}: {out}"
        at = out.index(want, at) + 1

    from PIL import Image

    for name in ("nas.png", "end.png", "start.png"):
        with Image.open(tmp_path / name) as im:
            assert im.format == "PNG" and im.size[0] > 100
    with Image.open(tmp_path / "run.gif") as gif:
        assert gif.n_frames == 61
    with open(tmp_path / "trajectory.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 6 * 61
    assert {r["state"] for r in rows} <= {"WALK", "TURN", "WAIT", "DRIVE"}


def test_the_document_names_every_watching_flag_of_kobot_sim() -> None:
    from sim_hal.cli import build_parser

    text = DOC.read_text()
    group = next(g for g in build_parser()._action_groups if g.title == "watching the swarm")
    flags = [a.option_strings[0] for a in group._group_actions]
    assert len(flags) == 7
    for flag in flags:
        assert flag in text, flag
