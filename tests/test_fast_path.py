"""The swarm runner's fast path is bit-identical to plain stepping (``sim.exact``).

Plain stepping senses and steps every robot every tick and ignores every promise a
controller makes, as a robot's runtime does; the fast path keeps the promises
(``hold_until``, ``while_silent``) instead of stepping, sleeps through waits and jumps
empty ticks.  Both must give the very same floats: trajectories, NAS series,
summaries (``blocked_s`` included), learning states and action traces.  So must the
compiled kernel (``sim.kernel: compiled``, sim_hal/kernel.py), which also steps its
controllers exactly when the Python fast path does; those cases skip, saying why, only
when the kernel is not installed (.ci/run builds it).
"""

import copy
import math

import numpy as np
import pytest
from helpers import provided

from hal.commands import SILENT_FLOOR, MotionCommand
from sim_hal.kernel import INSTALL, available
from sim_hal.scenario import PRESETS, load_scenario
from sim_hal.swarm import Swarm

KERNEL = available()
NO_KERNEL = f"the compiled kernel is not installed ({INSTALL}; .ci/run builds it)"
REQUIRE = "KOBOT_REQUIRE_KERNEL"
needs_kernel = pytest.mark.needs(KERNEL, NO_KERNEL, REQUIRE)


def with_kernel() -> bool:
    """Whether to compare with the kernel too (a failure under .ci/run when it is missing)."""
    return provided(KERNEL, NO_KERNEL, REQUIRE)


METHODS = {
    "beeclust": [("controller.method", "beeclust")],
    "lba": [("controller.method", "lba")],
    "rla-cyclical": [("controller.method", "rla"), ("controller.rla.schedule", "cyclical")],
    "rla-vdbe": [("controller.method", "rla"), ("controller.rla.schedule", "vdbe")],
    "rla-constant": [("controller.method", "rla"), ("controller.rla.schedule", "constant")],
}
NOISE = ("paper", "independent", "drift")


def _run(
    preset: str, overrides: list, seed: int, exact: bool, every: int = 25, kernel: str = "python"
) -> dict:
    """One run (``kernel``: sim.kernel), recording the true poses and odometry every ``every`` ticks."""
    sc = load_scenario(preset, [*overrides, ("sim.exact", exact), ("sim.kernel", kernel)])
    swarm = Swarm(sc, seed, trace=True)
    assert (swarm.kernel is not None) == (kernel == "compiled")
    issued: list[MotionCommand] = []
    for c in swarm.controllers:
        step = c.step

        def counted(frame, now, rng, step=step):
            cmd = step(frame, now, rng)
            issued.append(cmd)
            return cmd

        c.step = counted
    end = math.ceil(sc.duration / sc.dt - 1e-9)
    poses = []
    while swarm.ticks < end:
        swarm.run((min(end, swarm.ticks + every)) * sc.dt)
        w = swarm.world
        poses.append((swarm.ticks, [w.pose(i) for i in range(sc.robots)], list(w.odometry)))
    methods = [c.method for c in swarm.controllers]
    return {
        "poses": poses,
        "samples": swarm.samples,
        "summary": swarm.summary(),
        "learning": [None if m.learning_state() is None else m.learning_state().to_dict() for m in methods],
        "trace": repr([getattr(m, "trace", None) for m in methods]),  # repr: a robot outcome's reward is nan
        "issued": issued,
    }


def _assert_same(fast: dict, plain: dict) -> None:
    for (tick, p_fast, o_fast), (_, p_plain, o_plain) in zip(fast["poses"], plain["poses"], strict=True):
        assert p_fast == p_plain, f"true poses differ at tick {tick}"
        assert o_fast == o_plain, f"odometry differs at tick {tick}"
    for key in ("samples", "summary", "learning", "trace"):
        assert fast[key] == plain[key], key


CASES = [(p, m, n) for p in PRESETS for m in METHODS for n in NOISE]


@pytest.mark.parametrize(("preset", "method", "noise"), CASES, ids=["-".join(c) for c in CASES])
def test_fast_path_is_bit_identical_to_plain_stepping(preset, method, noise):
    seed = 1 + CASES.index((preset, method, noise)) % 7  # several seeds across the grid
    overrides = [*METHODS[method], ("noise.model", noise), ("duration", 2000.0)]
    if preset.startswith("paper"):
        overrides.append(("noise.sigma_deg", 10.0))
    if preset == "paper-dynamic":
        overrides.append(("cue.change_at", 0.4))  # the cue moves within the run
    fast = _run(preset, overrides, seed, exact=False)
    plain = _run(preset, overrides, seed, exact=True)
    _assert_same(fast, plain)
    if with_kernel():
        compiled = _run(preset, overrides, seed, exact=False, kernel="compiled")
        _assert_same(compiled, plain)
        assert compiled["issued"] == fast["issued"], "the kernel stepped the controllers differently"
    # the run shows what it should: waits, and (LBA, RLA) drives under their promise
    assert any(c.hold_until and not c.while_silent for c in plain["issued"]), "no robot waited"
    if method != "beeclust":
        assert plain["summary"]["actions"] > 0
        assert any(c.while_silent & SILENT_FLOOR for c in plain["issued"]), "no drive promise"
    # and the fast path did skip work
    assert len(fast["issued"]) < 0.5 * len(plain["issued"])


@pytest.mark.parametrize("method", ["beeclust", "rla-cyclical"])
def test_trajectories_are_identical_tick_by_tick(method):
    overrides = [*METHODS[method], ("duration", 400 * 0.512)]
    fast = _run("paper-static", overrides, 5, exact=False, every=1)
    plain = _run("paper-static", overrides, 5, exact=True, every=1)
    _assert_same(fast, plain)
    if with_kernel():
        _assert_same(_run("paper-static", overrides, 5, exact=False, every=1, kernel="compiled"), plain)


