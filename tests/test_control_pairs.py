"""The per-tick pair query and kinematics: ``models.closest_pairs`` gives the same pairs as
``robot_human_distance``, the batched gradient equals the models gradient, and a tick with
nobody near skips the jerk terms and the projection."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handover.control.joint_bounds import JerkBox, JointLimits
from handover.control.pipeline import FanucTick, HumanState, TickInput, TickOutput
from handover.control.relative_kinematics import PairKinematics, RelativeKinematics
from handover.control.safe_set import SafetyResult
from handover.control.sim import reaching_human
from handover.models import HumanCapsules, load_robot, robot_human_distance
from handover.models.distance import ClosestPairs, closest_pairs

ROBOTS = ("fanuc_lrmate200id7l", "kinova_gen3_7dof")


def _scene(robot, rng):
    q = robot.random_q(rng)
    hand = rng.uniform([-0.2, -0.6, 0.0], [0.8, 0.6, 0.8])
    segs, radii = reaching_human(hand, rng.normal(size=2).tolist() + [0.0])
    return q, HumanCapsules(tuple("abcde"), segs, radii)


@pytest.mark.parametrize("robot_id", ROBOTS)
def test_closest_pairs_equal_robot_human_distance(robot_id):
    robot = load_robot(robot_id)
    data = robot.make_data()
    rng = np.random.default_rng(7)
    out = ClosestPairs(6)
    for _ in range(60):
        q, human = _scene(robot, rng)
        data.update(q)
        ref = robot_human_distance(data, human, k=6)
        assert closest_pairs(data, human, out) == len(ref.pairs) == 6
        assert out.min_distance == pytest.approx(ref.min_distance, abs=1e-12)
        for i, w in enumerate(ref.pairs):
            assert (out.robot_capsule[i], out.human_capsule[i]) == (w.robot_capsule, w.human_capsule)
            assert out.distance[i] == pytest.approx(w.distance, abs=1e-12)
            assert np.allclose(out.p_robot[i], w.p_robot, atol=1e-12)
            assert np.allclose(out.p_human[i], w.p_human, atol=1e-12)
            assert np.allclose(out.normal[i], w.normal, atol=1e-12)


def test_closest_pairs_of_nobody_is_empty():
    robot = load_robot(ROBOTS[0])
    data = robot.make_data()
    out = ClosestPairs(6)
    empty = HumanCapsules((), np.zeros((0, 2, 3)), np.zeros(0))
    assert closest_pairs(data, empty, out) == 0 and out.min_distance == np.inf


@pytest.mark.parametrize("robot_id", ROBOTS)
def test_batched_gradient_and_velocity_equal_the_models_per_pair_values(robot_id):
    robot = load_robot(robot_id)
    data = robot.make_data()
    kin = RelativeKinematics(robot, with_jerk=False)
    rng = np.random.default_rng(11)
    pk = PairKinematics(6, robot.nq)
    zero = np.zeros((5, 2, 3))
    for _ in range(20):
        q, human = _scene(robot, rng)
        dq = rng.normal(size=robot.nq)
        data.update(q, dq)
        ref = robot_human_distance(data, human, k=6)
        kin.fill(ref, human.segments, human.radii, zero, zero, q, dq, np.zeros(robot.nq), pk)
        for i, w in enumerate(ref.pairs):
            assert np.allclose(pk.nJ[i], w.gradient, atol=1e-12)
            assert np.allclose(pk.v[i], data.point_velocity(w.robot_capsule, w.p_robot), atol=1e-12)
            assert np.allclose(pk.a[i], data.point_jdot_qdot(w.robot_capsule, w.p_robot), atol=1e-12)


@pytest.mark.parametrize("robot_id", ROBOTS)
def test_the_human_counts_only_where_it_closes_the_gap(robot_id):
    """A person moving away along the normal gains the arm no credit (the same v and a as
    a person standing still); toward the arm and sideways count in full; without
    ``approach_only`` the retreat counts too."""
    robot = load_robot(robot_id)
    data = robot.make_data()
    rng = np.random.default_rng(5)
    q, human = _scene(robot, rng)
    dq, ddq = rng.normal(size=robot.nq), rng.normal(size=robot.nq)
    data.update(q, dq)
    ref = robot_human_distance(data, human, k=1)
    n = ref.pairs[0].normal                              # human -> robot
    side = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)

    def rel(kin, v_h, a_h):
        pk = PairKinematics(1, robot.nq)
        vel, acc = np.zeros((5, 2, 3)), np.zeros((5, 2, 3))
        vel[:], acc[:] = v_h, a_h
        kin.fill(ref, human.segments, human.radii, vel, acc, q, dq, ddq, pk)
        return pk.v[0].copy(), pk.a[0].copy()

    guarded = RelativeKinematics(robot, with_jerk=True)
    exact = RelativeKinematics(robot, with_jerk=True, approach_only=False)
    v0, a0 = rel(guarded, 0.0, 0.0)
    v_away, a_away = rel(guarded, -0.8 * n, -5.0 * n)
    assert np.allclose(v_away, v0, atol=1e-12) and np.allclose(a_away, a0, atol=1e-12)
    v_in, a_in = rel(guarded, 0.8 * n, 5.0 * n)
    assert np.allclose(v_in, v0 - 0.8 * n, atol=1e-12)
    assert np.allclose(a_in, a0 - 5.0 * n, atol=1e-12)
    v_side, _ = rel(guarded, 0.8 * side - 0.5 * n, 0.0)     # sideways kept, retreat dropped
    assert np.allclose(v_side, v0 - 0.8 * side, atol=1e-12)
    v_exact, a_exact = rel(exact, -0.8 * n, -5.0 * n)
    assert np.allclose(v_exact, v0 + 0.8 * n, atol=1e-12)
    assert np.allclose(a_exact, a0 + 5.0 * n, atol=1e-12)


def _tick_state(robot, hand):
    segs, radii = reaching_human(hand, (-1.0, 0.0, 0.0))
    hs = HumanState(len(radii), radii)
    hs.segments[:] = segs
    inp, out = TickInput(robot.nq, hs), TickOutput(robot.nq)
    inp.q[:] = [-0.35, 0.3, -0.2, 0.0, -1.2, 0.0]
    inp.dq[0] = 1.0
    inp.goal[:] = [1.2, 0.3, -0.2, 0.0, -1.2, 0.0]
    return inp, out


def test_nobody_near_skips_the_jerk_terms_and_the_projection():
    robot = load_robot(ROBOTS[0])
    tick = FanucTick(robot)
    inp, out = _tick_state(robot, [3.5, 0.0, 0.55])          # 3 m away, standing still
    assert tick.step(inp, out) == SafetyResult.INACTIVE
    assert out.active == 0 and np.array_equal(out.u, out.u_ref)
    assert tick.pairs._pending is not None                   # the jerk drift was never needed
    inp, out = _tick_state(robot, [0.70, 0.0, 0.55])         # in the arm's path
    inp.human.velocity[:] = [-1.0, 0.0, 0.0]
    assert tick.step(inp, out) in (SafetyResult.PROJECTED, SafetyResult.SLACK)
    assert out.active > 0 and tick.pairs._pending is None


LIM = JointLimits(q_lower=[-1.0, -2.0, -0.5], q_upper=[1.0, 0.5, 0.5], v_max=[2.0, 5.0, 1.0],
                  a_max=[10.0, 13.0, 30.0], j_max=[50.0, 60.0, 300.0])


@settings(max_examples=200, deadline=None)
@given(i=st.integers(0, 2), v=st.floats(-1.5, 1.5), a=st.floats(-1.5, 1.5), u=st.floats(-1.0, 1.0))
def test_jerk_box_reach_bound_is_above_the_exact_peak(i, v, a, u):
    """The cheap bound that lets the box skip the exact peak must never be below it."""
    box = JerkBox(LIM, 0.008)
    A, J, V = LIM.a_max[i], LIM.j_max[i], LIM.v_max[i]
    assert box._reach(0.0, v * V, a * A, A, J) >= box._peak(0.0, v * V, a * A, u * J, A, J) - 1e-12
