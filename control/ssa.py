"""SSA: the acceleration-based safe set algorithm (Kinova), one projection per cycle.

Per active pair (phi >= 0):  phi = d_m^2 - d|d| - k d',  phi' = -2|d| d' - k d'' <= -eta,
i.e. L u <= S with L = -k n^T J, S = -eta + 2|d| d' + k d''(u = 0)  (safety_index.py),
then the same projection as JSSA with the viable acceleration box (``AccelBox``:
acceleration, velocity and position limits) inside the QP, slack when infeasible and a
protective stop (maximum deceleration, velocity to zero within a_max) when that fails.

Defaults: k = 1.5 s, eta = 0.5 m^2/s (spark's real-robot eta), margin 0.05 m. The
algorithms.md start values (k = 1, eta = 0.1) let a 1.6 m/s human reach the margin
(0.002 m worst case in the closed-loop suite): with the Gen3's 1 rad/s^2 on J1-J4 the
arm needs the earlier reaction of a larger k, and eta = 0.5 recovers from the phi > 0
steps that 30 Hz perception and pair switches cause. Worst cases in docs/control.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from handover.control.joint_bounds import JointLimits
from handover.control.safe_set import SafetyInput, SafetyOutput, SafetyResult, SafeSetFilter
from handover.errors import ConfigError

__all__ = ["SSAParams", "SSA"]


@dataclass(frozen=True)
class SSAParams:
    margin: float = 0.05
    k: float = 1.5
    eta: float = 0.5
    slack_weight: float = 1e4
    max_pairs: int = 3            # constraints in the QP (inside the margin first, then largest phi)
    candidates: int = 6           # closest pairs evaluated each tick

    def __post_init__(self) -> None:
        for name in ("margin", "k", "eta", "slack_weight"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ConfigError(f"{name} = {v} must be finite and >= 0", field=name)
        if self.k <= 0:
            raise ConfigError(f"k = {self.k} must be > 0 (the acceleration enters phi' through k)", field="k")
        if not 1 <= self.max_pairs <= 8:
            raise ConfigError(f"max_pairs = {self.max_pairs} is outside 1 <= max_pairs <= 8", field="max_pairs")
        if not self.max_pairs <= self.candidates <= 16:
            raise ConfigError(f"candidates = {self.candidates} is outside max_pairs <= candidates <= 16",
                              field="candidates")


class SSA(SafeSetFilter):
    """Acceleration safe-set filter for the Kinova; ``step(inp, out) -> SafetyResult``.

    ``inp.ddq`` is unused (the control is the acceleration itself).
    """

    def __init__(self, params: SSAParams, limits: JointLimits, dt: float, weights=None) -> None:
        super().__init__(limits, dt, params.max_pairs, params.slack_weight, params.margin, weights)
        self.params = params
        # safety_index.ssa_index and ssa_constraint_terms: phi = m^2 - d|d| - k d';
        # L = -k n^T J, S = -eta + 2|d| d' + k (d'' with zero acceleration)
        self._phi_d1, self._phi_d2 = params.k, 0.0
        self._row_gain, self._row_d2, self._row_d3 = params.k, params.k, 0.0
        self._eta = params.eta

    def _stop(self, inp: SafetyInput, out: SafetyOutput) -> None:
        """Velocity to zero as fast as a_max allows, without overshooting zero."""
        if np.isfinite(inp.dq).all():
            np.clip(-inp.dq / self.dt, -self.limits.a_max, self.limits.a_max, out=out.u)
        else:
            out.u[:] = 0.0
