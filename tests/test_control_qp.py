"""The safety projection: constraints and box hold after it, nothing changes when nothing
is violated, the single-constraint closed form is the QP optimum, slack when infeasible."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from handover.control.qp import ProjectionResult, SafetyProjection, project_single

N = 6
SETTINGS = settings(max_examples=60, deadline=None)


def _problem(seed, m, feasible=True):
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(m, N)) * rng.uniform(0.01, 1.0)
    hi = rng.uniform(20, 300, size=N)
    lo = -hi
    u_ref = rng.uniform(lo, hi) * 1.2
    if feasible:
        u0 = rng.uniform(lo, hi) * 0.9
        S = L @ u0 + rng.uniform(0, 1, size=m)
    else:
        S = -np.abs(L).sum(axis=1) * hi.max() * 2.0    # beyond what the box allows
    return L, S, u_ref, lo, hi


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 5))
def test_projection_satisfies_constraints_and_box(seed, m):
    L, S, u_ref, lo, hi = _problem(seed, m)
    qp = SafetyProjection(N, 5)
    u = np.zeros(N)
    res = qp.solve(u_ref, L, S, m, lo, hi, u)
    assert res in (ProjectionResult.UNCHANGED, ProjectionResult.PROJECTED)
    assert (L @ u <= S + 1e-7).all()
    assert (u >= lo - 1e-9).all() and (u <= hi + 1e-9).all()
    # optimality against random feasible points: none is closer to u_ref
    rng = np.random.default_rng(seed + 1)
    for _ in range(20):
        t = rng.uniform(0, 1)
        cand = u + t * (rng.uniform(lo, hi) - u)
        if (L @ cand <= S).all():
            assert np.sum((cand - u_ref) ** 2) >= np.sum((u - u_ref) ** 2) - 1e-6


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(0, 5))
def test_feasible_reference_is_unchanged(seed, m):
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(max(m, 1), N))
    hi = np.full(N, 100.0)
    u_ref = rng.uniform(-hi, hi)
    S = L @ u_ref + rng.uniform(0, 1, size=L.shape[0])
    u = np.zeros(N)
    res = SafetyProjection(N, 5).solve(u_ref, L, S, m, -hi, hi, u)
    assert res == ProjectionResult.UNCHANGED
    assert np.array_equal(u, u_ref)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1))
def test_single_constraint_closed_form_equals_qp(seed):
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(1, N))
    u_ref = rng.normal(size=N) * 10
    S = np.array([float(L[0] @ u_ref) - abs(rng.normal()) * 5 - 0.1])
    w = rng.uniform(0.5, 2.0, size=N)
    closed = project_single(u_ref, L[0], float(S[0]), w)
    qp = SafetyProjection(N, 1, weights=w)
    x = np.zeros(N)
    big = np.full(N, 1e6)
    # force the QP path (not the closed-form shortcut) by asking its internal solver
    assert qp._solve_hard(u_ref, L, S, 1, -big, big, x)
    assert np.allclose(closed, x, atol=1e-7)
    assert abs(float(L[0] @ closed) - S[0]) < 1e-8          # active at the optimum


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 4))
def test_infeasible_problem_uses_slack_inside_the_box(seed, m):
    L, S, u_ref, lo, hi = _problem(seed, m, feasible=False)
    qp = SafetyProjection(N, 4)
    u = np.zeros(N)
    res = qp.solve(u_ref, L, S, m, lo, hi, u)
    assert res == ProjectionResult.SLACK
    assert (u >= lo - 1e-9).all() and (u <= hi + 1e-9).all()
    assert qp.last_slack[:m].max() > 0
    # minimal violation: the slack solution violates less than the nominal control
    viol = lambda x: np.sum(np.maximum(L @ x - S, 0) ** 2 / np.sum(L * L, axis=1))
    assert viol(u) <= viol(np.clip(u_ref, lo, hi)) + 1e-9


def test_zero_row_cannot_be_satisfied():
    L = np.zeros((1, N))
    assert project_single(np.ones(N), L[0], -1.0, np.ones(N)) is None
