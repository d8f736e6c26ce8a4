"""Closed loop, FANUC: JPC + JSSA keep a walking person outside the margin; without JSSA
the same runs collide. Humans at 0.5, 1.0 and 1.6 m/s (ISO 13855 walking speed), four
walking directions, 30 Hz perception, the arm sweeping through the person's reach."""

import numpy as np
import pytest

from handover.control.jpc import RuckigJPC
from handover.control.joint_bounds import JointLimits
from handover.control.jssa import JSSAParams
from handover.control.pipeline import FanucTick
from handover.control.safe_set import SafetyResult
from handover.control.sim import APPROACH_DIRECTIONS, run_sweep
from handover.models import load_robot
from handover.models.fanuc_coupling import J3_FANUC_RANGE_RAD

ROBOT = "fanuc_lrmate200id7l"
SPEEDS = (0.5, 1.0, 1.6)


@pytest.fixture(scope="module")
def robot():
    return load_robot(ROBOT)


def _tick(robot, safety=True, params=None):
    limits = JointLimits.from_robot(robot)
    # the handover motion: a 2.4 rad sweep in 2 s (TCP ~1 m/s), not the arm's top speed
    return FanucTick(robot, jpc=RuckigJPC(limits, minimum_duration=2.0), safety=safety, params=params)


def _check_bounds(robot, log):
    lim = JointLimits.from_robot(robot)
    assert (np.abs(log.u) <= lim.j_max + 1e-6).all()
    assert (log.q >= lim.q_lower - 1e-9).all() and (log.q <= lim.q_upper + 1e-9).all()
    coupled = log.q[:, 2] - log.q[:, 1]          # the controller's J3 (J2/J3 interaction limit)
    assert (coupled >= J3_FANUC_RANGE_RAD[0]).all() and (coupled <= J3_FANUC_RANGE_RAD[1]).all()


@pytest.mark.parametrize("speed", SPEEDS)
def test_jssa_keeps_the_margin(robot, speed):
    margin = JSSAParams().margin
    worst = []
    for direction in APPROACH_DIRECTIONS:
        log = run_sweep(_tick(robot), ROBOT, direction, speed)
        _check_bounds(robot, log)
        assert log.count(SafetyResult.PROTECTIVE_STOP) == 0
        worst.append(log.worst_distance)
    assert min(worst) >= margin, f"{speed} m/s: worst distances {worst}"


@pytest.mark.parametrize("speed", SPEEDS)
def test_without_jssa_the_same_runs_collide(robot, speed):
    for direction in APPROACH_DIRECTIONS:
        log = run_sweep(_tick(robot, safety=False), ROBOT, direction, speed)
        assert log.worst_distance < 0.0, (direction, log.worst_distance)
        # and the arm did sweep to its goal (nothing else stopped it)
        assert abs(log.final_q[0] - 1.2) < 1e-3


def test_lab_parameters_do_not_keep_the_margin(robot):
    """k1 = 0.1, k2 = 0.001 (CMU SMC): the jerk has too little say in phi' (docs/control.md)."""
    log = run_sweep(_tick(robot, params=JSSAParams.lab()), ROBOT, "left", 1.6)
    assert log.worst_distance < JSSAParams().margin
