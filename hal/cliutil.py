"""Command-line plumbing shared by the console scripts: one-line errors, exit 2, strict JSON."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any, NoReturn

EXIT_USAGE = 2


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr and exit status 2."""

    def error(self, message: str) -> NoReturn:
        fail(message, self.prog)


def add_set_option(parser: argparse.ArgumentParser, help: str) -> None:
    """The repeatable ``--set KEY=VALUE`` option every command line shares (into ``overrides``)."""
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help=help
    )


def fail(message: str, prog: str | None = None, code: int = EXIT_USAGE) -> NoReturn:
    """Print ``prog: error: message`` (one line) to stderr and exit with ``code``."""
    prog = prog or (sys.argv[0].rsplit("/", 1)[-1] if sys.argv else "kobot")
    print(f"{prog}: error: {' '.join(str(message).split())}", file=sys.stderr)
    raise SystemExit(code)


def finite_or_null(obj: Any) -> Any:
    """``obj`` with every NaN or infinite float (numpy's too) replaced by None, recursively.

    Mappings and sequences are rebuilt (tuples become lists, as json would write them);
    numpy scalars become Python numbers.  Anything else is returned as it is.
    """
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (str, int, bool)) or obj is None:
        return obj
    if isinstance(obj, dict):
        return {k: finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_null(v) for v in obj]
    if hasattr(obj, "dtype") and hasattr(obj, "tolist"):  # a numpy scalar or array
        return finite_or_null(obj.tolist())
    return obj


def strict_json(obj: Any, **kwargs: Any) -> str:
    """``json.dumps`` that never writes NaN or Infinity (not JSON): they become null.

    Every ``--json`` output and JSON file a tool writes for its user goes through here, so
    any JSON parser reads it; ``kwargs`` go to ``json.dumps`` (``indent``, ``sort_keys``).
    """
    return json.dumps(finite_or_null(obj), allow_nan=False, **kwargs)
