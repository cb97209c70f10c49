"""``kobot-agent``: the on-robot agent (and, with ``--hal sim``, its laptop twin).

kobot-agent [--config FILE] [--hal sim|kobot] [--set KEY=VALUE ...]
            [--speed X|max] [--duration S]
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Any

import numpy as np

from hal.cliutil import Parser, fail
from hal.config import ConfigError, parse_override
from hal.registry import UnknownBackend, open_backend
from kobot_agent import __version__
from kobot_agent.config import DEFAULT_CONFIG_PATH, AgentConfig, load_config
from kobot_agent.controller import make_controller
from kobot_agent.runtime import Runtime, install_signal_handlers, parse_speed

log = logging.getLogger("kobot_agent")


def build_parser() -> Parser:
    p = Parser(
        prog="kobot-agent", description="Run the aggregation controller on a robot or a simulated one."
    )
    p.add_argument("--config", type=Path, help=f"config file (default {DEFAULT_CONFIG_PATH} if it exists)")
    p.add_argument("--hal", choices=("sim", "kobot"), help="backend (sets hal.backend)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value by dotted key",
    )
    p.add_argument("--speed", default="1", help="times real time, or 'max' (default 1)")
    p.add_argument("--duration", type=float, help="stop after this many seconds of robot time")
    p.add_argument("--version", action="version", version=f"kobot-agent {__version__}")
    return p


def config_from(args: Any) -> AgentConfig:
    overrides = [parse_override(text) for text in args.overrides]
    if args.hal is not None:
        overrides.insert(0, ("hal.backend", args.hal))
    path = args.config
    if path is None and DEFAULT_CONFIG_PATH.exists():
        path = DEFAULT_CONFIG_PATH
    return load_config(path, overrides)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(levelname)s %(message)s")
    try:
        speed = parse_speed(args.speed)
        if args.duration is not None and args.duration < 0:
            raise ValueError(f"--duration {args.duration}: expected >= 0")
        cfg = config_from(args)
        settings = getattr(cfg.hal, cfg.hal.backend)
        backend = open_backend(cfg.hal.backend, settings, controller=cfg.controller, tick_s=cfg.agent.tick_s)
    except (ConfigError, UnknownBackend, ValueError) as exc:
        fail(str(exc), "kobot-agent")
    controller = make_controller(cfg.controller, cfg.robot.body, cfg.agent.tick_s)
    rng = np.random.default_rng(cfg.agent.seed)
    runtime = Runtime(backend, controller, rng, cfg.agent.tick_s, speed, cfg.agent.status_every_s)
    install_signal_handlers(runtime)
    log.info(
        "kobot-agent %s robot=%s backend=%s method=%s tick=%.3fs",
        __version__,
        cfg.robot.id,
        cfg.hal.backend,
        cfg.controller.method,
        cfg.agent.tick_s,
    )
    try:
        code = runtime.run(args.duration)
    finally:
        backend.close()
    log.info("stopped after %d ticks (%d overruns)", runtime.ticks, runtime.overruns)
    return code


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
