"""``kobot-sim``'s watching options: ``--trajectory`` (CSV) and ``--animate`` (GIF or MP4).

Everything is checked before the run (one line, exit 2: a bad file name, a missing Pillow or
ffmpeg, a window outside the run); the run is then driven by sim_hal/record.py, which only
observes it, and the animation is drawn after it (sim_hal/animate.py).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hal.cliutil import check_output_file, fail
from sim_hal.record import Observer, Recording, TrajectoryCsv, run_observed, times_between
from sim_hal.scenario import Scenario
from sim_hal.swarm import Swarm

PROG = "kobot-sim"
#: frames in a default animation window (plus the first)
DEFAULT_FRAMES = 100
DEFAULT_FPS = 10.0
MAX_FPS = 100.0


def _number(text: str) -> float:
    """A finite number (argparse type): NaN and infinities are refused."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"got {text!r}, expected a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"got {text!r}, expected a finite number")
    return value


def add_options(p: argparse.ArgumentParser) -> None:
    """The watching options (docs/python-api.md has the trajectory CSV's columns)."""
    g = p.add_argument_group("watching the swarm")
    g.add_argument(
        "--trajectory",
        type=Path,
        metavar="FILE.csv",
        help="write every robot's true pose and behaviour state (t, robot, x, y, theta, state)",
    )
    g.add_argument(
        "--trajectory-every",
        type=_number,
        metavar="S",
        help="seconds between trajectory samples (default: the scenario's nas.interval_s, 10 s)",
    )
    g.add_argument(
        "--animate",
        type=Path,
        metavar="FILE.gif|FILE.mp4",
        help="draw the run as an animation (.gif needs Pillow, .mp4 the ffmpeg program)",
    )
    g.add_argument(
        "--animate-from", type=_number, metavar="S", help="first frame's time (s) (default: 0, the start)"
    )
    g.add_argument(
        "--animate-to", type=_number, metavar="S", help="last frame's time (s) (default: the run's end)"
    )
    g.add_argument(
        "--animate-every",
        type=_number,
        metavar="S",
        help=f"simulated seconds between frames (default: the window / {DEFAULT_FRAMES}, at least one tick)",
    )
    g.add_argument(
        "--fps", type=_number, metavar="N", help=f"frames per second of playback (default: {DEFAULT_FPS:g})"
    )


@dataclass
class Watch:
    """What to record during a run and write after it (from :func:`plan`)."""

    trajectory: Path | None = None
    trajectory_times: list[float] = field(default_factory=list)
    animate: Path | None = None
    frame_times: list[float] = field(default_factory=list)
    fps: float = DEFAULT_FPS
    frames: Recording | None = None
    rows: int = 0

    def run(self, swarm: Swarm, until: float, progress: Callable[[float], None] | None) -> None:
        """Run ``swarm`` to ``until``, streaming the trajectory and keeping the frames' samples."""
        observers: list[Observer] = []
        with ExitStack() as stack:
            if self.trajectory is not None:
                csv = stack.enter_context(TrajectoryCsv(self.trajectory, self.trajectory_times))
                observers.append(csv)
            if self.animate is not None:
                self.frames = Recording(self.frame_times)
                observers.append(self.frames)
            run_observed(swarm, until, observers, progress)
            if self.trajectory is not None:
                self.rows = csv.rows

    def write(self, swarm: Swarm) -> str | None:
        """Write the animation; None, or the one line saying why it could not be written."""
        if self.animate is None or self.frames is None:
            return None
        from sim_hal.animate import AnimationError, write_animation
        from sim_hal.snapshot import run_label

        try:
            write_animation(self.animate, swarm.world, self.frames.samples, self.fps, label=run_label(swarm))
        except AnimationError as exc:
            return f"--animate {exc}"
        return None


def plan(args: Any, scenario: Scenario) -> Watch | None:
    """The watching the options ask for, or None; bad input is refused here, before the run."""
    for name in ("trajectory_every", "animate_from", "animate_to", "animate_every", "fps"):
        owner = "trajectory" if name.startswith("trajectory") else "animate"
        if getattr(args, name) is not None and getattr(args, owner) is None:
            fail(f"--{name.replace('_', '-')} needs --{owner}", PROG)
    if args.trajectory is None and args.animate is None:
        return None
    duration, dt = scenario.duration, scenario.dt
    watch = Watch()
    if args.trajectory is not None:
        if args.trajectory.suffix.lower() != ".csv":
            fail(f"--trajectory {args.trajectory}: expected a .csv file name", PROG)
        every = scenario.nas.interval_s if args.trajectory_every is None else args.trajectory_every
        _check_interval("--trajectory-every", every, dt)
        check_output_file(args.trajectory, "--trajectory", PROG)
        watch.trajectory, watch.trajectory_times = args.trajectory, times_between(0.0, duration, every)
    if args.animate is not None:
        watch.animate = args.animate
        watch.fps = DEFAULT_FPS if args.fps is None else args.fps
        watch.frame_times = _frame_times(args, duration, dt)
    return watch


def _check_interval(flag: str, every: float, dt: float) -> None:
    if every <= 0:
        fail(f"{flag} {every:g}: expected a number of seconds > 0", PROG)
    if every < dt - 1e-9:
        fail(f"{flag} {every:g}: shorter than one tick (dt {dt:g} s)", PROG)


def _frame_times(args: Any, duration: float, dt: float) -> list[float]:
    from sim_hal.animate import MAX_FRAMES, animation_problem

    path: Path = args.animate
    problem = animation_problem(path)
    if problem is not None:
        fail(f"--animate {problem}", PROG)
    check_output_file(path, "--animate", PROG)
    start = 0.0 if args.animate_from is None else args.animate_from
    end = duration if args.animate_to is None else args.animate_to
    if start < 0:
        fail(f"--animate-from {start:g}: before the run's start (0 s)", PROG)
    if end > duration + 1e-9:
        fail(f"--animate-to {end:g}: after the run's end (duration {duration:g} s)", PROG)
    if start >= end:
        fail(f"--animate-from {start:g}: not before the window's end ({end:g} s)", PROG)
    fps = DEFAULT_FPS if args.fps is None else args.fps
    if not 0 < fps <= MAX_FPS:
        fail(f"--fps {fps:g}: expected a number > 0 and <= {MAX_FPS:g}", PROG)
    every = max((end - start) / DEFAULT_FRAMES, dt) if args.animate_every is None else args.animate_every
    _check_interval("--animate-every", every, dt)
    times = times_between(start, end, every)
    limit = MAX_FRAMES[path.suffix.lower()]
    if len(times) > limit:
        fail(
            f"--animate-every {every:g} over {start:g}..{end:g} s makes {len(times)} frames, more than a "
            f"{path.suffix.lower()} holds ({limit}): choose a larger --animate-every or a shorter window",
            PROG,
        )
    return times