@needs_kernel
@pytest.mark.parametrize("method", ["beeclust", "lba", "rla-vdbe"])
def test_kernel_at_a_thousand_robots_is_bit_identical(method):
    """The arena scaled to keep the paper's density (benchmarks/bench_sim.py), 1000 robots."""
    k = math.sqrt(1000 / 10)
    scaled = [
        ("robots", 1000),
        ("duration", 150.0),
        ("arena.width", 2.82 * k),
        ("arena.height", 5.65 * k),
        ("cue.x", 1.41 * k),
        ("cue.y", 1.41 * k),
        ("cue.radius", 1.0 * k),
        ("noise.sigma_deg", 10.0),
    ]
    overrides = [*METHODS[method], *scaled]
    fast = _run("paper-static", overrides, 3, exact=False, every=60)
    compiled = _run("paper-static", overrides, 3, exact=False, every=60, kernel="compiled")
    _assert_same(compiled, fast)
    assert compiled["issued"] == fast["issued"]


@needs_kernel
def test_kernel_plain_stepping_is_python_plain_stepping():
    """``sim.kernel: compiled`` with ``sim.exact``: the kernel steps every robot every tick."""
    overrides = [*METHODS["rla-cyclical"], ("duration", 600.0), ("noise.sigma_deg", 10.0)]
    plain = _run("paper-static", overrides, 4, exact=True)
    compiled = _run("paper-static", overrides, 4, exact=True, kernel="compiled")
    _assert_same(compiled, plain)
    assert compiled["issued"] == plain["issued"]


@pytest.mark.parametrize("kernel", ["python", "compiled"])
def test_external_robot_and_blocked_time_are_the_same_either_way(kernel):
    """An outside-driven robot pushed into a wall (blocked_s counts it) among stepped peers."""
    if kernel == "compiled" and not with_kernel():
        pytest.skip(NO_KERNEL)
    runs = []
    for exact, how in ((False, kernel), (True, "python")):
        sc = load_scenario("paper-static", [("robots", 6), ("sim.exact", exact), ("sim.kernel", how)])
        swarm = Swarm(sc, seed=4, external=(0,))
        swarm.world.put(0, swarm.world.radius, 3.0, math.pi)  # touching the x = 0 wall, facing it
        for k in range(600):
            swarm.step({0: MotionCommand(0.14, 0.0) if k < 40 else MotionCommand(0.1, 0.3)})
        runs.append((swarm.samples, swarm.summary(), [swarm.world.pose(i) for i in range(6)]))
    assert runs[0] == runs[1]
    assert runs[0][1]["blocked_s"] > 5.0


def test_short_ticks_meter_blocked_time_the_same_on_every_path():
    """At dt = 5 ms a free full-speed move is 0.7 mm, under the meter's 1 mm a tick: the inlined
    free move once skipped the meter that plain stepping and the kernel keep."""
    overrides = [*METHODS["beeclust"], ("dt", 0.005), ("duration", 40.0)]
    plain = _run("paper-static", overrides, 3, exact=True, every=400)
    assert plain["summary"]["blocked_s"] > 0  # the literal definition counts these moves
    _assert_same(_run("paper-static", overrides, 3, exact=False, every=400), plain)
    if with_kernel():
        _assert_same(_run("paper-static", overrides, 3, exact=False, every=400, kernel="compiled"), plain)


@pytest.mark.parametrize("method", ["beeclust", "lba", "rla-cyclical"])
def test_every_promise_holds_under_plain_stepping(method):
    """Wherever the fast path would skip a robot, stepping it changes nothing at all.

    Plain stepping steps every robot; before each step, if the robot's last command
    promised to go on (and the promised sensors are silent, as the fast path checks),
    the step must return the same motion, leave the controller and its method as they
    were and draw nothing from the robot's generator.
    """
    sc = load_scenario("paper-static", [*METHODS[method], ("duration", 1500.0), ("sim.exact", True)])
    swarm = Swarm(sc, seed=2)
    senses = swarm.senses
    checked = 0
    for c, rng, i in zip(swarm.controllers, swarm.rngs, range(sc.robots), strict=True):
        step = c.step

        def watched(frame, now, r, step=step, c=c, rng=rng, i=i):
            nonlocal checked
            last = swarm.commands[i]
            until = last.hold_until
            sensors = last.while_silent
            timely = until == 0.0 or now < until
            holds = (timely and senses.silent(i, sensors)) if sensors else now < until
            if not holds:
                return step(frame, now, r)
            before = (copy.copy(vars(c)), copy.copy(vars(c.method)), rng.bit_generator.state)
            cmd = step(frame, now, r)
            assert (cmd.v, cmd.omega) == (last.v, last.omega)
            assert (vars(c), vars(c.method), rng.bit_generator.state) == before
            checked += 1
            return cmd

        c.step = watched
    swarm.run(sc.duration)
    assert checked > 0.5 * swarm.ticks * sc.robots


def test_plain_stepping_is_the_default_off_and_a_scenario_key():
    assert load_scenario("paper-static").sim.exact is False
    assert load_scenario("paper-static", [("sim.exact", True)]).sim.exact is True
    assert load_scenario("paper-static").sim.kernel == "auto"
    sc = load_scenario("paper-static", [("duration", 300.0)])
    a, b = Swarm(sc, 3), Swarm(sc, 3)
    a.run(sc.duration)
    b.run(sc.duration)
    assert a.summary() == b.summary() and np.array_equal(a.world.xs, b.world.xs)
