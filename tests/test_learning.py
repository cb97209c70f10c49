"""RLA and LBA (docs/model.md §5–6): equations, the learning state, and what a run learns."""

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.frames import CLEAR, DARK_FLOOR, LandmarkSighting, Pose, SensorFrame
from kobot_agent.learning import InvalidState, InvalidUpdate, LearningState, StateMismatch
from kobot_agent.methods.base import Outcome
from kobot_agent.methods.rla import Rla
from kobot_agent.params import ActionSet, ControllerParams, RlaParams
from kobot_agent.schedules import cyclical, vdbe_f, vdbe_update
from sim_hal.scenario import load_scenario
from sim_hal.swarm import Swarm


def test_eq5_cyclical_schedule():
    assert cyclical(1.0, 100, 0) == 1.0
    assert math.isclose(cyclical(1.0, 100, 50), 0.0, abs_tol=1e-12)
    assert math.isclose(cyclical(1.0, 100, 25), 0.5)
    assert math.isclose(cyclical(0.5, 100, 100), 0.5)
    assert math.isclose(cyclical(0.8, 10, 2), 0.8 * (1 + math.cos(0.4 * math.pi)) / 2)


def test_eq3_eq4_vdbe():
    # |dQ| = 1, sigma = 1: f = (1 - e^-1) / (1 + e^-1) = tanh(0.5) = 0.46211715726
    assert math.isclose(vdbe_f(1.0, 1.0), 0.46211715726000974)
    assert vdbe_f(0.0, 1.0) == 0.0
    assert math.isclose(vdbe_f(-25.5, 50.0), math.tanh(25.5 / 100))
    # eps <- delta f + (1 - delta) eps with delta = 1/44
    assert math.isclose(vdbe_update(1.0, 1.0, 1.0, 1 / 44), 0.46211715726000974 / 44 + 43 / 44)


def _sighting_frame(intensity=0.0):
    floor = DARK_FLOOR if intensity == 0 else (intensity,) * 4
    lm = (LandmarkSighting(3, 0.4, 0.0, math.pi),)
    return SensorFrame(0.0, floor, intensity, CLEAR, lm, Pose(0.0, 0.0, 0.0))


def test_eq2_q_update_and_vdbe_epsilon_through_the_method():
    params = ControllerParams(method="rla", rla=RlaParams(schedule="vdbe", sigma=1.0))
    rla = Rla(params)
    rng = np.random.default_rng(0)
    target = rla.choose(_sighting_frame(), 0.0, rng)
    row, a = 3, target.action
    rla.finish(Outcome.REACHED, _sighting_frame(200.0), 200.0, 1.0)
    assert rla.state.q[row][a] == pytest.approx(0.1 * 200.0)
    f = (1 - math.exp(-20.0)) / (1 + math.exp(-20.0))
    assert rla.state.epsilon[row] == pytest.approx(f / 44 + 43 / 44)
    rla.choose(_sighting_frame(), 2.0, rng)
    a2 = rla._pending[1]
    before = rla.state.q[row][a2]
    rla.finish(Outcome.WALL, _sighting_frame(), 0.0, 3.0)
    assert rla.state.q[row][a2] == pytest.approx(0.9 * before - 0.1)
    snapshot = [r[:] for r in rla.state.q]
    rla.choose(_sighting_frame(), 4.0, rng)
    rla.finish(Outcome.ROBOT, _sighting_frame(100.0), 100.0, 5.0)
    assert rla.state.q == snapshot  # a robot met on the way: no update
    assert rla.state.epoch == 3


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    on_interrupt=st.sampled_from(["no_update", "zero_reward"]),
    schedule=st.sampled_from(["cyclical", "vdbe", "constant"]),
    q0=st.floats(min_value=-1.0, max_value=255.0),
    sigma=st.floats(min_value=0.01, max_value=50.0),
)
def test_an_action_another_robot_cuts_short_is_learned_from_as_on_interrupt_says(
    on_interrupt, schedule, q0, sigma
):
    """docs/model.md §5: ``no_update`` leaves Q and epsilon alone; ``zero_reward`` is Eq. 2 with r = 0
    and, under VDBE, Eq. 3-4 on that update.  Either way the epoch was counted at the choice."""
    over = [
        ("controller.method", "rla"),
        ("controller.rla.on_interrupt", on_interrupt),
        ("controller.rla.schedule", schedule),
        ("controller.rla.sigma", sigma),
    ]
    sc = load_scenario("paper-static", over)
    rla = Rla(sc.controller)
    rng = np.random.default_rng(0)
    target = rla.choose(_sighting_frame(), 0.0, rng)
    row, a = 3, target.action
    rla.state.set_q(row, a, q0)
    eps0 = rla.state.epsilon[row]
    reward = rla.finish(Outcome.ROBOT, _sighting_frame(120.0), 120.0, 1.0)
    assert rla.state.epoch == 1
    if on_interrupt == "no_update":
        assert reward is None
        assert rla.state.q[row][a] == q0 and rla.state.epsilon[row] == eps0
        return
    assert reward == 0.0  # whatever the floor reads where it was cut short
    new = 0.9 * q0
    assert rla.state.q[row][a] == pytest.approx(new, abs=1e-12)
    expected_eps = (
        vdbe_update(eps0, (1.0 - 0.1) * q0 + 0.1 * 0.0 - q0, sigma, 1 / 44) if schedule == "vdbe" else eps0
    )
    assert rla.state.epsilon[row] == pytest.approx(expected_eps, abs=1e-15)


