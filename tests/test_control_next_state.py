"""The state the FANUC is sent (``kernels.next_state``): ruckig's own sample while the
filter keeps its jerk, the exact constant-jerk step otherwise, and never a sample that
no jerk-limited step could reach."""

import numpy as np

from handover.control.jpc import JPCInput, JPCOutput, RuckigJPC
from handover.control.joint_bounds import JointLimits
from handover.control.kernels import integrate_jerk, next_state
from handover.models import load_robot

DT = 0.008
ROBOT = load_robot("fanuc_lrmate200id7l")
LIMITS = JointLimits.from_robot(ROBOT)


def _step(u, plan, state, j_max=LIMITS.j_max):
    out = [np.zeros(6) for _ in range(3)]
    code = next_state(u, plan[3], plan[0], plan[1], plan[2], *state, j_max, DT, *out)
    return code, out


def test_every_sample_of_a_ruckig_motion_is_sent_as_it_is():
    jpc = RuckigJPC(LIMITS, DT)
    jin, jout = JPCInput(6), JPCOutput(6)
    q, dq, ddq = np.zeros(6), np.zeros(6), np.zeros(6)
    goal = np.array([0.8, -0.4, 0.3, 1.0, -0.6, 2.0])
    for _ in range(400):
        jin.set_state(q, dq, ddq)
        jin.goal[:] = goal
        jpc.step(jin, jout)
        code, (q, dq, ddq) = _step(jout.jerk, (jout.q, jout.dq, jout.ddq, jout.jerk), (q, dq, ddq))
        assert code == 0
        assert np.array_equal(q, jout.q) and np.array_equal(dq, jout.dq)
    assert np.allclose(q, goal, atol=1e-9)


def test_a_jerk_the_filter_changed_is_integrated_exactly():
    state = (np.zeros(6), np.full(6, 0.1), np.zeros(6))
    plan = (np.ones(6), np.ones(6), np.ones(6), np.full(6, 5.0))
    u = np.full(6, -3.0)
    code, out = _step(u, plan, state)
    expected = [np.zeros(6) for _ in range(3)]
    integrate_jerk(*state, u, DT, *expected)
    assert code == 1 and all(np.array_equal(a, b) for a, b in zip(out, expected))


def test_a_sample_no_jerk_limited_step_reaches_is_replaced_by_the_exact_step():
    """J1 as a demo run's step trace showed it: the velocity fell twice as far as the
    unchanged acceleration allows, and the controller refused the command."""
    q, dq, ddq = np.zeros(6), np.zeros(6), np.zeros(6)
    q[0], dq[0], ddq[0] = -0.533482892, 0.01720, -0.8601
    plan_q, plan_dq, plan_ddq = q.copy(), dq.copy(), ddq.copy()
    plan_q[0], plan_dq[0] = -0.533317752, 0.00344
    u_plan = (plan_ddq - ddq) / DT
    code, (q1, dq1, ddq1) = _step(u_plan, (plan_q, plan_dq, plan_ddq, u_plan), (q, dq, ddq))
    assert code == 2
    assert dq1[0] == 0.01720 - 0.8601 * DT and ddq1[0] == -0.8601
    assert abs(q1[0] - (q[0] + 0.01720 * DT - 0.8601 * DT * DT / 2)) < 1e-15


def _piecewise(state, jerks, durations):
    """(q, dq, ddq) after holding each jerk for its duration (exact)."""
    q, dq, ddq = (x.copy() for x in state)
    for u, t in zip(jerks, durations):
        integrate_jerk(q, dq, ddq, np.full(6, u), t, q, dq, ddq)
    return q, dq, ddq


def test_the_farthest_reach_of_a_jerk_limited_cycle_is_still_taken():
    """The position bound's worst case: -J for 0.42 of the cycle, then +J, misses the
    constant-jerk step by 2/(9 sqrt 3) J dt^3; a sample there is sent, one 20 % past it
    is not."""
    J = LIMITS.j_max[0]
    state = (np.zeros(6), np.full(6, 0.2), np.zeros(6))
    best, plan = 0.0, None
    for tau in np.linspace(0.0, DT, 401):
        q, dq, ddq = _piecewise(state, (-J, J), (tau, DT - tau))
        u = (ddq - state[2]) / DT
        q_exact = _piecewise(state, (u[0],), (DT,))[0]
        assert _step(u, (q, dq, ddq, u), state, np.full(6, J))[0] == 0
        if abs(q[0] - q_exact[0]) > best:
            best, plan = abs(q[0] - q_exact[0]), (q, dq, ddq, u, q_exact)
    assert best > 0.99 * 2 / (9 * np.sqrt(3)) * J * DT**3
    q, dq, ddq, u, q_exact = plan
    off = q_exact + 1.2 * (q - q_exact)
    assert _step(u, (off, dq, ddq, u), state, np.full(6, J))[0] == 2
