"""Command-line plumbing shared by the console scripts: one-line errors, exit 2."""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn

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
