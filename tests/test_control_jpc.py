"""JPC: the lab min-norm figures, ruckig inside every bound at every step (also after goal
changes mid-motion), our position limits, write-back replanning, rest-to-rest accuracy,
discrete durations, and ruckig's duration against the bound-respecting min-norm JPC."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handover.control.integrator import integrate_jerk
from handover.control.jpc import (FANUC_CYCLE_S, BrakingProfile, JPCInput, JPCOutput, JPCResult, MinNormJPC,
                                  RuckigJPC,
                                  min_norm_travel_time)
from handover.control.joint_bounds import JointLimits
from handover.models import load_robot

DT = FANUC_CYCLE_S


@pytest.fixture(scope="module")
def fanuc_limits():
    return JointLimits.from_robot(load_robot("fanuc_lrmate200id7l"))


def _run(jpc, start, goals, steps, writeback=None):
    """Step from rest at ``start``; ``goals`` maps step index -> goal. Returns states, jerks."""
    n = start.size
    inp, out = JPCInput(n), JPCOutput(n)
    inp.q[:] = start
    qs, vs, as_, js, results = [], [], [], [], []
    for k in range(steps):
        if k in goals:
            inp.goal[:] = goals[k]
        r = jpc.step(inp, out)
        if writeback and k in writeback:
            # a safety filter changed the jerk: the actual state is the integrated one
            out.jerk[:] = writeback[k]
            integrate_jerk(inp.q, inp.dq, inp.ddq, out.jerk, DT, out.q, out.dq, out.ddq)
        inp.set_state(out.q, out.dq, out.ddq)
        qs.append(inp.q.copy()); vs.append(inp.dq.copy()); as_.append(inp.ddq.copy())
        js.append(out.jerk.copy()); results.append(r)
    return np.array(qs), np.array(vs), np.array(as_), np.array(js), results


@pytest.mark.parametrize("T, jerk, acc, vel", [(1.0, 58.59, 5.774, 1.875), (0.5, 468.8, 23.50, 3.781),
                                               (2.0, 7.411, 1.443, 0.938)])
def test_min_norm_reproduces_the_lab_figures(T, jerk, acc, vel):
    roomy = JointLimits(q_lower=[-3], q_upper=[3], v_max=[100], a_max=[1e3], j_max=[1e4])
    jpc = MinNormJPC(roomy, travel_time=T)
    q, v, a, j, res = _run(jpc, np.zeros(1), {0: [1.0]}, int(round(T / DT)) + 3)
    assert np.abs(j).max() == pytest.approx(jerk, rel=1e-3)
    assert np.abs(a).max() == pytest.approx(acc, rel=1e-3)
    assert np.abs(v).max() == pytest.approx(vel, rel=1e-3)
    assert abs(q[-1, 0] - 1.0) < 1e-6 and abs(v[-1, 0]) < 1e-6 and abs(a[-1, 0]) < 1e-6
    assert res[-1] == JPCResult.FINISHED


def _within(limits, q, v, a, j, tol=1e-6):
    assert (q >= limits.q_lower - 1e-9).all() and (q <= limits.q_upper + 1e-9).all()
    assert (np.abs(v) <= limits.v_max + tol).all()
    assert (np.abs(a) <= limits.a_max + tol).all()
    assert (np.abs(j) <= limits.j_max + tol).all()


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), change_at=st.integers(5, 80))
def test_ruckig_within_bounds_also_after_goal_changes(fanuc_limits, seed, change_at):
    rng = np.random.default_rng(seed)
    lo, hi = fanuc_limits.q_lower, fanuc_limits.q_upper
    start = rng.uniform(lo, hi) * 0.8
    g1 = rng.uniform(lo, hi)
    g2 = np.where(rng.uniform(size=6) < 0.5, hi - 0.01, lo + 0.01)   # right next to a limit
    q, v, a, j, res = _run(RuckigJPC(fanuc_limits), start, {0: g1, change_at: g2}, 400)
    _within(fanuc_limits, q, v, a, j)
    assert res[-1] == JPCResult.FINISHED
    assert np.abs(q[-1] - g2).max() < 1e-4


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_rest_to_rest_reaches_the_goal(fanuc_limits, seed):
    rng = np.random.default_rng(seed)
    start = rng.uniform(fanuc_limits.q_lower, fanuc_limits.q_upper) * 0.9
    goal = rng.uniform(fanuc_limits.q_lower, fanuc_limits.q_upper) * 0.9
    jpc = RuckigJPC(fanuc_limits)
    q, v, a, j, res = _run(jpc, start, {0: goal}, 300)
    _within(fanuc_limits, q, v, a, j)
    k = res.index(JPCResult.FINISHED)
    assert np.abs(q[k] - goal).max() < 1e-4 and np.abs(v[k]).max() < 1e-6
    # Discrete durations: the planned duration is a whole number of cycles
    first = RuckigJPC(fanuc_limits)
    inp, out = JPCInput(6), JPCOutput(6)
    inp.q[:] = start
    inp.goal[:] = goal
    first.step(inp, out)
    assert abs(out.duration / DT - round(out.duration / DT)) < 1e-9


def test_minimum_duration_stretches_the_motion(fanuc_limits):
    inp, out = JPCInput(6), JPCOutput(6)
    inp.goal[:] = 0.2
    RuckigJPC(fanuc_limits, minimum_duration=2.0).step(inp, out)
    assert out.duration == pytest.approx(2.0, abs=1e-9)


def test_position_limit_enforced_by_our_box():
    """ruckig 0.19 ignores max_position: a goal change while racing toward a limit would
    overshoot it; the viable box brakes in time."""
    lim = JointLimits(q_lower=[-1.0], q_upper=[0.5], v_max=[3.0], a_max=[10.0], j_max=[50.0])
    jpc = RuckigJPC(lim)
    q, v, a, j, res = _run(jpc, np.array([-1.0]), {0: [0.5], 40: [0.49]}, 300)
    assert q.max() <= 0.5 + 1e-9
    _within(lim, q, v, a, j)
    assert abs(q[-1, 0] - 0.49) < 1e-4


def test_write_back_makes_ruckig_replan_from_the_actual_state(fanuc_limits):
    jpc = RuckigJPC(fanuc_limits)
    n = 6
    inp, out = JPCInput(n), JPCOutput(n)
    inp.goal[:] = 0.5
    jpc.step(inp, out)
    assert out.new_calculation
    inp.set_state(out.q, out.dq, out.ddq)
    jpc.step(inp, out)
    assert not out.new_calculation            # unfiltered: ruckig keeps its trajectory
    # the filter braked one joint: integrate that jerk and hand the state back
    u = out.jerk.copy()
    u[0] = -fanuc_limits.j_max[0]
    integrate_jerk(inp.q, inp.dq, inp.ddq, u, DT, out.q, out.dq, out.ddq)
    inp.set_state(out.q, out.dq, out.ddq)
    actual = inp.q.copy()
    jpc.step(inp, out)
    assert out.new_calculation
    assert np.allclose(jpc.trajectory.at_time(0.0)[0], actual)   # replanned from reality
    q, v, a, j, res = _run(jpc, inp.q, {0: inp.goal}, 2)
    _within(fanuc_limits, q, v, a, j)


def test_goal_outside_limits_brakes(fanuc_limits):
    jpc = RuckigJPC(fanuc_limits)
    inp, out = JPCInput(6), JPCOutput(6)
    inp.dq[:] = 0.5
    inp.goal[:] = 10.0
    assert jpc.step(inp, out) == JPCResult.ERROR_GOAL_OUTSIDE_LIMITS
    assert (out.dq < inp.dq).all()


def test_ruckig_is_markedly_shorter_than_the_bound_respecting_min_norm(fanuc_limits):
    rng = np.random.default_rng(7)
    ratios = []
    for k in range(24):
        start = rng.uniform(fanuc_limits.q_lower, fanuc_limits.q_upper) * 0.8
        scale = (1.0, 0.1, 0.02)[k % 3]            # large, medium and small moves
        goal = start + scale * (rng.uniform(fanuc_limits.q_lower, fanuc_limits.q_upper) * 0.8 - start)
        T_min_norm = min_norm_travel_time(goal - start, fanuc_limits)
        mn = MinNormJPC(fanuc_limits, travel_time=T_min_norm)
        q, v, a, j, res = _run(mn, start, {0: goal}, int(round(T_min_norm / DT)) + 2)
        _within(fanuc_limits, q, v, a, j)        # that T really respects the bounds
        assert np.abs(q[-1] - goal).max() < 1e-6
        inp, out = JPCInput(6), JPCOutput(6)
        inp.q[:] = start
        inp.goal[:] = goal
        RuckigJPC(fanuc_limits).step(inp, out)
        ratios.append(out.duration / T_min_norm)
    ratios = np.array(ratios)
    print(f"ruckig / min-norm duration: median {np.median(ratios):.3f}, max {ratios.max():.3f}")
    assert ratios.max() < 0.9


def _replan_every_cycle(jpc, goal, steps, integrate):
    """Hand ruckig a state it did not predict every cycle, as the tick does after a JSSA
    intervention: the integrated held jerk (``integrate``) or its own sample nudged by
    1e-12 rad. Returns the first FINISHED time (or None) and the final state."""
    inp, out = JPCInput(goal.size), JPCOutput(goal.size)
    inp.goal[:] = goal
    finished = None
    for k in range(steps):
        if jpc.step(inp, out) == JPCResult.FINISHED and finished is None:
            finished = (k + 1) * DT
        if integrate:
            integrate_jerk(inp.q, inp.dq, inp.ddq, out.jerk, DT, inp.q, inp.dq, inp.ddq)
        else:
            inp.set_state(out.q + 1e-12, out.dq, out.ddq)
    return finished, inp


def test_minimum_duration_counts_from_the_goal_not_from_each_replan(fanuc_limits):
    """Every replan used to put the goal a full minimum duration ahead: the motion crept."""
    goal = np.array([0.5, 0.3, -0.2, 0.4, 0.1, -0.3])
    for T in (1.0, 2.0):
        finished, state = _replan_every_cycle(RuckigJPC(fanuc_limits, minimum_duration=T), goal,
                                              int((T + 0.5) / DT), False)
        # replans on the cycle grid may add a few cycles, never a full T
        assert finished is not None and T - 1e-9 <= finished <= T + 0.1
        assert np.abs(state.q - goal).max() < 1e-9
    # with the integrated held jerk written back the arm is at the goal after T as well
    # (within 1e-4 rad: a held jerk cannot follow ruckig's switches inside a cycle)
    _, state = _replan_every_cycle(RuckigJPC(fanuc_limits, minimum_duration=1.0), goal,
                                   int(1.05 / DT), True)
    assert np.abs(state.q - goal).max() < 1e-4


def test_a_new_goal_restarts_the_minimum_duration(fanuc_limits):
    jpc = RuckigJPC(fanuc_limits, minimum_duration=1.0)
    q, v, a, j, res = _run(jpc, np.zeros(6), {0: np.full(6, 0.2), 50: np.full(6, 0.25)}, 250)
    done = [k for k, r in enumerate(res) if r == JPCResult.FINISHED]
    # T after the second goal; a jerk a hair (~1e-13) past the viable box makes the box
    # clip it and ruckig replan, which may add a few cycles on the grid
    assert done and 50 * DT + 1.0 - 1e-9 <= (done[0] + 1) * DT <= 50 * DT + 1.0 + 5 * DT
    _within(fanuc_limits, q, v, a, j)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_braking_ends_exactly_at_rest_within_the_bounds(fanuc_limits, seed):
    """The held jerk of the last braking cycle used to leave up to j_max dt^2 of velocity."""
    rng = np.random.default_rng(seed)
    lim = fanuc_limits
    brake = BrakingProfile(lim, DT)
    q = np.zeros(6)
    ddq = rng.uniform(-0.95, 0.95, 6) * lim.a_max
    # a state it can brake from without passing v_max (the acceleration still adds speed)
    dq = rng.uniform(-0.95, 0.95, 6) * (lim.v_max - ddq ** 2 / (2 * lim.j_max))
    u = np.zeros(6)
    for _ in range(250):
        brake.step(q, dq, ddq, u)
        assert (np.abs(u) <= lim.j_max + 1e-9).all()
        integrate_jerk(q, dq, ddq, u, DT, q, dq, ddq)
        assert (np.abs(ddq) <= lim.a_max + 1e-9).all() and (np.abs(dq) <= lim.v_max + 1e-9).all()
    assert np.abs(dq).max() < 1e-12 and np.abs(ddq).max() < 1e-10