def test_the_interrupt_reading_reaches_the_summary_and_the_updates():
    """A swarm run under each reading: zero_reward turns every cut-short action into an update with r = 0
    (in the trace), no_update leaves its reward NaN; the rest of the run's outcomes are the same kinds."""
    rows = {}
    for reading in ("no_update", "zero_reward"):
        over = [("controller.method", "rla"), ("controller.rla.on_interrupt", reading), ("duration", 4000)]
        swarm = Swarm(load_scenario("real-4", over), 3, trace=True)
        swarm.run(4000)
        rows[reading] = [r for rec in swarm.recorders for r in rec.rows]
    cut = [r for r in rows["no_update"] if r.outcome is Outcome.ROBOT]
    assert cut and all(math.isnan(r.reward) for r in cut)
    cut = [r for r in rows["zero_reward"] if r.outcome is Outcome.ROBOT]
    assert cut and all(r.reward == 0.0 for r in cut)
    assert all(not math.isnan(r.reward) for r in rows["zero_reward"])


def test_greedy_choice_takes_the_best_action_and_breaks_ties_at_random():
    params = ControllerParams(method="rla", rla=RlaParams(schedule="constant", epsilon=0.0))
    rla = Rla(params)
    rng = np.random.default_rng(1)
    picks = {rla.choose(_sighting_frame(), 0.0, rng).action for _ in range(300)}
    assert len(picks) > 30  # all zero: ties everywhere
    rla.state.q[3][17] = 5.0
    assert {rla.choose(_sighting_frame(), 0.0, rng).action for _ in range(50)} == {17}


def test_learning_state_round_trip_and_refusals():
    params = ControllerParams(method="rla")
    swarm = Swarm(load_scenario("paper-static", [("duration", 3000), ("controller.method", "rla")]), 2)
    swarm.run(3000)
    state = swarm.controllers[0].method.state
    assert state.epoch > 0
    data = json.loads(json.dumps(state.to_dict()))
    back = LearningState.from_dict(data, expect=params)
    assert back == state
    other = dataclasses.replace(
        params, rla=RlaParams(actions=ActionSet(lengths=(1.0, 1.4), angles_deg=(36, 90, 144)))
    )
    with pytest.raises(StateMismatch, match="another action space"):
        LearningState.from_dict(data, expect=other)
    with pytest.raises(StateMismatch, match="another action space"):
        LearningState.from_dict(data, expect=dataclasses.replace(params, landmark_ids=(0, 1, 2, 3, 4, 7)))
    tampered = dict(data, actions=[*data["actions"][:-1], [5.0, 179.0]])
    with pytest.raises(StateMismatch, match="fingerprint"):
        LearningState.from_dict(tampered)
    with pytest.raises(StateMismatch, match="version"):
        LearningState.from_dict(dict(data, version=99))
    with pytest.raises(StateMismatch, match="malformed"):
        LearningState.from_dict({k: v for k, v in data.items() if k != "q"})
    with pytest.raises(StateMismatch, match="not 6 x 44"):
        LearningState.from_dict(dict(data, q=data["q"][:-1]))


