"""Jerk-bounded position control (JPC): a joint goal in, one jerk per 8 ms cycle out.

Two interchangeable planners with the same ``step(inp, out) -> JPCResult``:

- ``RuckigJPC`` (default): ruckig's time-optimal jerk-limited state-to-state trajectory,
  v/a/j bounds per joint, a new goal taken on the very next cycle, optional minimum
  duration, durations on the cycle grid (``DurationDiscretization.Discrete``).
- ``MinNormJPC``: the lab's planner (CMU Stream_Motion_Controller ``jpc``): the
  minimum-norm jerk sequence U = pinv(B_N) (G - A^N X) over N = T/dt cycles, played one
  value per cycle; not time-optimal and not bound-aware (bounds come from the box).

Both read the *actual* state from the input every cycle. When a safety filter (or the
limit box) changed the jerk, the caller writes the integrated state into the input;
ruckig sees a state that differs from the one it expects and replans from it by itself
(``pass_to_input`` is never used, it would hide the change). ``MinNormJPC`` detects
the same difference and replans.

Joint position limits are enforced here (ruckig's community edition ignores
``max_position``): the nominal jerk is clipped into ``JerkBox``'s viable box, and the
box is handed on in ``out.jerk_lower``/``out.jerk_upper`` for the safety projection.
Limits on joint combinations (``linear``: the FANUC J2/J3 interaction limit, see
``linear_limits.py``) are enforced the same way: when the clipped jerk leaves their viable
rows it is projected onto box and rows, so even an unfiltered nominal motion (two goals
inside the limit, joints on differently shaped profiles) never crosses them.
"""

from __future__ import annotations

import math
from enum import IntEnum

import numpy as np
from ruckig import (ControlInterface, DurationDiscretization, InputParameter, OutputParameter,
                    Result, Ruckig, RuckigError, Synchronization)

from handover.control.joint_bounds import JerkBox, JointLimits
from handover.control.linear_limits import LinearLimit, ViableJerkSet, row_matrix
from handover.errors import ConfigError

__all__ = ["JPCResult", "JPCInput", "JPCOutput", "RuckigJPC", "MinNormJPC", "BrakingProfile",
           "min_norm_sequence_matrix", "min_norm_travel_time", "FANUC_CYCLE_S"]

FANUC_CYCLE_S = 0.008


class JPCResult(IntEnum):
    """Outcome of one JPC cycle: >= 0 fine, < 0 the output is a braking jerk."""

    WORKING = 0
    FINISHED = 1
    ERROR_INPUT = -1                 # state or goal not finite / wrong size
    ERROR_GOAL_OUTSIDE_LIMITS = -2   # goal outside the joint position (or linear) limits
    ERROR_PLANNER = -3               # ruckig refused the input


class JPCInput:
    """Actual joint state (q, dq, ddq) and the joint goal; preallocated, filled in place."""

    __slots__ = ("q", "dq", "ddq", "goal")

    def __init__(self, n: int) -> None:
        self.q = np.zeros(n)
        self.dq = np.zeros(n)
        self.ddq = np.zeros(n)
        self.goal = np.zeros(n)

    def set_state(self, q, dq, ddq) -> None:
        self.q[:] = q
        self.dq[:] = dq
        self.ddq[:] = ddq


class JPCOutput:
    """Nominal jerk for the next cycle, the state it leads to, and the viable jerk box."""

    __slots__ = ("jerk", "q", "dq", "ddq", "jerk_lower", "jerk_upper", "duration",
                 "new_calculation", "limited", "calculation_duration_us")

    def __init__(self, n: int) -> None:
        self.jerk = np.zeros(n)
        self.q = np.zeros(n)
        self.dq = np.zeros(n)
        self.ddq = np.zeros(n)
        self.jerk_lower = np.zeros(n)
        self.jerk_upper = np.zeros(n)
        self.duration = 0.0
        self.new_calculation = False
        self.limited = False          # the limit box changed the planner's jerk
        self.calculation_duration_us = 0.0


