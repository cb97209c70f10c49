"""Accepted means runnable, as properties (issue 26): what a loader accepts, the run honours.

1. Configs drawn from the schema's documented ranges, every numeric key of the agent's config and
   of the scenario under ``hal.sim.set`` (``hal.config.ranged``), run on the sim backend for a few
   hundred ticks: no exception, exit 0.  The draw respects the documented cross-field rules (the
   cue inside the arena, NAS samples); a refusal the loader still makes (robots that do not fit,
   the neighbour grid) must be one ConfigError line, and most draws must run.
2. Learning states drawn from the set the validator accepts (``LearningState.from_dict``) load
   and run for a few hundred ticks, save and load again.
3. Hostile values for every option of every tool (kobot-agent, kobot-sim, kobot-hil, kobot-fleet,
   kobot-experiments, kobot-markers, kobot-calibrate, deploy/fleet): a one-line exit 2, or
   success, within a time bound.  In process (the tools' ``main(argv)``), stderr captured.

Profiles: CI runs the ``ci`` profile (derandomized, no example database: the same examples on
every run, a few tens of seconds in all).  ``KOBOT_HYPOTHESIS_PROFILE=thorough`` draws ten times
as many random examples, for a local hunt: ``KOBOT_HYPOTHESIS_PROFILE=thorough .venv/bin/python
-m pytest tests/test_properties.py``.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import io
import logging
import math
import os
import signal
import threading
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import TOOLS, all_parsers, parser_of, tool_module
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from hal.config import ConfigError, Range, range_of
from hal.kobot.settings import DIST_LENGTHS
from hal.registry import open_backend
from kobot_agent.agent import Agent, load_learning, state_store
from kobot_agent.config import ROBOT_ID, AgentConfig, load_config
from kobot_agent.learning import EPSILON_SLACK, MAX_EPOCH, MAX_ERRORS, MAX_Q, MAX_VECTOR_M, LearningState
from kobot_agent.methods.registry import learns
from kobot_agent.runtime import Runtime
from kobot_agent.store import StateStore
from sim_hal.scenario import MAX_SAMPLES, PRESETS, Scenario
from sim_hal.settings import OWN_KEYS

settings.register_profile(
    "ci",
    max_examples=20,
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
)
settings.register_profile("thorough", parent=settings.get_profile("ci"), max_examples=200, derandomize=False)
PROFILE = os.environ.get("KOBOT_HYPOTHESIS_PROFILE", "ci")
SCALE = settings.get_profile(PROFILE).max_examples / 20
TICKS = 200


def examples(n: int) -> settings:
    """``n`` examples in the ci profile (scaled in the thorough one)."""
    return settings(settings.get_profile(PROFILE), max_examples=max(1, round(n * SCALE)))


# -- strategies from the declared ranges --------------------------------------------------------------


def number(rng: Range, kind: type) -> st.SearchStrategy[Any]:
    if kind is int:
        lo = math.floor(rng.lo) + (1 if rng.lo_open and float(rng.lo).is_integer() else 0)
        hi = math.floor(rng.hi) - (1 if rng.hi_open and float(rng.hi).is_integer() else 0)
        return st.integers(lo, hi)
    return st.floats(rng.lo, rng.hi, exclude_min=rng.lo_open, exclude_max=rng.hi_open, allow_nan=False)


def leaf(tp: Any, rng: Range | None) -> st.SearchStrategy[Any] | None:
    """A value of type ``tp`` inside ``rng``, or None for what is not drawn (strings, mappings)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is bool:
        return st.booleans()
    if origin is typing.Literal:
        return st.sampled_from(args)
    if tp in (int, float) and rng is not None:
        return number(rng, tp)
    if origin in (typing.Union, types_union()):
        parts = [s for a in args if a is not type(None) and (s := leaf(a, rng)) is not None]
        if not parts:
            return None
        return st.one_of(*parts, *([st.none()] if type(None) in args else []))
    if origin is tuple and rng is not None:
        if len(args) == 2 and args[1] is Ellipsis:
            low, high = rng.items or (0, 8)
            item = number(Range(rng.lo, rng.hi, "", rng.lo_open, rng.hi_open), args[0])
            return st.lists(item, min_size=low, max_size=min(high, 8), unique=args[0] is int).map(tuple)
        parts = [leaf(a, rng) for a in args]
        return st.tuples(*(p if p is not None else st.just(None) for p in parts))
    return None


