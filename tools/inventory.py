"""The fleet inventory (``FLEET.yaml``, ``docs/inventory.md``), shared by kobot-fleet and the deploy tool.

A top-level ``robots:`` list of entries (``id``, ``host``, ``ssh_port``, ``ssh_user``,
``link_port``, ``config``, ``service_manager``, for the deploy tool ``ssh_options`` and
``install_env``, and for the experiment station ``mocap_id``) and an optional ``defaults:``
mapping applied under every entry.  Every
problem raises :class:`InventoryError` naming the entry and the key, so a typo never
silently falls back to a default.
"""

from __future__ import annotations

import argparse
import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from hal.config import DOTTED_KEY, ConfigError, read_yaml_file, show
from kobot_agent.config import ROBOT_ID
from kobot_agent.link import DEFAULT_PORT

#: an id is a robot.id, which is also a safe folder name (deploy/fleet collect makes DEST/<id>)
ID_RE = ROBOT_ID
DOTTED_RE = DOTTED_KEY
DEFAULTS: dict[str, Any] = {
    "ssh_port": 22,
    "ssh_user": "pi",
    "link_port": DEFAULT_PORT,
    "config": {},
    "service_manager": "systemd",
    "ssh_options": [],
    "install_env": {},
}
#: keys whose mapping is merged key by key with the one in ``defaults:`` (the entry's keys win)
MERGED = ("config", "install_env")
ENV_RE = re.compile(r"[A-Z_][A-Z0-9_]*")
SSH_OPTION_RE = re.compile(r"[A-Za-z][A-Za-z0-9]*[= ]\S.*")
#: keys of an entry alone (never in ``defaults:``): its id, its host and its tracker body id
ENTRY_KEYS = ("id", "host", *DEFAULTS, "mocap_id")
#: the largest rigid-body / marker id (NatNet's ids are 32-bit signed)
MAX_MOCAP_ID = 2**31 - 1


class InventoryError(ValueError):
    """The inventory is malformed (one-line message naming the entry and key)."""


@dataclass(frozen=True)
class Robot:
    """One inventory entry, defaults applied; ``config`` holds dotted keys (robot.id included)."""

    id: str
    host: str
    ssh_port: int = 22
    ssh_user: str = "pi"
    link_port: int = DEFAULT_PORT
    config: Mapping[str, Any] = field(default_factory=dict)
    #: "systemd", or a mapping of action -> shell command for machines without systemd
    service_manager: str | Mapping[str, str] = "systemd"
    #: ssh ``-o`` options for the deploy tool, e.g. ``IdentityFile=~/.ssh/fleet``
    ssh_options: tuple[str, ...] = ()
    #: environment for deploy/install.sh on the robot (KOBOT_PREFIX, KOBOT_ETC, ...)
    install_env: Mapping[str, str] = field(default_factory=dict)
    #: the experiment station's id for this robot: its rigid body in the motion-capture stream, or
    #: the id of the marker on its top for the overhead camera; :func:`parse_inventory` always sets
    #: it (the entry's value, by default the robot's 1-based position in the inventory)
    mocap_id: int | None = None


def load_inventory(path: str | os.PathLike[str]) -> list[Robot]:
    """Read and validate ``FLEET.yaml``."""
    try:
        data = read_yaml_file(path, "inventory")
    except ConfigError as exc:
        raise InventoryError(str(exc)) from None
    return parse_inventory(data, str(path))


def parse_inventory(data: Any, source: str = "inventory") -> list[Robot]:
    """Validate already-loaded inventory data; ids must be unique."""
    if not isinstance(data, Mapping):
        raise InventoryError(f"{source}: expected a mapping with a 'robots' list")
    unknown = sorted(set(map(str, data)) - {"robots", "defaults"})
    if unknown:
        raise InventoryError(f"{source}: unknown top-level key {show(unknown[0])} (known: defaults, robots)")
    defaults = data.get("defaults") or {}
    if not isinstance(defaults, Mapping):
        raise InventoryError(f"{source}: defaults: expected a mapping")
    for key in defaults:
        if key not in DEFAULTS:
            raise InventoryError(f"{source}: defaults.{key}: unknown key (known: {', '.join(DEFAULTS)})")
    base = {k: _check(f"{source}: defaults", k, defaults.get(k, v)) for k, v in DEFAULTS.items()}
    entries = data.get("robots")
    if not isinstance(entries, list) or not entries:
        raise InventoryError(f"{source}: robots: expected a non-empty list of entries")
    robots: list[Robot] = []
    seen: set[str] = set()
    bodies: dict[int, str] = {}
    for i, entry in enumerate(entries):
        robot = _entry(f"{source}: robots[{i}]", entry, base, default_mocap_id=i + 1)
        where = f"{source}: robots[{i}] ({robot.id})"
        if robot.id in seen:
            raise InventoryError(f"{where}: id: duplicate of an earlier entry")
        assert robot.mocap_id is not None
        if robot.mocap_id in bodies:
            given = "" if "mocap_id" in entry else " (its default: the 1-based position)"
            raise InventoryError(
                f"{where}: mocap_id: {robot.mocap_id}{given} is also {bodies[robot.mocap_id]}'s; "
                "every robot needs its own rigid-body id"
            )
        seen.add(robot.id)
        bodies[robot.mocap_id] = f"robots[{i}] ({robot.id})"
        robots.append(robot)
    return robots


