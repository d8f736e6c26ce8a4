"""The safety projection: the control closest to the nominal one that satisfies the
safe-set constraints and the box, as a small dense QP.

    u* = argmin (u - u_ref)^T W (u - u_ref)   s.t.  L_i u <= S_i (i < m),  lo <= u <= hi

W = diag(weights). The box is *inside* the problem, never clipped afterwards, and so are
the fixed rows rlo <= K u <= rhi (``fixed_rows``: limits on joint combinations, e.g. the
FANUC J2/J3 interaction limit, ``linear_limits.py``), hard in the slack problem too:
``LinearJerkRows`` keeps them reachable inside the box, so only safe-set rows give way.

Solver: DAQP (dual active-set, dense, C, PyPI ``daqp``). Measured on this problem size
(6 variables, 3 constraints + box, 2000 random active problems, this 2-core VM):
DAQP median 10 us / p99 34 us, quadprog 23 / 59 us, proxsuite dense 50-90 / 124-195 us,
OSQP 392 / 872 us (and only 1e-8 accurate). DAQP is exact (active set), handles the
box as simple bounds natively and reports infeasibility, which we need for the slack
fallback. Two exact shortcuts come first: nothing to do when u_ref is already feasible,
and the single-constraint closed form when its result lies inside the box (then it is
the QP optimum, because it is optimal without the box and feasible with it).

The shortcuts and DAQP's data are one compiled pass (``kernels.projection_shortcuts``);
only DAQP's own update and solve remain as calls. The hard problem of each row count
keeps one DAQP workspace (``daqp.Model``: set up
once, then only its data updated; no allocation per solve).

Infeasible hard problem: a second QP with one slack per constraint, rows normalised so
that a slack is in control units, cost slack_weight * s^2 (lab M = 1e4), s >= 0.
If that fails too the caller gets ``FAILED`` and must fall back to a protective stop.
"""

from __future__ import annotations

from enum import IntEnum

import daqp
import numpy as np

__all__ = ["ProjectionResult", "SafetyProjection", "project_single"]

_INF = 1e30


class ProjectionResult(IntEnum):
    UNCHANGED = 0      # u_ref already satisfies everything
    PROJECTED = 1      # hard constraints met (closed form or QP)
    SLACK = 2          # hard problem infeasible inside the box; minimal violation
    FAILED = -1        # even the slack problem failed: protective stop


def project_single(u_ref: np.ndarray, L: np.ndarray, S: float, weights: np.ndarray) -> np.ndarray | None:
    """Closed form for one constraint L u <= S and no box:
    u* = u_ref - W^-1 L^T max(0, L u_ref - S) / (L W^-1 L^T); None when L = 0 and the
    constraint is violated (no control can satisfy it)."""
    winv_l = L / weights
    excess = float(L @ u_ref) - S
    if excess <= 0.0:
        return u_ref.copy()
    denom = float(L @ winv_l)
    if denom <= 1e-15:
        return None
    return u_ref - winv_l * (excess / denom)


