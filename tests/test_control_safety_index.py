"""Distance derivatives against finite differences, and the JSSA/SSA filters' contract:
u = u_ref when every phi < 0, L u <= S and the box after projection, protective stop on
bad input, and the relative kinematics of a real arm against finite differences."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handover.control.joint_bounds import JointLimits
from handover.control.jssa import JSSA, JSSAParams
from handover.control.relative_kinematics import PairKinematics, RelativeKinematics
from handover.control.safe_set import SafetyInput, SafetyOutput, SafetyResult
from handover.control.safety_index import (distance_derivatives, jssa_constraint_terms, jssa_index,
                                           ssa_constraint_terms, ssa_index)
from handover.control.sim import reaching_human
from handover.control.ssa import SSA, SSAParams
from handover.models import HumanCapsules, load_robot, robot_human_distance

SETTINGS = settings(max_examples=50, deadline=None)
N = 6


def _trajectory(c):
    """Relative position p(t) = c0 + c1 t + c2 t^2/2 + c3 t^3/6 + c4 t^4/24 and derivatives."""
    def at(t):
        p = c[0] + c[1] * t + c[2] * t**2 / 2 + c[3] * t**3 / 6 + c[4] * t**4 / 24
        v = c[1] + c[2] * t + c[3] * t**2 / 2 + c[4] * t**3 / 6
        a = c[2] + c[3] * t + c[4] * t**2 / 2
        j = c[3] + c[4] * t
        return p, v, a, j
    return at


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1))
def test_distance_derivatives_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    c = rng.normal(size=(5, 3))
    c[0] = rng.normal(size=3)
    c[0] *= rng.uniform(0.3, 2.0) / np.linalg.norm(c[0])      # rho well away from 0
    at = _trajectory(c)
    r = np.array([0.15])

    def dist(t):
        p, v, a, j = at(t)
        return distance_derivatives(p[None], v[None], a[None], j[None], r)

    h = 1e-4
    d, d1, d2, d3, _, _ = dist(0.0)
    m, p_ = dist(-h), dist(h)
    assert d1[0] == pytest.approx((p_[0][0] - m[0][0]) / (2 * h), rel=1e-5, abs=1e-6)
    assert d2[0] == pytest.approx((p_[1][0] - m[1][0]) / (2 * h), rel=1e-5, abs=1e-5)
    assert d3[0] == pytest.approx((p_[2][0] - m[2][0]) / (2 * h), rel=1e-4, abs=1e-4)


def _limits():
    return JointLimits(q_lower=[-3] * N, q_upper=[3] * N, v_max=[6] * N, a_max=[13] * N, j_max=[60] * N)


def _pairs(rng, k, closing):
    pk = PairKinematics(k, N)
    pk.count = k
    for i in range(k):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        pk.p[i] = n * rng.uniform(0.05, 1.5)       # some pairs overlap (d < 0)
        pk.v[i] = rng.normal(size=3) * 0.2 - closing * n
        pk.a[i] = rng.normal(size=3) * 0.5
        pk.j_drift[i] = rng.normal(size=3)
        pk.radius_sum[i] = rng.uniform(0.1, 0.3)
        pk.nJ[i] = rng.normal(size=N) * 0.4
        pk.distance[i] = np.linalg.norm(pk.p[i]) - pk.radius_sum[i]
    return pk


def _constrained(d, phi, margin, max_pairs):
    """The pairs the filter must constrain: phi >= 0 or inside the margin; of more than
    ``max_pairs``, those inside the margin (nearest first), then the largest phi."""
    candidates = [i for i in range(len(d)) if phi[i] >= 0 or d[i] < margin]
    candidates.sort(key=lambda i: (0, d[i]) if d[i] < margin else (1, -phi[i]))
    return np.array(candidates[:max_pairs], dtype=int)


def _filter_input(pk, rng, box=60.0):
    si = SafetyInput(N, pk)
    si.u_ref[:] = rng.uniform(-box, box, size=N) * 0.8
    si.lo[:] = -box
    si.hi[:] = box
    return si


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 6))
def test_jssa_leaves_u_ref_alone_when_every_phi_is_negative(seed, k):
    rng = np.random.default_rng(seed)
    pk = _pairs(rng, k, closing=-1.0)          # all pairs separating: phi < 0
    params = JSSAParams()
    f = JSSA(params, _limits(), 0.008)
    si = _filter_input(pk, rng)
    so = SafetyOutput(N, k)
    res = f.step(si, so)
    d, d1, d2, _, _, _ = distance_derivatives(pk.p[:k], pk.v[:k], pk.a[:k], None, pk.radius_sum[:k])
    # every phi < 0 and nobody inside the margin (a pair inside is constrained whatever
    # its phi: docs/control.md, "Inside the margin")
    if (jssa_index(d, d1, d2, params.margin, params.k1, params.k2) < 0).all() and \
            (d >= params.margin).all():
        assert res == SafetyResult.INACTIVE
        assert np.array_equal(so.u, si.u_ref)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 6), closing=st.floats(0.0, 2.0))
def test_jssa_projection_satisfies_active_constraints_and_bounds(seed, k, closing):
    rng = np.random.default_rng(seed)
    pk = _pairs(rng, k, closing)
    params = JSSAParams()
    f = JSSA(params, _limits(), 0.008)
    si = _filter_input(pk, rng)
    so = SafetyOutput(N, k)
    res = f.step(si, so)
    assert (so.u >= si.lo - 1e-9).all() and (so.u <= si.hi + 1e-9).all()
    d, d1, d2, d3, _, _ = distance_derivatives(pk.p[:k], pk.v[:k], pk.a[:k], pk.j_drift[:k], pk.radius_sum[:k])
    phi = jssa_index(d, d1, d2, params.margin, params.k1, params.k2)
    L, S = jssa_constraint_terms(d, d1, d2, d3, pk.nJ[:k], params.k1, params.k2, params.eta)
    active = _constrained(d, phi, params.margin, params.max_pairs)
    if res == SafetyResult.PROJECTED:
        assert (L[active] @ so.u <= S[active] + 1e-7).all()
    else:
        assert res in (SafetyResult.INACTIVE, SafetyResult.SLACK)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 6), closing=st.floats(0.0, 2.0))
def test_ssa_projection_satisfies_active_constraints_and_bounds(seed, k, closing):
    rng = np.random.default_rng(seed)
    pk = _pairs(rng, k, closing)
    params = SSAParams()
    f = SSA(params, _limits(), 1 / 30)
    si = _filter_input(pk, rng, box=13.0)
    so = SafetyOutput(N, k)
    res = f.step(si, so)
    assert (so.u >= si.lo - 1e-9).all() and (so.u <= si.hi + 1e-9).all()
    d, d1, d2, _, _, _ = distance_derivatives(pk.p[:k], pk.v[:k], pk.a[:k], None, pk.radius_sum[:k])
    phi = ssa_index(d, d1, params.margin, params.k)
    L, S = ssa_constraint_terms(d, d1, d2, pk.nJ[:k], params.k, params.eta)
    if (phi < 0).all() and (d >= params.margin).all():
        assert res == SafetyResult.INACTIVE and np.array_equal(so.u, si.u_ref)
    active = _constrained(d, phi, params.margin, params.max_pairs)
    if res == SafetyResult.PROJECTED:
        assert (L[active] @ so.u <= S[active] + 1e-7).all()


def test_an_overlap_raises_the_index_and_tightens_the_row_the_deeper_it_goes():
    """Capsules overlap: the surface distance is negative. The paper's d^2 falls again
    past d = 0 (a pair 10 cm deep at rest read phi < 0) and its row's 2 d d' loosened
    for a pair moving deeper; d |d| keeps both monotonic in d."""
    d = np.linspace(-0.3, 0.3, 61)
    zero = np.zeros_like(d)
    for phi in (jssa_index(d, zero, zero, 0.05, 2.0, 0.6), ssa_index(d, zero, 0.05, 1.5)):
        assert (np.diff(phi) < 0).all()                   # nearer or deeper: larger phi
        assert phi[d < 0.05].min() > 0 > phi[d > 0.05].max()
    closing = np.full_like(d, -0.2)                       # moving deeper at 0.2 m/s
    nJ = np.ones((len(d), N))
    _, S_j = jssa_constraint_terms(d, closing, zero, zero, nJ, 2.0, 0.6, 0.5)
    _, S_s = ssa_constraint_terms(d, closing, zero, nJ, 1.5, 0.5)
    for S in (S_j, S_s):       # L u <= S: a smaller S asks more of the robot
        assert (np.diff(S[d <= 0]) > 0).all()             # the deeper, the tighter


def test_a_pair_inside_the_margin_keeps_its_row_against_faster_pairs():
    """Three pairs, two rows: the one already inside the margin but barely moving has the
    smallest phi and is still constrained; the two approaching from 10 cm share one row."""
    rng = np.random.default_rng(2)
    pk = PairKinematics(3, N)
    pk.count = 3
    for i, (x, closing) in enumerate([(0.30, 0.6), (0.23, 0.02), (0.31, 0.5)]):
        n = np.eye(3)[i]
        pk.p[i] = n * x
        pk.v[i] = -closing * n
        pk.radius_sum[i] = 0.2
        pk.nJ[i] = rng.normal(size=N) * 0.4
        pk.distance[i] = x - 0.2
    params = JSSAParams(max_pairs=2)
    f = JSSA(params, _limits(), 0.008)
    si = _filter_input(pk, rng)
    so = SafetyOutput(N, 3)
    res = f.step(si, so)
    assert so.phi[1] < so.phi[0] and so.phi[1] < so.phi[2]    # by phi alone it would lose
    assert res in (SafetyResult.PROJECTED, SafetyResult.SLACK) and so.active == 2
    d, d1, d2, d3, _, _ = distance_derivatives(pk.p[:3], pk.v[:3], pk.a[:3], pk.j_drift[:3],
                                               pk.radius_sum[:3])
    L, S = jssa_constraint_terms(d, d1, d2, d3, pk.nJ[:3], params.k1, params.k2, params.eta)
    assert list(_constrained(d, so.phi[:3], params.margin, 2)) == [1, 0]
    if res == SafetyResult.PROJECTED:
        assert L[1] @ so.u <= S[1] + 1e-7


def test_non_finite_input_is_a_protective_stop():
    rng = np.random.default_rng(0)
    pk = _pairs(rng, 2, 1.0)
    pk.v[0, 0] = np.nan
    f = JSSA(JSSAParams(), _limits(), 0.008)
    si = _filter_input(pk, rng)
    si.dq[:] = 1.0
    so = SafetyOutput(N, 2)
    assert f.step(si, so) == SafetyResult.ERROR_INPUT
    assert np.isfinite(so.u).all() and (so.u <= 0).all()     # braking against +dq


def test_immovable_pair_inside_the_margin_stops_the_robot():
    rng = np.random.default_rng(1)
    pk = _pairs(rng, 1, 1.0)
    pk.nJ[0] = 0.0                      # e.g. the base capsule
    pk.distance[0] = 0.01
    f = JSSA(JSSAParams(), _limits(), 0.008)
    si = _filter_input(pk, rng)
    si.dq[:] = -0.5
    so = SafetyOutput(N, 1)
    assert f.step(si, so) == SafetyResult.PROTECTIVE_STOP
    assert (so.u >= 0).all()


@pytest.mark.parametrize("robot_id", ["fanuc_lrmate200id7l", "kinova_gen3_7dof"])
def test_relative_kinematics_match_finite_differences(robot_id):
    """d', d'' and d''' of a real pair (the witness held on its link, the lab's model)."""
    robot = load_robot(robot_id)
    segs, radii = reaching_human([0.45, -0.2, 0.35], (-1, 0, 0))
    human = HumanCapsules(tuple("abcde"), segs, radii)
    zero = np.zeros((5, 2, 3))
    data = robot.make_data()
    kin = RelativeKinematics(robot, with_jerk=True)
    pk = PairKinematics(1, robot.nq)
    rng = np.random.default_rng(3)
    q = robot.random_q(rng) * 0.3
    dq = rng.normal(size=robot.nq) * 0.5
    ddq = rng.normal(size=robot.nq)
    data.update(q, dq)
    res = robot_human_distance(data, human, k=1)
    kin.fill(res, human.segments, human.radii, zero, zero, q, dq, ddq, pk)
    i_r = pk.robot_capsule[0]

    def axis_state(t):
        """p, and the witness fixed on the robot link, moved along the zero-jerk motion."""
        qt = q + dq * t + ddq * t * t / 2
        data.update(qt)
        seg0 = res.pairs[0]
        s = np.dot(seg0.p_robot - seg_start, seg_axis) / np.dot(seg_axis, seg_axis)
        seg = data.capsule_segments[i_r]
        return seg[0] + s * (seg[1] - seg[0]) - seg0.p_human

    data.update(q)
    seg_start = data.capsule_segments[i_r][0].copy()
    seg_axis = data.capsule_segments[i_r][1] - seg_start
    h = 1e-3
    ps = [axis_state(k * h) for k in (-2, -1, 0, 1, 2)]
    v = (ps[3] - ps[1]) / (2 * h)
    a = (ps[3] - 2 * ps[2] + ps[1]) / h**2
    j = (ps[4] - 2 * ps[3] + 2 * ps[1] - ps[0]) / (2 * h**3)
    assert np.allclose(pk.p[0], ps[2], atol=1e-9)
    assert np.allclose(pk.v[0], v, atol=1e-5)
    assert np.allclose(pk.a[0], a, atol=1e-3)
    assert np.allclose(pk.j_drift[0], j, atol=2e-2)


def _pair_distance(data, robot_capsule, human_capsule, q, segments, radii):
    """(surface distance, s, t) of one robot/human capsule pair at q."""
    from handover.models.distance import capsule_distances
    data.update(q)
    seg_r = data.capsule_segments[robot_capsule][None]
    d, s, t = capsule_distances(seg_r, data.capsule_radii[robot_capsule:robot_capsule + 1],
                                segments[human_capsule][None], radii[human_capsule:human_capsule + 1])
    return float(d[0, 0]), float(s[0, 0]), float(t[0, 0])


def _status(s):
    return "start" if s <= 1e-9 else "end" if s >= 1 - 1e-9 else "inside"


@pytest.mark.parametrize("robot_id", ["fanuc_lrmate200id7l", "kinova_gen3_7dof"])
def test_d2_of_a_sliding_witness_matches_the_distance_itself(robot_id):
    """d'' = n.a + |v_t|^2/rho - slide is the second derivative of the pair's distance
    (a minimum over the witnesses), checked by finite differences along the arm's
    zero-jerk motion with the person's capsules moving too; where a witness slides, the
    fixed-witness d'' (slide = 0) is measurably too large."""
    robot = load_robot(robot_id)
    data = robot.make_data()
    kin = RelativeKinematics(robot, with_jerk=False, approach_only=False)
    rng = np.random.default_rng(17)
    h = 1e-3
    checked = sliding = 0
    for _ in range(40):
        q = robot.random_q(rng) * 0.6
        dq = rng.normal(size=robot.nq) * 0.8
        ddq = rng.normal(size=robot.nq)
        segs, radii = reaching_human(rng.uniform([0.2, -0.4, 0.1], [0.7, 0.4, 0.6]),
                                     rng.normal(size=2).tolist() + [0.0])
        human = HumanCapsules(tuple("abcde"), segs, radii)
        vel = rng.normal(size=segs.shape) * 0.3
        data.update(q, dq)
        res = robot_human_distance(data, human, k=3)
        pk = PairKinematics(3, robot.nq)
        kin.fill(res, segs, radii, vel, np.zeros_like(vel), q, dq, ddq, pk)
        for c in range(pk.count):
            i, j = pk.robot_capsule[c], pk.human_capsule[c]
            at = [_pair_distance(data, i, j, q + dq * t + ddq * t * t / 2, segs + vel * t, radii)
                  for t in (-h, 0.0, h)]
            if len({(_status(s), _status(t)) for _, s, t in at}) > 1:
                continue                      # a witness reaches an end within +-h
            fd = (at[2][0] - 2 * at[1][0] + at[0][0]) / h**2
            p, v, a = pk.p[c], pk.v[c], pk.a[c]
            rho = np.linalg.norm(p)
            n = p / rho
            fixed = n @ a + (v @ v - (n @ v) ** 2) / rho
            assert fixed - pk.slide[c] == pytest.approx(fd, abs=2e-3), (c, at[1], pk.slide[c])
            checked += 1
            if pk.slide[c] > 0.05:
                sliding += 1
                assert abs(fixed - fd) > 0.04
    assert checked >= 60 and sliding >= 10, (checked, sliding)


def test_tick_rejects_a_non_finite_state_and_filters_a_refused_goal():
    from handover.control.pipeline import FanucTick, HumanState, TickInput, TickOutput
    robot = load_robot("fanuc_lrmate200id7l")
    segs, radii = reaching_human([0.7, 0.0, 0.55], (-1, 0, 0))
    hs = HumanState(len(radii), radii)
    hs.segments[:] = segs
    tick = FanucTick(robot)
    inp, out = TickInput(6, hs), TickOutput(6)
    inp.q[:] = [-0.3, 0.3, -0.2, 0, -1.2, 0]
    inp.dq[0] = 1.0
    inp.goal[:] = 9.0                                # outside the limits: braking
    res = tick.step(inp, out)
    assert out.tracking < 0 and res != SafetyResult.ERROR_INPUT
    assert out.dq[0] < 1.0 and np.isfinite(out.q).all()
    inp.q[2] = np.nan
    assert tick.step(inp, out) == SafetyResult.ERROR_INPUT
    assert (out.u == 0).all() and out.min_distance == -np.inf
