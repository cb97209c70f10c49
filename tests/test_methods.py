"""The method registry, the wait hook, the controller's events and any method's learning state."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hal.frames import CLEAR, DARK_FLOOR, Kind, LandmarkSighting, Pose, ProximityReading, SensorFrame
from hal.robot import RobotSpec
from kobot_agent.controller import Controller, State, make_controller
from kobot_agent.events import ActionChosen, ActionFinished, Encounter, Wait
from kobot_agent.learning import InvalidState, LearningState, StateMismatch, check_payload, load_state
from kobot_agent.methods import Method, Outcome, UnknownMethod, info, learns, names
from kobot_agent.methods.beeclust import Beeclust
from kobot_agent.methods.lba import Lba
from kobot_agent.methods.registry import _check
from kobot_agent.methods.rla import Rla
from kobot_agent.params import BeeclustParams, ControllerParams, LbaParams, RlaParams
from kobot_agent.store import LoadStatus, StateStore
from sim_hal.scenario import load_scenario
from sim_hal.swarm import Swarm

DT = 0.512
ROOT = Path(__file__).resolve().parents[1]


def ahead(t: float, intensity: float) -> SensorFrame:
    prox = tuple(ProximityReading(Kind.ROBOT, 0.03) if k == 0 else r for k, r in enumerate(CLEAR))
    floor = DARK_FLOOR if intensity == 0 else (intensity,) * 4
    return SensorFrame(t, floor, intensity, prox, (), Pose(0.0, 0.0, 0.0))


# -- the registry -----------------------------------------------------------------------------


def test_the_built_ins_register_with_their_sections_and_beeclust_is_a_class_of_its_own():
    assert {"beeclust", "lba", "rla"} <= set(names())
    assert (info("beeclust").cls, info("rla").cls, info("lba").cls) == (Beeclust, Rla, Lba)
    assert (info("beeclust").params, info("rla").params, info("lba").params) == (
        BeeclustParams,
        RlaParams,
        LbaParams,
    )
    assert Beeclust is not Method and not learns("beeclust") and learns("rla") and learns("lba")
    fields = [f.name for f in dataclasses.fields(ControllerParams)]
    assert fields[:8] == [
        "method",
        "landmark_ids",
        "turn_tolerance_deg",
        "drive_tolerance_m",
        "action_rest_s",
        "beeclust",
        "rla",
        "lba",
    ]
    assert isinstance(Controller(ControllerParams(), RobotSpec(), DT).method, Beeclust)


def test_an_unknown_method_is_refused_naming_the_known_ones():
    with pytest.raises(UnknownMethod, match=r"unknown method 'nope' \(known: beeclust, lba, rla"):
        info("nope")


class _Params:
    x: int = 1


@dataclasses.dataclass(frozen=True)
class _Frozen:
    x: int = 1


@dataclasses.dataclass(frozen=True)
class _NoDefault:
    x: int


def _method(name: str, **attrs) -> type:
    return type("M", (Method,), {"name": name, **attrs})


@pytest.mark.parametrize(
    ("name", "cls", "why"),
    [
        ("good", _method("other"), "name is 'other'"),
        ("good", int, "not a kobot_agent.methods.Method subclass"),
        ("method", _method("method"), "not a method name"),
        ("action_rest_s", _method("action_rest_s"), "not a method name"),  # a controller key
        ("Bad-Name", _method("Bad-Name"), "not a method name"),
        ("good", _method("good", params_class=dataclasses.dataclass(_Params)), "not a frozen dataclass"),
        ("good", _method("good", params_class=_NoDefault), "fails with its defaults"),
        ("good", _method("good", state_class=int), "lacks empty()"),
    ],
)
def test_a_class_that_does_not_fit_is_refused_with_the_reason(name, cls, why):
    with pytest.raises(ValueError, match=re.escape(why)):
        _check(name, cls, "pkg:M")


def test_a_section_is_a_classes_own_not_inherited():
    sub = type("FixedWait", (Beeclust,), {"name": "fixedwait"})
    assert _check("fixedwait", sub, "pkg:FixedWait").params is None
    assert _check("fixedwait", _method("fixedwait", params_class=_Frozen), "x").params is _Frozen


def test_a_broken_plugin_is_left_out_with_one_warning_and_the_other_methods_work(tmp_path):
    """A real installed distribution (a dist-info on sys.path) whose module fails to import."""
    (tmp_path / "broken_method.py").write_text("raise ImportError('no such thing as a free lunch')\n")
    info_dir = tmp_path / "broken_method-0.1.dist-info"
    info_dir.mkdir()
    (info_dir / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-method\nVersion: 0.1\n")
    (info_dir / "entry_points.txt").write_text("[kobot_agent.methods]\nbroken = broken_method:Broken\n")
    env = {"PYTHONPATH": f"{tmp_path}:{ROOT}", "PATH": "/usr/bin:/bin"}
    cli = [sys.executable, "-m", "sim_hal.cli"]
    p = subprocess.run(
        [*cli, "--method", "beeclust", "--duration", "100", "--json", "--quiet"],
        capture_output=True, text=True, env=env, timeout=120,
    )  # fmt: skip
    assert p.returncode == 0 and json.loads(p.stdout.splitlines()[-1])["method"] == "beeclust"
    warnings = [line for line in p.stderr.splitlines() if "broken" in line]
    assert len(warnings) == 1 and "no such thing as a free lunch" in warnings[0], p.stderr
    code = "from kobot_agent.methods import info\ntry:\n    info('broken')\nexcept ValueError as e:\n"
    code += "    print(e)"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert "'broken' is installed but failed to load: ImportError: no such thing" in p.stdout


# -- the wait hook and the events -------------------------------------------------------------


class TenSeconds(Beeclust):
    """The issue's example: wait a fixed 10 s on the cue."""

    name = "tenseconds"

    def wait_s(self, intensity: float) -> float:
        return 10.0 if intensity > 0 else 0.0


