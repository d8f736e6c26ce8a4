"""The compiled kernels of the control tick give what the numpy/Python code they replaced
gave (tests/control_reference.py, the pre-kernel implementations), on random states far
from and at the limits, and the tick never compiles inside a cycle."""

import numpy as np
import pytest
from control_reference import (OldAccelBox, OldJerkBox, OldJSSA, OldLinearJerkRows, OldRelativeKinematics,
                               OldSafetyProjection, OldSSA)
from hypothesis import given, settings
from hypothesis import strategies as st

from handover.control import kernels
from handover.control.jssa import JSSA, JSSAParams
from handover.control.joint_bounds import AccelBox, JerkBox, JointLimits
from handover.control.linear_limits import LinearJerkRows, fanuc_j2_j3_limit
from handover.control.pipeline import FanucTick, HumanState, KinovaTick, TickInput, TickOutput
from handover.control.qp import SafetyProjection
from handover.control.relative_kinematics import PairKinematics, RelativeKinematics
from handover.control.safe_set import SafetyInput, SafetyOutput, SafetyResult
from handover.control.sim import reaching_human
from handover.control.ssa import SSA, SSAParams
from handover.models import HumanCapsules, load_robot
from handover.models import capsule_kernels
from handover.models.distance import ClosestPairs, closest_pairs

SETTINGS = settings(max_examples=60, deadline=None)
FANUC, KINOVA = "fanuc_lrmate200id7l", "kinova_gen3_7dof"
DT = 0.008
LIM = JointLimits.from_robot(load_robot(FANUC))


def _state(rng, near_limit: bool):
    """A random FANUC state; ``near_limit``: positions within a few cm of a limit, fast."""
    if near_limit:
        side = rng.choice([-1.0, 1.0], size=6)
        q = np.where(side > 0, LIM.q_upper, LIM.q_lower) - side * rng.uniform(0.0, 0.05, 6)
        dq = side * rng.uniform(0.0, 1.0, 6) * LIM.v_max
    else:
        q = rng.uniform(LIM.q_lower, LIM.q_upper) * 0.8
        dq = rng.uniform(-1.0, 1.0, 6) * LIM.v_max
    ddq = rng.uniform(-1.0, 1.0, 6) * LIM.a_max
    return q, dq, ddq


# ------------------------------------------------------------------ viable jerk bounds
@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), near=st.booleans())
def test_jerk_box_equals_the_python_box(seed, near):
    rng = np.random.default_rng(seed)
    new, old = JerkBox(LIM, DT), OldJerkBox(LIM, DT)
    for _ in range(20):
        q, dq, ddq = _state(rng, near)
        lo, hi, lo0, hi0 = (np.zeros(6) for _ in range(4))
        assert new.compute(q, dq, ddq, lo, hi) == old.compute(q, dq, ddq, lo0, hi0)
        assert np.array_equal(lo, lo0) and np.array_equal(hi, hi0), (q, dq, ddq, lo - lo0, hi - hi0)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), near=st.booleans())
def test_accel_box_equals_the_numpy_box(seed, near):
    """The Kinova's box: continuous joints (no position side) and limited ones."""
    robot = load_robot(KINOVA)
    lim = JointLimits.from_robot(robot)
    new, old = AccelBox(lim, 1 / 30), OldAccelBox(lim, 1 / 30)
    rng = np.random.default_rng(seed)
    finite_lo = np.where(np.isfinite(lim.q_lower), lim.q_lower, -np.pi)
    finite_hi = np.where(np.isfinite(lim.q_upper), lim.q_upper, np.pi)
    for _ in range(20):
        if near:
            side = rng.choice([-1.0, 1.0], size=robot.nq)
            q = np.where(side > 0, finite_hi, finite_lo) - side * rng.uniform(0.0, 0.05, robot.nq)
            dq = side * rng.uniform(0.0, 1.2, robot.nq) * lim.v_max
        else:
            q = rng.uniform(finite_lo, finite_hi)
            dq = rng.uniform(-1.0, 1.0, robot.nq) * lim.v_max
        lo, hi, lo0, hi0 = (np.zeros(robot.nq) for _ in range(4))
        assert new.compute(q, dq, lo, hi) == old.compute(q, dq, lo0, hi0)
        assert np.array_equal(lo, lo0) and np.array_equal(hi, hi0), (q, dq, lo - lo0, hi - hi0)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), near=st.booleans())
def test_linear_rows_equal_the_python_rows(seed, near):
    rng = np.random.default_rng(seed)
    linear = (fanuc_j2_j3_limit(),)
    new, old = LinearJerkRows(LIM, linear, DT), OldLinearJerkRows(LIM, linear, DT)
    box = JerkBox(LIM, DT)
    for _ in range(20):
        q, dq, ddq = _state(rng, near)
        if near:              # put q3 - q2 at its limits too
            lower, upper = linear[0].lower, linear[0].upper
            q[2] = q[1] + rng.choice([lower, upper]) + rng.uniform(-0.05, 0.05)
        lo, hi = np.zeros(6), np.zeros(6)
        box.compute(q, dq, ddq, lo, hi)
        r = [np.zeros(1) for _ in range(4)]
        assert new.compute(q, dq, ddq, lo, hi, r[0], r[1]) == old.compute(q, dq, ddq, lo, hi, r[2], r[3])
        assert np.array_equal(r[0], r[2]) and np.array_equal(r[1], r[3])


