"""The one config machinery: typed, frozen dataclass trees built from YAML data.

Each parameter's default lives in exactly one dataclass field.  Values arrive
from YAML documents and from dotted ``KEY=VALUE`` overrides; every value is
checked against its field's type, and any problem raises :class:`ConfigError`
naming the dotted key, the value and what was expected.

Input is bounded before it is trusted: a YAML file is read up to :data:`MAX_FILE_BYTES`,
a document may expand to at most :data:`MAX_NODES` values with its aliases (``*name``)
followed (the billion-laughs bomb is refused, a shared list is fine), nesting is at most
:data:`MAX_DEPTH` levels, integers have at most 64 bits (a longer digit string stays text), strings at most
:data:`MAX_STRING` characters, lists at most :data:`MAX_ITEMS` items, and an error message
is one line that echoes at most :data:`MAX_ECHO` characters of any value.
"""

from __future__ import annotations

import dataclasses
import os
import re
import reprlib
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

import yaml
from yaml.composer import ComposerError
from yaml.constructor import ConstructorError

from hal.inputfile import read_input

T = TypeVar("T")
_FLOAT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")
#: a dotted key like ``agent.tick_s`` (the ``--set`` and inventory form)
DOTTED_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")

#: config, scenario and inventory files are refused above this size
MAX_FILE_BYTES = 1 << 20
#: mappings and lists nested deeper than this are refused
MAX_DEPTH = 32
#: a YAML document expanding to more values than this, aliases followed, is refused
MAX_NODES = 100_000
#: the longest string value (PATH_MAX)
MAX_STRING = 4096
#: the longest list value
MAX_ITEMS = 10_000
#: integers are 64-bit: -2^63 .. 2^64 - 1 (a seed may use the full unsigned range)
INT_MIN, INT_MAX = -(2**63), 2**64 - 1
#: at most this many characters of a value are echoed in an error message
MAX_ECHO = 60
#: an error message is cut to this many characters
MAX_MESSAGE = 600
_MAX_DIGITS = 100


class ConfigError(ValueError):
    """A configuration value is missing, unknown or malformed (one-line message)."""

    def __init__(self, message: str) -> None:
        line = " ".join(str(message).split())
        if len(line) > MAX_MESSAGE:
            line = line[: MAX_MESSAGE - 3] + "..."
        super().__init__(line)


class DuplicateKeyError(ConfigError):
    """A YAML mapping names the same key twice (the second would silently win)."""


class _Echo(reprlib.Repr):
    """``repr`` with every part bounded (a huge int is described, not converted to digits)."""

    def __init__(self) -> None:
        super().__init__()
        self.maxstring = self.maxother = self.maxlong = MAX_ECHO
        self.maxlevel, self.maxdict, self.maxlist, self.maxtuple = 3, 4, 6, 6

    def repr_int(self, x: int, level: int) -> str:
        if x.bit_length() > 192:
            return f"<an integer of {x.bit_length()} bits>"
        return super().repr_int(x, level)


_ECHO = _Echo()


def show(value: Any) -> str:
    """``repr(value)`` cut to about :data:`MAX_ECHO` characters, for error messages."""
    try:
        text = _ECHO.repr(value)
    except Exception:  # a value whose repr fails is still reported
        text = f"<{type(value).__name__}>"
    return text if len(text) <= MAX_ECHO + 5 else text[:MAX_ECHO] + "..."


# --- reading YAML ---------------------------------------------------------------------------


