"""Kinova PD tracking: reaches the goal within 1e-4 rad inside the Gen3's speed and
acceleration bounds; wrapped error on continuous joints; refused goals come to rest."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handover.control.joint_bounds import JointLimits
from handover.control.pd import KINOVA_CYCLE_S, PDInput, PDOutput, PDResult, PDTracker
from handover.models import load_robot


@pytest.fixture(scope="module")
def gen3():
    return load_robot("kinova_gen3_7dof")


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_rest_to_rest_within_bounds(gen3, seed):
    rng = np.random.default_rng(seed)
    lim = JointLimits.from_robot(gen3)
    pd = PDTracker(lim, continuous=gen3.continuous)
    inp, out = PDInput(7), PDOutput(7)
    inp.q[:] = gen3.random_q(rng) * 0.5
    inp.goal[:] = gen3.random_q(rng) * 0.5
    result = PDResult.WORKING
    for _ in range(int(40 / KINOVA_CYCLE_S)):
        result = pd.step(inp, out)
        assert (np.abs(out.accel) <= lim.a_max + 1e-12).all()
        assert (np.abs(out.dq) <= lim.v_max + 1e-9).all()
        inp.q[:] = out.q
        inp.dq[:] = out.dq
        if result == PDResult.FINISHED:
            break
    assert result == PDResult.FINISHED
    err = (inp.goal - inp.q + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(err).max() <= 1e-4


def test_continuous_joint_takes_the_short_way(gen3):
    lim = JointLimits.from_robot(gen3)
    pd = PDTracker(lim, continuous=gen3.continuous)
    inp, out = PDInput(7), PDOutput(7)
    inp.q[0] = 3.0
    inp.goal[0] = -3.0           # 0.28 rad away across +-pi
    pd.step(inp, out)
    assert out.accel[0] > 0


def test_goal_outside_limits_comes_to_rest(gen3):
    lim = JointLimits.from_robot(gen3)
    pd = PDTracker(lim, continuous=gen3.continuous)
    inp, out = PDInput(7), PDOutput(7)
    inp.dq[1] = 0.5
    inp.goal[1] = 3.0            # joint_2 is limited to +-2.24
    assert pd.step(inp, out) == PDResult.ERROR_GOAL_OUTSIDE_LIMITS
    assert out.accel[1] < 0
