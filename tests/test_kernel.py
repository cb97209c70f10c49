"""The compiled kernel (simkernel/, sim_hal/kernel.py): the same floats as the Python world.

Whole runs are compared in tests/test_fast_path.py; here each piece is compared on its own
(frames, the silence checks, moves, NAS, the squares Python takes with ``**``) on many random
states, and the Python World is checked to stay the view tools read.  The tests that need
the kernel skip, saying why, when it is not installed (.ci/run builds it); the selection
logic (``sim.kernel``) is tested either way.
"""

from __future__ import annotations

import gc
import logging
import math
import sys
import types
import weakref

import numpy as np
import pytest

from hal.commands import SILENT_CAMERA, SILENT_FLOOR, SILENT_PROXIMITY, MotionCommand, silent_sensor
from hal.config import ConfigError
from hal.frames import CLEAR, DARK_FLOOR, NO_LANDMARKS, Kind
from kobot_agent.controller import make_controller
from sim_hal import kernel as glue
from sim_hal.backend import open_backend
from sim_hal.scenario import load_scenario
from sim_hal.snapshot import render
from sim_hal.swarm import Swarm

needs_kernel = pytest.mark.needs(
    glue.available(), f"the compiled kernel is not installed ({glue.INSTALL})", "KOBOT_REQUIRE_KERNEL"
)
CROWDED = [("robots", 40), ("arena.width", 1.6), ("arena.height", 2.4)]


def _pair(overrides: list, seed: int = 1) -> tuple[Swarm, Swarm]:
    """Two swarms on the same seed: one Python, one with the kernel."""
    py = Swarm(load_scenario("paper-static", [*overrides, ("sim.kernel", "python")]), seed)
    c = Swarm(load_scenario("paper-static", [*overrides, ("sim.kernel", "compiled")]), seed)
    return py, c


def _world_state(swarm: Swarm) -> tuple:
    w = swarm.world
    cells = [sorted(c) for c in w.cells]
    meter = (w.blocked._run, w.blocked._last, w.blocked.ticks, w.blocked.episodes, w.blocked.longest_s)
    return (w.xs, w.ys, w.ths, w.ux, w.uy, w.odometry, w._odo_cos, w._odo_sin, w._turning, w.cell_of, w.crowd,
            cells, meter, w.noise.heading_error)  # fmt: skip


def _scatter(swarm: Swarm, rng: np.random.Generator) -> None:
    """New random headings (and the same poses), through World.put as a tool would."""
    w = swarm.world
    for i in range(w.n):
        w.put(i, w.xs[i], w.ys[i], float(rng.uniform(-math.pi, math.pi)))


@needs_kernel
def test_squares_are_pythons_not_x_times_x():
    """Python's ``x ** 2`` is libm's pow, which differs from x * x in the last bit now and then."""
    import kobot_simkernel

    rng = np.random.default_rng(0)
    xs = [float(x) for x in rng.uniform(-3.0, 3.0, 200000)]
    assert all(kobot_simkernel.pow2(x) == x**2 for x in xs)
    # the check has teeth where the platform's pow is not x * x (glibc: about one in a thousand)
    differ = sum(x**2 != x * x for x in xs)
    assert differ == 0 or any(kobot_simkernel.pow2(x) != x * x for x in xs)


@needs_kernel
def test_frames_are_the_python_frames():
    """Every robot's frame on many random crowded states: the same values and shared constants."""
    rng = np.random.default_rng(2)
    seen = {"robot": 0, "wall": 0, "landmark": 0, "floor": 0, "clear": 0}
    for trial in range(40):
        py, c = _pair(CROWDED, seed=trial)
        _scatter(py, rng)
        for i in range(c.world.n):  # the same poses in both
            c.world.put(i, py.world.xs[i], py.world.ys[i], py.world.ths[i])
        for i in range(py.world.n):
            t = float(rng.uniform(0, 1000))
            a, b = py.senses.frame(i, t), c.kernel.frame(i, t)
            assert a == b, (trial, i)
            assert type(b) is type(a) and type(b.odometry) is type(a.odometry)
            # the shared constants where Python uses them (the controller tests CLEAR by identity)
            assert (a.proximity is CLEAR) == (b.proximity is CLEAR)
            assert (a.floor_raw is DARK_FLOOR) == (b.floor_raw is DARK_FLOOR)
            assert (a.landmarks is NO_LANDMARKS) == (b.landmarks is NO_LANDMARKS)
            assert all(rb.kind is ra.kind for ra, rb in zip(a.proximity, b.proximity, strict=True))
            kinds = {r.kind for r in a.proximity}
            seen["robot"] += Kind.ROBOT in kinds
            seen["wall"] += Kind.OBSTACLE in kinds
            seen["landmark"] += bool(a.landmarks)
            seen["floor"] += a.intensity > 0
            seen["clear"] += a.proximity is CLEAR
    assert all(v > 20 for v in seen.values()), seen