class _Loader(yaml.SafeLoader):
    """SafeLoader with bounded expansion, nesting and integers: no YAML bombs.

    Each composed node's expanded size (values, aliases followed) is counted once, so a
    document whose aliases would multiply into more than MAX_NODES values is refused while it
    is read, before anything copies it; an alias to a node still being read (a recursive
    structure) is refused too.
    """

    def __init__(self, stream: Any) -> None:
        super().__init__(stream)
        self._depth = 0
        self._size: dict[int, int] = {}

    def compose_node(self, parent: Any, index: Any) -> Any:
        mark = self.peek_event().start_mark
        alias = self.check_event(yaml.AliasEvent)
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise ComposerError(None, None, f"nested deeper than {MAX_DEPTH} levels", mark)
            node = super().compose_node(parent, index)
        finally:
            self._depth -= 1
        size = self._size.get(id(node))
        if size is None:
            if alias:
                raise ComposerError(None, None, "a recursive alias (a structure containing itself)", mark)
            if isinstance(node, yaml.SequenceNode):
                size = 1 + sum(self._size[id(child)] for child in node.value)
            elif isinstance(node, yaml.MappingNode):
                size = 1 + sum(self._size[id(k)] + self._size[id(v)] for k, v in node.value)
            else:
                size = 1
            self._size[id(node)] = size
        if size > MAX_NODES:
            raise ComposerError(
                None, None, f"expands to more than {MAX_NODES} values with its aliases (*name)", mark
            )
        return node

    def construct_mapping(self, node: Any, deep: bool = False) -> dict[Any, Any]:
        """A mapping; a key given twice is refused, naming the key and both lines (YAML itself
        lets the second win, so a second ``controller:`` section would silently replace the first)."""
        if isinstance(node, yaml.MappingNode):
            first: dict[Any, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":  # <<: *base, then keys that override it
                    continue
                key = self.construct_object(key_node, deep=True)
                line = key_node.start_mark.line + 1
                try:
                    if key in first:
                        raise _Duplicate(key, first[key], line)
                    first[key] = line
                except TypeError:  # an unhashable key: the base class reports it
                    continue
        return super().construct_mapping(node, deep)

    def construct_yaml_int(self, node: Any) -> int | str:
        """An integer; one longer than 100 digits stays text, which no number key accepts."""
        if len(str(node.value)) > _MAX_DIGITS:
            return str(node.value)
        return super().construct_yaml_int(node)


_Loader.add_constructor("tag:yaml.org,2002:int", _Loader.construct_yaml_int)


class _Duplicate(ConstructorError):
    def __init__(self, key: Any, first: int, second: int) -> None:
        super().__init__(None, None, f"duplicate key {show(key)}")
        self.key, self.lines = key, (first, second)


def parse_yaml(text: str, what: str) -> Any:
    """The YAML document in ``text`` (bounded as the module docstring says); ConfigError if not YAML."""
    try:
        return yaml.load(text, Loader=_Loader)
    except _Duplicate as exc:
        first, second = exc.lines
        raise DuplicateKeyError(
            f"{what}: key {show(exc.key)} appears twice, on lines {first} and {second}"
        ) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None)
        where = f"line {mark.line + 1}" if mark else ""
        detail = ": ".join(str(p) for p in (where, problem) if p)
        raise ConfigError(f"{what}: not valid YAML" + (f" ({detail})" if detail else "")) from None
    except (ValueError, RecursionError, MemoryError) as exc:
        raise ConfigError(f"{what}: not valid YAML ({type(exc).__name__})") from None


