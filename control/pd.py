"""PD joint tracking for the Kinova (paper 3.3.1): joint acceleration from the position and
velocity error, integrated to the joint speeds the Kortex interface takes (~30 Hz).

    u_ref = kd (v_des - q'),   v_des = clip((kp/kd) e, +-sqrt(2 a_max |e| * brake), +-v_max)

which is exactly u = kp e - kd q' while unsaturated. The cap on the position term keeps
a saturated acceleration from overshooting: the velocity setpoint never exceeds what
the joint can still brake from (``brake`` < 1 leaves headroom). Continuous joints track
the wrapped error. ``speed_scale`` in (0, 1] lowers v_max in that cap for the goal being
tracked (the daemon caps contact goals, a delivery to the hand, this way); the viable box
keeps the full limits, so the safety filter may still evade at full speed. The viable box
(``AccelBox``: acceleration, speed and position limits) is computed here and handed to
SSA, which puts it inside its projection.
"""

from __future__ import annotations

import math
from enum import IntEnum

import numpy as np

from handover.control.integrator import integrate_accel
from handover.control.joint_bounds import AccelBox, JointLimits
from handover.errors import ConfigError

__all__ = ["PDResult", "PDInput", "PDOutput", "PDTracker", "KINOVA_CYCLE_S"]

KINOVA_CYCLE_S = 1.0 / 30.0


class PDResult(IntEnum):
    WORKING = 0
    FINISHED = 1                      # within tolerance and at rest
    ERROR_INPUT = -1
    ERROR_GOAL_OUTSIDE_LIMITS = -2


class PDInput:
    __slots__ = ("q", "dq", "goal")

    def __init__(self, n: int) -> None:
        self.q = np.zeros(n)
        self.dq = np.zeros(n)
        self.goal = np.zeros(n)


class PDOutput:
    """Nominal acceleration, the state it leads to, and the viable acceleration box."""

    __slots__ = ("accel", "q", "dq", "accel_lower", "accel_upper")

    def __init__(self, n: int) -> None:
        self.accel = np.zeros(n)
        self.q = np.zeros(n)
        self.dq = np.zeros(n)
        self.accel_lower = np.zeros(n)
        self.accel_upper = np.zeros(n)


class PDTracker:
    """``step(inp, out) -> PDResult``; ``continuous`` marks joints without limits."""

    def __init__(self, limits: JointLimits, dt: float = KINOVA_CYCLE_S, *, kp: float = 4.0,
                 kd: float = 4.0, brake: float = 0.8, tolerance: float = 1e-4,
                 continuous=None) -> None:
        if not (kp > 0 and kd > 0 and 0 < brake <= 1):
            raise ConfigError(f"PD gains kp = {kp}, kd = {kd} must be > 0 and brake = {brake} in (0, 1]",
                              field="kp")
        self.limits = limits
        self.dt = float(dt)
        self.kp = float(kp)
        self.kd = float(kd)
        self.brake = float(brake)
        self.tolerance = float(tolerance)
        self.box = AccelBox(limits, dt)
        self._v_setpoint_max = np.array(limits.v_max, dtype=float)
        self._speed_scale = 1.0
        self.continuous = (np.zeros(limits.n, bool) if continuous is None
                           else np.asarray(continuous, bool))
        self._e = np.zeros(limits.n)

    @property
    def speed_scale(self) -> float:
        return self._speed_scale

    @speed_scale.setter
    def speed_scale(self, value: float) -> None:
        if not (math.isfinite(value) and 0.0 < value <= 1.0):
            raise ConfigError(f"speed_scale = {value} is outside (0, 1]", field="speed_scale")
        if value != self._speed_scale:
            self._speed_scale = float(value)
            np.multiply(self.limits.v_max, value, out=self._v_setpoint_max)

    def step(self, inp: PDInput, out: PDOutput) -> PDResult:
        lim = self.limits
        if not (np.isfinite(inp.q).all() and np.isfinite(inp.dq).all() and np.isfinite(inp.goal).all()):
            out.accel[:] = 0.0
            return PDResult.ERROR_INPUT
        e = self._e
        np.subtract(inp.goal, inp.q, out=e)
        if self.continuous.any():
            e[self.continuous] = (e[self.continuous] + math.pi) % (2 * math.pi) - math.pi
        bad_goal = ~self.continuous & ((inp.goal < lim.q_lower) | (inp.goal > lim.q_upper))
        result = PDResult.WORKING
        if bad_goal.any():
            e[:] = 0.0                                  # refused goal: come to rest here
            result = PDResult.ERROR_GOAL_OUTSIDE_LIMITS
        v_cap = np.minimum(np.sqrt(2.0 * lim.a_max * self.brake * np.abs(e)), self._v_setpoint_max)
        v_des = np.clip(self.kp / self.kd * e, -v_cap, v_cap)
        np.multiply(v_des - inp.dq, self.kd, out=out.accel)
        np.clip(out.accel, -lim.a_max, lim.a_max, out=out.accel)
        self.box.compute(inp.q, inp.dq, out.accel_lower, out.accel_upper)
        np.clip(out.accel, out.accel_lower, out.accel_upper, out=out.accel)
        integrate_accel(inp.q, inp.dq, out.accel, self.dt, out.q, out.dq)
        if result == PDResult.WORKING and np.abs(e).max() <= self.tolerance \
                and np.abs(inp.dq).max() <= self.tolerance:
            result = PDResult.FINISHED
        return result
