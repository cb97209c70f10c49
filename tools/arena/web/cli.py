"""The tools' ``--web HOST:PORT`` and ``--tui`` options: the few lines a command line needs.

``kobot-arena run|watch|replay`` and ``kobot-sim serve`` call :func:`add_view_options` on their
parser and, after parsing, :func:`open_views`; they then feed every returned view the same
messages (tools/arena/web/messages.py) and close them at the end::

    views = open_views(args, prog, control=station.control)   # [] without --web and --tui
    for view in views: view.publish_scene(scene)
    ...   for view in views: view.publish(update)
    ...   for view in views: view.close()

The web server and the terminal UI are imported here, lazily, only when asked for; a missing
``arena`` extra is one line and exit 2, as is an address that cannot be listened on.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any

from hal.cliutil import fail, missing_module
from tools.arena.web.guard import is_loopback, parse_web_address


def add_view_options(parser: argparse.ArgumentParser, *, tui: bool = True, remote: bool = True) -> None:
    """``--web HOST:PORT``, ``--allow-remote`` and (unless ``tui`` is False) ``--tui``.

    ``remote`` False: the parser has an ``--allow-remote`` of its own, which covers ``--web`` too.
    """
    g = parser.add_argument_group("live views (the arena extra: pip install 'kobot-agent[arena]')")
    g.add_argument(
        "--web",
        metavar="HOST:PORT",
        help="serve the live page there (loopback only unless --allow-remote; PORT 0: any free port)",
    )
    if remote:
        g.add_argument(
            "--allow-remote",
            action="store_true",
            help="let --web listen on an address other machines can reach (prints a warning)",
        )
    if tui:
        g.add_argument(
            "--tui", action="store_true", help="show NAS, the robots and the events in this terminal"
        )


def open_views(
    args: argparse.Namespace,
    prog: str,
    *,
    control: Callable[[str, str | None], dict] | None = None,
    out: Any = None,
) -> list[Any]:
    """The views the options ask for, started; the operator URL printed to ``out`` (stdout)."""
    out = out or sys.stdout
    views: list[Any] = []
    if getattr(args, "web", None):
        try:
            host, port = parse_web_address(args.web)
        except ValueError as exc:
            fail(str(exc), prog)
        if not is_loopback(host) and not args.allow_remote:
            fail(
                f"--web {args.web}: not a loopback address; add --allow-remote to serve other machines", prog
            )
        problem = missing_module("aiohttp", "--web")
        if problem:
            fail(problem, prog)
        from tools.arena.web.server import WebView

        view = WebView(host, port, allow_remote=args.allow_remote, control=control)
        try:
            url = view.start()
        except OSError as exc:
            fail(f"--web {args.web}: {exc}", prog)
        print(f"{prog}: live page (read-only): {view.viewer_url}", file=out, flush=True)
        if control is not None:
            print(
                f"{prog}: operator page (keep it private, it can stop the robots): {url}",
                file=out,
                flush=True,
            )
        views.append(view)
    if getattr(args, "tui", False):
        problem = missing_module("rich", "--tui")
        if problem:
            fail(problem, prog)
        from tools.arena.tui import TerminalView

        tui_view = TerminalView()
        tui_view.start()
        views.append(tui_view)
    return views
