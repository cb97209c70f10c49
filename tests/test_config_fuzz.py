"""Fuzzing the config loader: random YAML-ish documents and ``--set`` values through load_config.

Whatever comes in, the outcome is a valid AgentConfig or a one-line ConfigError: never another
exception, never a hang (each example has a deadline), never a message that floods the log.
Documents are built from the schema's real keys (and near misses) with values of every shape,
dumped as YAML and then mangled with YAML's sharp edges (anchors, aliases, merge keys, tags,
directives, unbalanced brackets, tabs, NUL).  Bounded examples keep this to a few seconds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hal.config import ConfigError, apply_overrides, keys, parse_override
from kobot_agent.config import AgentConfig, load_config

KEYS = keys(AgentConfig)
MAX_MESSAGE = 600  # hal.config.MAX_MESSAGE: an error line is cut to this
SHARP = [
    "&a ",
    "*a",
    "<<: *a\n",
    "!!python/object:os.system ",
    "!!binary ",
    "!!set ",
    "? ",
    "[",
    "]",
    "{",
    "}",
    "\t",
    "- ",
    "%YAML 1.1\n",
    "---\n",
    "...\n",
    "'",
    '"',
    "\x00",
    ": ",
    "9" * 120,
    "1e400",
    ".nan",
    "~",
    "\\u0000",
]
FUZZ = settings(
    max_examples=120,
    deadline=2000,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    derandomize=True,
)


def near(key: str) -> st.SearchStrategy[str]:
    """The key itself, a typo of it, or one level off."""
    parts = key.split(".")
    return st.one_of(
        st.just(key),
        st.just(".".join([*parts[:-1], parts[-1][:-1] or "x"])),
        st.just(".".join(parts[:-1]) or key),
        st.just(f"{key}.extra"),
    )


#: values that broke the loader or what comes after it before (issue 12 items 4, 5 and 10)
HAZARDS = [10**400, -(10**400), 2**64, -1, 0, 1e308, float("nan"), float("inf"), [1], {1: 2}, "x" * 5000]
scalars = st.one_of(
    st.sampled_from(HAZARDS),
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=30),
    st.sampled_from(["sim", "kobot", "rla", "lba", "beeclust", "paper-static", "/dev/null", "x.yaml"]),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)
pairs = st.lists(st.tuples(st.sampled_from(KEYS).flatmap(near), values), min_size=1, max_size=8)


def check(outcome: Any) -> None:
    """A valid config or a one-line ConfigError; anything else fails the example."""
    assert isinstance(outcome, AgentConfig | ConfigError), repr(outcome)
    if isinstance(outcome, AgentConfig):
        np.random.default_rng(outcome.agent.seed)  # what the agent does first with it
    else:
        message = str(outcome)
        assert "\n" not in message and 0 < len(message) <= MAX_MESSAGE, message


def load(path: Path | None, overrides: list[tuple[str, Any]]) -> AgentConfig | ConfigError:
    try:
        return load_config(path, overrides)
    except ConfigError as exc:
        return exc


@FUZZ
@given(
    pairs=pairs,
    cuts=st.lists(st.tuples(st.integers(0, 10_000), st.sampled_from(SHARP)), max_size=4),
)
def test_random_config_documents_load_or_fail_in_one_line(
    tmp_path_factory: Any, pairs: Any, cuts: Any
) -> None:
    try:
        data = apply_overrides({}, pairs)
    except ConfigError:
        data = {}
    text = yaml.safe_dump(data, default_flow_style=False, allow_unicode=True)
    for at, snippet in cuts:
        at %= len(text) + 1
        text = text[:at] + snippet + text[at:]
    path = tmp_path_factory.mktemp("fuzz") / "config.yaml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    check(load(path, []))


@FUZZ
@given(
    key=st.sampled_from(KEYS).flatmap(near),
    raw=st.one_of(
        st.text(max_size=40),
        st.lists(st.sampled_from(SHARP), max_size=6).map("".join),
        values.map(lambda v: yaml.safe_dump(v, default_flow_style=True).strip()),
    ),
)
def test_random_set_values_load_or_fail_in_one_line(key: str, raw: str) -> None:
    try:
        override = parse_override(f"{key}={raw}")
    except ConfigError as exc:
        check(exc)
        return
    check(load(None, [override]))