class _JPCBase:
    def __init__(self, limits: JointLimits, dt: float, linear: tuple[LinearLimit, ...] = ()) -> None:
        if not (dt > 0 and math.isfinite(dt)):
            raise ConfigError(f"dt = {dt} must be a finite period > 0 s", field="dt")
        from handover.control import kernels    # numba: loaded by the first planner built
        self.limits = limits
        self.dt = float(dt)
        self.n = limits.n
        self.box = JerkBox(limits, dt)
        self._brake = BrakingProfile(limits, dt)
        self.linear = tuple(linear)
        self._viable = ViableJerkSet(limits, linear, dt) if linear else None
        self._finite = kernels.finite_state
        self._inside = kernels.goal_inside
        self._clip_into = kernels.clip_into
        self._integrate = kernels.integrate_jerk
        self._q_lower, self._q_upper = np.array(limits.q_lower), np.array(limits.q_upper)
        self._K = row_matrix(self.linear, self.n).copy()
        self._K_lower = np.array([lim.lower for lim in self.linear], dtype=float)
        self._K_upper = np.array([lim.upper for lim in self.linear], dtype=float)
        zero = np.zeros(self.n)
        self._finite(zero, zero, zero, zero)          # compile/load the kernels now
        self._goal_inside(zero)
        self._clip_into(zero.copy(), zero, zero)
        self._integrate(zero, zero, zero, zero, self.dt, zero.copy(), zero.copy(), zero.copy())

    def _goal_inside(self, goal: np.ndarray) -> bool:
        """Inside the joint limits and (1e-9 rad tolerance) every linear limit."""
        return self._inside(goal, self._q_lower, self._q_upper, self._K, self._K_lower,
                            self._K_upper, 1e-9)

    def _finish(self, inp: JPCInput, out: JPCOutput) -> None:
        """Clip the nominal jerk into the viable box; re-integrate if it changed."""
        self.box.compute(inp.q, inp.dq, inp.ddq, out.jerk_lower, out.jerk_upper)
        out.limited = self._within(inp, out)
        if out.limited:
            self._integrate(inp.q, inp.dq, inp.ddq, out.jerk, self.dt, out.q, out.dq, out.ddq)

    def _within(self, inp: JPCInput, out: JPCOutput) -> bool:
        """Move the nominal jerk into the box (and the linear-limit rows); True if it moved."""
        if self._viable is not None:
            return self._viable.project_in_box(inp.q, inp.dq, inp.ddq, out.jerk, out.jerk_lower,
                                               out.jerk_upper)
        return self._clip_into(out.jerk, out.jerk_lower, out.jerk_upper)

    def _fail(self, inp: JPCInput, out: JPCOutput, result: JPCResult) -> JPCResult:
        """Bad input or goal: brake to rest within the bounds (a controlled stop)."""
        if np.isfinite(inp.q).all() and np.isfinite(inp.dq).all() and np.isfinite(inp.ddq).all():
            self._brake.step(inp.q, inp.dq, inp.ddq, out.jerk)
            self.box.compute(inp.q, inp.dq, inp.ddq, out.jerk_lower, out.jerk_upper)
            self._within(inp, out)
            self._integrate(inp.q, inp.dq, inp.ddq, out.jerk, self.dt, out.q, out.dq, out.ddq)
        else:
            out.jerk[:] = 0.0
        out.new_calculation = False
        return result


