"""Limits on a linear combination of joints, enforced as viable rows on the control.

Some robots limit a combination of joint angles that no per-joint box can express: the
FANUC controller's J3 axis is the forearm angle q3 - q2 (``models/fanuc_coupling.py``),
and a command with q3 - q2 outside -70..213 deg is refused by the Stream Motion client.
``LinearLimit(a, lower, upper)`` is such a limit on c = a.q. ``LinearJerkRows`` turns it
into an interval on a.u for the next jerk u, with the same viability logic as the per-joint
position side of ``JerkBox``: after one cycle inside the interval, c can still brake to
rest inside [lower, upper]. The rows go *inside* the safety projection (and into the
JPC's own projection), never clipped after it.

Braking model of c: jerk -J_c until c'' = -A_c, then -A_c, never more than one joint can
give alone. A_c = min_i |a_i| a_max_i over the joints in the combination: *any one* of
them can hold c'' there alone (``_brake_acceleration``). J_c is the strongest joint's
|a_i| j_max_i less every other one's (``_brake_jerk``): a joint that its own box holds
may be pinned at full jerk the wrong way for c (until 2026-12-21 J_c was the weakest
joint alone, and the lean-in scenario crossed the limit). Counting on one joint, not the
sum, is what keeps the rows feasible beside the per-joint box in the same QP. The summed
capability is not enough: a hostile push held against the FANUC limit (q3 braking its
own -70 deg limit at a_max, u3 <= 0) made a J_c of 0.5 (47 + 89) = 68 rad/s^3
unreachable for q2 (47) alone; the QP then had to slack the row
(tests/test_control_linear_limits.py). Velocity and acceleration of c get
no bound of their own: the per-joint bounds already imply |c'| <= sum |a_i| v_max_i, and
the client checks the coupled rates within those (``rt_loop.fanuc_pipeline.command_limits``
splits J3's budget between q2 and q3).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from handover.control.joint_bounds import JerkBox, JointLimits
from handover.control.qp import ProjectionResult, SafetyProjection
from handover.errors import ConfigError
from handover.models.fanuc_coupling import J3_FANUC_RANGE_RAD

__all__ = ["LinearLimit", "LinearJerkRows", "ViableJerkSet", "fanuc_j2_j3_limit",
           "linear_limits_for", "row_matrix"]

_FANUC_ID = "fanuc_lrmate200id7l"


@dataclass(frozen=True)
class LinearLimit:
    """lower <= a . q <= upper (rad); ``name`` appears in errors and logs."""

    a: np.ndarray
    lower: float
    upper: float
    name: str = "linear limit"

    def __post_init__(self) -> None:
        a = np.array(self.a, dtype=float).reshape(-1)
        if not (np.isfinite(a).all() and np.abs(a).sum() > 0):
            raise ConfigError(f"{self.name}: a = {a.tolist()} must be finite and not all zero",
                              field="a")
        if not (math.isfinite(self.lower) and math.isfinite(self.upper) and self.lower < self.upper):
            raise ConfigError(f"{self.name}: lower = {self.lower} must be below upper = {self.upper}"
                              " (both finite)", field="lower")
        a.setflags(write=False)
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "lower", float(self.lower))
        object.__setattr__(self, "upper", float(self.upper))

    def value(self, q: np.ndarray) -> float:
        return float(self.a @ q)

    def contains(self, q: np.ndarray, tol: float = 1e-9) -> bool:
        c = self.value(q)
        return self.lower - tol <= c <= self.upper + tol


def fanuc_j2_j3_limit(nq: int = 6) -> LinearLimit:
    """The FANUC J2/J3 interaction limit: J3_fanuc = q3 - q2 inside the controller's J3 range."""
    a = np.zeros(nq)
    a[1], a[2] = -1.0, 1.0
    lower, upper = J3_FANUC_RANGE_RAD
    return LinearLimit(a, lower, upper, name="J3_fanuc = q3 - q2")


def linear_limits_for(robot) -> tuple[LinearLimit, ...]:
    """The linear limits a ``RobotModel`` has beyond its per-joint box (FANUC: J2/J3)."""
    return (fanuc_j2_j3_limit(robot.nq),) if robot.id == _FANUC_ID else ()


def row_matrix(linear: Sequence[LinearLimit], n: int) -> np.ndarray:
    """(len(linear), n) read-only matrix of the rows a . u."""
    K = np.zeros((len(linear), n))
    for i, lim in enumerate(linear):
        if lim.a.shape != (n,):
            raise ConfigError(f"{lim.name}: a has {lim.a.size} entries, the robot {n} joints",
                              field="a")
        K[i] = lim.a
    K.setflags(write=False)
    return K


def _brake_jerk(name: str, reach: np.ndarray) -> float:
    """The jerk of c that braking can count on, from each joint's share |a_i| j_max_i:
    the strongest joint at full while every other one works against it at full. That is
    what a joint held by its own box can do: at its velocity limit and still
    accelerating, its box pins its jerk at the bound that takes the acceleration off,
    which may be the wrong way for c. The lean-in scenario showed it: q2 at its velocity
    limit with u2 at +j_max2 left c = q3 - q2 braking at j_max3 - j_max2 (10.7 rad/s^3
    where the model counted on the weaker joint alone, 11.8); c crossed -70 deg by 2 mrad,
    the Stream Motion client refused the command and the controller's buffer ran dry
    (MOTN-603). A combination whose other joints can outweigh the strongest has no such
    guarantee, and is refused rather than given a model known to fail."""
    shares = reach[reach > 0]
    guaranteed = 2.0 * float(shares.max()) - float(shares.sum())
    if guaranteed <= 0.0:
        raise ConfigError(f"{name}: no joint of the combination can brake it against the "
                          f"others (jerk shares {np.round(shares, 3).tolist()})", field="a")
    return guaranteed