def _true_endpoint_best(world, lm, actions):
    """Per landmark, the action whose endpoint (reachable, inside the arena) is brightest."""
    best, value = None, 0.0
    r = world.radius
    for k, (l, psi) in enumerate(actions):
        psi = math.radians(psi)
        ax, ay = l * math.cos(psi), l * math.sin(psi)
        ex, ey = lm.x + ax * lm.ny + ay * lm.nx, lm.y - ax * lm.nx + ay * lm.ny
        if not (r <= ex <= world.width - r and r <= ey <= world.height - r):
            continue
        i = world.cue.intensity(ex, ey)
        if i > value:
            best, value = k, i
    return best


def test_rla_learns_the_best_action_per_landmark_on_a_small_scenario():
    sc = load_scenario("real-4", [("controller.method", "rla"), ("noise.sigma_deg", 0), ("duration", 20000)])
    swarm = Swarm(sc, 4)
    swarm.run(sc.duration)
    q = np.mean([c.method.state.q for c in swarm.controllers], axis=0)
    actions = swarm.controllers[0].method.state.actions
    checked = 0
    for row, lm in enumerate(swarm.world.landmarks):
        best = _true_endpoint_best(swarm.world, lm, actions)
        if best is None:
            continue
        checked += 1
        assert int(np.argmax(q[row])) == best, (lm, q[row].round(1))
    assert checked >= 4


def test_after_a_paper_run_the_landmarks_next_to_the_cue_point_into_it():
    """The paper's Fig. 8: arg-max actions of the landmarks beside the cue end on the cue."""
    sc = load_scenario("paper-static", [("controller.method", "rla"), ("duration", 30000)])
    swarm = Swarm(sc, 1)
    swarm.run(sc.duration)
    q = np.mean([c.method.state.q for c in swarm.controllers], axis=0)
    actions = swarm.controllers[0].method.state.actions
    cue = swarm.world.cue
    near = [
        row for row, lm in enumerate(swarm.world.landmarks) if math.hypot(lm.x - cue.x, lm.y - cue.y) < 1.5
    ]
    assert len(near) == 2
    for row in near:
        lm = swarm.world.landmarks[row]
        l, psi = actions[int(np.argmax(q[row]))]
        psi = math.radians(psi)
        ax, ay = l * math.cos(psi), l * math.sin(psi)
        ex, ey = lm.x + ax * lm.ny + ay * lm.nx, lm.y - ax * lm.nx + ay * lm.ny
        assert cue.contains(ex, ey), (lm, l, math.degrees(psi))


def test_lba_without_noise_learns_the_true_landmark_to_cue_vector():
    sc = load_scenario("paper-static", [("controller.method", "lba"), ("duration", 20000)])
    swarm = Swarm(sc, 3)
    start = [swarm.world.pose(i) for i in range(sc.robots)]
    learned = 0
    for _ in range(int(sc.duration / sc.dt)):
        before = [dict(c.method.state.lba_vectors) for c in swarm.controllers]
        swarm.step()
        for i, c in enumerate(swarm.controllers):
            for marker, v in c.method.state.lba_vectors.items():
                if before[i].get(marker) == v:
                    continue
                # the vector from the landmark to where the robot stands, in its odometry frame
                lm = swarm.world.landmarks[marker]
                th0 = start[i].theta
                p = swarm.world.pose(i)
                dx, dy = p.x - lm.x, p.y - lm.y
                tx = math.cos(-th0) * dx - math.sin(-th0) * dy
                ty = math.sin(-th0) * dx + math.cos(-th0) * dy
                assert math.hypot(v[0] - tx, v[1] - ty) < 0.01
                cue = swarm.world.cue
                assert math.hypot(p.x - cue.x, p.y - cue.y) <= cue.radius + 0.03  # learned on the cue
                learned += 1
        if learned >= 5:
            break
    assert learned >= 5


