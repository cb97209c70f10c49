"""Write the key tables in the docs from the code, so the references cannot drift.

- docs/scenarios.md: every scenario key with its default and range;
- docs/kobot-backend.md and docs/agent.md: every ``hal.kobot`` and ``hal.sim`` key with its
  default, range and meaning (the ``#:`` comment above the field in its settings dataclass);
- docs/controller.md: every ``controller`` key of the built-in methods, default, range and meaning.

A number's range is the one declared beside its field (``hal.config.ranged``), the one the
loader checks.

The project's documents list the built-in methods only, whatever plugins are installed; a
plugin's own table (``controller.<name>.*``, from its parameters dataclass) is printed with
``--method NAME``, for the plugin's documentation.

python tools/docgen.py                  # rewrite the tables
python tools/docgen.py --check          # exit 1 if any is out of date
python -m tools.docgen --method NAME    # print method NAME's keys (a plugin's too)
"""

from __future__ import annotations

import dataclasses
import sys
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hal.config import field_notes, keys, missing, range_of, to_dict
from hal.registry import settings_class
from kobot_agent.methods.registry import BUILTIN, info
from kobot_agent.params import ControllerParams
from sim_hal.scenario import Scenario

DOCS = Path(__file__).resolve().parents[1] / "docs"
END = "<!-- end of keys -->"


def _plugin_key(key: str) -> bool:
    """True for a ``controller.<name>.*`` key of an installed plugin (not in the project's docs)."""
    parts = key.split(".")
    return parts[0] == "controller" and len(parts) > 2 and parts[1] not in BUILTIN


def key_table() -> str:
    """Every scenario key with its default and range (the built-in methods' sections only), as a table."""
    data = to_dict(Scenario())
    ranges = _ranges(Scenario)
    rows = ["| key | default | range |", "| --- | --- | --- |"]
    for key in keys(Scenario):
        if _plugin_key(key):
            continue
        value = data
        for part in key.split("."):
            value = value[part]
        rows.append(f"| `{key}` | `{value}` | {ranges.get(key, '')} |")
    return "\n".join(rows)


def _ranges(cls: type, prefix: str = "") -> dict[str, str]:
    """Dotted key -> the declared range's text, for every number of a config tree."""
    out = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            out |= _ranges(hints[f.name], f"{prefix}{f.name}.")
        elif (rng := range_of(f)) is not None:
            out[f"{prefix}{f.name}"] = rng.describe()
    return out


def settings_table(backend: str) -> str:
    """Every key of backend ``backend``'s settings: default (or **required**) and meaning."""
    cls = settings_class(backend)
    rows = ["| key | default | range | meaning |", "| --- | --- | --- | --- |"]
    rows += _rows(cls(), "", set(missing(cls())))
    return "\n".join(rows)


def controller_table(methods: tuple[str, ...] | None = None) -> str:
    """The controller's own keys and each method's section (default: the built-ins'), with meanings.

    Given ``methods``, only their sections: ``("fixedwait",)`` is a plugin's own table.
    """
    params = ControllerParams()
    rows = ["| key | default | range | meaning |", "| --- | --- | --- | --- |"]
    if methods is None:
        methods = tuple(BUILTIN)
        notes = field_notes(type(params))
        for f in dataclasses.fields(params):
            value = getattr(params, f.name)
            if not dataclasses.is_dataclass(value):
                default = _plain(to_dict(value))
                rows.append(
                    f"| `controller.{f.name}` | `{default}` | {_range(f)} | {notes.get(f.name, '')} |"
                )
    for name in methods:
        section = getattr(params, name, None)
        if section is None:
            rows.append(f"| `controller.{name}` | | | (the method has no parameters) |")
            continue
        note = (type(section).__doc__ or "").strip().splitlines()[0]
        rows.append(f"| `controller.{name}` | | | {note} |")
        rows += _rows(section, f"controller.{name}.", set(missing(section)))
    return "\n".join(rows)


def _rows(obj: Any, prefix: str, required: set[str], inherited: str = "") -> list[str]:
    notes = field_notes(type(obj))
    out = []
    for f in dataclasses.fields(obj):
        key, value = f"{prefix}{f.name}", getattr(obj, f.name)
        note = notes.get(f.name, "")
        if dataclasses.is_dataclass(value):
            if note:
                out.append(f"| `{key}` | | | {note} |")
            out += _rows(value, f"{key}.", required, note and f"see `{key}`")
            continue
        default = "**required**" if key in required else f"`{_plain(to_dict(value))}`"
        out.append(f"| `{key}` | {default} | {_range(f)} | {note or inherited} |")
    return out


def _range(f: dataclasses.Field[Any]) -> str:
    rng = range_of(f)
    return rng.describe() if rng is not None else ""


def _plain(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    return str(value)


#: (document, marker name, table) for every generated table
TABLES: list[tuple[str, str, Callable[[], str]]] = [
    ("scenarios.md", "keys", key_table),
    ("kobot-backend.md", "hal.kobot keys", lambda: settings_table("kobot")),
    ("agent.md", "hal.sim keys", lambda: settings_table("sim")),
    ("controller.md", "controller keys", controller_table),
]


def begin(name: str) -> str:
    return f"<!-- {name}: generated by tools/docgen.py -->"


def render(text: str, name: str = "keys", table: Callable[[], str] = key_table) -> str:
    """``text`` with the generated table between the markers replaced."""
    head, _, rest = text.partition(begin(name))
    _, _, tail = rest.partition(END)
    return f"{head}{begin(name)}\n{table()}\n{END}{tail}"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "--method" in argv:
        k = argv.index("--method")
        if k + 1 >= len(argv):
            print("docgen: --method needs a method name", file=sys.stderr)
            return 2
        try:
            print(controller_table((info(argv[k + 1]).name,)))
        except ValueError as exc:
            print(f"docgen: {exc}", file=sys.stderr)
            return 2
        return 0
    stale = []
    for doc, name, table in TABLES:
        path = DOCS / doc
        text = path.read_text()
        fresh = render(text, name, table)
        if fresh != text:
            stale.append(doc)
            if "--check" not in argv:
                path.write_text(fresh)
    return 1 if stale and "--check" in argv else 0


if __name__ == "__main__":
    raise SystemExit(main())
