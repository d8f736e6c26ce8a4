"""f(): Algorithm 1 (fast solver and the lab procedure), and experiment E2 (two people)."""

from pathlib import Path

import numpy as np
import pytest

from handover.bench.adapt import HOME, random_person
from handover.errors import NoSolutionFound, ValidationError
from handover.models import human_from_keypoints, load_robot
from handover.task.lighting import adapt_goal
from handover.task.scenario import load_scenario
from handover.task.sim_human import SimulatedPerson
from handover.task.skeleton import StdTracker
from handover.task.user_adaptation import (AdaptParams, adapt, build_adaptation,
                                           solve_adaptation, solve_lab_procedure)

SCENARIOS = Path(__file__).parent / "scenarios"
MARGIN = 0.05   # the lab's safety margin (algorithms.md section 1)


def _perceived(name: str):
    """Robot, person capsules and g()'s goal from the scenario's last tracked frame."""
    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    person = SimulatedPerson(scenario)
    tracker = StdTracker(person.layout)
    for frame in person.frames():
        tracked = tracker.update(frame)
    human = human_from_keypoints(person.layout, tracked.keypoint_dict(min_confidence=0.3))
    robot = load_robot(scenario.robot)
    return robot, human, adapt_goal(tracked).position


@pytest.fixture(scope="module")
def e2():
    out = {}
    for name in ("e2_fanuc_close", "e2_fanuc_far"):
        robot, human, goal = _perceived(name)
        out[name] = (robot, human, goal, adapt(robot, human, goal, q0=HOME[robot.id]))
    return out


def _tcp(robot, q):
    data = robot.make_data()
    data.update(q)
    return data.frame_position(robot.ee_frame)


def test_e2_close_person_plain_ik_too_close_adapted_not(e2):
    robot, human, goal, res = e2["e2_fanuc_close"]
    assert res.d_nominal < MARGIN <= res.d_adapted
    assert np.linalg.norm(_tcp(robot, res.q_adapted) - goal) < 1e-3
    assert np.linalg.norm(_tcp(robot, res.q_adapted) - _tcp(robot, res.q_nominal)) < 1e-3
    robot.check_q(res.q_adapted)
    assert np.linalg.norm(res.q_adapted - res.q_nominal) > 0.1   # the links did move


def test_e2_far_person_distance_still_grows(e2):
    robot, human, goal, res = e2["e2_fanuc_far"]
    assert res.d_nominal > MARGIN                     # plain IK is already safe
    assert res.d_adapted > res.d_nominal + 0.01       # and still moves away
    assert res.position_error_m < 1e-3
    robot.check_q(res.q_adapted)


def test_objective_improves_and_diagnostics_are_consistent(e2):
    for robot, human, goal, res in e2.values():
        assert res.v_adapted <= res.v_nominal
        lam = AdaptParams().lambda_w
        assert res.v_adapted == pytest.approx(-res.d_adapted + lam * res.orientation_error_rad)
        assert res.iterations >= 1 and res.evaluations > res.iterations
        assert res.solve_s == pytest.approx(res.ik_s + res.search_s)
        js = res.to_json()
        for key in ("q_nominal", "q_adapted", "d_nominal", "d_adapted", "position_error_m",
                    "solve_ms"):
            assert key in js


def test_lab_procedure_keeps_the_position_and_never_loses_distance(e2):
    robot, human, goal, _ = e2["e2_fanuc_close"]
    problem = build_adaptation(robot, human, goal, q0=HOME[robot.id])
    lab = solve_lab_procedure(problem)
    assert lab.evaluations <= 2 * AdaptParams().lab_iterations + 1
    assert lab.v_adapted <= lab.v_nominal
    assert lab.position_error_m < 1e-4
    robot.check_q(lab.q_adapted)


@pytest.mark.parametrize("robot_id", ["fanuc_lrmate200id7l", "kinova_gen3_7dof"])
def test_fast_solver_against_the_lab_procedure(robot_id):
    """Same random people for both: the fast solver keeps the TCP, stays in the limits,
    and does not lose distance against the lab procedure overall (bench: per case)."""
    robot = load_robot(robot_id)
    rng = np.random.default_rng(3)
    diffs = []
    while len(diffs) < 12:
        layout, keypoints, goal = random_person(robot_id, rng)
        try:
            problem = build_adaptation(robot, human_from_keypoints(layout, keypoints), goal,
                                       q0=HOME[robot_id])
        except NoSolutionFound:
            continue
        fast, lab = solve_adaptation(problem), solve_lab_procedure(problem)
        assert fast.position_error_m < 1e-4 and fast.d_adapted >= fast.d_nominal
        robot.check_q(fast.q_adapted)
        diffs.append(fast.d_adapted - lab.d_adapted)
    assert np.mean(diffs) >= 0.0
    assert np.mean(np.array(diffs) >= -1e-3) >= 0.9


def test_gradient_matches_finite_differences(e2):
    robot, human, goal, res = e2["e2_fanuc_far"]
    problem = build_adaptation(robot, human, goal, q0=HOME[robot.id],
                               params=AdaptParams(pairs=1, lambda_w=0.0))
    q = res.q_adapted + 0.01          # off the optimum, smooth there
    problem.data.update(q)
    base = problem.evaluate(q)
    grad = problem.gradient()
    h = 1e-6
    for i in range(robot.nq):
        dq = np.zeros(robot.nq)
        dq[i] = h
        problem.data.update(q + dq)
        fd = (problem.evaluate(q + dq).v - base.v) / h
        assert grad[i] == pytest.approx(fd, abs=1e-4)


def test_icop_projects_onto_the_goal_and_respects_limits():
    robot = load_robot("kinova_gen3_7dof")
    human = human_from_keypoints("kinect_v2", {"Neck": [1.2, 0, 0.6], "SpineBase": [1.2, 0, 0.0]})
    problem = build_adaptation(robot, human, [0.5, -0.1, 0.3], q0=HOME[robot.id])
    rng = np.random.default_rng(0)
    for _ in range(20):
        q, residual = problem.project(problem.q_nominal + rng.normal(0, 0.1, robot.nq))
        assert residual < 1e-5
        assert problem.within_limits(q)


def test_unreachable_goal_and_bad_input():
    robot = load_robot("fanuc_lrmate200id7l")
    human = human_from_keypoints("kinect_v2", {"Neck": [1.2, 0, 0.6], "SpineBase": [1.2, 0, 0.0]})
    with pytest.raises(NoSolutionFound):
        adapt(robot, human, [3.0, 0.0, 0.0])
    with pytest.raises(ValidationError, match="goal"):
        adapt(robot, human, [0.5, 0.0])
    with pytest.raises(ValidationError, match="method"):
        adapt(robot, human, [0.5, 0.0, 0.3], method="magic")
    with pytest.raises(ValidationError, match="lambda_w"):
        AdaptParams(lambda_w=-1.0)


def test_nobody_to_keep_away_from_gives_the_nominal_goal():
    robot = load_robot("fanuc_lrmate200id7l")
    nobody = human_from_keypoints("kinect_v2", {})
    assert len(nobody) == 0
    for method in ("fast", "lab"):
        res = adapt(robot, nobody, [0.5, -0.2, 0.25], q0=HOME[robot.id],
                    method=method)
        assert res.stop_reason == "no_person"
        np.testing.assert_array_equal(res.q_adapted, res.q_nominal)
