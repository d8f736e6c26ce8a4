"""The clearance of recorded states to the simulated person's true pose.

A person is placed with the right hand tip on the tool of a FANUC at a fixed pose: every
pair counts outside contact mode (a breach), the tool/hand pair is left out while the
goal names the hand as a contact part (clear), and the true pose is interpolated between
frames to each state's time.
"""

from __future__ import annotations

import numpy as np

from handover.models import load_robot
from handover.record.clearance import true_clearance
from handover.record.profile import RunRecording
from handover.task.scenario import parse_scenario
from handover.task.sim_human import SimulatedPerson
from handover.task.skeleton import keypoint_names

ROBOT = "fanuc_lrmate200id7l"
Q = [0.0, 0.3, -0.3, 0.0, -0.9, 0.0]
MARGIN = 0.05
_SCENARIO = """
robot = "fanuc_lrmate200id7l"
sensor = "kinect_v2"
[person]
position = [1.2, 0.0]
facing = [0.0, 0.0]
[[timeline]]
action = "stand"
duration_s = 5.0
"""


def _person_with_hand_at_tool() -> np.ndarray:
    """(K, 3) true keypoints of a standing person moved so the right hand tip is on the
    tool point at ``Q``."""
    person = SimulatedPerson(parse_scenario(_SCENARIO))
    keypoints, _ = person.truth(1.0)
    robot = load_robot(ROBOT)
    data = robot.make_data()
    data.update(np.array(Q))
    tip = keypoints[keypoint_names("kinect_v2").index("HandTipRight")]
    return keypoints + (data.frame_position(robot.ee_frame) - tip)


def _truth(t: float, keypoints: np.ndarray) -> dict:
    k = len(keypoints)
    return {"t_capture": t, "layout": "kinect_v2", "keypoints": keypoints.tolist(),
            "confidence": [1.0] * k, "std": [[0.0] * 3] * k}


def _run(states, truths, contact_parts=("hand_right", "forearm_right")) -> RunRecording:
    goals = [{"goal_id": 1, "q": Q, "contact_parts": list(contact_parts)}]
    return RunRecording("fanuc", states, goals, [], [], [], [], truths)


def _state(t: float, contact: bool) -> dict:
    return {"t": t, "q": Q, "goal_id": 1, "contact": contact}


def test_the_tool_at_the_hand_is_a_breach_outside_contact_mode_only():
    kp = _person_with_hand_at_tool()
    truths = [_truth(0.0, kp), _truth(0.1, kp)]
    outside = true_clearance(_run([_state(0.02, False), _state(0.05, False)], truths), ROBOT)
    assert outside.full.max() < 0.0 and (outside.guarded == outside.full).all()
    summary = outside.summary(MARGIN)
    assert summary["breached"] and summary["time_below_margin_s"] > 0.0
    inside = true_clearance(_run([_state(0.02, True), _state(0.05, True)], truths), ROBOT)
    assert inside.full.max() < 0.0              # the tool is still in the hand ...
    assert inside.guarded.min() > inside.full.max()   # ... but that pair is not guarded
    assert inside.contact.all()


def test_no_contact_parts_in_the_goal_guards_every_pair_even_in_contact_mode():
    kp = _person_with_hand_at_tool()
    run = _run([_state(0.05, True)], [_truth(0.0, kp), _truth(0.1, kp)], contact_parts=())
    clearance = true_clearance(run, ROBOT)
    assert clearance.guarded[0] == clearance.full[0] < 0.0


def test_the_true_pose_is_interpolated_to_the_state_time():
    kp = _person_with_hand_at_tool()
    away = kp + [1.0, 0.0, 0.0]                # a metre further from the robot
    truths = [_truth(0.0, kp + [0.5, 0, 0]), _truth(0.05, away)]
    mid = true_clearance(_run([_state(0.025, False)], truths), ROBOT)
    start = true_clearance(_run([_state(0.0, False)], truths), ROBOT)
    end = true_clearance(_run([_state(0.05, False)], truths), ROBOT)
    assert start.full[0] < mid.full[0] < end.full[0]


def test_states_far_from_any_true_pose_are_not_judged_and_no_truth_is_none():
    kp = _person_with_hand_at_tool()
    clearance = true_clearance(_run([_state(5.0, False), _state(0.01, False)],
                                    [_truth(0.0, kp)]), ROBOT)
    assert len(clearance.t) == 1 and clearance.t[0] == 0.01
    assert true_clearance(_run([_state(0.0, False)], []), ROBOT) is None


def test_a_dip_is_the_robots_only_where_its_own_step_closed_the_gap():
    """The person walking into a robot at rest breaches the margin without the robot's
    motion; the robot stepping toward a person standing still breaches it with it."""
    kp = _person_with_hand_at_tool() + [0.04, 0.0, 0.0]     # the hand 4 cm off the tool
    walking_in = [_truth(0.0, kp + [0.2, 0.0, 0.0]), _truth(0.2, kp)]
    at_rest = [_state(t, False) for t in (0.0, 0.05, 0.1, 0.15, 0.2)]
    person_did = true_clearance(_run(at_rest, walking_in), ROBOT)
    assert person_did.summary(MARGIN)["breached"]
    assert not person_did.robot_closing.any()
    assert not person_did.summary(MARGIN)["breached_by_robot_motion"]

    aside = list(Q)
    aside[0] += 0.6                                # the base turned: the tool swung aside
    still = [_truth(0.0, kp), _truth(0.15, kp), _truth(0.3, kp)]
    stepping_in = [{"t": 0.0, "q": aside, "goal_id": 1, "contact": False},
                   {"t": 0.1, "q": Q, "goal_id": 1, "contact": False},
                   {"t": 0.2, "q": Q, "goal_id": 1, "contact": False}]
    robot_did = true_clearance(_run(stepping_in, still), ROBOT)
    assert robot_did.guarded[0] > MARGIN > robot_did.guarded[1]
    assert robot_did.robot_closing.tolist() == [False, True, False]
    summary = robot_did.summary(MARGIN)
    assert summary["breached_by_robot_motion"] and summary["time_below_margin_robot_closing_s"] > 0