def parse_override(text: str) -> tuple[str, Any]:
    """``"a.b=1.5"`` -> ``("a.b", 1.5)``; the value is read as YAML (text that is not YAML: a string)."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set {show(text)}: expected KEY=VALUE")
    if len(key) > 200 or not DOTTED_KEY.fullmatch(key):
        raise ConfigError(f"--set {show(key)}: expected a dotted key like agent.tick_s")
    if len(raw) > MAX_FILE_BYTES:
        raise ConfigError(f"{key}: the value is longer than {MAX_FILE_BYTES} bytes")
    try:
        value = parse_yaml(raw, key) if raw.strip() else ""
    except DuplicateKeyError:
        raise
    except ConfigError:  # not YAML (an alias, say): the text itself, which the key's type then checks
        value = raw
    return key, value


def read_yaml_file(path: str | os.PathLike[str], what: str) -> dict[str, Any]:
    """The YAML mapping in ``path`` (empty file: {}); any problem is a one-line ConfigError.

    The file must be a regular file (a FIFO, a device or a symlink to one is refused before it
    is opened) of at most :data:`MAX_FILE_BYTES` (hal.inputfile); a key given twice is refused.
    """
    name = show(str(path))
    try:
        raw = read_input(path, MAX_FILE_BYTES)
    except OSError as exc:
        raise ConfigError(f"{what} {name}: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{what} {name}: not UTF-8 text") from None
    data = parse_yaml(text, f"{what} {name}")
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{what} {name}: expected a mapping at the top, got {type(data).__name__}")
    return data


def apply_overrides(data: dict[str, Any], overrides: Iterable[tuple[str, Any]]) -> dict[str, Any]:
    """Set each dotted key in a nested dict (copied where touched)."""
    data = _deepcopy(data)
    for key, value in overrides:
        node = data
        parts = str(key).split(".")
        for part in parts[:-1]:
            child = node.get(part)
            if not isinstance(child, dict):
                child = {} if child is None else child
                if not isinstance(child, dict):
                    raise ConfigError(f"{show(key)}: {show(part)} is not a section")
                node[part] = child
            node = child
        node[parts[-1]] = value
    return data


# --- building dataclass trees ---------------------------------------------------------------


# --- ranges: every number declares what the run can honour -----------------------------------


@dataclass(frozen=True)
class Range:
    """A number's documented range, declared once beside its field (:func:`ranged`) or option.

    ``lo``..``hi`` (either end open with ``lo_open`` / ``hi_open``), in ``unit``.  For a list
    of numbers the range holds for every item, and ``items`` bounds how many there may be.
    The loader checks it (:func:`build`), ``--print-default-config`` and the generated docs show
    it, and the tools' options use the same class (hal.cliutil.number).
    """

    lo: float
    hi: float
    unit: str = ""
    lo_open: bool = False
    hi_open: bool = False
    items: tuple[int, int] | None = None

    def holds(self, x: float) -> bool:
        """True when the number ``x`` is in the range (NaN never is)."""
        above = x > self.lo if self.lo_open else x >= self.lo
        below = x < self.hi if self.hi_open else x <= self.hi
        return above and below

    def describe(self) -> str:
        """The range as the docs and error messages write it: ``0..3600 s``, ``(0, 1]``, ..."""
        unit = f" {self.unit}" if self.unit else ""
        if not (self.lo_open or self.hi_open):
            text = f"{_number_text(self.lo)}..{_number_text(self.hi)}{unit}"
        else:
            left, right = "(" if self.lo_open else "[", ")" if self.hi_open else "]"
            text = f"{left}{_number_text(self.lo)}, {_number_text(self.hi)}{right}{unit}"
        if self.items is not None:
            low, high = self.items
            count = f"{low}..{high}" if low != high else f"{low}"
            text = f"{count} items, each {text}"
        return text

    def check(self, value: Any, key: str) -> None:
        """ConfigError naming ``key`` unless ``value`` (a number, a list of them, or None) fits."""
        if value is None or isinstance(value, bool | str):
            return
        if isinstance(value, tuple | list):
            if self.items is not None and not self.items[0] <= len(value) <= self.items[1]:
                low, high = self.items
                raise ConfigError(f"{key}: {len(value)} items, expected {low}..{high}")
            for i, item in enumerate(value):
                Range(self.lo, self.hi, self.unit, self.lo_open, self.hi_open).check(item, f"{key}[{i}]")
            return
        if isinstance(value, int | float) and not self.holds(value):
            raise ConfigError(f"{key}: got {show(value)}, expected {self.describe()}")


def _number_text(x: float) -> str:
    if isinstance(x, int) and x > 10**6:
        bits = (x + 1).bit_length() - 1
        if x + 1 == 1 << bits:
            return f"2^{bits} - 1"
    if float(x).is_integer() and abs(x) < 10**5:
        return str(int(x))
    mantissa, _, exponent = f"{x:g}".partition("e")
    return f"{mantissa}e{int(exponent)}" if exponent else mantissa


def ranged(
    default: Any,
    lo: float,
    hi: float,
    unit: str = "",
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    items: tuple[int, int] | None = None,
    doc: str | None = None,
) -> Any:
    """A config field holding a number (or a list of them) with its documented :class:`Range`.

    ``speed: float = ranged(0.14, 0, 2, "m/s", lo_open=True)``.  Every number of a config tree
    must declare one: :func:`build` refuses to build a class with an undeclared number, so a
    new key cannot slip in without the range the run can honour (tests/test_ranges.py).
    """
    metadata: dict[str, Any] = {"range": Range(lo, hi, unit, lo_open, hi_open, items)}
    if doc is not None:
        metadata["doc"] = doc
    return dataclasses.field(default=default, metadata=metadata)


def range_of(f: dataclasses.Field[Any]) -> Range | None:
    """A field's declared range, or None."""
    return f.metadata.get("range")