def types_union() -> Any:
    import types

    return types.UnionType


def tree(
    cls: type, prefix: str = "", skip: frozenset[str] = frozenset()
) -> dict[str, st.SearchStrategy[Any]]:
    """A strategy per dotted key of a config tree (numbers in their ranges, booleans, choices)."""
    out: dict[str, st.SearchStrategy[Any]] = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key = f"{prefix}{f.name}"
        if key in skip:
            continue
        if dataclasses.is_dataclass(hints[f.name]):
            out |= tree(hints[f.name], f"{key}.", skip)
        elif (strategy := leaf(hints[f.name], range_of(f))) is not None:
            out[key] = strategy
    return out


#: keys the property does not draw: what a sim run cannot use (the link needs a key file, the
#: state directory is the test's), what is drawn below with its cross-field rule, and the scenario
AGENT_FIXED = frozenset(
    {
        "hal.backend",
        "link.enabled",
        "hal.kobot.camera.distortion",
        "hal.kobot.camera.matrix",
        "hal.kobot.floor",
    }
)
AGENT_KEYS = tree(AgentConfig, skip=AGENT_FIXED)
SCENARIO_KEYS = {
    k: s
    for k, s in tree(Scenario).items()
    if k.split(".")[0] not in OWN_KEYS and not k.startswith(("arena.", "cue.", "nas."))
}


WIDTHS = ("cue.sigma_m", "cue.sigma_fraction")


@st.composite
def scenario_overrides(draw: st.DrawFn) -> dict[str, Any]:
    """``hal.sim.set``: every scenario key but the agent's own, the cue inside the arena."""
    arena = Scenario().arena
    rng = {f.name: range_of(f) for f in dataclasses.fields(arena)}
    width, height = draw(number(rng["width"], float)), draw(number(rng["height"], float))
    out = {"arena.width": width, "arena.height": height}
    out["cue.x"], out["cue.y"] = draw(st.floats(0, width)), draw(st.floats(0, height))
    cue = {f.name: range_of(f) for f in dataclasses.fields(Scenario().cue)}
    spread = draw(st.sampled_from(("sigma_m", "sigma_fraction")))  # one of the two widths: both is refused
    for name in ("radius", spread, "peak", "change_at"):
        out[f"cue.{name}"] = draw(number(cue[name], float))
    if draw(st.booleans()):
        out["cue.move_to"] = [draw(st.floats(0, width)), draw(st.floats(0, height))]
    duration = draw(number(range_of(_field(Scenario, "duration")), float))
    out["duration"] = duration
    nas = {f.name: range_of(f) for f in dataclasses.fields(Scenario().nas)}
    low = max(nas["interval_s"].lo, duration / MAX_SAMPLES)
    out["nas.interval_s"] = draw(st.floats(low, max(low, nas["interval_s"].hi)))
    out["nas.steady_samples"] = draw(number(nas["steady_samples"], int))
    for key, strategy in SCENARIO_KEYS.items():
        if key not in out and key not in WIDTHS and key != "duration" and draw(st.booleans()):
            out[key] = draw(strategy)
    return out


def _field(cls: type, name: str) -> dataclasses.Field[Any]:
    return next(f for f in dataclasses.fields(cls) if f.name == name)


