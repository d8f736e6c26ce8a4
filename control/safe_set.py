"""What SSA and JSSA share: the per-cycle input/output buffers, the result codes, and the
projection of the nominal control onto the active safe-set constraints, the box and the
fixed rows (limits on joint combinations, ``linear_limits.py``: the FANUC J2/J3 limit).
"""

from __future__ import annotations

import math
from enum import IntEnum

import numpy as np

from handover.control.joint_bounds import JointLimits
from handover.control.qp import ProjectionResult, SafetyProjection
from handover.control.relative_kinematics import PairKinematics

__all__ = ["SafetyResult", "SafetyInput", "SafetyOutput", "SafeSetFilter"]


class SafetyResult(IntEnum):
    """Outcome of one safety-filter cycle."""

    INACTIVE = 0          # every phi < 0: u = u_ref
    PROJECTED = 1         # constraints met by the projection
    SLACK = 2             # infeasible inside the bounds: minimal violation
    PROTECTIVE_STOP = 3   # projection failed: maximum-deceleration stop
    ERROR_INPUT = -1      # non-finite input: protective stop


class SafetyInput:
    """Nominal control, joint state, the pair kinematics, the viable box (lo, hi) and the
    viable bounds of the fixed rows (row_lo <= K u <= row_hi, ``rows`` of them)."""

    __slots__ = ("u_ref", "q", "dq", "ddq", "pairs", "lo", "hi", "row_lo", "row_hi")

    def __init__(self, n: int, pairs: PairKinematics, rows: int = 0) -> None:
        self.u_ref = np.zeros(n)
        self.q = np.zeros(n)
        self.dq = np.zeros(n)
        self.ddq = np.zeros(n)
        self.pairs = pairs
        self.lo = np.zeros(n)
        self.hi = np.zeros(n)
        self.row_lo = np.zeros(rows)
        self.row_hi = np.zeros(rows)


class SafetyOutput:
    """Safe control and what the filter saw (phi per pair, active count, slack)."""

    __slots__ = ("u", "phi", "active", "max_slack", "min_distance")

    def __init__(self, n: int, k: int) -> None:
        self.u = np.zeros(n)
        self.phi = np.full(k, -np.inf)
        self.active = 0
        self.max_slack = 0.0
        self.min_distance = np.inf


class SafeSetFilter:
    """What SSA and JSSA share: active-pair selection, projection and the fallbacks.

    A subclass defines ``_index`` (d and phi per pair), ``_rows`` (the constraint rows
    L u <= S, built only when some pair is active; None when a term they need is not
    finite) and ``_stop`` (its protective stop for the control it filters).
    ``fixed_rows`` (h, n): the rows K of the linear limits, always in the projection.
    """

    min_gradient = 0.02   # m/rad: sum |n^T J| below which a pair counts as immovable

    def __init__(self, limits: JointLimits, dt: float, max_pairs: int, slack_weight: float,
                 margin: float, weights=None, fixed_rows: np.ndarray | None = None) -> None:
        n = limits.n
        self.n = n
        self.dt = float(dt)
        self.limits = limits
        self.max_constraints = int(max_pairs)
        self.margin = float(margin)
        self.qp = SafetyProjection(n, max_pairs, weights=weights, slack_weight=slack_weight,
                                   fixed_rows=fixed_rows)
        self._L = np.zeros((max_pairs, n))
        self._S = np.zeros(max_pairs)

    def step(self, inp: SafetyInput, out: SafetyOutput) -> SafetyResult:
        """One cycle: check the input, the index of every pair, project onto the active rows."""
        pk = inp.pairs
        count = pk.count
        if not self._inputs_finite(inp):
            self._stop(inp, out)
            return SafetyResult.ERROR_INPUT
        if count == 0:
            out.phi[:] = -np.inf
            out.active = 0
            out.max_slack = 0.0
            out.min_distance = np.inf
            return self.within_limits(inp, out)
        d, phi = self._index(pk, count)
        out.min_distance = float(d.min())
        out.phi[:] = -np.inf
        out.phi[:count] = phi
        out.max_slack = 0.0
        # A pair whose robot capsule the joints cannot move along the normal (the base,
        # the shoulder for a radial approach) gives a row L ~ 0 that no control can
        # satisfy; in the slack QP it would drive u to the box for nothing. Such pairs
        # are left out of the projection and watched: inside the margin they stop the robot.
        movable = np.abs(pk.nJ[:count]).sum(axis=1) >= self.min_gradient
        if bool((~movable & (pk.distance[:count] < self.margin)).any()):
            return self._protective_stop(inp, out)
        active = (phi >= 0.0) & movable
        m = int(np.count_nonzero(active))
        out.active = 0
        if m == 0:                    # nobody near: no rows, no jerk terms
            return self.within_limits(inp, out)
        rows = self._rows(pk, count)
        if rows is None:
            self._stop(inp, out)
            return SafetyResult.ERROR_INPUT
        L, S = rows
        if m > self.max_constraints:          # keep the most violated pairs
            order = np.argsort(-np.where(active, phi, -np.inf))[:self.max_constraints]
            active = np.zeros(count, dtype=bool)
            active[order] = True
            m = self.max_constraints
        out.active = m
        self._L[:m] = L[active]
        self._S[:m] = S[active]
        res = self.qp.solve(inp.u_ref, self._L, self._S, m, inp.lo, inp.hi, out.u,
                            inp.row_lo, inp.row_hi)
        if res == ProjectionResult.FAILED or not math.isfinite(float(out.u.sum())):
            return self._protective_stop(inp, out)
        if res == ProjectionResult.SLACK:
            out.max_slack = float(self.qp.last_slack[:m].max())
            return SafetyResult.SLACK
        return SafetyResult.PROJECTED

    def within_limits(self, inp: SafetyInput, out: SafetyOutput) -> SafetyResult:
        """u_ref projected onto the box and the fixed rows only (no pair is active, or the
        safety filter is off: the limits hold either way)."""
        self.project_onto_limits(inp.u_ref, inp, out.u)
        return SafetyResult.INACTIVE

    def project_onto_limits(self, u: np.ndarray, inp: SafetyInput, u_out: np.ndarray) -> None:
        """The control nearest ``u`` inside the box and the fixed rows (box clip when the
        projection fails: the rows are then beyond reach this cycle)."""
        res = self.qp.solve(u, self._L, self._S, 0, inp.lo, inp.hi, u_out, inp.row_lo, inp.row_hi)
        if res == ProjectionResult.FAILED:
            np.clip(u, inp.lo, inp.hi, out=u_out)

    def _protective_stop(self, inp: SafetyInput, out: SafetyOutput) -> SafetyResult:
        self._stop(inp, out)
        out.active = 0
        out.max_slack = 0.0
        return SafetyResult.PROTECTIVE_STOP

    def _inputs_finite(self, inp: SafetyInput) -> bool:
        """Every input finite (a sum is non-finite as soon as one term is: one check each).

        The jerk drift is checked where it is used (``_rows``): it is computed lazily."""
        c = inp.pairs.count
        pk = inp.pairs
        total = (inp.u_ref.sum() + inp.q.sum() + inp.dq.sum() + inp.ddq.sum() + pk.p[:c].sum()
                 + pk.v[:c].sum() + pk.a[:c].sum() + pk.nJ[:c].sum())
        return math.isfinite(float(total))
