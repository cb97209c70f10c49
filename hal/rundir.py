"""Output folders that describe their run: one helper for every tool with an ``--out DIR``.

A run's folder holds, besides its results, ``run.yaml``: the exact command, the tool, the
package version, the git commit, the code version (a hash of the sources that compute the
run), the simulator's kernel and the run's identity; the tool adds the resolved configuration
(kobot-sim writes ``scenario.yaml``, loadable again with ``--scenario``).  :func:`claim` keeps
two runs from mixing their files: a folder that is not empty is refused in one line (exit 2)
unless ``--force`` is given (the files the tool owns are then removed first) or it holds the
description of the very same run (the same ``identity``: an interrupted run resumed).

Generic on purpose (plain data in, files out): kobot-sim, kobot-hil, kobot-experiments and
any other tool (a server, the station) call the same functions.
"""

from __future__ import annotations

import dataclasses
import functools
import shlex
import shutil
import subprocess
import sys
from collections.abc import Iterable, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import yaml

from hal.cliutil import check_output_dir, fail, finite_or_null

RUN_FILE = "run.yaml"
#: the checkout this package sits in, when it is one (an editable install)
ROOT = Path(__file__).resolve().parents[1]
#: written into the package by setup.py when it is built from a git checkout
BUILD_COMMIT = Path(__file__).resolve().parent / "BUILD_COMMIT"


@functools.cache
def commit() -> str | None:
    """The git commit the code runs from: ``abc1234`` (``+dirty`` with local edits), or None.

    From the checkout when the package is one (an editable install), else the commit setup.py
    recorded when it built the installed package.
    """
    if (ROOT / ".git").exists() and shutil.which("git"):
        try:
            head = subprocess.run(
                ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
            )
            dirty = subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"],
                cwd=ROOT,
                capture_output=True,
                text=True,
            )
        except OSError:
            return None
        if head.returncode == 0:
            return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    try:
        return BUILD_COMMIT.read_text(encoding="utf-8").strip() or None
    except OSError:
        return None


def command_line(prog: str, argv: Sequence[str] | None) -> str:
    """The exact command as a shell would take it again: ``prog`` and the arguments, quoted."""
    return shlex.join([prog, *(sys.argv[1:] if argv is None else argv)])


def _entries(out: Path) -> list[Path]:
    try:
        return sorted(out.iterdir())
    except OSError:  # not there yet, or not a folder: check_output_dir names the problem
        return []


def read_description(out: Path) -> dict[str, Any] | None:
    """The ``run.yaml`` in ``out`` as data, or None (none there, or not readable)."""
    try:
        data = yaml.safe_load((Path(out) / RUN_FILE).read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError, UnicodeDecodeError):
        return None
    return data if isinstance(data, dict) else None


def claim(
    out: Path,
    *,
    force: bool,
    prog: str,
    owned: Iterable[str] = (),
    identity: Mapping[str, Any] | None = None,
    flag: str = "--out",
) -> bool:
    """Make ``out`` this run's folder, before any work; True when it resumes the same run.

    Refused (one line, exit 2): a folder that is not empty, unless ``force`` or it holds the
    description of a run with the same ``identity`` (a resume).  With ``force`` the entries
    named by ``owned`` (file or folder names, glob patterns) are removed first, so no file of
    the earlier run stays next to the new ones; anything else in the folder is left alone.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        fail(f"{flag} {out}: is a file, expected a folder", prog)
    entries = _entries(out)
    resume = False
    if entries and not force:
        old = read_description(out)
        if identity is not None and old is not None and old.get("identity") == _plain(identity):
            resume = True
        else:
            what = (
                f"holds an earlier run ({old.get('command')})"
                if old
                else f"is not empty ({len(entries)} entries)"
            )
            fail(f"{flag} {out}: {what}; pass --force to replace its results, or choose a new folder", prog)
    if entries and force:
        for pattern in owned:
            for path in out.glob(pattern):
                if path.is_dir() and not path.is_symlink():
                    shutil.rmtree(path)
                else:
                    path.unlink(missing_ok=True)
    check_output_dir(out, flag, prog)
    return resume


def _plain(data: Any) -> Any:
    """Data as YAML and JSON keep it: tuples as lists, numpy scalars as numbers, NaN as None."""
    if dataclasses.is_dataclass(data) and not isinstance(data, type):
        data = dataclasses.asdict(data)
    if isinstance(data, Mapping):
        return {str(k): _plain(v) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [_plain(v) for v in data]
    return finite_or_null(data)


def differences(values: Mapping[str, Any], defaults: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Every dotted key whose value in ``values`` differs from ``defaults`` (nested mappings)."""
    out: dict[str, Any] = {}
    for key, value in values.items():
        dotted = f"{prefix}{key}"
        default = defaults.get(key) if isinstance(defaults, Mapping) else None
        if isinstance(value, Mapping) and isinstance(default, Mapping):
            out |= differences(value, default, dotted + ".")
        elif _plain(value) != _plain(default):
            out[dotted] = _plain(value)
    return out


def describe(
    out: Path,
    *,
    prog: str,
    argv: Sequence[str] | None,
    code_version: str | None = None,
    kernel: str | None = None,
    identity: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
    files: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Write ``out/run.yaml`` (and each of ``files``, name -> data, as YAML); return run.yaml's data.

    ``run.yaml``: ``command`` (exact, re-runnable), ``tool``, ``version``, ``commit``,
    ``code_version``, ``kernel``, ``python``, ``started`` (UTC), ``identity`` and ``extra``.
    """
    from kobot_agent import __version__

    data: dict[str, Any] = {
        "command": command_line(prog, argv),
        "tool": prog,
        "version": __version__,
        "commit": commit(),
        "code_version": code_version,
        "kernel": kernel,
        "python": sys.version.split()[0],
        "started": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
    if identity is not None:
        data["identity"] = _plain(identity)
    data |= _plain(dict(extra or {}))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    head = f"# how this folder's run was made (written by {prog}; docs/python-api.md#run-folders)\n"
    text = yaml.safe_dump(data, sort_keys=False, width=1_000_000)  # the command on one line
    (out / RUN_FILE).write_text(head + text, encoding="utf-8")
    for name, content in (files or {}).items():
        (out / name).write_text(yaml.safe_dump(_plain(content), sort_keys=False), encoding="utf-8")
    return data