class RuckigJPC(_JPCBase):
    """Time-optimal jerk-limited JPC on ruckig; see the module docstring.

    ``minimum_duration`` (s) mimics the lab's travel time T when given: it applies to a
    *motion*, set when its goal comes in. ruckig alone would put every replan a full T
    ahead, so with the state written back every cycle the motion would creep and never
    finish. A replan from a written-back state (a safety intervention) therefore gets
    max(T - elapsed, T * f), f = the fraction of the motion still to go (largest over the
    joints): the motion ends about T after its goal when it was not held up, and after
    a hold-up it goes on at its own pace, never faster; it does not race to make up the
    lost time (the closed-loop suite measured that racing as a collision: the arm would
    push back into the person the filter had just steered it around).
    ``discrete`` puts every trajectory duration on the cycle grid.
    """

    def __init__(self, limits: JointLimits, dt: float = FANUC_CYCLE_S, *,
                 minimum_duration: float | None = None, discrete: bool = True,
                 linear: tuple[LinearLimit, ...] = ()) -> None:
        super().__init__(limits, dt, linear)
        self._otg = Ruckig(self.n, self.dt)
        self._inp = InputParameter(self.n)
        self._out = OutputParameter(self.n)
        self._inp.max_velocity = limits.v_max
        self._inp.max_acceleration = limits.a_max
        self._inp.max_jerk = limits.j_max
        self._discrete = discrete
        if discrete:
            self._inp.duration_discretization = DurationDiscretization.Discrete
        if minimum_duration is not None:
            if not (minimum_duration >= 0 and math.isfinite(minimum_duration)):
                raise ConfigError(f"minimum_duration = {minimum_duration} must be >= 0 s",
                                  field="minimum_duration")
            minimum_duration = float(minimum_duration)
        self.minimum_duration = minimum_duration
        self._motion_cycles = 0          # cycles since the current goal came in
        self._span = np.zeros(self.n)    # |goal - q| when the goal came in
        self._goal: list[float] = []
        self._expected: list[float] = []  # ruckig's own next state (q, dq, ddq) of the last cycle

    def _update(self, rin, rout) -> int:
        """ruckig's update; its step-2 synchronisation can fail on the cycle grid for some
        states (RuckigError "error in step 2 ... for t sync"): then plan that cycle with a
        continuous duration, which always synchronises, and go back to the grid next time."""
        try:
            return self._otg.update(rin, rout)
        except RuckigError:
            if not self._discrete:
                return -1
        rin.duration_discretization = DurationDiscretization.Continuous
        try:
            return self._otg.update(rin, rout)
        except RuckigError:
            return -1
        finally:
            rin.duration_discretization = DurationDiscretization.Discrete

    @property
    def trajectory(self):
        """ruckig's current ``Trajectory`` (duration, ``at_time``, position extrema)."""
        return self._out.trajectory

    def _minimum_left(self, inp: JPCInput) -> float | None:
        """The minimum duration of a replan this cycle (None: none left); see the class."""
        T = self.minimum_duration
        moving = self._span > 1e-9
        to_go = float((np.abs(inp.goal - inp.q)[moving] / self._span[moving]).max()) if moving.any() else 0.0
        left = max(T - self._motion_cycles * self.dt, T * min(to_go, 1.0))
        # 1 ns less: ruckig rounds a duration up to the cycle grid, float noise included
        return left - 1e-9 if left > 1e-9 else None

    def step(self, inp: JPCInput, out: JPCOutput) -> JPCResult:
        if not self._finite(inp.q, inp.dq, inp.ddq, inp.goal):
            return self._fail(inp, out, JPCResult.ERROR_INPUT)
        if not self._goal_inside(inp.goal):
            return self._fail(inp, out, JPCResult.ERROR_GOAL_OUTSIDE_LIMITS)
        rin = self._inp
        q, dq, ddq = inp.q.tolist(), inp.dq.tolist(), inp.ddq.tolist()
        rin.current_position = q
        rin.current_velocity = dq
        rin.current_acceleration = ddq
        goal = inp.goal.tolist()
        new_goal = goal != self._goal
        if new_goal:
            self._goal = goal
            rin.target_position = goal
            self._motion_cycles = 0
            np.abs(inp.goal - inp.q, out=self._span)
        if self.minimum_duration is not None and (new_goal or q + dq + ddq != self._expected):
            rin.minimum_duration = self._minimum_left(inp)
        rout = self._out
        result = self._update(rin, rout)
        if result < 0:
            self._expected = []
            return self._fail(inp, out, JPCResult.ERROR_PLANNER)
        self._motion_cycles += 1
        new_q, new_dq, new_ddq = rout.new_position, rout.new_velocity, rout.new_acceleration
        self._expected = new_q + new_dq + new_ddq
        out.q[:] = new_q
        out.dq[:] = new_dq
        out.ddq[:] = new_ddq
        # the constant jerk over the cycle that lands on ruckig's acceleration
        np.subtract(out.ddq, inp.ddq, out=out.jerk)
        out.jerk /= self.dt
        out.duration = rout.trajectory.duration
        out.new_calculation = rout.new_calculation
        out.calculation_duration_us = rout.calculation_duration
        self._finish(inp, out)
        # ruckig says Finished only on the cycle after the one that reached the target, so a
        # replan every cycle (a write-back) would never finish: the sample at the end counts
        at_end = result == Result.Finished or rout.time >= rout.trajectory.duration - 1e-9
        return JPCResult.FINISHED if at_end and not out.limited else JPCResult.WORKING


