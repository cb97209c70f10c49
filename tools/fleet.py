"""kobot-fleet: send one signed link command to every robot at once and show the signed replies.

    kobot-fleet --key-file K (--robot HOST:PORT ... | --inventory FLEET.yaml [--limit IDS])
                [--timeout S] [--json] start|stop|status|reset-learning

``--limit ID,...`` (repeatable) picks robots of the inventory by id, as deploy/fleet's does.
Prints a table, or with ``--json`` one JSON list on the last line of stdout (one object
per robot: the reply's fields plus ``robot``, ``host``, ``port``, ``ok``, ``error``).
Exit 0 when every robot answered ok, 1 when any did not, 2 on bad usage (also a bad
counter file, or a sender id whose counters are used up). START, STOP and RESET-LEARNING
to a ``--robot HOST:PORT`` go to the id that robot names in a STATUS asked first.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence
from typing import Any

from hal.cliutil import Parser, interruptible, rounded, strict_json
from kobot_agent import __version__
from kobot_agent.link import (
    DEFAULT_PORT,
    SENDER_RE,
    CounterError,
    KeyFileError,
    LinkClient,
    LinkError,
    Target,
    default_counter_file,
    default_sender,
    load_key,
)
from tools.inventory import InventoryError, add_limit_option, limited, load_inventory

COMMANDS = ("start", "stop", "status", "reset-learning")
COLUMNS = ("robot", "address", "state", "method", "epoch", "rejected", "uptime", "error")


class UsageError(Exception):
    """Bad command line or input file: one line on stderr, exit 2."""


class _Parser(Parser):
    def error(self, message: str) -> Any:  # one line, no usage dump, no SystemExit
        raise UsageError(message)


@interruptible("kobot-fleet")
def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point (``kobot-fleet = tools.fleet:main``); returns the exit status."""
    try:
        opts = _parser().parse_args(argv)
        key = load_key(opts.key_file)
        targets, names = _targets(opts)
        if not 0 < opts.timeout <= 600:
            raise UsageError(f"--timeout {opts.timeout:g}: expected seconds in (0, 600]")
        sender = opts.sender or default_sender()
        if not SENDER_RE.fullmatch(sender):
            raise UsageError(f"--sender {sender!r}: expected 1-64 characters of A-Za-z0-9._@:-")
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    except (UsageError, KeyFileError, InventoryError) as exc:
        print(f"kobot-fleet: error: {exc}", file=sys.stderr)
        return 2
    counter_file = opts.counter_file or default_counter_file(sender)
    try:
        client = LinkClient(key, sender, counter_file)
        results = client.request_many(targets, opts.command, opts.timeout)
    except CounterError as exc:  # the counter file or the sender id needs the operator's hand
        print(f"kobot-fleet: error: {exc}", file=sys.stderr)
        return 2
    except (LinkError, OSError) as exc:
        print(f"kobot-fleet: error: {exc}", file=sys.stderr)
        return 1
    rows = rounded([_row(name, t, r) for name, t, r in zip(names, targets, results, strict=True)])
    if opts.json:
        print(strict_json(rows))
    else:
        print(_table(rows))
    failed = sum(not row["ok"] for row in rows)
    if failed:
        print(f"kobot-fleet: {failed} of {len(rows)} robots did not answer ok", file=sys.stderr)
    return 1 if failed else 0


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="kobot-fleet", description="Send a signed link command to every robot.", version=__version__
    )
    p.add_argument("--key-file", required=True, metavar="K", help="fleet key file (mode 0600)")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--robot", action="append", metavar="HOST:PORT", help="a robot (repeatable)")
    where.add_argument("--inventory", metavar="FLEET.yaml", help="every robot in the inventory")
    add_limit_option(p)
    p.add_argument("--timeout", type=float, default=2.0, metavar="S", help="wait for replies (s)")
    p.add_argument("--json", action="store_true", help="one JSON list on the last line of stdout")
    p.add_argument("--sender", help="sender id (default: USER@HOST)")
    p.add_argument(
        "--counter-file",
        help="persisted counter floor (default: $XDG_STATE_HOME/kobot-fleet/SENDER.counter.json)",
    )
    p.add_argument("command", choices=COMMANDS, help="the link command")
    return p


def _targets(opts: argparse.Namespace) -> tuple[list[Target], list[str | None]]:
    """(targets, inventory ids or None): inventory requests are addressed to their robot id."""
    if opts.inventory:
        robots = limited(load_inventory(opts.inventory), opts.limit)
        return [Target(r.host, r.link_port, r.id) for r in robots], [r.id for r in robots]
    if opts.limit:
        raise UsageError("--limit picks robots of an --inventory by id; with --robot, list only those")
    targets = [_parse_robot(text) for text in opts.robot]
    return targets, [None] * len(targets)


def _parse_robot(text: str) -> Target:
    m = re.fullmatch(r"\[([0-9A-Fa-f:.]+)\](?::(\d+))?|([^\s:\[\]]+)(?::(\d+))?", text)
    port = int((m.group(2) or m.group(4) or DEFAULT_PORT) if m else 0)
    if not m or not 1 <= port <= 65535:
        raise UsageError(f"--robot {text!r}: expected HOST:PORT (or [IPV6]:PORT), port 1..65535")
    return Target(m.group(1) or m.group(3), port)


def _row(name: str | None, target: Target, result: dict[str, Any] | LinkError) -> dict[str, Any]:
    if isinstance(result, LinkError):
        body: dict[str, Any] = {}
        ok, error = False, str(result)
    else:
        body = {k: v for k, v in result.items() if k not in ("ok", "error")}
        ok = result.get("ok") is True
        error = None if ok else str(result.get("error") or "refused")
    robot = name or body.get("robot_id")
    return {**body, "robot": robot, "host": target.host, "port": target.port, "ok": ok, "error": error}


def _table(rows: list[dict[str, Any]]) -> str:
    cells = [[c.upper() for c in COLUMNS]]
    for row in rows:
        host = f"[{row['host']}]" if ":" in row["host"] else row["host"]
        values = {
            **row,
            "address": f"{host}:{row['port']}",
            "rejected": row.get("link_rejected"),
            "uptime": _uptime(row.get("uptime_s")),
        }
        cells.append(["-" if values.get(c) is None else str(values[c]) for c in COLUMNS])
    widths = [max(len(line[i]) for line in cells) for i in range(len(COLUMNS))]
    return "\n".join(
        "  ".join(v.ljust(w) for v, w in zip(line, widths, strict=True)).rstrip() for line in cells
    )


def _uptime(seconds: Any) -> str | None:
    if not isinstance(seconds, int | float) or isinstance(seconds, bool) or seconds < 0:
        return None if seconds is None else str(seconds)
    s = int(seconds)
    days, s = divmod(s, 86400)
    text = f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"
    return f"{days}d {text}" if days else text


if __name__ == "__main__":
    sys.exit(main())