def test_the_wait_hook_sets_the_wait_and_a_bad_wait_is_refused_naming_the_method():
    params = ControllerParams()
    c = Controller(params, RobotSpec(), DT, TenSeconds(params))
    cmd = c.step(ahead(5.0, 30.0), 5.0, np.random.default_rng(0))
    assert c.state is State.WAIT and cmd.hold_until == 15.0
    for bad in (math.nan, math.inf, -1.0):
        m = TenSeconds(params)
        m.wait_s = lambda _i, bad=bad: bad
        c = Controller(params, RobotSpec(), DT, m)
        with pytest.raises(ValueError, match="method 'tenseconds': wait_s gave"):
            c.step(ahead(5.0, 30.0), 5.0, np.random.default_rng(0))


def test_the_controller_reports_each_seam_to_its_observer():
    params = ControllerParams(method="rla", rla=RlaParams(schedule="constant", epsilon=0.25))
    events = []
    c = make_controller(params, RobotSpec(), DT, observer=events.append)
    rng = np.random.default_rng(3)
    sighting = (LandmarkSighting(3, 0.4, 0.0, math.pi),)
    c.step(SensorFrame(0.0, DARK_FLOOR, 0.0, CLEAR, sighting, Pose(0.0, 0.0, 0.0)), 0.0, rng)
    (chosen,) = events
    assert type(chosen) is ActionChosen and (chosen.t, chosen.landmark, chosen.epsilon) == (0.0, 3, 0.25)
    goal = c._heading_goal
    c.step(SensorFrame(0.5, DARK_FLOOR, 0.0, CLEAR, (), Pose(0.0, 0.0, goal)), 0.5, rng)
    assert c.state is State.DRIVE and len(events) == 1
    c.step(ahead(1.0, 100.0), 1.0, rng)  # a robot met on the way, on the cue
    finished, encounter, wait = events[1:]
    assert type(finished) is ActionFinished and finished.outcome is Outcome.ROBOT
    assert (finished.landmark, finished.action) == (3, chosen.action) and math.isnan(finished.reward)
    assert encounter == Encounter(1.0, 100.0)
    assert wait == Wait(1.0, BeeclustParams().wait_s(100.0), 100.0)


def test_the_robots_agent_measures_through_its_observer_and_methods_keep_no_measurements():
    from kobot_agent.agent import Agent
    from kobot_agent.config import load_config
    from kobot_agent.trace import RunMeter

    agent = Agent(load_config(None, [("controller.method", "rla")]))
    assert agent.controller.observer is agent.meter and isinstance(agent.meter, RunMeter)
    agent.command("RESET-LEARNING")  # a new controller, the same observer
    assert agent.controller.observer is agent.meter
    for cls in (Beeclust, Rla, Lba):
        m = cls(ControllerParams(method=cls.name))
        assert not any(hasattr(m, a) for a in ("rewards", "rewarded", "trace", "revision"))


def test_the_summarys_actions_and_mean_reward_are_built_from_the_events():
    sc = load_scenario("paper-static", [("controller.method", "rla"), ("duration", 2000)])
    swarm = Swarm(sc, 5, trace=True)
    swarm.run(sc.duration)
    s = swarm.summary()
    rows = [r for rec in swarm.recorders for r in rec.rows]
    rewards = [r.reward for r in rows if not math.isnan(r.reward)]
    assert s["actions"] == sum(c.method.learning_state().epoch for c in swarm.controllers) > 0
    assert s["mean_reward"] == pytest.approx(sum(rewards) / len(rewards))
    assert all(r.outcome is Outcome.ROBOT for r in rows if math.isnan(r.reward))


# -- any method's learning state --------------------------------------------------------------


def test_a_state_of_another_method_is_refused_and_one_of_an_uninstalled_method_is_kept(tmp_path):
    from kobot_agent.agent import StartupError, load_learning
    from kobot_agent.config import load_config

    data = LearningState.empty(ControllerParams(method="rla")).to_dict()
    with pytest.raises(StateMismatch, match="for method 'rla'; this robot runs 'lba'"):
        load_state(data, expect=ControllerParams(method="lba"))
    assert load_state(data, expect=ControllerParams(method="rla")).method == "rla"
    elsewhere = dict(data, method="notinstalled")
    check_payload(elsewhere)  # valid, just not loadable here: not corrupt
    with pytest.raises(StateMismatch, match="not installed here") as exc:
        load_state(elsewhere)
    assert not isinstance(exc.value, InvalidState)
    for bad in ({**data, "q": "x"}, {"method": 5}, [1]):
        with pytest.raises(InvalidState):
            check_payload(bad)
    store = StateStore(tmp_path, validate=check_payload)
    store.save(elsewhere)
    assert store.load().status is LoadStatus.LOADED and (tmp_path / "state.json").exists()
    cfg = load_config(None, [("controller.method", "rla"), ("state.dir", str(tmp_path))])
    with pytest.raises(StartupError, match="notinstalled"):
        load_learning(store, cfg)
    assert not list(tmp_path.glob("*.corrupt-*"))