@st.composite
def agent_configs(draw: st.DrawFn) -> list[tuple[str, Any]]:
    """Dotted overrides for every key of the agent's config, drawn in their documented ranges."""
    out = [(key, draw(strategy)) for key, strategy in AGENT_KEYS.items()]
    out += [
        ("hal.backend", "sim"),
        ("link.enabled", False),
        ("robot.id", draw(st.from_regex(ROBOT_ID, fullmatch=True))),
    ]
    out.append(("hal.sim.scenario", draw(st.sampled_from(PRESETS))))
    out.append(("hal.sim.set", draw(scenario_overrides())))
    out.append(("hal.kobot.camera.distortion", draw(st.sampled_from(DIST_LENGTHS).map(lambda n: [0.0] * n))))
    floor = draw(st.lists(st.floats(0, 65535), min_size=4, max_size=4))
    out.append(("hal.kobot.floor.floor", floor))
    out.append(("hal.kobot.floor.bright", [v + 1.0 if v < 65535 else v - 1.0 for v in floor]))
    out = [(k, v) for k, v in out if k not in ("hal.sim.robots",)]
    out.append(("hal.sim.robots", draw(st.integers(1, 1000) | st.integers(1, 30))))  # small ones too
    return out


def run_agent(cfg: AgentConfig, state_dir: Path, learning: Any = None) -> tuple[int, Agent]:
    """The agent on the sim backend for TICKS ticks, unpaced, as kobot-agent runs it."""
    backend = open_backend("sim", cfg.hal.sim, controller=cfg.controller, tick_s=cfg.agent.tick_s)
    agent = Agent(cfg, learning)
    store = StateStore(state_dir) if learns(cfg.controller.method) else None
    runtime = Runtime(
        backend,
        agent,
        np.random.default_rng(cfg.agent.seed),
        cfg.agent.tick_s,
        speed=None,
        status_every_s=cfg.agent.status_every_s,
        store=store,
        save_every_s=cfg.state.save_every_s,
    )
    try:
        return runtime.run(TICKS * cfg.agent.tick_s), agent
    finally:
        backend.close()


# -- 1. configs -----------------------------------------------------------------------------------------


