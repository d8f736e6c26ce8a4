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

# what ``kernels.screen_pairs`` found
SCREEN_BAD_INPUT = -1     # an input is not finite
SCREEN_NO_PAIRS = 0       # no pair at all
SCREEN_STOP = 1           # an immovable pair inside the margin: protective stop
SCREEN_INACTIVE = 2       # no pair with phi >= 0 that the joints can move
SCREEN_ACTIVE = 3         # pairs selected for the projection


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

    A subclass sets the coefficients of its index, phi = margin^2 - d|d| - c1 d' - c2 d''
    (``_phi_d1``, ``_phi_d2``), and of its rows L u <= S, L = -gain n^T J and
    S = -eta + 2|d| d' + k_d2 d'' + k_d3 d''' (``_row_gain``, ``_row_d2``, ``_row_d3``,
    ``_eta``; ``kernels.constraint_rows``), ``_prepare_rows`` (what the rows need first:
    JSSA's jerk drift) and ``_stop`` (its protective stop for the control it filters).
    ``fixed_rows`` (h, n): the rows K of the linear limits, always in the projection.
    """

    min_gradient = 0.02   # m/rad: sum |n^T J| below which a pair counts as immovable
    _phi_d1 = _phi_d2 = _row_gain = _row_d2 = _row_d3 = _eta = 0.0

    def __init__(self, limits: JointLimits, dt: float, max_pairs: int, slack_weight: float,
                 margin: float, weights=None, fixed_rows: np.ndarray | None = None) -> None:
        from handover.control import kernels    # numba: loaded by the first filter built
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
        self._screen = kernels.screen_pairs
        self._constraint_rows = kernels.constraint_rows
        self._rates = np.zeros((0, 8))
        self._selected = np.zeros(0, dtype=np.int64)

    def _scratch(self, k: int) -> None:
        if self._rates.shape[0] < k:
            self._rates = np.zeros((k, 8))
            self._selected = np.zeros(k, dtype=np.int64)

    def warm_up(self, inp: SafetyInput, out: SafetyOutput) -> None:
        """Run the screening and row kernels once on these buffers' types (compile or load
        them now, not in a tick); the buffers are left as they were."""
        pk = inp.pairs
        self._scratch(pk.k)
        zero = np.zeros_like(inp.u_ref)
        self._screen(zero, zero, zero, zero, 0, pk.p, pk.v, pk.a, pk.slide, pk.nJ, pk.radius_sum,
                     pk.distance, self.margin, self._phi_d1, self._phi_d2, self.min_gradient,
                     self.max_constraints, out.phi.copy(), self._rates, self._selected)
        self._constraint_rows(self._selected, 0, 0, pk.p, pk.v, pk.a, pk.j_drift, pk.nJ,
                              self._rates, pk.radius_sum, self._row_gain, self._row_d2,
                              self._row_d3, self._eta, self._L, self._S)

    def step(self, inp: SafetyInput, out: SafetyOutput) -> SafetyResult:
        """One cycle: check the input, the index of every pair, project onto the active rows.

        The screening is one compiled pass (``kernels.screen_pairs``): every input finite,
        phi of every pair, the immovable pairs and the pairs for the projection. A pair
        whose robot capsule the joints cannot move along the normal (the base, the
        shoulder for a radial approach) gives a row L ~ 0 that no control can satisfy; in
        the slack QP it would drive u to the box for nothing. Such pairs are left out of
        the projection and watched: inside the margin they stop the robot. Of the pairs
        with phi >= 0 or inside the margin, the ``max_constraints`` most urgent go into
        the projection (inside the margin first, nearest first; then the largest phi).
        """
        pk = inp.pairs
        count = pk.count
        self._scratch(pk.k)
        code, m, min_d = self._screen(inp.u_ref, inp.q, inp.dq, inp.ddq, count, pk.p, pk.v, pk.a,
                                      pk.slide, pk.nJ, pk.radius_sum, pk.distance, self.margin,
                                      self._phi_d1, self._phi_d2, self.min_gradient,
                                      self.max_constraints, out.phi, self._rates, self._selected)
        if code == SCREEN_BAD_INPUT:
            self._stop(inp, out)
            return SafetyResult.ERROR_INPUT
        out.min_distance = min_d
        out.max_slack = 0.0
        out.active = 0
        if code == SCREEN_NO_PAIRS or code == SCREEN_INACTIVE:    # nobody near: no rows
            return self.within_limits(inp, out)
        if code == SCREEN_STOP:
            return self._protective_stop(inp, out)
        self._prepare_rows(pk)
        if not self._constraint_rows(self._selected, m, count, pk.p, pk.v, pk.a, pk.j_drift,
                                     pk.nJ, self._rates, pk.radius_sum, self._row_gain,
                                     self._row_d2, self._row_d3, self._eta, self._L, self._S):
            self._stop(inp, out)
            return SafetyResult.ERROR_INPUT
        out.active = m
        res = self.qp.solve(inp.u_ref, self._L, self._S, m, inp.lo, inp.hi, out.u,
                            inp.row_lo, inp.row_hi)
        if res == ProjectionResult.FAILED or not math.isfinite(float(out.u.sum())):
            return self._protective_stop(inp, out)
        if res == ProjectionResult.SLACK:
            out.max_slack = float(self.qp.last_slack[:m].max())
            return SafetyResult.SLACK
        return SafetyResult.PROJECTED

    def _prepare_rows(self, pk: PairKinematics) -> None:
        """What the rows need beyond the screening (SSA: nothing)."""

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