def add_limit_option(parser: argparse.ArgumentParser) -> None:
    """``--limit ID,...`` (repeatable, into ``limit``): the same option in kobot-fleet and deploy/fleet."""
    parser.add_argument(
        "--limit",
        action="append",
        default=[],
        metavar="IDS",
        help="only these robots of the inventory: comma-separated ids (repeatable)",
    )


def limited(robots: Iterable[Robot], limits: Iterable[str]) -> list[Robot]:
    """The robots ``--limit`` names (its comma-separated texts), all of them without one;
    an unknown id is an InventoryError."""
    ids = [i.strip() for text in limits for i in text.split(",") if i.strip()]
    return select(robots, ids) if ids else list(robots)


def select(robots: Iterable[Robot], ids: Iterable[str]) -> list[Robot]:
    """The robots named in ``ids`` (inventory order); an unknown id is an error."""
    robots = list(robots)
    wanted = set(ids)
    missing = sorted(wanted - {r.id for r in robots})
    if missing:
        raise InventoryError(f"no robot {show(missing[0])} in the inventory")
    return [r for r in robots if r.id in wanted]


def _entry(where: str, entry: Any, base: Mapping[str, Any], default_mocap_id: int = 1) -> Robot:
    if not isinstance(entry, Mapping):
        raise InventoryError(f"{where}: expected a mapping with id and host")
    rid = entry.get("id")
    if not isinstance(rid, str) or not ID_RE.fullmatch(rid):
        raise InventoryError(
            f"{where}: id: got {show(rid)}, expected 1-64 characters of A-Za-z0-9._-, starting with a letter"
            " or digit"
        )
    where = f"{where} ({rid})"
    for key in entry:
        if key not in ENTRY_KEYS:
            raise InventoryError(f"{where}: {key}: unknown key (known: {', '.join(ENTRY_KEYS)})")
    host = entry.get("host")
    if not isinstance(host, str) or not host or any(c.isspace() for c in host):
        raise InventoryError(f"{where}: host: got {show(host)}, expected a host name or address")
    values = {k: _check(where, k, entry[k]) if k in entry else v for k, v in base.items()}
    for key in MERGED:
        values[key] = {**base[key], **(values[key] if key in entry else {})}
    config = values["config"]
    robot_id = config.setdefault("robot.id", rid)
    if robot_id != rid:
        raise InventoryError(
            f"{where}: config.robot.id: got {show(robot_id)}, expected the entry's id {show(rid)}"
        )
    mocap_id = entry.get("mocap_id", default_mocap_id)
    if not isinstance(mocap_id, int) or isinstance(mocap_id, bool) or not 0 <= mocap_id <= MAX_MOCAP_ID:
        raise InventoryError(
            f"{where}: mocap_id: got {show(mocap_id)}, expected a rigid-body or marker id 0..{MAX_MOCAP_ID}"
        )
    return Robot(id=rid, host=host.strip("[]"), **{**values, "config": config}, mocap_id=mocap_id)


def _check(where: str, key: str, value: Any) -> Any:
    if key in ("ssh_port", "link_port"):
        if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= 65535:
            raise InventoryError(f"{where}: {key}: got {show(value)}, expected a port 1..65535")
    elif key == "ssh_user":
        if not isinstance(value, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.-]*", value):
            raise InventoryError(f"{where}: {key}: got {show(value)}, expected a user name")
    elif key == "config":
        if not isinstance(value, Mapping):
            raise InventoryError(f"{where}: config: got {show(value)}, expected a mapping of dotted keys")
        for k in value:
            if not isinstance(k, str) or not DOTTED_RE.fullmatch(k):
                raise InventoryError(f"{where}: config: key {show(k)} is not a dotted key like agent.tick_s")
        return dict(value)
    elif key == "ssh_options":
        if not isinstance(value, list) or not all(
            isinstance(o, str) and SSH_OPTION_RE.fullmatch(o) for o in value
        ):
            raise InventoryError(
                f"{where}: ssh_options: got {show(value)}, expected a list of ssh -o options like Name=value"
            )
        return tuple(value)
    elif key == "install_env":
        if not isinstance(value, Mapping):
            raise InventoryError(f"{where}: install_env: got {show(value)}, expected a mapping NAME: value")
        for name, v in value.items():
            if not isinstance(name, str) or not ENV_RE.fullmatch(name):
                raise InventoryError(f"{where}: install_env: {show(name)} is not a name like KOBOT_PREFIX")
            if not isinstance(v, str | int) or isinstance(v, bool):
                raise InventoryError(
                    f"{where}: install_env.{name}: got {show(v)}, expected a string or integer"
                )
        return {name: str(v) for name, v in value.items()}
    elif key == "service_manager":
        if isinstance(value, Mapping):
            for action, command in value.items():
                if not isinstance(action, str) or not isinstance(command, str) or not command.strip():
                    raise InventoryError(
                        f"{where}: service_manager.{action}: expected a shell command string"
                    )
            return dict(value)
        if value != "systemd":
            raise InventoryError(
                f"{where}: service_manager: got {show(value)}, expected 'systemd' or a mapping"
                " action -> command"
            )
    return value