def test_configs_drawn_from_the_documented_ranges_run(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    outcomes: list[str] = []

    @examples(15)
    @given(overrides=agent_configs())
    def check(overrides: list[tuple[str, Any]]) -> None:
        state = tmp_path / f"state-{len(outcomes)}"
        try:
            cfg = load_config(None, [*overrides, ("state.dir", str(state))])
            code, _ = run_agent(cfg, state)
        except ConfigError as exc:  # a cross-field refusal: one line, naming a key
            assert "\n" not in str(exc) and ":" in str(exc), exc
            outcomes.append("refused")
            return
        assert code == 0, [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR][-3:]
        outcomes.append("ran")

    with caplog.at_level(logging.ERROR):
        check()
    assert outcomes.count("ran") >= 0.6 * len(outcomes), outcomes  # the property is not vacuous


# -- 2. learning states -----------------------------------------------------------------------------------


@st.composite
def learning_setups(draw: st.DrawFn) -> tuple[AgentConfig, LearningState]:
    """A small RLA or LBA robot whose landmarks the world has, and a state the validator accepts."""
    method = draw(st.sampled_from(["rla", "lba"]))
    ids = draw(st.lists(st.integers(0, 7) | st.integers(0, 2**31 - 1), min_size=1, max_size=8, unique=True))
    lengths = draw(st.lists(st.floats(0.01, 100), min_size=1, max_size=4))
    angles = draw(st.lists(st.floats(0, 180), min_size=1, max_size=6))
    schedule = draw(st.sampled_from(["cyclical", "vdbe", "constant"]))
    cfg = load_config(
        None,
        [
            ("controller.method", method),
            ("controller.landmark_ids", ids),
            ("controller.rla.actions.lengths", lengths),
            ("controller.rla.actions.angles_deg", angles),
            ("controller.rla.schedule", schedule),
            ("controller.lba.stop_at_target", draw(st.booleans())),
            ("hal.sim.robots", draw(st.integers(1, 6))),
            ("hal.sim.seed", draw(st.integers(0, 2**64 - 1))),
            ("hal.sim.set", {"sensing.fov_deg": 180.0}),
        ],
    )
    empty = LearningState.empty(cfg.controller)
    m, n = empty.shape
    q = [[draw(st.floats(-MAX_Q, MAX_Q)) for _ in range(n)] for _ in range(m)]
    epsilon = [draw(st.floats(0, 1 + EPSILON_SLACK)) for _ in range(m)]
    epoch = draw(st.integers(0, MAX_EPOCH) | st.just(MAX_EPOCH))
    marked = draw(st.lists(st.sampled_from(ids), unique=True))
    vector = st.floats(-MAX_VECTOR_M, MAX_VECTOR_M)
    vectors = {k: (draw(vector), draw(vector)) for k in marked}
    errors = {k: draw(st.integers(0, MAX_ERRORS)) for k in draw(st.lists(st.sampled_from(ids), unique=True))}
    state = dataclasses.replace(
        empty, q=q, epsilon=epsilon, epoch=epoch, lba_vectors=vectors, lba_errors=errors
    )
    return cfg, state


def test_learning_states_the_validator_accepts_load_and_run(tmp_path: Path) -> None:
    runs: list[int] = []

    @examples(20)
    @given(setup=learning_setups())
    def check(setup: tuple[AgentConfig, LearningState]) -> None:
        cfg, drawn = setup
        state_dir = tmp_path / f"s{len(runs)}"
        cfg = dataclasses.replace(cfg, state=dataclasses.replace(cfg.state, dir=str(state_dir)))
        LearningState.from_dict(drawn.to_dict(), expect=cfg.controller)  # in the accepted set ...
        state_store(cfg).save(drawn.to_dict())
        loaded, _ = load_learning(state_store(cfg), cfg)  # ... loaded as the agent loads it ...
        assert loaded == drawn
        code, agent = run_agent(cfg, state_dir, loaded)
        assert code == 0  # ... and runnable
        agent.learning.next_epoch()  # a change, so that the last save writes it
        saved = state_store(cfg).load()
        assert saved.payload is not None and not saved.moved_aside, saved  # what it saved loads again
        assert LearningState.from_dict(saved.payload, expect=cfg.controller).epoch >= drawn.epoch
        runs.append(code)

    check()


# -- 3. hostile command-line values ------------------------------------------------------------------------

#: values that broke or hung the tools, and their kin
HOSTILE = [
    "",
    " ",
    "nan",
    "NaN",
    "inf",
    "-inf",
    "-1",
    "0",
    "-0",
    "1e-320",
    "5e-324",
    "1e308",
    "-1e308",
    "1e400",
    str(10**23),
    "9" * 400,
    "0x10",
    "1_000",
    "١٢",
    "max",
    "\x00",
    "x" * 5000,
    "-",
    "--",
    "*",
    "a=b",
    "{a: 1, a: 2}",
    "&x [*x, *x]",
]
#: seconds an example may take: a refusal is at once, a success a short run
BOUND_S = 60


class TookTooLong(Exception):
    pass


@contextlib.contextmanager
def bounded(seconds: float) -> Iterator[None]:
    def alarm(*_: Any) -> None:
        raise TookTooLong(f"still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def call(main: Any, argv: list[str]) -> tuple[int, str]:
    """``main(argv)`` in process: (exit status, stderr)."""
    err, out = io.StringIO(), io.StringIO()
    handlers, level = logging.root.handlers[:], logging.root.level
    interrupt, terminate = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out), bounded(BOUND_S):
            try:
                code = main(argv)
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        logging.root.handlers[:] = handlers
        logging.root.setLevel(level)
        signal.signal(signal.SIGINT, interrupt)  # kobot-agent's runtime installs its own
        signal.signal(signal.SIGTERM, terminate)
    return int(code or 0), err.getvalue()


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """What the tools' base command lines read: a key, an inventory, a FIFO, a plain file."""
    tmp = tmp_path_factory.mktemp("hostile")
    key = tmp / "fleet.key"
    key.write_text("k" * 32)
    key.chmod(0o600)
    inventory = tmp / "FLEET.yaml"
    inventory.write_text(
        "defaults:\n  config: {hal.kobot.odometry.ticks_per_rev: 1440, hal.kobot.floor.floor: [1, 1, 1, 1],"
        " hal.kobot.floor.bright: [9, 9, 9, 9]}\nrobots:\n  - {id: r1, host: 127.0.0.1}\n"
    )
    fifo = tmp / "fifo.yaml"
    os.mkfifo(fifo)
    (tmp / "images").mkdir()
    plain = tmp / "plain"
    plain.write_text("x")
    zero = tmp / "zero.yaml"
    zero.symlink_to("/dev/zero")
    return {"tmp": tmp, "key": key, "inventory": inventory, "fifo": fifo, "plain": plain, "zero": zero}


@pytest.fixture(scope="module")
def robot(files: dict[str, Path]) -> Iterator[int]:
    """A robot answering the link in this process (a LinkServer polled by a thread): its port."""
    from kobot_agent.link import LinkServer

    def handler(command: str, args: dict[str, Any]) -> dict[str, Any]:
        return {"robot_id": "r1", "state": "IDLE"}

    stop = threading.Event()
    with LinkServer("127.0.0.1", 0, (files["key"]).read_bytes(), handler, robot_id="r1") as srv:

        def run() -> None:
            while not stop.is_set():
                if not srv.poll(64):
                    stop.wait(0.001)

        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        yield srv.address[1]
        stop.set()
        thread.join(2)


def base_argv(tool: str, files: dict[str, Path], port: int, out: Path) -> list[str]:
    """A short, successful command line for each tool, which the hostile option is added to."""
    return {
        "kobot-agent": [
            "--hal",
            "sim",
            "--speed",
            "max",
            "--duration",
            "20",
            "--set",
            f"state.dir={out}/state",
        ],
        "kobot-sim": ["--duration", "20", "--quiet"],
        "kobot-hil": ["--duration", "5", "--quiet", "--robots", "2"],
        "kobot-fleet": ["--key-file", str(files["key"]), "--robot", f"127.0.0.1:{port}", "--timeout", "2"],
        "kobot-experiments": [
            *("sweep", "--methods", "beeclust", "--trials", "1", "--duration", "20"),
            *("--out", str(out), "--no-cache", "--workers", "1"),
        ],
        "kobot-markers": ["--ids", "0", "1", "--out", str(out / "markers")],
        "kobot-calibrate": ["camera", str(files["tmp"] / "images"), "--out", str(out / "i.yaml")],
        "deploy/fleet": ["--inventory", str(files["inventory"]), "--dry-run"],
        "kobot-deploy": ["--inventory", str(files["inventory"]), "--dry-run"],
        "kobot-sim serve": ["--listen", "127.0.0.1:0", "--print-agent-config"],
        "kobot-arena": [
            *("validate-steady", "--seeds", "100..100", "--scenarios", "real-4", "--methods", "beeclust"),
            *("--workers", "1"),
        ],
    }[tool]


#: positional words the base command lines end with (after the options)
TAIL = {"kobot-fleet": ["status"], "deploy/fleet": ["status"], "kobot-deploy": ["status"]}
#: the subcommand whose options are drawn, for a tool that has them
SUBCOMMAND = {"kobot-calibrate": "camera", "kobot-arena": "validate-steady"}


def options(tool: str, monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, Any]]:
    """Every option of ``tool`` that takes a value (of its :data:`SUBCOMMAND`, if it has one)."""
    parsers = all_parsers(parser_of(tool, monkeypatch))
    sub = SUBCOMMAND.get(tool)
    parser = next(p for p in parsers if p.prog.endswith(f" {sub}")) if sub else parsers[0]
    return [
        (a.option_strings[-1], a)
        for a in parser._actions
        if a.option_strings and a.nargs != 0 and a.option_strings[-1] not in ("--help", "--version")
    ]