def range_at(cls: type, key: str) -> Range:
    """The range declared for dotted ``key`` of config tree ``cls`` (a tool's flag that sets it uses it)."""
    *sections, name = key.split(".")
    for part in sections:
        cls = typing.get_type_hints(cls)[part]
    rng = range_of(next(f for f in dataclasses.fields(cls) if f.name == name))
    if rng is None:
        raise KeyError(f"{key}: no declared range")
    return rng


def _is_number_type(tp: Any) -> bool:
    """True when values of type ``tp`` may be (or contain) an int or a float (bool does not count)."""
    if tp in (int, float):
        return True
    return any(_is_number_type(arg) for arg in typing.get_args(tp) if arg is not Ellipsis)


def unranged(cls: type, prefix: str = "") -> list[str]:
    """The dotted keys of every number of a config dataclass tree that declares no range."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            out += unranged(tp, f"{prefix}{f.name}.")
        elif typing.get_origin(tp) is not typing.Literal and _is_number_type(tp) and range_of(f) is None:
            out.append(f"{prefix}{f.name}")
    return out


_DECLARED: dict[type, None] = {}


def _check_declared(cls: type) -> None:
    """TypeError (a programming error, not a user's) when ``cls`` has a number without a range."""
    if cls in _DECLARED:
        return
    hints = typing.get_type_hints(cls)
    bare = [
        f.name
        for f in dataclasses.fields(cls)
        if not dataclasses.is_dataclass(hints[f.name])
        and typing.get_origin(hints[f.name]) is not typing.Literal
        and _is_number_type(hints[f.name])
        and range_of(f) is None
    ]
    if bare:
        raise TypeError(
            f"{cls.__module__}.{cls.__qualname__}: {', '.join(bare)}: a number without a declared "
            "range; declare it with hal.config.ranged(default, lo, hi, unit)"
        )
    _DECLARED[cls] = None


def required(rng: Range | None = None) -> Any:
    """A field with no safe default: None until configured; :func:`missing` lists the unset ones.

    A number's range goes in ``rng``.
    """
    metadata: dict[str, Any] = {"required": True}
    if rng is not None:
        metadata["range"] = rng
    return dataclasses.field(default=None, metadata=metadata)


def missing(obj: Any, prefix: str = "") -> list[str]:
    """The dotted keys of every :func:`required` field still None in a dataclass tree."""
    out = []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out += missing(value, f"{prefix}{f.name}.")
        elif value is None and f.metadata.get("required"):
            out.append(f"{prefix}{f.name}")
    return out


def build(cls: type[T], data: Mapping[str, Any] | None, prefix: str = "") -> T:
    """Build dataclass ``cls`` from nested ``data``; unknown keys are errors.

    Every value is checked against its field's type and, for a number, its declared range
    (:func:`ranged`); a class with a number that declares none is a TypeError.
    """
    _check_declared(cls)
    data = {} if data is None else data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{prefix[:-1] or '(top)'}: got {show(data)}, expected a mapping")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(f"{prefix}{_key(key)}: unknown key (known here: {known})")
    kwargs = {}
    for name in fields:
        if name in data:
            kwargs[name] = _coerce(hints[name], data[name], f"{prefix}{name}")
            rng = range_of(fields[name])
            if rng is not None:
                rng.check(kwargs[name], f"{prefix}{name}")
    try:
        return cls(**kwargs)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ConfigError(f"{prefix}{exc}") from None


def to_dict(obj: Any) -> Any:
    """A config dataclass tree as plain data (for JSON, YAML and fingerprints)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_dict(v) for v in obj]
    return obj


def keys(cls: type) -> list[str]:
    """Every dotted leaf key a dataclass tree accepts."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            out += [f"{f.name}.{k}" for k in keys(tp)]
        else:
            out.append(f.name)
    return out


def field_notes(cls: type) -> dict[str, str]:
    """Each field's meaning: the ``#:`` comment above it in the source, or its ``doc`` metadata."""
    import inspect

    notes = {f.name: f.metadata["doc"] for f in dataclasses.fields(cls) if "doc" in f.metadata}
    try:
        source = inspect.getsource(cls).splitlines()
    except (OSError, TypeError):
        return notes
    pending: list[str] = []
    for raw in source:
        line = raw.strip()
        if line.startswith("#:"):
            pending.append(line[2:].strip())
        elif ":" in line and pending and not line.startswith(("#", '"')):
            notes[line.split(":", 1)[0].strip()] = " ".join(pending)
            pending = []
        else:
            pending = []
    return notes


def _key(key: Any) -> str:
    return key if isinstance(key, str) and len(key) <= MAX_ECHO else show(key)


def _describe(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in typing.get_args(tp))
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin in (tuple, list):
        args = typing.get_args(tp)
        return f"a list of {_describe(args[0])}" if args else "a list"
    if tp is dict or origin is dict:
        return "a mapping"
    if tp is type(None):
        return "null"
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string"}.get(
        tp, getattr(tp, "__name__", str(tp))
    )