def _brake_acceleration(reach: np.ndarray) -> float:
    """The acceleration of c braking counts on: any one joint alone (the weakest share).
    Unlike the jerk, a held joint's acceleration is not pinned the wrong way: a velocity
    limit takes it to 0, and a joint braking its own position limit the wrong way for c
    would put the other joint outside its range (FANUC: at c = -70 deg, q2 braking its
    lower limit means q3 = -2.97 rad, q3 braking its upper one q2 = 4.94 rad; the same at
    213 deg), so c'' can be held at the weaker joint's a_max."""
    return float(reach[reach > 0].min())


class LinearJerkRows:
    """Viable interval [lo_i, hi_i] of a_i . u (jerk u held one cycle ``dt``) per limit.

    hi is the largest a.u after which c+ + peak_displacement(c'+, c''+, A_c, J_c) <=
    upper - position_pad (bisection: the peak increases with a.u), the mirror for lo.
    A state the model cannot save gives hi = -J_c (brake c as the model does). The model
    is conservative for a large |c''| (it removes c'' at J_c only), so far from a limit its
    bound can conflict with the other side's; then the nearer limit's bound is kept.
    """

    def __init__(self, limits: JointLimits, linear: Sequence[LinearLimit], dt: float, *,
                 position_pad: float = 1e-3) -> None:
        from handover.control import kernels    # numba: loaded by the first rows built
        self.linear = tuple(linear)
        self.dt = float(dt)
        self.K = row_matrix(self.linear, limits.n)
        self.h = len(self.linear)
        absK = np.abs(self.K)
        self._kernel = kernels.linear_rows
        self._Kc = np.array(self.K)                          # writable: one kernel type
        self._Kp = np.maximum(self.K, 0.0)
        self._Kn = np.minimum(self.K, 0.0)
        self._range = absK @ limits.j_max                      # largest |a.u| in the box
        self._J = np.array([_brake_jerk(lim.name, absK[i] * limits.j_max)
                            for i, lim in enumerate(self.linear)])
        self._A = np.array([_brake_acceleration(absK[i] * limits.a_max) for i in range(self.h)])
        self._top = np.array([lim.upper - position_pad for lim in self.linear])
        self._bottom = np.array([lim.lower + position_pad for lim in self.linear])
        zero, rows = np.zeros(limits.n), np.zeros(self.h)
        self.compute(zero, zero, zero, zero, zero, rows, rows.copy())   # compile/load it now

    @property
    def brake_jerk(self) -> np.ndarray:
        """J_c of every row (rad/s^3): the braking model's jerk (see the module docstring)."""
        return self._J.copy()

    @property
    def brake_acceleration(self) -> np.ndarray:
        """A_c of every row (rad/s^2)."""
        return self._A.copy()

    def compute(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, box_lo: np.ndarray,
                box_hi: np.ndarray, lo_out: np.ndarray, hi_out: np.ndarray) -> bool:
        """Fill ``lo_out``/``hi_out`` (h,) for the state and the joint box [box_lo, box_hi]
        of this cycle; True when some row cuts into that box.

        A row is never left disjoint from the box: when the box cannot reach it (a joint
        held by its own limit), it is moved to the nearest a.u the box reaches (brake c
        as hard as the joints are free to), so the projection keeps both hard. One
        compiled loop over the rows (``kernels.linear_rows``): hi is the largest a.u whose
        braking peak stays inside (bisection, the peak increases with a.u)."""
        return self._kernel(self._Kc, self._Kp, self._Kn, q, dq, ddq, box_lo, box_hi, self._range,
                            self._J, self._A, self._top, self._bottom, self.dt, lo_out, hi_out)


class ViableJerkSet:
    """The viable jerk box and linear-limit rows of a state, and the projection onto both:
    for a jerk from outside the safety filter (a braking profile, a nominal plan)."""

    def __init__(self, limits: JointLimits, linear: Sequence[LinearLimit], dt: float) -> None:
        n = limits.n
        self.box = JerkBox(limits, dt)
        self.rows = LinearJerkRows(limits, linear, dt)
        self._qp = SafetyProjection(n, 0, fixed_rows=self.rows.K)
        self.lo, self.hi = np.zeros(n), np.zeros(n)
        self.row_lo, self.row_hi = np.zeros(self.rows.h), np.zeros(self.rows.h)
        self._none_L, self._none_S = np.zeros((0, n)), np.zeros(0)
        from handover.control import kernels    # numba: loaded by the first set built
        self._clip_into = kernels.clip_into
        self._rows_hold = kernels.rows_hold
        self._K = np.array(self.rows.K)
        self._rows_hold(self.lo, self._K, self.row_lo, self.row_hi, 0.0)   # compile/load it now

    def project(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, u: np.ndarray) -> bool:
        """Move ``u`` (in place) to the nearest jerk inside box and rows; True if it moved."""
        self.box.compute(q, dq, ddq, self.lo, self.hi)
        return self.project_in_box(q, dq, ddq, u, self.lo, self.hi)

    def project_in_box(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, u: np.ndarray,
                       lo: np.ndarray, hi: np.ndarray) -> bool:
        """The same with the box [lo, hi] of this state already computed."""
        moved = self._clip_into(u, lo, hi)
        if not self.rows.compute(q, dq, ddq, lo, hi, self.row_lo, self.row_hi):
            return moved
        if self._rows_hold(u, self._K, self.row_lo, self.row_hi, 0.0):
            return moved
        res = self._qp.solve(u.copy(), self._none_L, self._none_S, 0, lo, hi, u,
                             self.row_lo, self.row_hi)
        return moved or res != ProjectionResult.UNCHANGED