#: options whose value is the size of the work (robot seconds, trials, how slow): a value in range
#: runs as long as it says, so only cheap ones are drawn (the run is honoured, just not within
#: BOUND_S); each test says which parsed values are cheap
WORK: dict[str, dict[str, Any]] = {
    "kobot-agent": {"--duration": lambda v: v <= 200, "--speed": lambda v: v is None or v >= 1},
    "kobot-sim": {"--duration": lambda v: v <= 200},
    "kobot-hil": {"--duration": lambda v: v <= 30, "--robots": lambda v: v <= 50},
    "kobot-arena": {"--workers": lambda v: v <= 2},
    "kobot-experiments": {
        "--trials": lambda v: v <= 2,
        "--duration": lambda v: v <= 200,
        "--workers": lambda v: v <= 2,
    },
}

#: exit statuses beside 0 and 2 that mean "ran, and a robot failed", not a crash: kobot-fleet when a
#: robot does not answer (a --robot the value names), deploy/fleet's dry run with an invalid config,
#: kobot-arena validate-steady when the rule misses its acceptance on the seeds drawn
ALLOWED = {"kobot-fleet": (1, 2), "deploy/fleet": (1, 2), "kobot-deploy": (1, 2), "kobot-arena": (1, 2)}


def hostile_values(files: dict[str, Path]) -> st.SearchStrategy[str]:
    paths = [str(files[name]) for name in ("fifo", "plain", "tmp", "zero")]
    return st.one_of(
        st.sampled_from(HOSTILE + paths),
        st.floats().map(repr),
        st.integers(-(10**30), 10**30).map(str),
        st.text(max_size=12),
    )


