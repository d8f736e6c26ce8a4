"""Closed loop, Kinova Gen3: PD + SSA at 30 Hz keep a walking person outside the margin;
without SSA the same runs collide."""

import numpy as np
import pytest

from handover.control.joint_bounds import JointLimits
from handover.control.pipeline import KinovaTick
from handover.control.safe_set import SafetyResult
from handover.control.sim import APPROACH_DIRECTIONS, run_sweep
from handover.control.ssa import SSAParams
from handover.models import load_robot

ROBOT = "kinova_gen3_7dof"
SPEEDS = (0.5, 1.0, 1.6)


@pytest.fixture(scope="module")
def robot():
    return load_robot(ROBOT)


@pytest.mark.parametrize("speed", SPEEDS)
def test_ssa_keeps_the_margin(robot, speed):
    lim = JointLimits.from_robot(robot)
    worst = []
    for direction in APPROACH_DIRECTIONS:
        log = run_sweep(KinovaTick(robot), ROBOT, direction, speed)
        assert (np.abs(log.u) <= lim.a_max + 1e-9).all()
        speeds = np.diff(log.q, axis=0) / (log.t[1] - log.t[0])
        assert (np.abs(speeds) <= lim.v_max + 1e-6).all()
        assert log.count(SafetyResult.PROTECTIVE_STOP) == 0
        worst.append(log.worst_distance)
    assert min(worst) >= SSAParams().margin, f"{speed} m/s: worst distances {worst}"


@pytest.mark.parametrize("speed", SPEEDS)
def test_without_ssa_the_same_runs_collide(robot, speed):
    for direction in APPROACH_DIRECTIONS:
        log = run_sweep(KinovaTick(robot, safety=False), ROBOT, direction, speed)
        assert log.worst_distance < 0.0, (direction, log.worst_distance)