def _transition(dt: float) -> tuple[np.ndarray, np.ndarray]:
    A = np.array([[1.0, dt, dt * dt / 2.0], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    b = np.array([dt ** 3 / 6.0, dt * dt / 2.0, dt])
    return A, b


def min_norm_sequence_matrix(steps: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(pinv(B_N) (N, 3), A^N (3, 3)) of the lab's JPC: U = pinv(B_N) (G - A^N X)."""
    if steps < 3:
        raise ConfigError(f"the min-norm JPC needs at least 3 cycles, got {steps}", field="travel_time")
    A, b = _transition(dt)
    cols = []
    power = np.eye(3)
    for _ in range(steps):                 # A^0 b, A^1 b, ..., A^(N-1) b
        cols.append(power @ b)
        power = A @ power
    B = np.array(cols[::-1]).T             # [A^(N-1) b, ..., A b, b]
    return np.linalg.pinv(B), power


def _unit_peaks(steps: int, dt: float) -> tuple[float, float, float]:
    """Peak |jerk|, |acc|, |vel| of the rest-to-rest min-norm profile for a 1 rad move."""
    P, _ = min_norm_sequence_matrix(steps, dt)
    u = P @ np.array([1.0, 0.0, 0.0])
    v = a = 0.0
    vmax = amax = 0.0
    for uk in u:
        # the velocity is quadratic inside a cycle: check its interior extremum too
        if uk != 0.0:
            t = -a / uk
            if 0.0 < t < dt:
                vmax = max(vmax, abs(v + a * t + uk * t * t / 2.0))
        v += a * dt + uk * dt * dt / 2.0
        a += uk * dt
        vmax = max(vmax, abs(v))
        amax = max(amax, abs(a))
    return float(np.abs(u).max()), amax, vmax


def min_norm_travel_time(delta: np.ndarray, limits: JointLimits, dt: float = FANUC_CYCLE_S) -> float:
    """Shortest T on the cycle grid for which the min-norm rest-to-rest move by ``delta``
    stays inside every joint's v/a/j bound (the lab used a fixed T = 1 s)."""
    d = float(np.max(np.abs(delta)))
    if d == 0.0:
        return 3 * dt
    ratio = np.abs(np.asarray(delta, float))
    # continuous estimate, then walk the grid (peaks of the discrete profile are exact)
    t0 = max(np.max((60.0 * ratio / limits.j_max) ** (1 / 3)),
             np.max(np.sqrt(5.7735 * ratio / limits.a_max)), np.max(1.875 * ratio / limits.v_max))
    n = max(3, int(math.floor(t0 / dt)) - 2)
    while True:
        pj, pa, pv = _unit_peaks(n, dt)
        if (np.all(pj * ratio <= limits.j_max + 1e-9) and np.all(pa * ratio <= limits.a_max + 1e-9)
                and np.all(pv * ratio <= limits.v_max + 1e-9)):
            return n * dt
        n += 1


class MinNormJPC(_JPCBase):
    """The lab's minimum-norm JPC (a selectable variant; ``RuckigJPC`` is the default).

    Replans when the goal moves by more than ``replan_goal_change`` (lab 5 deg), when the
    joint is idle farther than ``idle_tolerance`` (lab 1 deg) from the goal, or when the
    actual state differs from the one the plan predicted (a safety intervention).
    """

    def __init__(self, limits: JointLimits, dt: float = FANUC_CYCLE_S, *, travel_time: float = 1.0,
                 replan_goal_change: float = math.radians(5.0),
                 idle_tolerance: float = math.radians(1.0),
                 linear: tuple[LinearLimit, ...] = ()) -> None:
        super().__init__(limits, dt, linear)
        self.steps = int(round(travel_time / self.dt))
        self._P, self._AN = min_norm_sequence_matrix(self.steps, self.dt)
        self.travel_time = self.steps * self.dt
        self.replan_goal_change = float(replan_goal_change)
        self.idle_tolerance = float(idle_tolerance)
        self._U = np.zeros((self.steps, self.n))
        self._k = self.steps                 # index into U; == steps: sequence played out
        self._goal = np.full(self.n, np.nan)
        self._expect = np.full((3, self.n), np.nan)
        self._X = np.zeros((3, self.n))
        self._G = np.zeros((3, self.n))

    def _replan(self, inp: JPCInput) -> None:
        self._X[0], self._X[1], self._X[2] = inp.q, inp.dq, inp.ddq
        self._G[0] = inp.goal
        self._goal[:] = inp.goal
        np.matmul(self._P, self._G - self._AN @ self._X, out=self._U)
        self._k = 0

    def _needs_replan(self, inp: JPCInput) -> bool:
        if not np.isfinite(self._goal).all():
            return True
        if np.max(np.abs(inp.goal - self._goal)) > self.replan_goal_change:
            return True
        e = self._expect
        if not (np.array_equal(e[0], inp.q) and np.array_equal(e[1], inp.dq) and np.array_equal(e[2], inp.ddq)):
            return True
        idle = self._k >= self.steps
        return idle and np.max(np.abs(inp.goal - inp.q)) > self.idle_tolerance

    def step(self, inp: JPCInput, out: JPCOutput) -> JPCResult:
        if not self._finite(inp.q, inp.dq, inp.ddq, inp.goal):
            return self._fail(inp, out, JPCResult.ERROR_INPUT)
        if not self._goal_inside(inp.goal):
            return self._fail(inp, out, JPCResult.ERROR_GOAL_OUTSIDE_LIMITS)
        out.new_calculation = self._needs_replan(inp)
        if out.new_calculation:
            self._replan(inp)
        if self._k < self.steps:
            out.jerk[:] = self._U[self._k]
            self._k += 1
        else:
            out.jerk[:] = 0.0
        self._integrate(inp.q, inp.dq, inp.ddq, out.jerk, self.dt, out.q, out.dq, out.ddq)
        self._finish(inp, out)
        self._expect[0], self._expect[1], self._expect[2] = out.q, out.dq, out.ddq
        out.duration = (self.steps - self._k) * self.dt
        done = self._k >= self.steps and not out.limited
        return JPCResult.FINISHED if done else JPCResult.WORKING


class BrakingProfile:
    """Maximum-deceleration stop inside the bounds: every joint to rest as fast as it can,
    and then exactly at rest.

    ruckig's velocity interface with target velocity and acceleration 0 and no
    synchronisation computes the time-optimal jerk-limited stop per joint. Its last
    phase is shorter than a cycle, and a jerk held for a whole cycle (the robot's
    interface) that lands on ruckig's acceleration misses its velocity by up to
    j_max dt^2; ruckig then reports "at rest" with that velocity left. So the last two
    cycles are ours: from (v, a) the held jerks
        u1 = -(v + 1.5 a dt) / dt^2,   u2 = -(a + u1 dt) / dt
    end at v = a = 0 exactly (solved from the zero-order-hold steps); a joint uses them
    as soon as both are inside its jerk and acceleration bounds, otherwise ruckig's jerk.
    Used as the protective stop of the safety filters and for a refused goal.
    ``linear``: limits on joint combinations (the FANUC J2/J3 limit); each joint's own
    stop can move such a combination (q2 and q3 stop over different distances), so the
    jerk is then projected onto the viable box and rows (``ViableJerkSet``).
    """

    def __init__(self, limits: JointLimits, dt: float, linear: tuple[LinearLimit, ...] = ()) -> None:
        n = limits.n
        self.dt = float(dt)
        self._otg = Ruckig(n, self.dt)
        self._inp = InputParameter(n)
        self._out = OutputParameter(n)
        self._inp.control_interface = ControlInterface.Velocity
        self._inp.synchronization = Synchronization.No
        self._inp.max_velocity = limits.v_max
        self._inp.max_acceleration = limits.a_max
        self._inp.max_jerk = limits.j_max
        self._inp.target_velocity = np.zeros(n)
        self._inp.target_acceleration = np.zeros(n)
        self._limits = limits
        self._viable = ViableJerkSet(limits, linear, dt) if linear else None

    def step(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, jerk_out: np.ndarray) -> bool:
        """Braking jerk for the next cycle into ``jerk_out``; False if ruckig refused the state."""
        lim = self._limits
        rin = self._inp
        rin.current_position = q
        rin.current_velocity = dq
        # ruckig wants the current acceleration inside its bound
        rin.current_acceleration = np.clip(ddq, -lim.a_max, lim.a_max)
        try:
            result = self._otg.update(rin, self._out)
        except RuckigError:
            result = -1
        if result < 0:
            # fall back to the plain rule: drive the acceleration against the velocity
            target = -np.sign(dq) * lim.a_max
            np.clip((target - ddq) / self.dt, -lim.j_max, lim.j_max, out=jerk_out)
            ok = False
        else:
            np.subtract(self._out.new_acceleration, ddq, out=jerk_out)
            jerk_out /= self.dt
            np.clip(jerk_out, -lim.j_max, lim.j_max, out=jerk_out)
            ok = True
        self._land(dq, ddq, jerk_out)
        if self._viable is not None:
            self._viable.project(q, dq, ddq, jerk_out)
        return ok

    def _land(self, dq: np.ndarray, ddq: np.ndarray, jerk_out: np.ndarray) -> None:
        """The two-cycle landing on v = a = 0 for every joint that can take it."""
        dt = self.dt
        u1 = -(dq + 1.5 * dt * ddq) / (dt * dt)
        u2 = -(ddq + u1 * dt) / dt
        lim = self._limits
        reach = ((np.abs(u1) <= lim.j_max) & (np.abs(u2) <= lim.j_max)
                 & (np.abs(u2) * dt <= lim.a_max))
        np.copyto(jerk_out, u1, where=reach)