# ------------------------------------------------------------------ pair kinematics
def _random_pairs(robot, rng, k):
    """k closest pairs of a random configuration and person, with random human motion."""
    data = robot.make_data()
    q = robot.random_q(rng)
    data.update(q)
    segs, radii = reaching_human(rng.uniform([-0.2, -0.6, 0.0], [0.8, 0.6, 0.8]),
                                 rng.normal(size=2).tolist() + [0.0])
    human = HumanCapsules(tuple("abcde"), segs, radii)
    cp = ClosestPairs(k)
    closest_pairs(data, human, cp)
    hv, ha = rng.normal(size=segs.shape), rng.normal(size=segs.shape)
    return q, human, cp, hv, ha


@pytest.mark.parametrize("robot_id", [FANUC, KINOVA])
@SETTINGS
@given(seed=st.integers(0, 2**32 - 1))
def test_pair_kinematics_equal_the_numpy_fill(robot_id, seed):
    robot = load_robot(robot_id)
    rng = np.random.default_rng(seed)
    q, human, cp, hv, ha = _random_pairs(robot, rng, 6)
    dq, ddq = rng.normal(size=robot.nq), rng.normal(size=robot.nq) * 3
    new, old = RelativeKinematics(robot, with_jerk=True), OldRelativeKinematics(robot, with_jerk=True)
    pk, pk0 = PairKinematics(6, robot.nq), PairKinematics(6, robot.nq)
    new.fill_pairs(cp, human.radii, hv, ha, q, dq, ddq, pk)
    old.fill_pairs(cp, human.radii, hv, ha, q, dq, ddq, pk0)
    pk.ensure_jerk()
    pk0.ensure_jerk()
    assert pk.count == pk0.count == 6
    for name in ("p", "v", "a", "nJ", "radius_sum", "distance"):
        assert np.allclose(getattr(pk, name), getattr(pk0, name), rtol=0, atol=1e-12), name
    assert np.array_equal(pk.robot_capsule, pk0.robot_capsule)
    assert np.array_equal(pk.human_capsule, pk0.human_capsule)
    # a forward difference over 1e-4 s: rounding of A (~1e-15) is amplified 1e4 times
    assert np.allclose(pk.j_drift, pk0.j_drift, rtol=1e-9, atol=1e-9)


# ------------------------------------------------------------------ safe-set filters
def _filter_case(rng, n, k, closing):
    pk = PairKinematics(k, n)
    pk.count = k
    for i in range(k):
        nrm = rng.normal(size=3)
        nrm /= np.linalg.norm(nrm)
        pk.p[i] = nrm * rng.uniform(0.05, 1.5)
        pk.v[i] = rng.normal(size=3) * 0.3 - closing * nrm
        pk.a[i] = rng.normal(size=3)
        pk.j_drift[i] = rng.normal(size=3) * 5
        pk.radius_sum[i] = rng.uniform(0.05, 0.3)
        pk.nJ[i] = rng.normal(size=n) * rng.choice([0.001, 0.4])     # some immovable pairs
        pk.distance[i] = np.linalg.norm(pk.p[i]) - pk.radius_sum[i]
    si = SafetyInput(n, pk, rows=1 if n == 6 else 0)
    si.u_ref[:] = rng.uniform(-40, 40, size=n)
    si.q[:] = rng.uniform(-1, 1, size=n)
    si.dq[:] = rng.uniform(-1, 1, size=n)
    box = rng.choice([0.5, 60.0])                  # a tight box makes some problems need slack
    si.lo[:] = -rng.uniform(box / 3, box, size=n)
    si.hi[:] = rng.uniform(box / 3, box, size=n)
    if n == 6:
        si.row_lo[:] = -rng.uniform(10, 80)
        si.row_hi[:] = rng.uniform(10, 80)
    return si


@pytest.mark.parametrize("kind", ["jssa", "ssa"])
@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(0, 6), closing=st.floats(0.0, 3.0))
def test_safe_set_filters_equal_the_numpy_filters(kind, seed, k, closing):
    rng = np.random.default_rng(seed)
    if kind == "jssa":
        n, lim = 6, LIM
        K = fanuc_j2_j3_limit().a[None]
        new, old = (cls(JSSAParams(), lim, DT, fixed_rows=K) for cls in (JSSA, OldJSSA))
    else:
        robot = load_robot(KINOVA)
        n, lim = robot.nq, JointLimits.from_robot(robot)
        new, old = (cls(SSAParams(), lim, 1 / 30) for cls in (SSA, OldSSA))
    si = _filter_case(rng, n, k, closing)
    if rng.uniform() < 0.1:                         # a non-finite input now and then
        (si.pairs.v[rng.integers(0, k)] if k else si.u_ref)[0] = np.nan
    out, out0 = SafetyOutput(n, 6), SafetyOutput(n, 6)
    res, res0 = new.step(si, out), old.step(si, out0)
    assert res == res0
    assert np.allclose(out.u, out0.u, rtol=0, atol=1e-9), (out.u, out0.u)
    assert np.array_equal(out.phi, out0.phi) or np.allclose(out.phi, out0.phi, rtol=0, atol=1e-12)
    assert (out.active, out.min_distance) == (out0.active, out0.min_distance) \
        or (out.active == out0.active and out.min_distance == pytest.approx(out0.min_distance, abs=1e-12))
    assert out.max_slack == pytest.approx(out0.max_slack, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(0, 3), rows=st.booleans())
