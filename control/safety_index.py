"""Distance derivatives from the relative kinematics, and the SSA / JSSA safety indices.

For one robot/human capsule pair with witness points on the capsule axes:
p = p_r - p_h, v, a, j its time derivatives, rho = |p|, n = p/rho, d = rho - r_r - r_h:

    d'   = n.v
    d''  = n.a + (|v|^2 - d'^2)/rho
    d''' = n.j + 3[(v.a - d' n.a)/rho - d'(|v|^2 - d'^2)/rho^2]

(derived by differentiating rho = |p|; checked against finite differences in the tests).
The robot's control enters j (jerk control, FANUC) or a (acceleration control, Kinova)
through n^T J u, so each index gives one linear constraint L u <= S per pair:

- JSSA:  phi = d_m^2 - d|d| - k1 d' - k2 d'', phi' = -2|d| d' - k1 d'' - k2 d''' <= -eta
         L = -k2 n^T J,  S = -eta + 2|d| d' + k1 d'' + k2 (d''' - n^T J u)
- SSA:   phi = d_m^2 - d|d| - k d',           phi' = -2|d| d' - k d'' <= -eta
         L = -k n^T J,   S = -eta + 2|d| d' + k (d'' - n^T J u)

Why d|d| where the paper writes d^2: its d is a distance between points, never negative;
ours is the surface distance of two capsules, negative once they overlap. With d^2 the
index fell again past d = 0 (at rest phi < 0, "safe", for any d < -d_m) and the row's
2 d d' term changed sign there, so moving deeper into the person loosened the
constraint; on the Gen3 a hand reaching across the tool's path went 0.126 m into it
(the reach_across_deliver_kinova scenario). d|d| equals d^2 for d >= 0 and keeps phi
growing, and the row tightening, the deeper the overlap.

All functions work on K pairs at once: arrays (K, 3) for vectors, (K,) for scalars.
They are the numpy definition of these terms (analysis, tests); the control tick computes
the same expressions in one compiled pass (``kernels.screen_pairs``/``constraint_rows``),
and a test checks the filters give the same result either way.
"""

from __future__ import annotations

import numpy as np

__all__ = ["DistanceRates", "distance_derivatives", "jssa_index", "jssa_constraint_terms", "ssa_index",
           "ssa_constraint_terms", "RHO_MIN"]

RHO_MIN = 1e-6   # guards the divisions by rho when two axes touch


_dot = np.vecdot      # row-wise dot product of (K, 3) arrays


class DistanceRates:
    """d, d', d'' of K pairs, and d''' on demand from the same intermediate terms (JSSA
    needs d''' only when a pair is active)."""

    __slots__ = ("d", "d1", "d2", "n", "rho", "na", "tangential")

    def __init__(self, p: np.ndarray, v: np.ndarray, a: np.ndarray, radius_sum: np.ndarray) -> None:
        rho = np.maximum(np.sqrt(_dot(p, p)), RHO_MIN)
        n = p / rho[:, None]
        d1 = _dot(n, v)
        na = _dot(n, a)
        tangential = np.maximum(_dot(v, v) - d1 * d1, 0.0)
        self.d = rho - radius_sum
        self.d1 = d1
        self.d2 = na + tangential / rho
        self.n, self.rho, self.na, self.tangential = n, rho, na, tangential

    def third(self, v: np.ndarray, a: np.ndarray, j: np.ndarray) -> np.ndarray:
        """d''' for the relative jerk ``j`` (``v``, ``a``: the same pairs' as in the constructor)."""
        rho, d1 = self.rho, self.d1
        return _dot(self.n, j) + 3.0 * ((_dot(v, a) - d1 * self.na) / rho - d1 * self.tangential / (rho * rho))


def distance_derivatives(p: np.ndarray, v: np.ndarray, a: np.ndarray, j: np.ndarray | None,
                         radius_sum: np.ndarray):
    """(d, d', d'', d''' or None, n, rho) for K pairs; ``j`` may be None (no d''').

    ``p, v, a, j`` are the relative (robot minus human) position, velocity, acceleration,
    jerk of the witness points; ``radius_sum`` = r_r + r_h.
    """
    r = DistanceRates(p, v, a, radius_sum)
    d3 = None if j is None else r.third(v, a, j)
    return r.d, r.d1, r.d2, d3, r.n, r.rho


def jssa_index(d, d1, d2, margin: float, k1: float, k2: float):
    """phi = d_m^2 - d |d| - k1 d' - k2 d'' (relative degree one in jerk)."""
    return margin * margin - d * np.abs(d) - k1 * d1 - k2 * d2


def jssa_constraint_terms(d, d1, d2, d3_drift, nJ, k1: float, k2: float, eta: float):
    """(L (K, N), S (K,)) of phi' <= -eta; ``d3_drift`` = d''' with zero joint jerk."""
    L = -k2 * nJ
    S = -eta + 2.0 * np.abs(d) * d1 + k1 * d2 + k2 * d3_drift
    return L, S


def ssa_index(d, d1, margin: float, k: float):
    """phi = d_m^2 - d |d| - k d' (relative degree one in acceleration)."""
    return margin * margin - d * np.abs(d) - k * d1


def ssa_constraint_terms(d, d1, d2_drift, nJ, k: float, eta: float):
    """(L (K, N), S (K,)) of phi' <= -eta; ``d2_drift`` = d'' with zero joint acceleration."""
    L = -k * nJ
    S = -eta + 2.0 * np.abs(d) * d1 + k * d2_drift
    return L, S
