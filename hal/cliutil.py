"""Command-line plumbing shared by the console scripts: one command-line style for every tool.

- :class:`Parser`: one-line errors with exit 2, every default shown in ``--help``, ``--version``;
- :func:`require_module`: a missing optional dependency refused in one line naming the fix;
- :func:`check_output_file`, :func:`check_output_dir`: an unwritable output refused before work;
- :func:`strict_json`, :func:`rounded`, :func:`csv_number`: numbers as a user reads them (no NaN
  tokens, no ``0.4440000000000001``), rounded by one policy (:data:`DECIMALS_BY_NAME`);
- :func:`interruptible`: Ctrl-C and SIGTERM end a tool in one line (exit 130 or 143).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib
import json
import math
import os
import signal
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn, TypeVar

EXIT_USAGE = 2
F = TypeVar("F", bound=Callable[..., int])


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """Appends ``(default: X)`` to an option's help when it has a default worth showing.

    Left out: no default (None), a flag's False, an empty repeatable option, and help that
    already says what its default is (a computed one, like "all cores").
    """

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        default = action.default
        if (
            not action.option_strings
            or default is None
            or default is argparse.SUPPRESS
            or default is False
            or default == []
            or "default" in text.lower()
        ):
            return action.help
        return f"{text} (default: %(default)s)" if text else "(default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """An ArgumentParser in the project's style: errors are one line on stderr and exit status 2,
    ``--help`` shows every default, and ``version`` (``kobot_agent.__version__``) adds ``--version``.
    """

    def __init__(self, *args: Any, version: str | None = None, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", DefaultsHelpFormatter)
        super().__init__(*args, **kwargs)
        if version is not None:
            text = f"%(prog)s {version}"
            self.add_argument("--version", action="version", version=text, help="print the version and exit")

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


# -- interrupts -------------------------------------------------------------------------------


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C's KeyboardInterrupt (so one handler ends both)."""


def _on_sigterm(signum: int, frame: object) -> None:
    raise Terminated()


def interrupt_code(exc: BaseException) -> int:
    """The exit status for an interrupt: 143 (128 + SIGTERM) for SIGTERM, 130 for Ctrl-C."""
    return 128 + (signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT)


def interruptible(prog: str, hint: Callable[[], str] | None = None) -> Callable[[F], F]:
    """Wrap a tool's ``main``: SIGTERM is handled as Ctrl-C, and either ends the tool with one
    line, ``prog: interrupted`` (and ``hint()``, e.g. how to resume), no traceback.

    Clean-up runs as the interrupt unwinds (``finally`` blocks, context managers: a process pool
    is terminated there), so no child process outlives the tool.
    """

    def wrap(main: F) -> F:
        @functools.wraps(main)
        def run(*args: Any, **kwargs: Any) -> int:
            previous = None
            with contextlib.suppress(ValueError):  # not the main thread: leave SIGTERM alone
                previous = signal.signal(signal.SIGTERM, _on_sigterm)
            try:
                return main(*args, **kwargs)
            except KeyboardInterrupt as exc:
                with contextlib.suppress(ValueError):
                    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a second SIGTERM ends it at once
                what = "terminated" if isinstance(exc, Terminated) else "interrupted"
                extra = hint() if hint is not None else ""
                if sys.stderr.isatty():  # end a progress line first
                    print(file=sys.stderr)
                print(f"{prog}: {what}{': ' + extra if extra else ''}", file=sys.stderr, flush=True)
                return interrupt_code(exc)
            finally:
                if previous is not None:
                    with contextlib.suppress(ValueError):
                        signal.signal(signal.SIGTERM, previous)

        return run  # type: ignore[return-value]

    return wrap


# -- optional dependencies --------------------------------------------------------------------

_ROBOT = "; on a robot (Raspberry Pi OS): sudo apt install {}"
#: the optional modules: (what the user knows it as, how to install it)
OPTIONAL_MODULES: dict[str, tuple[str, str]] = {
    "cv2": ("OpenCV", "pip install 'kobot-agent[kobot]'" + _ROBOT.format("python3-opencv")),
    "serial": ("pyserial", "pip install 'kobot-agent[kobot]'" + _ROBOT.format("python3-serial")),
    "matplotlib": ("matplotlib", "pip install 'kobot-agent[plot]'"),
    "distributed": ("Dask", "pip install 'kobot-agent[cluster]'"),
    "aiohttp": ("aiohttp", "pip install 'kobot-agent[arena]'"),
    "rich": ("rich", "pip install 'kobot-agent[arena]'"),
}


def missing_module(module: str, needed_for: str) -> str | None:
    """None when ``module`` imports; otherwise one line naming it, what needs it and the fix.

    The module is really imported (not just looked up), so a broken install is caught too.
    """
    try:
        importlib.import_module(module)
    except ImportError:
        return not_installed(module, needed_for)
    return None


def not_installed(module: str, needed_for: str) -> str:
    """The one line for a missing optional ``module``: what it is, what needs it, the fix."""
    name, fix = OPTIONAL_MODULES.get(module, (module, f"pip install {module}"))
    return f"{name} ({module}) is not installed ({needed_for} needs it): {fix}"


def require_module(module: str, needed_for: str, prog: str) -> None:
    """Exit 2 with :func:`missing_module`'s line when ``module`` does not import."""
    problem = missing_module(module, needed_for)
    if problem is not None:
        fail(problem, prog)


