"""``kobot-agent``: the on-robot agent (and, with ``--hal sim``, its laptop twin).

    kobot-agent [--config FILE] [--hal sim|kobot] [--set KEY=VALUE ...]
                [--speed X|max] [--duration S]
    kobot-agent --print-default-config
    kobot-agent [--config FILE] --show-state

Exit status: 0 after a clean stop (SIGTERM, SIGINT, --duration), 1 when a tick
failed (motors stopped first), 2 for bad configuration or usage.  Learning state goes to
``state.dir``, or when that is null to systemd's ``$STATE_DIRECTORY``, /var/lib/kobot-agent
as root, else the user's ``$XDG_STATE_HOME/kobot-agent`` (docs/agent.md#state-directory).
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from hal.backend import BackendFault
from hal.cliutil import Parser, add_set_option, fail, strict_json
from hal.config import ConfigError, parse_override
from hal.registry import BACKENDS, UnknownBackend, open_backend
from kobot_agent import __version__
from kobot_agent.agent import Agent, StartupError, load_learning, state_store
from kobot_agent.config import (
    DEFAULT_CONFIG_PATH,
    AgentConfig,
    default_config_yaml,
    load_config,
    with_state_dir,
)
from kobot_agent.learning import LearningState, StateMismatch, load_state
from kobot_agent.logsetup import setup_logging
from kobot_agent.methods.registry import learns
from kobot_agent.runtime import Runtime, parse_speed
from kobot_agent.store import LoadStatus
from kobot_agent.trace import TraceFile

log = logging.getLogger("kobot_agent")

EXIT_NO_STATE = 3


def build_parser() -> Parser:
    p = Parser(
        prog="kobot-agent",
        description="Run the aggregation controller on a robot or a simulated one.",
        version=__version__,
    )
    p.add_argument("--config", type=Path, help=f"config file (default: {DEFAULT_CONFIG_PATH} if it exists)")
    p.add_argument(
        "--hal",
        choices=tuple(BACKENDS),
        help="backend (sets hal.backend, also for --print-default-config; default: the config's, sim)",
    )
    add_set_option(p, "override a config value by dotted key")
    p.add_argument("--speed", default="1", help="times real time, or 'max'")
    p.add_argument(
        "--duration",
        type=float,
        help="stop after this many seconds of robot time (default: run until stopped)",
    )
    p.add_argument(
        "--print-default-config", action="store_true", help="print the default config (YAML) and exit"
    )
    p.add_argument(
        "--show-state",
        action="store_true",
        help="print the stored learning state's summary as JSON; exit 0 valid, 3 none, 1 unloadable",
    )
    p.add_argument(
        "--log-level",
        default="INFO",
        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
        help="least severe logged",
    )
    return p


def config_from(args: Any) -> tuple[AgentConfig, str]:
    """The config the command line asks for, ``state.dir`` resolved; and why that directory."""
    overrides = [parse_override(text) for text in args.overrides]
    if args.hal is not None:
        overrides.insert(0, ("hal.backend", args.hal))
    path = args.config
    if path is None and DEFAULT_CONFIG_PATH.exists():
        path = DEFAULT_CONFIG_PATH
    return with_state_dir(load_config(path, overrides))


def show_state(cfg: AgentConfig) -> int:
    """``--show-state``: the stored learning state's summary, read-only."""
    result = state_store(cfg).load(move_aside=False)
    # ``hal``: a backend's live status exists only in the running agent (STATUS over the
    # link); --show-state opens no backend, so as not to take the robot's serial port.
    summary: dict[str, Any] = {
        "dir": cfg.state.dir,
        "backend": cfg.hal.backend,
        "status": result.status.value,
        "hal": None,
    }
    if result.status is not LoadStatus.LOADED:
        print(strict_json(summary))
        return EXIT_NO_STATE if result.status is LoadStatus.NONE else 1
    summary.update(
        file=str(result.path),
        from_previous=result.from_previous,
        saved_at=result.saved_at.isoformat() if result.saved_at else None,
    )
    try:
        state = load_state(result.payload)
    except StateMismatch as exc:
        summary.update(status="unloadable", error=str(exc))
        print(strict_json(summary))
        return 1
    summary.update(method=state.method, epoch=state.epoch, fingerprint=state.fingerprint)
    if isinstance(state, LearningState):
        summary.update(shape=list(state.shape), lba_vectors=len(state.lba_vectors))
    try:
        load_state(result.payload, expect=cfg.controller)
        summary["matches_config"] = True
    except StateMismatch as exc:
        summary.update(matches_config=False, error=str(exc))
    print(strict_json(summary))
    return 0  # a valid state, whether or not it fits this config (matches_config says which)