@needs_kernel
def test_silence_checks_are_the_python_checks():
    rng = np.random.default_rng(3)
    masks = [SILENT_PROXIMITY, SILENT_CAMERA, SILENT_FLOOR, SILENT_PROXIMITY | SILENT_CAMERA]
    masks += [silent_sensor(k) for k in range(8)] + [silent_sensor(0) | silent_sensor(1) | silent_sensor(7)]
    checked = quiet = 0
    for trial in range(30):
        py, c = _pair(CROWDED, seed=trial)
        _scatter(py, rng)
        for i in range(c.world.n):
            c.world.put(i, py.world.xs[i], py.world.ys[i], py.world.ths[i])
        for i in range(py.world.n):
            for bits in masks:
                expected = py.senses.silent(i, bits)
                assert c.kernel.silent(i, bits) is expected, (trial, i, bits)
                checked += 1
                quiet += expected
    assert checked > 10000 and 0.1 * checked < quiet < 0.9 * checked


@needs_kernel
@pytest.mark.parametrize("noise", ["paper", "independent", "drift"])
def test_moves_are_the_python_moves(noise):
    """Random commands (forward, backward, turning, both) in a crowded arena: World.apply's floats,
    the same noise draws, grid, block counts and blocked meter."""
    over = [("robots", 25), ("arena.width", 1.5), ("arena.height", 2.0), ("noise.model", noise)]
    py, c = _pair([*over, ("noise.sigma_deg", 10.0)], seed=3)
    rng = np.random.default_rng(4)
    for tick in range(1500):
        py.world.tick = c.world.tick = tick
        for i in range(py.world.n):
            kind = int(rng.integers(5))
            v = (0.14, float(rng.uniform(0.0, 0.2)), 0.0, float(rng.uniform(-0.2, 0.2)), 0.14)[kind]
            omega = 0.0 if kind < 2 else float(rng.uniform(-7, 7))
            cmd = MotionCommand(v, omega)
            if cmd.v or cmd.omega:
                py.world.apply(i, cmd)
                c.kernel.apply(i, cmd)
    assert _world_state(c) == _world_state(py)
    assert max(py.world.blocked._last) >= 0  # the crowd pushes: the meter has counted something


@needs_kernel
def test_nas_is_the_python_nas():
    rng = np.random.default_rng(5)
    for trial in range(20):
        py, c = _pair([("robots", 30)], seed=trial)
        c.world.move_cue(float(rng.uniform(0.5, 2.3)), float(rng.uniform(0.5, 5.1)))
        py.world.move_cue(c.world.cue.x, c.world.cue.y)
        assert c.kernel.nas() == py.world.nas()


@needs_kernel
def test_the_world_stays_the_view_after_kernel_runs():
    """After a kernel run the Python World, Senses and summary read exactly as after a Python run."""
    over = [("controller.method", "rla"), ("duration", 3000.0), ("noise.sigma_deg", 10.0)]
    py, c = _pair(over, seed=6)
    for swarm in (py, c):
        swarm.run(1500.0)
    assert _world_state(c) == _world_state(py)
    assert [c.senses.frame(i, c.t) for i in range(10)] == [py.senses.frame(i, py.t) for i in range(10)]
    assert (c.ticks, c.cue_moved, c._next_sample, c.world.tick) == (py.ticks, py.cue_moved, py._next_sample,
                                                                   py.world.tick)  # fmt: skip
    assert np.array_equal(render(c.world), render(py.world))
    # a tool moves a robot mid-run: both take it, and go on alike
    for swarm in (py, c):
        swarm.world.put(3, 1.0, 4.0, 0.5)
        swarm.run(3000.0)
    assert _world_state(c) == _world_state(py)
    assert c.samples == py.samples and c.summary() == py.summary()
    assert [m.method.learning_state().to_dict() for m in c.controllers] == [
        m.method.learning_state().to_dict() for m in py.controllers
    ]