class SafetyProjection:
    """Preallocated QP for ``n`` controls and at most ``max_constraints`` constraints."""

    def __init__(self, n: int, max_constraints: int, weights=None, slack_weight: float = 1e4,
                 tolerance: float = 1e-9, fixed_rows: np.ndarray | None = None) -> None:
        from handover.control import kernels    # numba: loaded by the first projection built
        self._shortcuts = kernels.projection_shortcuts
        self._clip_solution = kernels.clip_solution
        self._fill_hard = kernels.hard_problem_data
        self.n = int(n)
        self.max_constraints = int(max_constraints)
        self.K = np.zeros((0, n)) if fixed_rows is None else np.array(fixed_rows, dtype=float)
        self.h = h = self.K.shape[0]
        self.weights = np.ones(n) if weights is None else np.array(weights, dtype=float)
        self.slack_weight = float(slack_weight)
        self.tolerance = float(tolerance)
        self._H = np.diag(self.weights)
        self._f = np.zeros(n)
        self.last_slack = np.zeros(max_constraints)   # slack of the last solve (control units)
        # per active-constraint count m: preallocated hard / slack problems
        self._hard = {}
        self._soft = {}
        self._models: dict[int, daqp.Model] = {}       # DAQP workspaces of the hard problems
        self._A = {}
        self._no_rows = np.zeros(0)
        for m in range(0 if h else 1, max_constraints + 1):
            r = m + h
            self._hard[m] = (np.zeros(n + r), np.zeros(n + r), np.zeros(n + r, dtype=np.int32))
            A = np.zeros((r, n))
            A[m:] = self.K
            self._A[m] = A
            # slack problem: variables (u, s (m)); rows: m safe-set rows with their slack,
            # then the h fixed rows, hard
            hs = np.zeros((n + m, n + m))
            hs[:n, :n] = self._H
            hs[n:, n:] = np.eye(m) * self.slack_weight
            As = np.zeros((r, n + m))
            As[:m, n:] = -np.eye(m)
            As[m:, :n] = self.K
            self._soft[m] = (hs, np.zeros(n + m), As, np.zeros(n + m + r), np.zeros(n + m + r),
                             np.zeros(n + m + r, dtype=np.int32))
        if not h:                          # m = 0 never reaches the QP without fixed rows
            self._hard[0] = (np.zeros(n), np.zeros(n), np.zeros(n, dtype=np.int32))
            self._A[0] = np.zeros((0, n))
        self._candidate = np.zeros(n)
        self._warm_up()

    def _warm_up(self) -> None:
        """Run both kernels once (compile or load them now, not in a tick)."""
        n, h = self.n, self.h
        lo, hi, u = np.full(n, -1.0), np.ones(n), np.zeros(n)
        m = min(1, self.max_constraints)
        self.solve(u, np.zeros((1, n)), np.zeros(1), m, lo, hi, u.copy(), np.zeros(h), np.zeros(h))
        self._clip_solution(u, lo, hi, u.copy())

    def solve(self, u_ref: np.ndarray, L: np.ndarray, S: np.ndarray, m: int,
              lo: np.ndarray, hi: np.ndarray, u_out: np.ndarray,
              rlo: np.ndarray | None = None, rhi: np.ndarray | None = None) -> ProjectionResult:
        """Project ``u_ref`` onto {L[:m] u <= S[:m], lo <= u <= hi, rlo <= K u <= rhi}
        into ``u_out`` (``rlo``/``rhi``: the fixed rows' bounds, needed when K has rows)."""
        self.last_slack[:] = 0.0
        if self.h == 0:
            rlo = rhi = self._no_rows
        bu, bl, _ = self._hard[m]
        A = self._A[m]
        code = self._shortcuts(u_ref, L, S, m, lo, hi, self.K, rlo, rhi, self.tolerance,
                               self.weights, u_out, self._candidate, A, bu, bl, self._f)
        if code == ProjectionResult.UNCHANGED:
            return ProjectionResult.UNCHANGED
        if code == ProjectionResult.PROJECTED:
            return ProjectionResult.PROJECTED
        if self._run_hard(m, lo, hi, u_out):
            return ProjectionResult.PROJECTED
        if self._solve_slack(u_ref, L[:m], S[:m], m, lo, hi, u_out, rlo, rhi):
            return ProjectionResult.SLACK
        return ProjectionResult.FAILED

    def _solve_hard(self, u_ref, Lm, Sm, m, lo, hi, u_out, rlo=None, rhi=None) -> bool:
        """The hard QP alone (no shortcut), u_out its solution; False if DAQP fails."""
        if self.h == 0:
            rlo = rhi = self._no_rows
        bu, bl, _ = self._hard[m]
        self._fill_hard(u_ref, Lm, Sm, m, lo, hi, rlo, rhi, self.weights, self._A[m], bu, bl,
                        self._f)
        return self._run_hard(m, lo, hi, u_out)

    def _run_hard(self, m: int, lo: np.ndarray, hi: np.ndarray, u_out: np.ndarray) -> bool:
        """DAQP on the hard problem whose data are filled in (``kernels.hard_problem_data``)."""
        bu, bl, sense = self._hard[m]
        A = self._A[m]
        model = self._models.get(m)
        if model is None:                  # set up once per row count, then only updated
            model = self._models[m] = daqp.Model()
            if model.setup(self._H, self._f, A.copy(), bu, bl, sense)[0] < 0:
                del self._models[m]
                return False
        elif model.update(f=self._f, A=A, bupper=bu, blower=bl) < 0:
            return False
        x, _, exitflag, _ = model.solve()
        return exitflag == 1 and self._clip_solution(x, lo, hi, u_out)

    def _solve_slack(self, u_ref, Lm, Sm, m, lo, hi, u_out, rlo=None, rhi=None) -> bool:
        n = self.n
        if self.h == 0:
            rlo = rhi = self._no_rows
        H, f, A, bu, bl, sense = self._soft[m]
        norms = np.linalg.norm(Lm, axis=1)
        norms[norms == 0.0] = 1.0
        A[:m, :n] = Lm / norms[:, None]                # row i: L_i/|L_i| u - s_i <= S_i/|L_i|
        f[:n] = -self.weights * u_ref
        bu[:n] = hi
        bl[:n] = lo
        bu[n:n + m] = _INF                             # s >= 0
        bl[n:n + m] = 0.0
        bu[n + m:n + 2 * m] = Sm / norms
        bl[n + m:n + 2 * m] = -_INF
        bu[n + 2 * m:] = rhi
        bl[n + 2 * m:] = rlo
        x, _, exitflag, _ = daqp.solve(H, f, A, bu, bl, sense)
        if exitflag != 1 or not np.isfinite(x).all():
            return False
        np.clip(x[:n], lo, hi, out=u_out)  # only the solver's ~1e-9 tolerance on the box
        self.last_slack[:m] = x[n:]
        return True