def _coerce(tp: Any, value: Any, key: str) -> Any:
    if dataclasses.is_dataclass(tp):
        return build(tp, value, key + ".")
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        specific = []
        for arg in typing.get_args(tp):
            try:
                return _coerce(arg, value, key)
            except ConfigError as exc:
                if str(exc) != str(_bad(key, value, arg)):  # the right type, but too long, too big...
                    specific.append(exc)
        if len(specific) == 1:
            raise specific[0]
        raise _bad(key, value, tp)
    if origin is typing.Literal:
        if isinstance(value, str | int | bool | None) and value in typing.get_args(tp):
            return value
        raise _bad(key, value, tp)
    if tp is dict or origin is dict:
        if not isinstance(value, Mapping):
            raise _bad(key, value, tp)
        for k in value:
            if not isinstance(k, str):
                raise ConfigError(f"{key}: key {show(k)} is not a string")
        return dict(value)
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            raise _bad(key, value, tp)
        if len(value) > MAX_ITEMS:
            raise ConfigError(f"{key}: {len(value)} items, expected at most {MAX_ITEMS}")
        args = typing.get_args(tp)
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
        if origin is tuple and args:
            if len(args) != len(value):
                raise ConfigError(f"{key}: got {show(value)}, expected {len(args)} values")
            return tuple(
                _coerce(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True))
            )
        return list(value)
    if tp is type(None):
        if value is None:
            return None
        raise _bad(key, value, tp)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise _bad(key, value, tp)
    if tp is float:
        return _float(value, key)
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            if not INT_MIN <= value <= INT_MAX:
                raise ConfigError(f"{key}: got {show(value)}, expected an integer of at most 64 bits")
            return value
        raise _bad(key, value, tp)
    if tp is str:
        if isinstance(value, str):
            if len(value) > MAX_STRING:
                raise ConfigError(
                    f"{key}: a string of {len(value)} characters, expected at most {MAX_STRING}"
                )
            if "\x00" in value:
                raise ConfigError(f"{key}: got {show(value)}, expected a string without NUL characters")
            return value
        raise _bad(key, value, tp)
    return value


def _float(value: Any, key: str) -> float:
    number = value
    if isinstance(value, str) and len(value) <= 400 and _FLOAT.fullmatch(value.strip()):
        number = float(value)  # YAML 1.1 reads "1e9" (no dot) as a string
    if isinstance(number, int | float) and not isinstance(number, bool):
        try:
            number = float(number)
        except OverflowError:  # an int beyond the float range
            raise _bad(key, value, float) from None
        if number != number or number in (float("inf"), float("-inf")):
            raise _bad(key, value, float)
        return number
    raise _bad(key, value, float)


def require(ok: bool, key: str, value: Any, expected: str) -> None:
    """For ``__post_init__`` checks: raise a ConfigError unless ``ok``."""
    if not ok:
        raise ConfigError(f"{key}: got {show(value)}, expected {expected}")


def _bad(key: str, value: Any, tp: Any) -> ConfigError:
    return ConfigError(f"{key}: got {show(value)}, expected {_describe(tp)}")


def _deepcopy(data: Any) -> Any:
    if isinstance(data, dict):
        return {k: _deepcopy(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_deepcopy(v) for v in data]
    return data