@needs_kernel
def test_sim_backend_on_the_kernel_is_the_python_backend():
    """The per-robot sim backend (robot 0 driven by a runtime-like loop) on either implementation."""
    results = []
    for how in ("python", "compiled"):
        backend = open_backend({"robots": 8, "seed": 3, "set": {"sim.kernel": how, "noise.sigma_deg": 5.0}})
        swarm = backend.swarm
        assert (swarm.kernel is not None) == (how == "compiled")
        sc = swarm.scenario
        controller = make_controller(swarm.controller_params, sc.robot, sc.dt)
        rng = np.random.default_rng(9)
        frames = []
        for _ in range(3000):
            frame = backend.read()
            frames.append(frame)
            backend.drive(controller.step(frame, frame.t, rng))
        results.append((frames, swarm.samples, swarm.summary(), backend.diagnostics(), _world_state(swarm)))
    assert results[0] == results[1]


@needs_kernel
def test_a_controller_error_propagates_and_leaves_the_world_consistent():
    sc = load_scenario("paper-static", [("sim.kernel", "compiled"), ("duration", 500.0)])
    swarm = Swarm(sc, 2)
    swarm.run(100.0)
    calls = 0

    def broken(frame, now, rng):
        nonlocal calls
        calls += 1
        raise ZeroDivisionError("controller bug")

    swarm.controllers[4].step = broken
    with pytest.raises(ZeroDivisionError, match="controller bug"):
        swarm.run(sc.duration)
    assert calls == 1
    w = swarm.world
    for i in range(w.n):  # the grid the World shows matches the poses it shows
        assert i in w.cells[w.cell_index(w.xs[i], w.ys[i])]


@needs_kernel
def test_re_entering_the_kernel_from_a_controller_is_refused():
    swarm = Swarm(load_scenario("paper-static", [("sim.kernel", "compiled")]), 1)

    def meddling(frame, now, rng):
        swarm.step()
        return MotionCommand(0.0, 0.0)

    swarm.controllers[0].step = meddling
    with pytest.raises(RuntimeError, match="already stepping"):
        swarm.step()


@needs_kernel
def test_a_finished_swarm_and_its_kernel_are_collected():
    swarm = Swarm(load_scenario("paper-static", [("sim.kernel", "compiled"), ("duration", 50.0)]), 1)
    swarm.run(50.0)
    ref = weakref.ref(swarm)
    del swarm
    gc.collect()
    assert ref() is None


def _without_kernel(monkeypatch: pytest.MonkeyPatch, module: object | None) -> None:
    """Make ``import kobot_simkernel`` fail (None) or find ``module``."""
    monkeypatch.setitem(sys.modules, "kobot_simkernel", module)
    monkeypatch.setattr(glue, "_warned", set())


def test_compiled_without_the_kernel_is_a_config_error(monkeypatch):
    _without_kernel(monkeypatch, None)
    assert not glue.available()
    sc = load_scenario("paper-static", [("sim.kernel", "compiled")])
    with pytest.raises(ConfigError, match=r"sim\.kernel: compiled, but the compiled kernel is not installed"):
        Swarm(sc, 1)
    # auto quietly steps in Python; so does python
    for how in ("auto", "python"):
        assert Swarm(load_scenario("paper-static", [("sim.kernel", how)]), 1).kernel is None


def test_kobot_sim_names_a_missing_kernel_in_one_line(monkeypatch, capsys):
    from sim_hal.cli import main

    _without_kernel(monkeypatch, None)
    with pytest.raises(SystemExit) as exit_info:
        main(["--duration", "10", "--set", "sim.kernel=compiled"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "sim.kernel" in err and glue.INSTALL in err


def test_a_stale_kernel_is_not_used_and_said_once(monkeypatch, caplog):
    _without_kernel(monkeypatch, types.SimpleNamespace(API=glue.API - 1))
    sc = load_scenario("paper-static")
    with caplog.at_level(logging.WARNING, logger="sim_hal.kernel"):
        assert Swarm(sc, 1).kernel is None
        assert Swarm(sc, 2).kernel is None
    assert len(caplog.records) == 1 and "speaks API" in caplog.records[0].getMessage()
    with pytest.raises(ConfigError, match="speaks API"):
        Swarm(load_scenario("paper-static", [("sim.kernel", "compiled")]), 1)


def test_exact_steps_in_python_unless_the_kernel_is_required():
    sc = load_scenario("paper-static", [("sim.exact", True)])
    assert Swarm(sc, 1).kernel is None
    with pytest.raises(ConfigError, match=r"kernel"):
        load_scenario("paper-static", [("sim.kernel", "fast")])