@pytest.mark.parametrize("tool", list(TOOLS))
def test_hostile_values_for_every_option_are_one_line_exit_2_or_run(
    tool: str, files: dict[str, Path], robot: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    if tool in ("kobot-markers", "kobot-calibrate"):
        pytest.importorskip("cv2")
    if tool == "kobot-hil":
        pytest.importorskip("serial")
    opts = options(tool, monkeypatch)
    monkeypatch.undo()  # parse_args again
    module = tool_module(tool, monkeypatch)
    monkeypatch.chdir(tmp_path)  # relative names land here
    outcomes: list[tuple[str, str, int]] = []

    @examples(25 if tool not in ("kobot-experiments", "kobot-hil") else 12)
    @given(option=st.sampled_from(opts), value=hostile_values(files))
    def check(option: tuple[str, Any], value: str) -> None:
        flag, action = option
        cheap = WORK.get(tool, {}).get(flag)
        if cheap is not None:
            try:
                parsed = action.type(value)
            except Exception:  # refused: that is the point
                pass
            else:
                assume(cheap(parsed))
        out = tmp_path / f"o{len(outcomes)}"
        argv = [*base_argv(tool, files, robot, out), flag, value, *TAIL.get(tool, [])]
        code, err = call(module.main, argv)
        lines = err.strip().splitlines()
        outcomes.append((flag, value[:20], code))
        if code == 0:
            return
        assert code in ALLOWED.get(tool, (2,)), (argv[-3:], code, err[-1500:])
        assert "Traceback" not in err and len(lines) == 1 and len(lines[0]) < 700, (argv[-3:], err[-1500:])

    check()
    if os.environ.get("KOBOT_PROPERTY_REPORT"):
        print(tool, sorted(collections.Counter(code for *_, code in outcomes).items()))
    assert any(code == 2 for *_, code in outcomes)  # hostile values were refused ...