# -- output paths -----------------------------------------------------------------------------


def _probe_dir(directory: Path) -> None:
    """Create ``directory`` (and its parents) and write a throwaway file in it; OSError if not."""
    directory.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryFile(dir=directory):
        pass


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc)


def check_output_dir(path: str | os.PathLike[str], flag: str, prog: str) -> None:
    """Exit 2 (one line naming ``flag``) unless the output directory ``path`` can be made and written.

    Called before any work, so a long run never ends in a traceback over its output.  The
    directory (and its parents) is created, as the tool would have done at the end.
    """
    path = Path(path)
    try:
        _probe_dir(path)
    except OSError as exc:
        fail(f"{flag} {path}: not writable ({_reason(exc)})", prog)


def check_output_file(path: str | os.PathLike[str], flag: str, prog: str) -> None:
    """Exit 2 (one line naming ``flag``) unless the output file ``path`` can be written.

    Its folder is created (as :func:`check_output_dir`); an existing file must be writable and
    not a directory.  The file itself is neither created nor touched.
    """
    path = Path(path)
    if path.is_dir():
        fail(f"{flag} {path}: is a directory, expected a file name", prog)
    try:
        _probe_dir(path.parent if str(path.parent) else Path("."))
    except OSError as exc:
        fail(f"{flag} {path}: its folder is not writable ({_reason(exc)})", prog)
    if path.exists() and not os.access(path, os.W_OK):
        fail(f"{flag} {path}: not writable (permission denied)", prog)


# -- numbers for people -----------------------------------------------------------------------

#: Decimals for a number by what it means, found from its name (a JSON key or CSV column):
#: any ``nas`` part (NAS, a fraction of the swarm, docs/model.md §7) gives 4; otherwise the
#: last ``_`` part decides.  Every other float keeps 6 significant digits (and its whole part).
DECIMALS_BY_NAME: dict[str, int] = {
    # times in seconds, to the millisecond (sim_seconds, uptime_s, change_time, t)
    "t": 3,
    "s": 3,
    "seconds": 3,
    "time": 3,
    "duration": 3,
    # a duration in milliseconds (hil_tick_ms): to 10 microseconds
    "ms": 2,
    # lengths in metres and arena coordinates, to 0.1 mm; unit vectors alike
    "m": 4,
    "x": 4,
    "y": 4,
    "nx": 4,
    "ny": 4,
    "width": 4,
    "height": 4,
    "radius": 4,
    # angles in degrees
    "deg": 2,
    # RLA's exploration probability and the action rewards (docs/model.md §5)
    "epsilon": 4,
    "reward": 3,
    # load averages
    "load": 2,
}
NAS_DECIMALS = 4
SIGNIFICANT = 6


def decimals_for(name: str | None) -> int | None:
    """The decimals :data:`DECIMALS_BY_NAME` gives a number called ``name`` (None: significant digits)."""
    if not name:
        return None
    parts = str(name).lower().split("_")
    if "nas" in parts:
        return NAS_DECIMALS
    return DECIMALS_BY_NAME.get(parts[-1])


def round_number(name: str | None, value: float) -> float:
    """``value`` rounded as its name says (a non-finite value is returned as it is)."""
    if not math.isfinite(value):
        return value
    places = decimals_for(name)
    if places is None:
        if abs(value) >= 10**SIGNIFICANT:
            return float(round(value))
        out = float(f"{value:.{SIGNIFICANT}g}")
    else:
        out = round(value, places)
    return out + 0.0  # no -0.0


def rounded(obj: Any, name: str | None = None) -> Any:
    """``obj`` with every float rounded by :func:`round_number` under its key, recursively.

    A list's items go by the list's key (``"load": [0.52, ...]``); ints, bools and strings are
    returned as they are.  Numpy values should be made plain first (:func:`finite_or_null`).
    """
    if isinstance(obj, float):
        return round_number(name, obj)
    if isinstance(obj, dict):
        return {k: rounded(v, k) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [rounded(v, name) for v in obj]
    return obj


def csv_number(name: str, value: Any) -> str:
    """``value`` for a CSV column called ``name``: fixed decimals by the policy, else 6 significant."""
    if isinstance(value, bool) or not isinstance(value, float):
        return str(value)
    places = decimals_for(name)
    if places is None or not math.isfinite(value):
        return repr(round_number(name, value))
    return f"{round_number(name, value):.{places}f}"


def csv_line(names: tuple[str, ...] | list[str], values: Any) -> str:
    """One CSV row (newline included): each value by :func:`csv_number` under its column's name."""
    return ",".join(csv_number(n, v) for n, v in zip(names, values, strict=True)) + "\n"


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


def strict_json(obj: Any, *, rounding: bool = True, **kwargs: Any) -> str:
    """``json.dumps`` that never writes NaN or Infinity (not JSON: they become null), numbers
    rounded to what they mean (:func:`rounded`; ``rounding=False`` keeps every digit).

    Every ``--json`` output and JSON file a tool writes for its user goes through here, so
    any JSON parser reads it; ``kwargs`` go to ``json.dumps`` (``indent``, ``sort_keys``).
    """
    plain = finite_or_null(obj)
    return json.dumps(rounded(plain) if rounding else plain, allow_nan=False, **kwargs)
