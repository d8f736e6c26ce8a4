"""Per-joint limits and the admissible control box that keeps a joint inside them.

Ruckig's community edition ignores position limits and a safety filter may push any
joint toward a limit, so position (and velocity/acceleration) limits are enforced here,
once per tick, as a box on the next control value. The box is *viable*: after one cycle
with any control inside it, the joint can still brake to rest inside all its limits
with the bounds it has. Both controllers use the box (JPC clips its nominal jerk into
it; JSSA/SSA put it inside their projection QP), so a limit is never violated by
clipping after the safety filter.

- ``JerkBox``: a triple integrator (q, q', q'') driven by jerk, the FANUC model;
- ``AccelBox``: a double integrator (q, q') driven by acceleration, the Kinova model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from handover.errors import ConfigError

__all__ = ["JointLimits", "JerkBox", "AccelBox", "peak_displacement", "peak_after_cycle"]


def _ro(values, n: int | None = None) -> np.ndarray:
    arr = np.array(values, dtype=float).reshape(-1)
    if n is not None and arr.shape != (n,):
        raise ConfigError(f"expected {n} values, got {arr.size}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class JointLimits:
    """Joint position (rad, +-inf for continuous joints), velocity, acceleration, jerk bounds.

    Symmetric bounds: ``|q'| <= v_max``, ``|q''| <= a_max``, ``|q'''| <= j_max``.
    """

    q_lower: np.ndarray
    q_upper: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray
    j_max: np.ndarray

    def __post_init__(self) -> None:
        n = np.asarray(self.q_lower).size
        for name in ("q_lower", "q_upper", "v_max", "a_max", "j_max"):
            object.__setattr__(self, name, _ro(getattr(self, name), n))
        for name in ("v_max", "a_max", "j_max"):
            arr = getattr(self, name)
            if not (np.isfinite(arr).all() and (arr > 0).all()):
                raise ConfigError(f"{name} must be finite and > 0 for every joint, got {arr.tolist()}",
                                  field=name)
        if not (self.q_lower < self.q_upper).all():
            raise ConfigError("q_lower must be below q_upper for every joint", field="q_lower")

    @property
    def n(self) -> int:
        return int(self.q_lower.size)

    @classmethod
    def from_robot(cls, robot, *, velocity_scale: float = 1.0, acceleration_scale: float = 1.0,
                   jerk_scale: float = 1.0) -> JointLimits:
        """The limits of a ``handover.models.RobotModel``, optionally scaled down (0 < s <= 1)."""
        for name, s in (("velocity_scale", velocity_scale), ("acceleration_scale", acceleration_scale),
                        ("jerk_scale", jerk_scale)):
            if not 0.0 < s <= 1.0:
                raise ConfigError(f"{name} = {s} is outside 0 < {name} <= 1", field=name)
        return cls(q_lower=robot.q_lower, q_upper=robot.q_upper, v_max=robot.v_max * velocity_scale,
                   a_max=robot.a_max * acceleration_scale, j_max=robot.j_max * jerk_scale)

    def contains(self, q, dq=None, ddq=None, tol: float = 1e-9) -> bool:
        """True when the state is inside every bound (with ``tol`` of slack)."""
        ok = bool(((q >= self.q_lower - tol) & (q <= self.q_upper + tol)).all())
        if dq is not None:
            ok &= bool((np.abs(dq) <= self.v_max + tol).all())
        if ddq is not None:
            ok &= bool((np.abs(ddq) <= self.a_max + tol).all())
        return ok


def _check_period(dt: float) -> None:
    if not (dt > 0 and math.isfinite(dt)):
        raise ConfigError(f"dt = {dt} must be a finite period > 0 s", field="dt")


def peak_displacement(v: float, a: float, a_max: float, j_max: float) -> float:
    """How far a jerk-limited joint still moves in +q when braking as hard as it can.

    Braking = jerk -j_max until the acceleration is -a_max, then -a_max, until the
    velocity is zero; returns max(0, displacement at that moment). The braking that
    minimises the highest position reached is exactly this bang-bang profile.
    """
    if v <= 0.0 and a <= 0.0:
        return 0.0
    t1 = max(0.0, (a + a_max) / j_max)           # time to reach -a_max at jerk -j_max
    v1 = v + (a * a - a_max * a_max) / (2.0 * j_max) if a > -a_max else v
    if v1 <= 0.0:
        # the velocity reaches zero during the jerk phase: v + a t - j t^2 / 2 = 0
        disc = a * a + 2.0 * j_max * v
        if disc <= 0.0:
            return 0.0
        t = (a + math.sqrt(disc)) / j_max
        if t <= 0.0:
            return 0.0
        return max(0.0, v * t + a * t * t / 2.0 - j_max * t * t * t / 6.0)
    s1 = v * t1 + a * t1 * t1 / 2.0 - j_max * t1 * t1 * t1 / 6.0
    return max(0.0, s1 + v1 * v1 / (2.0 * a_max))


def peak_after_cycle(q: float, v: float, a: float, u: float, dt: float, a_max: float,
                     j_max: float) -> float:
    """Highest q reached when jerk u is held one cycle from (q, v, a), then the hardest
    braking (``peak_displacement``); increasing in u."""
    a1 = a + u * dt
    v1 = v + a * dt + u * dt * dt / 2.0
    q1 = q + v * dt + a * dt * dt / 2.0 + u * dt * dt * dt / 6.0
    return q1 + peak_displacement(v1, a1, a_max, j_max)


class JerkBox:
    """Admissible jerk interval per joint for the triple integrator at cycle ``dt``.

    For jerk u held for one cycle from (q, v, a): a+ = a + u dt, v+ = v + a dt + u dt^2/2,
    q+ = q + v dt + a dt^2/2 + u dt^3/6. The box keeps
      |u| <= j_max, |a+| <= a_max,
      v+ + max(a+, 0)^2 / (2 j_max) + j_max dt^2 / 8 <= v_max (and the mirror),
      q+ + peak_displacement(v+, a+) <= q_upper - position_pad (and the mirror).
    All are monotone in u: the velocity bound has a closed form, the position bound is
    found by bisection only for joints whose unrestricted bound fails (near a limit).
    ``position_pad`` (1e-3 rad) absorbs the difference between the continuous braking
    profile and its zero-order-hold version on the cycle grid (measured up to ~1e-4 rad).
    When even maximal braking cannot satisfy a bound (state already outside the viable
    set), the box collapses onto that braking jerk.
    """

    def __init__(self, limits: JointLimits, dt: float, position_pad: float = 1e-3) -> None:
        from handover.control import kernels    # numba: loaded by the first box built
        _check_period(dt)
        self.limits = limits
        self.dt = float(dt)
        self.position_pad = float(position_pad)
        self._kernel = kernels.jerk_box
        self._reach_kernel = kernels.reach
        self._peak_kernel = kernels.peak_after_cycle
        self._J = np.array(limits.j_max, dtype=float)
        self._A = np.array(limits.a_max, dtype=float)
        self._V = np.array(limits.v_max, dtype=float)
        self._vpad = limits.j_max * dt * dt / 8.0          # discrete braking overshoot bound
        self._top = limits.q_upper - position_pad
        self._bottom = limits.q_lower + position_pad
        zero = np.zeros(limits.n)
        self.compute(zero, zero, zero, zero.copy(), zero.copy())     # compile/load it now

    def compute(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
                lo_out: np.ndarray, hi_out: np.ndarray) -> bool:
        """Fill ``lo_out``/``hi_out``; return True when a limit (not just |u| <= j_max) binds.

        One compiled loop over the joints (``kernels.jerk_box``): the velocity side in
        closed form, the position side by bisection only where the cheap ``_reach``
        bound says the limit may be in reach.
        """
        return self._kernel(q, dq, ddq, self._J, self._A, self._V, self._vpad, self._top,
                            self._bottom, self.dt, lo_out, hi_out)

    def _reach(self, q: float, v: float, a: float, A: float, J: float) -> float:
        """A cheap upper bound of ``_peak`` for any u <= J: when it stays below the limit,
        the exact (costlier) peak is not needed. After the cycle v+ <= vb, a+ <= ab;
        braking then never exceeds the speed vpk = vb + ab^2/(2J) and travels at most
        vpk (ab + A)/J while the acceleration ramps down to -A, then vpk^2/(2A)."""
        return self._reach_kernel(q, v, a, A, J, self.dt)

    def _peak(self, q: float, v: float, a: float, u: float, A: float, J: float) -> float:
        return self._peak_kernel(q, v, a, u, self.dt, A, J)


class AccelBox:
    """Admissible acceleration interval per joint for the double integrator at cycle ``dt``.

    For acceleration u held one cycle from (q, v): v+ = v + u dt, q+ = q + (v + v+) dt/2.
    The box keeps |u| <= a_max, |v+| <= v_max and q+ + max(v+, 0)^2/(2 a_max) <= q_upper
    (and the mirror); every side has a closed form.
    """

    def __init__(self, limits: JointLimits, dt: float, position_pad: float = 1e-3) -> None:
        _check_period(dt)
        self.limits = limits
        self.dt = float(dt)
        self.position_pad = float(position_pad)
        self._top = np.where(np.isfinite(limits.q_upper), limits.q_upper - position_pad, np.inf)
        self._bottom = np.where(np.isfinite(limits.q_lower), limits.q_lower + position_pad, -np.inf)
        from handover.control import kernels    # numba: loaded by the first box built
        self._kernel = kernels.accel_box
        self._A = np.array(limits.a_max, dtype=float)
        self._V = np.array(limits.v_max, dtype=float)
        zero = np.zeros(limits.n)
        self.compute(zero, zero, zero.copy(), zero.copy())            # compile/load it now

    def compute(self, q: np.ndarray, dq: np.ndarray, lo_out: np.ndarray, hi_out: np.ndarray) -> bool:
        """Fill ``lo_out``/``hi_out``; True when a limit (not just |u| <= a_max) binds.

        One compiled loop over the joints (``kernels.accel_box``): the largest v+ with
        q + (v + v+) dt/2 + max(v+, 0)^2/(2 a_max) <= q_upper - pad in closed form (none for
        a continuous joint), the mirror for the lower side, then |v+| <= v_max and
        |u| <= a_max; a state outside the viable set gets the braking acceleration."""
        return self._kernel(q, dq, self._A, self._V, self._top, self._bottom, self.dt, lo_out, hi_out)