def test_projection_equals_the_numpy_projection(seed, m, rows):
    """Shortcuts (u_ref feasible, the box clip, the one-row closed form) and the DAQP data
    in the kernel: the same result and control as before, 0 to 3 rows, with and without
    a fixed row."""
    rng = np.random.default_rng(seed)
    n = 6
    K = fanuc_j2_j3_limit().a[None] if rows else None
    new, old = SafetyProjection(n, 3, fixed_rows=K), OldSafetyProjection(n, 3, fixed_rows=K)
    L = rng.normal(size=(3, n))
    u_ref = rng.normal(size=n) * 30
    S = L @ u_ref - rng.uniform(-5, 20, size=3)          # some rows hold, most are violated
    lo, hi = -rng.uniform(5, 60, size=n), rng.uniform(5, 60, size=n)
    rlo, rhi = (np.array([-rng.uniform(1, 50)]), np.array([rng.uniform(1, 50)])) if rows \
        else (np.zeros(0), np.zeros(0))
    u, u0 = np.zeros(n), np.zeros(n)
    res = new.solve(u_ref, L, S, m, lo, hi, u, rlo, rhi)
    assert res == old.solve(u_ref, L, S, m, lo, hi, u0, rlo, rhi)
    assert np.allclose(u, u0, rtol=0, atol=1e-9)
    assert np.allclose(new.last_slack, old.last_slack, atol=1e-9)


# ------------------------------------------------------------------ no compilation in a tick
def _signatures():
    modules = (kernels, capsule_kernels)
    return {f"{m.__name__}.{name}": len(getattr(m, name).signatures)
            for m in modules for name in dir(m) if hasattr(getattr(m, name), "signatures")}


def _fanuc_tick_cases(robot):
    tick = FanucTick(robot)
    segs, radii = reaching_human([0.70, 0.0, 0.55], (-1.0, 0.0, 0.0))
    hs = HumanState(len(radii), radii)
    hs.segments[:] = segs
    hs.velocity[:] = [-1.0, 0.0, 0.0]
    inp, out = TickInput(robot.nq, hs), TickOutput(robot.nq)
    inp.q[:] = [-0.35, 0.3, -0.2, 0.0, -1.2, 0.0]
    inp.dq[0] = 1.0
    inp.goal[:] = [1.2, 0.3, -0.2, 0.0, -1.2, 0.0]
    return tick, inp, out


def test_ticks_compile_nothing_after_construction():
    """Every kernel a tick runs was compiled (or loaded) when the tick was built: stepping
    through active, idle, far, unfiltered, stopping and bad-input cycles adds no signature."""
    fanuc, kinova = load_robot(FANUC), load_robot(KINOVA)
    tick, inp, out = _fanuc_tick_cases(fanuc)
    ktick = KinovaTick(kinova)
    kin, kout = TickInput(kinova.nq, inp.human), TickOutput(kinova.nq)
    kin.q[:] = [-0.6, 0.5, 0.0, 1.8, 0.0, 0.8, 0.0]
    kin.goal[:] = [1.2, 0.5, 0.0, 1.8, 0.0, 0.8, 0.0]
    before = _signatures()
    results = set()
    for i in range(60):
        results.add(tick.step(inp, out))
        inp.q[:], inp.dq[:], inp.ddq[:] = out.q, out.dq, out.ddq
        results.add(ktick.step(kin, kout))
        kin.q[:], kin.dq[:] = kout.q, kout.dq
    assert {SafetyResult.PROJECTED, SafetyResult.INACTIVE} & results
    inp.contact = np.zeros(len(inp.human), dtype=bool)   # contact mode: hand exempt
    inp.contact[-1] = True
    tick.step(inp, out)
    inp.contact = None
    inp.human.segments[:, :, 0] += 3.0                     # nobody near
    tick.step(inp, out)
    tick.safety = False                                     # the unfiltered tick
    tick.step(inp, out)
    tick.safety = True
    inp.human.segments[0, 0, 0] = np.nan                    # bad perception
    assert tick.step(inp, out) == SafetyResult.ERROR_INPUT
    inp.q[0] = np.nan                                       # bad state
    assert tick.step(inp, out) == SafetyResult.ERROR_INPUT
    assert _signatures() == before
