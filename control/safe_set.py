"""What SSA and JSSA share: the per-cycle input/output buffers, the result codes, and the
projection of the nominal control onto the active safe-set constraints and the box.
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
    """Nominal control, joint state, the pair kinematics and the viable box (lo, hi)."""

    __slots__ = ("u_ref", "q", "dq", "ddq", "pairs", "lo", "hi")

    def __init__(self, n: int, pairs: PairKinematics) -> None:
        self.u_ref = np.zeros(n)
        self.q = np.zeros(n)
        self.dq = np.zeros(n)
        self.ddq = np.zeros(n)
        self.pairs = pairs
        self.lo = np.zeros(n)
        self.hi = np.zeros(n)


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

    A subclass defines ``_constraints`` (its index and rows) and ``_stop`` (its
    protective stop for the control it filters).
    """

    min_gradient = 0.02   # m/rad: sum |n^T J| below which a pair counts as immovable

    def __init__(self, limits: JointLimits, dt: float, max_pairs: int, slack_weight: float,
                 margin: float, weights=None) -> None:
        n = limits.n
        self.n = n
        self.dt = float(dt)
        self.limits = limits
        self.max_constraints = int(max_pairs)
        self.margin = float(margin)
        self.qp = SafetyProjection(n, max_pairs, weights=weights, slack_weight=slack_weight)
        self._L = np.zeros((max_pairs, n))
        self._S = np.zeros(max_pairs)

    def step(self, inp: SafetyInput, out: SafetyOutput) -> SafetyResult:
        """One cycle: check the input, build the rows of the active pairs, project."""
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
            np.clip(inp.u_ref, inp.lo, inp.hi, out=out.u)
            return SafetyResult.INACTIVE
        d, phi, L, S = self._constraints(pk, count)
        out.min_distance = float(d.min())
        return self._project(inp, out, L, S, phi)

    def _project(self, inp: SafetyInput, out: SafetyOutput, L: np.ndarray, S: np.ndarray,
                 phi: np.ndarray) -> SafetyResult:
        count = inp.pairs.count
        out.phi[:] = -np.inf
        out.phi[:count] = phi
        # A pair whose robot capsule the joints cannot move along the normal (the base,
        # the shoulder for a radial approach) gives a row L ~ 0 that no control can
        # satisfy; in the slack QP it would drive u to the box for nothing. Such pairs
        # are left out of the projection and watched: inside the margin they stop the robot.
        movable = np.abs(inp.pairs.nJ[:count]).sum(axis=1) >= self.min_gradient
        if bool((~movable & (inp.pairs.distance[:count] < self.margin)).any()):
            self._stop(inp, out)
            out.active = 0
            out.max_slack = 0.0
            return SafetyResult.PROTECTIVE_STOP
        active = (phi >= 0.0) & movable
        m = int(active.sum())
        if m > self.max_constraints:          # keep the most violated pairs
            order = np.argsort(-np.where(active, phi, -np.inf))[:self.max_constraints]
            active = np.zeros(count, dtype=bool)
            active[order] = True
            m = self.max_constraints
        out.active = m
        out.max_slack = 0.0
        if m:
            self._L[:m] = L[active]
            self._S[:m] = S[active]
        res = self.qp.solve(inp.u_ref, self._L, self._S, m, inp.lo, inp.hi, out.u)
        if res == ProjectionResult.FAILED or not np.isfinite(out.u).all():
            self._stop(inp, out)
            return SafetyResult.PROTECTIVE_STOP
        if res == ProjectionResult.SLACK:
            out.max_slack = float(self.qp.last_slack[:m].max())
            return SafetyResult.SLACK
        if m == 0:
            return SafetyResult.INACTIVE
        return SafetyResult.PROJECTED

    def _inputs_finite(self, inp: SafetyInput) -> bool:
        """Every input finite (a sum is non-finite as soon as one term is: one check each)."""
        c = inp.pairs.count
        pk = inp.pairs
        total = (inp.u_ref.sum() + inp.q.sum() + inp.dq.sum() + inp.ddq.sum() + pk.p[:c].sum()
                 + pk.v[:c].sum() + pk.a[:c].sum() + pk.nJ[:c].sum() + pk.j_drift[:c].sum())
        return math.isfinite(float(total))
