"""JSSA: the jerk-based safe set algorithm (FANUC), one projection of the joint jerk per cycle.

Per active robot/human capsule pair (phi >= 0):
    phi = d_m^2 - d|d| - k1 d' - k2 d'',   phi' <= -eta  <=>  L u <= S   (safety_index.py)
then u* = argmin |u - u_ref|_W^2 s.t. every L_i u <= S_i and the viable jerk box
(``JerkBox``: jerk, acceleration, velocity and position limits) and the viable rows of
the linear limits (``LinearJerkRows``: the FANUC J2/J3 interaction limit) *inside* the QP.
Infeasible: slack QP (minimal violation within the box). If that fails, or an input is
not finite: protective stop (``BrakingProfile``: maximum-deceleration jerk within the bounds).

Parameters (why not the lab's k1 = 0.1, k2 = 0.001): the jerk enters phi' only through
k2 n^T J u, so with k2 = 0.001 and |n^T J| < 1 m/rad a whole FANUC jerk bound (47-290
rad/s^3) moves phi' by < 0.3 m^2/s^2 while k1 d'' alone reaches several m^2/s^2 as soon as
the arm brakes or the human accelerates: the constraint is infeasible exactly when it
matters, and the index reacts only at d ~ sqrt(k1 |d'|), i.e. 0.4 m at 1.6 m/s, too late
for a jerk-limited arm. The lab values stay available as ``JSSAParams.lab()`` and the
closed-loop tests show them failing. ``JSSAParams()`` (k1 = 2.0 s, k2 = 0.6 s^2,
eta = 0.5 m^2/s) react early (d ~ 1.8 m at 1.6 m/s closing speed), give the jerk a gain
the bounds can use, and recover quickly from phi > 0 (pair switches, 30 Hz perception
steps); they were chosen with the closed-loop suite (tests/test_control_sim_*.py): humans
at 0.5/1.0/1.6 m/s from four directions keep the distance above the margin
(docs/control.md has the numbers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from handover.control.jpc import BrakingProfile
from handover.control.joint_bounds import JointLimits
from handover.control.safe_set import SafetyInput, SafetyOutput, SafetyResult, SafeSetFilter
from handover.errors import ConfigError

__all__ = ["SafetyResult", "JSSAParams", "JSSA", "SafetyInput", "SafetyOutput"]


@dataclass(frozen=True)
class JSSAParams:
    margin: float = 0.05          # d_m, surface distance (m); radii are in d already
    k1: float = 2.0               # s
    k2: float = 0.6               # s^2
    eta: float = 0.5              # m^2/s
    slack_weight: float = 1e4
    max_pairs: int = 3            # constraints in the QP (inside the margin first, then largest phi)
    candidates: int = 6           # closest pairs evaluated each tick

    def __post_init__(self) -> None:
        for name in ("margin", "k1", "k2", "eta", "slack_weight"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ConfigError(f"{name} = {v} must be finite and >= 0", field=name)
        if self.k2 <= 0:
            raise ConfigError(f"k2 = {self.k2} must be > 0 (the jerk enters phi' through k2)", field="k2")
        if not 1 <= self.max_pairs <= 8:
            raise ConfigError(f"max_pairs = {self.max_pairs} is outside 1 <= max_pairs <= 8", field="max_pairs")
        if not self.max_pairs <= self.candidates <= 16:
            raise ConfigError(f"candidates = {self.candidates} is outside max_pairs <= candidates <= 16",
                              field="candidates")

    @classmethod
    def lab(cls) -> JSSAParams:
        """CMU Stream_Motion_Controller values (k1 = 0.1, k2 = 0.001); too weak, see above."""
        return cls(k1=0.1, k2=0.001, eta=0.05)


class JSSA(SafeSetFilter):
    """Jerk safe-set filter for the FANUC; ``step(inp, out) -> SafetyResult``."""

    def __init__(self, params: JSSAParams, limits: JointLimits, dt: float, weights=None,
                 fixed_rows: np.ndarray | None = None) -> None:
        super().__init__(limits, dt, params.max_pairs, params.slack_weight, params.margin, weights,
                         fixed_rows)
        self.params = params
        self._brake = BrakingProfile(limits, dt)
        # safety_index.jssa_index and jssa_constraint_terms: phi = m^2 - d|d| - k1 d' - k2 d'';
        # L = -k2 n^T J, S = -eta + 2|d| d' + k1 d'' + k2 (d''' with zero jerk)
        self._phi_d1, self._phi_d2 = params.k1, params.k2
        self._row_gain, self._row_d2, self._row_d3 = params.k2, params.k1, params.k2
        self._eta = params.eta

    def _prepare_rows(self, pk) -> None:
        """The rows need the jerk drift: its second kinematics pass runs only now."""
        pk.ensure_jerk()

    def _stop(self, inp: SafetyInput, out: SafetyOutput) -> None:
        if np.isfinite(inp.dq).all() and np.isfinite(inp.ddq).all() and np.isfinite(inp.q).all():
            self._brake.step(inp.q, inp.dq, inp.ddq, out.u)
            if math.isfinite(float(inp.lo.sum() + inp.hi.sum() + inp.row_lo.sum() + inp.row_hi.sum())):
                self.project_onto_limits(out.u.copy(), inp, out.u)
        else:
            out.u[:] = 0.0