@pytest.mark.parametrize("stop_at_target", [False, True])
def test_an_lba_trip_drives_on_past_the_target_until_something_stops_it(stop_at_target):
    """The paper's §4.1: LBA follows the vector's direction until an obstacle or a robot."""
    from hal.frames import Kind, ProximityReading
    from hal.robot import RobotSpec
    from kobot_agent.controller import State, make_controller
    from kobot_agent.params import LbaParams

    params = ControllerParams(method="lba", lba=LbaParams(stop_at_target=stop_at_target))
    state = LearningState.empty(params)
    state.learn_vector(3, 0.5, 0.0)  # the target: 0.5 m beyond the landmark, 0.9 m straight ahead
    c = make_controller(params, RobotSpec(), 0.512, state)
    rng = np.random.default_rng(0)
    lm = (LandmarkSighting(3, 0.4, 0.0, math.pi),)
    c.step(SensorFrame(0.0, DARK_FLOOR, 0.0, CLEAR, lm, Pose(0.0, 0.0, 0.0)), 0.0, rng)
    x, t = 0.0, 0.512
    for _ in range(30):  # 30 ticks: 2.15 m, well past the target
        cmd = c.step(SensorFrame(t, DARK_FLOOR, 0.0, CLEAR, (), Pose(x, 0.0, 0.0)), t, rng)
        x += cmd.v * 0.512
        t += 0.512
    if stop_at_target:
        assert c.state is State.WALK  # the trip ended at 0.9 m; it walks on
        assert state.lba_errors[3] == 1
        return
    assert c.state is State.DRIVE and x > 2.0  # still on its trip
    wall = tuple(ProximityReading(Kind.OBSTACLE, 0.02) if k == 0 else r for k, r in enumerate(CLEAR))
    c.step(SensorFrame(t, DARK_FLOOR, 0.0, wall, (), Pose(x, 0.0, 0.0)), t, rng)
    assert c.state is State.TURN
    assert state.lba_errors[3] == 1  # a fruitless trip: it never sensed the cue


# -- the state keeps its own books and refuses what is not a number ----------------------------


def _valid() -> dict:
    state = LearningState.empty(ControllerParams(method="lba"))
    state.learn_vector(2, 0.4, -0.7)
    state.set_errors(2, 1)
    state.next_epoch()
    return json.loads(json.dumps(state.to_dict()))


BAD = {
    "epoch string": ("epoch", "12"),
    "epoch float": ("epoch", 3.7),
    "epoch negative": ("epoch", -5),
    "epoch huge": ("epoch", 10**400),
    "epoch bool": ("epoch", True),
    "epsilon negative": ("epsilon", [-3.0] * 6),
    "epsilon huge": ("epsilon", [1e308] * 6),
    "epsilon string": ("epsilon", ["x"] * 6),
    "epsilon nan": ("epsilon", [math.nan] * 6),
    "q string": ("q", [["0.5"] * 44] * 6),
    "q bool": ("q", [[True] * 44] * 6),
    "q inf": ("q", [[math.inf] * 44] * 6),
    "q huge int": ("q", [[10**400] * 44] * 6),
    "q ragged": ("q", [[0.0] * 44] * 5 + [[0.0] * 43]),
    "method number": ("method", 123),
    "method empty": ("method", ""),
    "ids strings": ("landmark_ids", ["0", "1", "2", "3", "4", "5"]),
    "ids negative": ("landmark_ids", [-1, 1, 2, 3, 4, 5]),
    "ids repeated": ("landmark_ids", [0, 0, 2, 3, 4, 5]),
    "actions zero length": ("actions", [[0.0, 0.0]] * 44),
    "actions triple": ("actions", [[1.0, 0.0, 0.0]] * 44),
    "actions empty": ("actions", []),
    "lba errors negative": ("lba_errors", {"2": -1}),
    "lba errors float": ("lba_errors", {"2": 1.5}),
    "lba errors unknown landmark": ("lba_errors", {"9": 1}),
    "lba key not canonical": ("lba_vectors", {"02": [0.4, -0.7]}),
    "lba key long digits": ("lba_vectors", {"9" * 5000: [0.4, -0.7]}),
    "lba vector nan": ("lba_vectors", {"2": [math.nan, 0.0]}),
    "lba vector short": ("lba_vectors", {"2": [0.4]}),
    "version bool": ("version", True),
    "unknown key": ("extra", 1),
    "not an object": (None, [1, 2]),
}