def open_link(cfg: AgentConfig, runtime: Runtime) -> Any:
    """The UDP command link, when enabled (the key file must be private)."""
    from kobot_agent.link import LinkServer, load_key

    key = load_key(cfg.link.key_file)
    counters = Path(cfg.state.dir) / "link-counters.json"
    return LinkServer(cfg.link.bind, cfg.link.port, key, counters, runtime.handle, robot_id=cfg.robot.id)


def check_state_dir(cfg: AgentConfig, why: str = "state.dir") -> None:
    """The resolved state directory exists (made 0700 if not) and is writable, or a ConfigError
    that names where the directory came from and how to choose another."""
    directory = Path(cfg.state.dir)
    origin = "" if why == "state.dir" else f" (from {why}; set state.dir to choose another)"
    try:
        directory.mkdir(parents=True, exist_ok=True, mode=0o700)
    except OSError as exc:
        raise ConfigError(
            f"state.dir: {cfg.state.dir!r} cannot be created ({exc.strerror}){origin}"
        ) from None
    if not os.access(directory, os.W_OK | os.X_OK):
        raise ConfigError(f"state.dir: {cfg.state.dir!r} is not writable{origin}")


def controller_seed(cfg: AgentConfig, backend: Any) -> Any:
    """The controller's seed: ``agent.seed`` when set, else the backend's (a world server gives each
    slot kobot-sim's seed for that robot: docs/world-protocol.md), else None (fresh entropy)."""
    if cfg.agent.seed is not None:
        return cfg.agent.seed
    return getattr(backend, "controller_seed", None)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.print_default_config:
        sys.stdout.write(default_config_yaml(args.hal))
        return 0
    setup_logging(args.log_level)
    try:
        speed = parse_speed(args.speed)
        if args.duration is not None and args.duration < 0:
            raise ValueError(f"--duration {args.duration}: expected >= 0")
        cfg, state_why = config_from(args)
    except (ConfigError, ValueError) as exc:
        fail(str(exc), "kobot-agent")
    if args.show_state:
        return show_state(cfg)
    learning_method = learns(cfg.controller.method)
    try:
        if learning_method:
            check_state_dir(cfg, state_why)
        learning, _ = load_learning(state_store(cfg), cfg) if learning_method else (None, None)
        settings = getattr(cfg.hal, cfg.hal.backend)
        backend = open_backend(
            cfg.hal.backend, settings, controller=cfg.controller, tick_s=cfg.agent.tick_s, robot=cfg.robot
        )
    except (StartupError, BackendFault) as exc:
        fail(str(exc), "kobot-agent", code=1)
    except (ConfigError, UnknownBackend, ValueError) as exc:
        fail(str(exc), "kobot-agent")
    trace = None
    if cfg.state.trace_max_bytes:  # opened at the first finished action: BEECLUST writes none
        trace = TraceFile(Path(cfg.state.dir) / "trace.csv", cfg.state.trace_max_bytes, cfg.robot.id)
    agent = Agent(cfg, learning, trace)
    runtime = Runtime(
        backend,
        agent,
        np.random.default_rng(controller_seed(cfg, backend)),
        cfg.agent.tick_s,
        speed,
        cfg.agent.status_every_s,
        store=state_store(cfg) if learning_method else None,
        save_every_s=cfg.state.save_every_s,
    )
    if cfg.link.enabled:
        from kobot_agent.link import LinkError

        try:
            check_state_dir(cfg, state_why)
            runtime.link = open_link(cfg, runtime)
        except (LinkError, ConfigError, OSError) as exc:
            backend.close()
            fail(f"link: {exc}", "kobot-agent")
    runtime.install_signal_handlers()
    log.info(
        "kobot-agent %s robot=%s backend=%s method=%s state=%s tick=%.3fs link=%s state_dir=%s (%s)",
        __version__,
        cfg.robot.id,
        cfg.hal.backend,
        cfg.controller.method,
        agent.state.value,
        cfg.agent.tick_s,
        f"{cfg.link.bind}:{runtime.link.address[1]}" if runtime.link else "off",
        cfg.state.dir,
        state_why,
    )
    try:
        code = runtime.run(args.duration)
    finally:
        if runtime.link is not None:
            runtime.link.close()
        if trace is not None:
            trace.close()
        backend.close()
    log.info("stopped after %d ticks (%d overruns), exit %d", runtime.ticks, runtime.overruns, code)
    result = getattr(backend, "result", None)  # the sim backend: how the simulated swarm did
    if result is not None:
        print(f"kobot-agent: {result()}", flush=True)
    return code


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
