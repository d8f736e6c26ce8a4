"""Distance derivatives from the relative kinematics, and the SSA / JSSA safety indices.

For one robot/human capsule pair with witness points on the capsule axes:
p = p_r - p_h, v, a, j its time derivatives, rho = |p|, n = p/rho, d = rho - r_r - r_h:

    d'   = n.v
    d''  = n.a + (|v|^2 - d'^2)/rho
    d''' = n.j + 3[(v.a - d' n.a)/rho - d'(|v|^2 - d'^2)/rho^2]

(derived by differentiating rho = |p|; checked against finite differences in the tests).
The robot's control enters j (jerk control, FANUC) or a (acceleration control, Kinova)
through n^T J u, so each index gives one linear constraint L u <= S per pair:

- JSSA:  phi = d_m^2 - d^2 - k1 d' - k2 d'',  phi' = -2 d d' - k1 d'' - k2 d''' <= -eta
         L = -k2 n^T J,  S = -eta + 2 d d' + k1 d'' + k2 (d''' - n^T J u)
- SSA:   phi = d_m^2 - d^2 - k d',            phi' = -2 d d' - k d'' <= -eta
         L = -k n^T J,   S = -eta + 2 d d' + k (d'' - n^T J u)

All functions work on K pairs at once: arrays (K, 3) for vectors, (K,) for scalars.
"""

from __future__ import annotations

import numpy as np

__all__ = ["distance_derivatives", "jssa_index", "jssa_constraint_terms", "ssa_index",
           "ssa_constraint_terms", "RHO_MIN"]

RHO_MIN = 1e-6   # guards the divisions by rho when two axes touch


def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.einsum("ki,ki->k", x, y)


def distance_derivatives(p: np.ndarray, v: np.ndarray, a: np.ndarray, j: np.ndarray | None,
                         radius_sum: np.ndarray):
    """(d, d', d'', d''' or None, n, rho) for K pairs; ``j`` may be None (no d''').

    ``p, v, a, j`` are the relative (robot minus human) position, velocity, acceleration,
    jerk of the witness points; ``radius_sum`` = r_r + r_h.
    """
    rho = np.sqrt(_dot(p, p))
    rho = np.maximum(rho, RHO_MIN)
    n = p / rho[:, None]
    d = rho - radius_sum
    d1 = _dot(n, v)
    vv = _dot(v, v)
    na = _dot(n, a)
    tangential = np.maximum(vv - d1 * d1, 0.0)
    d2 = na + tangential / rho
    if j is None:
        return d, d1, d2, None, n, rho
    d3 = _dot(n, j) + 3.0 * ((_dot(v, a) - d1 * na) / rho - d1 * tangential / (rho * rho))
    return d, d1, d2, d3, n, rho


def jssa_index(d, d1, d2, margin: float, k1: float, k2: float):
    """phi = d_m^2 - d^2 - k1 d' - k2 d'' (relative degree one in jerk)."""
    return margin * margin - d * d - k1 * d1 - k2 * d2


def jssa_constraint_terms(d, d1, d2, d3_drift, nJ, k1: float, k2: float, eta: float):
    """(L (K, N), S (K,)) of phi' <= -eta; ``d3_drift`` = d''' with zero joint jerk."""
    L = -k2 * nJ
    S = -eta + 2.0 * d * d1 + k1 * d2 + k2 * d3_drift
    return L, S


def ssa_index(d, d1, margin: float, k: float):
    """phi = d_m^2 - d^2 - k d' (relative degree one in acceleration)."""
    return margin * margin - d * d - k * d1


def ssa_constraint_terms(d, d1, d2_drift, nJ, k: float, eta: float):
    """(L (K, N), S (K,)) of phi' <= -eta; ``d2_drift`` = d'' with zero joint acceleration."""
    L = -k * nJ
    S = -eta + 2.0 * d * d1 + k * d2_drift
    return L, S