@pytest.mark.parametrize("case", list(BAD), ids=list(BAD))
def test_from_dict_refuses_every_field_of_the_wrong_type_or_range(case):
    key, value = BAD[case]
    data = value if key is None else {**_valid(), key: value}
    with pytest.raises(InvalidState) as exc:
        LearningState.from_dict(data)
    assert len(str(exc.value)) < 200 and "\n" not in str(exc.value)


def test_from_dict_takes_what_to_dict_writes_including_vdbe_rounding():
    data = _valid()
    data["epsilon"][0] = 1.0 + 1e-12  # VDBE's update can round a hair past 1
    back = LearningState.from_dict(data)
    assert back.lba_vectors == {2: (0.4, -0.7)} and back.lba_errors == {2: 1} and back.epoch == 1


def test_mutators_refuse_non_finite_values_and_change_nothing():
    state = LearningState.empty(ControllerParams(method="rla"))
    before = state.to_dict()
    for bad in (math.nan, math.inf, -math.inf, "1", None, True):
        with pytest.raises(InvalidUpdate):
            state.set_q(0, 0, bad)
        with pytest.raises(InvalidUpdate):
            state.set_epsilon(0, bad)
        with pytest.raises(InvalidUpdate):
            state.learn_vector(1, 0.0, bad)
    with pytest.raises(InvalidUpdate):
        state.set_epsilon(0, 1.5)
    with pytest.raises(InvalidUpdate):
        state.set_errors(1, -1)
    assert state.to_dict() == before and state.revision == 0


def test_a_nan_reward_is_refused_at_the_update_not_at_save_time():
    rla = Rla(ControllerParams(method="rla", rla=RlaParams(schedule="vdbe")))
    rng = np.random.default_rng(0)
    rla.choose(_sighting_frame(), 0.0, rng)
    before = rla.state.to_dict()
    with pytest.raises(InvalidUpdate):
        rla.finish(Outcome.REACHED, _sighting_frame(math.nan), math.nan, 1.0)
    assert rla.state.to_dict() == before


def test_every_change_bumps_the_state_revision_which_is_what_the_agent_saves_by():
    from kobot_agent.agent import Agent
    from kobot_agent.config import load_config

    agent = Agent(load_config(None, [("controller.method", "lba")]))
    state = agent.learning
    assert agent.unsaved  # never saved
    agent.mark_saved(state, state.revision)
    assert not agent.unsaved
    for change in (
        lambda: state.next_epoch(),
        lambda: state.set_q(0, 0, 1.0),
        lambda: state.set_epsilon(0, 0.5),
        lambda: state.learn_vector(3, 1.0, 2.0),
        lambda: state.set_errors(3, 2),
        lambda: state.forget_vector(3),
    ):
        revision = state.revision
        change()  # no method involved: the state itself says it changed
        assert state.revision == revision + 1 and agent.unsaved
        agent.mark_saved(state, state.revision)
    assert LearningState.from_dict(state.to_dict()) == state  # the revision is not part of the data
