"""The FANUC J2/J3 interaction limit (J3_fanuc = q3 - q2 >= -70 deg) inside the projection:
an evasion that crossed it now stays inside; after any projection the next coupled angle
and its braking peak stay inside, and a push held against the limit never crosses it."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from handover.control.integrator import integrate_jerk
from handover.control.jpc import BrakingProfile, JPCInput, JPCOutput, JPCResult, RuckigJPC
from handover.control.joint_bounds import JerkBox, JointLimits, peak_displacement
from handover.control.linear_limits import LinearJerkRows, LinearLimit, fanuc_j2_j3_limit
from handover.control.pipeline import FanucTick
from handover.control.qp import ProjectionResult, SafetyProjection
from handover.control.sim import run_sweep
from handover.errors import ConfigError
from handover.models import load_robot
from handover.models.fanuc_coupling import J3_FANUC_RANGE_RAD

ROBOT = "fanuc_lrmate200id7l"
DT = 0.008
LOWER, UPPER = J3_FANUC_RANGE_RAD


@pytest.fixture(scope="module")
def robot():
    return load_robot(ROBOT)


_LIM = JointLimits.from_robot(load_robot(ROBOT))
_ROWS = LinearJerkRows(_LIM, (fanuc_j2_j3_limit(),), DT)
_BOX = JerkBox(_LIM, DT)
_NONE = np.zeros((0, 6))


def _project(q, dq, ddq, u_ref):
    lo, hi, rlo, rhi, u = np.zeros(6), np.zeros(6), np.zeros(1), np.zeros(1), np.zeros(6)
    _BOX.compute(q, dq, ddq, lo, hi)
    _ROWS.compute(q, dq, ddq, lo, hi, rlo, rhi)
    qp = SafetyProjection(6, 0, fixed_rows=_ROWS.K)
    res = qp.solve(u_ref, _NONE, np.zeros(0), 0, lo, hi, u, rlo, rhi)
    return res, u


def _sweep(robot, linear):
    tick = FanucTick(robot, jpc=RuckigJPC(JointLimits.from_robot(robot), minimum_duration=2.0),
                     linear=linear)
    log = run_sweep(tick, ROBOT, "left", 1.0)
    return log, log.q[:, 2] - log.q[:, 1]


def test_a_person_pushing_the_arm_no_longer_drives_j3_past_its_limit(robot):
    """The closed-loop 'left' walk at 1 m/s: JSSA's evasion folds the forearm down; without
    the coupled row q3 - q2 reaches about -2.7 rad (the controller refuses past -1.22)."""
    _, unlimited = _sweep(robot, linear=())
    assert unlimited.min() < LOWER - 0.5
    log, coupled = _sweep(robot, linear=None)          # the robot's own: the J2/J3 limit
    assert coupled.min() >= LOWER - 1e-9
    assert log.worst_distance >= 0.05


_J = float(_ROWS.brake_jerk[0])             # the coupled brake's model (linear_limits.py)
_A = float(_ROWS.brake_acceleration[0])


def test_the_coupled_brake_counts_on_the_stronger_joint_against_the_weaker():
    assert _J == pytest.approx(_LIM.j_max[2] - _LIM.j_max[1])
    assert _A == pytest.approx(min(_LIM.a_max[1], _LIM.a_max[2]))


def test_a_combination_no_joint_can_brake_against_the_others_is_refused():
    equal = JointLimits(q_lower=_LIM.q_lower, q_upper=_LIM.q_upper, v_max=_LIM.v_max,
                        a_max=_LIM.a_max, j_max=np.full(6, 40.0))
    with pytest.raises(ConfigError, match="no joint of the combination can brake it"):
        LinearJerkRows(equal, (fanuc_j2_j3_limit(),), DT)


@settings(max_examples=80, deadline=None)
@given(q2=st.floats(0.0, 1.0), extra=st.floats(0.0, 0.05), v2=st.floats(-1.0, 1.0),
       v3=st.floats(-1.0, 1.0), a2=st.floats(-1.0, 1.0), a3=st.floats(-1.0, 1.0),
       push=st.floats(0.1, 1.0))
def test_after_projection_the_coupled_angle_and_its_braking_peak_stay_inside(q2, extra, v2, v3,
                                                                             a2, a3, push):
    """States just inside the viable set (the coupled braking peak ``extra`` above -70 deg,
    moving either way), a push toward the limit: the projected jerk's next coupled angle
    and its braking peak stay inside."""
    dq = np.array([0.0, v2 * _LIM.v_max[1], v3 * _LIM.v_max[2], 0.0, 0.0, 0.0]) * 0.5
    ddq = np.array([0.0, a2 * _LIM.a_max[1], a3 * _LIM.a_max[2], 0.0, 0.0, 0.0]) * 0.5
    room = 1e-3 + extra + peak_displacement(-(dq[2] - dq[1]), -(ddq[2] - ddq[1]), _A, _J)
    q = np.array([0.0, q2, q2 + LOWER + room, 0.0, -0.5, 0.0])
    lo, hi, rlo, rhi = np.zeros(6), np.zeros(6), np.zeros(1), np.zeros(1)
    _BOX.compute(q, dq, ddq, lo, hi)
    binding = _ROWS.compute(q, dq, ddq, lo, hi, rlo, rhi)
    # inside every joint's own viable box, and the coupled row cuts into it (not vacuous)
    assume((lo < hi).all() and _LIM.contains(q, dq, ddq) and binding)
    u_push = np.array([0.0, push, -push, 0.0, 0.0, 0.0]) * _LIM.j_max   # q3 - q2 down
    res, u = _project(q, dq, ddq, u_push)
    assert res in (ProjectionResult.UNCHANGED, ProjectionResult.PROJECTED)
    c, v, a, k = q[2] - q[1], dq[2] - dq[1], ddq[2] - ddq[1], u[2] - u[1]
    c1 = c + v * DT + a * DT ** 2 / 2 + k * DT ** 3 / 6
    v1, a1 = v + a * DT + k * DT ** 2 / 2, a + k * DT
    assert c1 >= LOWER
    assert c1 - peak_displacement(-v1, -a1, _A, _J) >= LOWER


@settings(max_examples=15, deadline=None)
@given(v2=st.floats(-1.0, 1.0), v3=st.floats(-1.0, 1.0), push=st.floats(0.3, 1.0))
def test_a_push_held_against_the_limit_never_crosses_it(v2, v3, push):
    """Closed loop: the projected jerk integrated for 1.2 s under a push toward -70 deg."""
    q = np.array([0.0, 0.3, 0.3 + LOWER + 0.4, 0.0, -0.5, 0.0])
    dq = np.array([0.0, v2 * _LIM.v_max[1], v3 * _LIM.v_max[2], 0.0, 0.0, 0.0]) * 0.3
    ddq = np.zeros(6)
    rlo, rhi, lo, hi = np.zeros(1), np.zeros(1), np.zeros(6), np.zeros(6)
    _BOX.compute(q, dq, ddq, lo, hi)
    _ROWS.compute(q, dq, ddq, lo, hi, rlo, rhi)
    assume(rlo[0] < _J - 1e-9)                 # a state the coupled brake can save
    u_push = np.array([0.0, push, -push, 0.0, 0.0, 0.0]) * _LIM.j_max
    for _ in range(150):
        res, u = _project(q, dq, ddq, u_push)
        assert res in (ProjectionResult.UNCHANGED, ProjectionResult.PROJECTED)
        q, dq, ddq = (q + dq * DT + ddq * DT ** 2 / 2 + u * DT ** 3 / 6,
                      dq + ddq * DT + u * DT ** 2 / 2, ddq + u * DT)
        assert q[2] - q[1] >= LOWER
        assert _LIM.contains(q, dq, ddq, tol=1e-6)


@settings(max_examples=60, deadline=None)
@given(v3=st.floats(-1.0, -0.85), a2=st.floats(0.0, 0.4), push=st.floats(0.0, 1.0),
       extra=st.floats(0.0, 0.05))
def test_a_joint_its_own_box_holds_does_not_take_the_coupled_brake_away(v3, a2, push, extra):
    """q2 on its velocity boundary and still accelerating: its own box pins its jerk at +j_max2
    to take the acceleration off, the wrong way for q3 - q2, which only q3 can brake then.
    Both joints far from their own position limits (q3 has 2.5 rad to go), so every joint
    can save itself; from any such state the coupled model can save, 1.6 s under a push
    toward -70 deg stays inside. With J_c = min(j_max2, j_max3) the lean-in scenario
    crossed by 2 mrad (a refused command, MOTN-603), and so do some of these starts."""
    a = -a2 * _LIM.a_max[1]           # on q2's own velocity boundary: its box must brake
    v2 = -0.9999 * (_LIM.v_max[1] - a * a / (2.0 * _LIM.j_max[1]))
    dq = np.array([0.0, v2, v3 * 0.999 * _LIM.v_max[2], 0.0, 0.0, 0.0])
    ddq = np.array([0.0, a, 0.0, 0.0, 0.0, 0.0])
    room = 1e-3 + extra + peak_displacement(-(dq[2] - dq[1]), -(ddq[2] - ddq[1]), _A, _J)
    q = np.array([0.0, 2.3, 2.3 + LOWER + room, 0.0, -0.5, 0.0])
    assert _LIM.contains(q, dq, ddq)
    u_push = np.array([0.0, push, -push, 0.0, 0.0, 0.0]) * _LIM.j_max
    for _ in range(200):
        _, u = _project(q, dq, ddq, u_push)
        q, dq, ddq = (q + dq * DT + ddq * DT ** 2 / 2 + u * DT ** 3 / 6,
                      dq + ddq * DT + u * DT ** 2 / 2, ddq + u * DT)
        assert q[2] - q[1] >= LOWER
        assert _LIM.contains(q, dq, ddq, tol=1e-6)


def _nominal_motion(linear, q0, goal):
    jpc, inp, out = RuckigJPC(_LIM, linear=linear), JPCInput(6), JPCOutput(6)
    inp.q[:] = q0
    inp.goal[:] = goal
    coupled, results = [], set()
    for _ in range(300):
        results.add(jpc.step(inp, out))
        inp.set_state(out.q, out.dq, out.ddq)
        coupled.append(out.q[2] - out.q[1])
    return np.array(coupled), inp.q, results


def test_the_jpc_keeps_a_nominal_motion_between_two_goals_inside_the_limit():
    """Both goals at q3 - q2 = -1.2 rad; ruckig's time-synchronised profiles differ per
    joint, so unfiltered q3 - q2 dips to about -1.33 rad on the way. With the row the JPC
    projects its own jerk and still arrives."""
    q0 = np.array([0.0, 0.0, -1.2, 0.0, -1.0, 0.0])
    goal = np.array([0.0, 2.0, 0.8, 0.0, -1.0, 0.0])
    free, _, _ = _nominal_motion((), q0, goal)
    assert free.min() < LOWER - 0.05
    kept, q_end, results = _nominal_motion((fanuc_j2_j3_limit(),), q0, goal)
    assert kept.min() >= LOWER
    assert np.abs(q_end - goal).max() < 1e-6 and JPCResult.FINISHED in results
    outside = goal.copy()
    outside[2] = outside[1] + LOWER - 0.01
    _, q_held, results = _nominal_motion((fanuc_j2_j3_limit(),), q0, outside)
    assert results == {JPCResult.ERROR_GOAL_OUTSIDE_LIMITS}
    assert q_held[2] - q_held[1] >= LOWER


def _stop(linear):
    """Both joints up at 4 rad/s with q3 - q2 = -1.0 rad and not changing: each joint's own
    stop takes q2 (11 rad/s^2) farther than q3 (18 rad/s^2), so q3 - q2 falls."""
    brake = BrakingProfile(_LIM, DT, linear=linear)
    q = np.array([0.0, 0.0, -1.0, 0.0, -0.5, 0.0])
    dq = np.array([0.0, 4.0, 4.0, 0.0, 0.0, 0.0])
    ddq, u, coupled = np.zeros(6), np.zeros(6), []
    for _ in range(250):
        brake.step(q, dq, ddq, u)
        integrate_jerk(q, dq, ddq, u, DT, q, dq, ddq)
        coupled.append(q[2] - q[1])
    return np.array(coupled), dq


def test_the_protective_stop_keeps_the_limit_that_each_joint_s_own_stop_crosses():
    free, _ = _stop(())
    assert free.min() < LOWER
    kept, dq = _stop((fanuc_j2_j3_limit(),))
    assert kept.min() >= LOWER
    assert np.abs(dq).max() < 1e-6        # and it still comes to rest


def test_a_linear_limit_refuses_a_bad_definition():
    with pytest.raises(ConfigError, match="not all zero"):
        LinearLimit(np.zeros(6), -1.0, 1.0)
    with pytest.raises(ConfigError, match="below upper"):
        LinearLimit(np.ones(6), 1.0, -1.0)
    with pytest.raises(ConfigError, match="6 joints"):
        LinearJerkRows(_LIM, (LinearLimit(np.ones(7), -1.0, 1.0),), DT)
