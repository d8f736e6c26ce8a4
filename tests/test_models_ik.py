"""IK: round trips over random reachable poses, joint limits, clear failure."""

import numpy as np
import pytest

from handover.errors import NoSolutionFound, ValidationError
from handover.models import ROBOT_IDS, load_robot, solve_ik


@pytest.mark.parametrize("robot_id", ROBOT_IDS)
@pytest.mark.parametrize("with_orientation", [False, True], ids=["position", "pose"])
def test_ik_round_trips_over_random_reachable_poses(robot_id, with_orientation):
    robot = load_robot(robot_id)
    data = robot.make_data()
    rng = np.random.default_rng(21 + with_orientation)
    for _ in range(12):
        data.update(robot.random_q(rng))                      # a reachable pose
        R, p = data.frame_pose(robot.ee_frame)
        res = solve_ik(robot, p, orientation=R if with_orientation else None, restarts=16, rng=rng)
        robot.check_q(res.q)                                   # inside the limits
        data.update(res.q)
        R2, p2 = data.frame_pose(robot.ee_frame)
        assert np.linalg.norm(p2 - p) <= 1e-4 and res.position_error <= 1e-4
        if with_orientation:
            assert np.arccos(np.clip((np.trace(R2.T @ R) - 1) / 2, -1, 1)) <= 1e-3
        else:
            assert res.orientation_error == 0.0


def test_ik_on_another_frame_from_a_nearby_start_converges_quickly():
    robot = load_robot(ROBOT_IDS[0])
    data = robot.make_data()
    q = np.array([0.2, 0.3, -0.1, 0.4, -0.6, 0.1])
    data.update(q)
    target = data.frame_position("flange")
    res = solve_ik(robot, target, frame="flange", q0=q + 0.05, restarts=0)
    assert res.iterations <= 10 and res.position_error <= 1e-4


def test_unreachable_target_raises_with_the_best_residual():
    robot = load_robot(ROBOT_IDS[0])
    with pytest.raises(NoSolutionFound) as info:
        solve_ik(robot, [2.0, 0.0, 0.5], restarts=2)
    err = info.value
    # 2 m from the base is ~1 m beyond the reach (0.91 m wrist + 0.31 m flange/tool)
    assert 0.6 < err.residual < 1.2
    robot.check_q(err.q_best)
    assert "no IK solution" in str(err) and "best residual" in str(err)


def test_bad_targets_are_validation_errors():
    robot = load_robot(ROBOT_IDS[1])
    with pytest.raises(ValidationError):
        solve_ik(robot, [0.3, np.nan, 0.5])
    with pytest.raises(ValidationError):
        solve_ik(robot, [0.3, 0.2, 0.5], orientation=np.eye(2))
    with pytest.raises(ValidationError):
        solve_ik(robot, [0.3, 0.2, 0.5], q0=np.zeros(6))
