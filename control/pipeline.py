"""One control tick per robot: tracking + distance + safety filter + state update.

- ``FanucTick``: ``RuckigJPC`` (or ``MinNormJPC``) -> d(q, E) -> ``JSSA`` on the jerk (with
  the robot's linear limits, the J2/J3 interaction limit, as fixed rows: on or off) ->
  the state the robot is sent. When JSSA (or the limit box) changed the jerk, the state is
  the exact triple-integrator step with the safe jerk, and the planner reads it next tick
  and replans from it; otherwise it is the planner's own next sample.
- ``KinovaTick``: ``PDTracker`` -> d(q, E) -> ``SSA`` on the acceleration -> integrated
  joint speeds (the Kortex command) and positions.

Both are pure (no I/O; the per-cycle work runs in compiled kernels over preallocated
buffers, ``kernels.py``, plus ruckig, Pinocchio and DAQP); the real-time loop and the
closed-loop simulator (``sim.py``) call ``step(inp, out)`` once per cycle. Building a tick
compiles or loads (numba's on-disk cache, ``models/jit.py``) and runs every kernel once
(``warm_up``), so no cycle ever waits for a compiler. A
non-finite robot state returns ``SafetyResult.ERROR_INPUT`` with zero control and
``min_distance = -inf``: the caller (rt loop) must stop the robot. The human arrays must
be fresh (``HumanMotionEstimator.state_at`` returned True); stale perception is the
caller's controlled stop too.
The human capsules come in as arrays (segments, radii, endpoint velocity/acceleration,
e.g. from ``HumanMotionEstimator.state_at``).
"""

from __future__ import annotations

import math

import numpy as np

from handover.control.integrator import integrate_accel
from handover.control.jpc import FANUC_CYCLE_S, JPCInput, JPCOutput, JPCResult, RuckigJPC
from handover.control.joint_bounds import JerkBox, JointLimits
from handover.control.jssa import JSSA, JSSAParams
from handover.control.linear_limits import LinearJerkRows, LinearLimit, linear_limits_for
from handover.control.pd import KINOVA_CYCLE_S, PDInput, PDOutput, PDResult, PDTracker
from handover.control.relative_kinematics import PairKinematics, RelativeKinematics
from handover.control.safe_set import SafetyInput, SafetyOutput, SafetyResult
from handover.control.ssa import SSA, SSAParams
from handover.models.distance import ClosestPairs, PairQuery

__all__ = ["HumanState", "TickInput", "TickOutput", "FanucTick", "KinovaTick"]


class HumanState:
    """Human capsules at the tick time: segments (M, 2, 3), radii (M,), endpoint v and a.

    ``growth`` (M,): how much of each radius the caller added to the person as perceived
    (``rt_loop.human_feed``: the measured jitter); the filter keeps its margin to the
    grown person, the tick reports the distance to the perceived one."""

    __slots__ = ("segments", "radii", "velocity", "acceleration", "growth")

    def __init__(self, m: int, radii) -> None:
        self.segments = np.zeros((m, 2, 3))
        self.radii = np.array(radii, dtype=float)
        self.velocity = np.zeros((m, 2, 3))
        self.acceleration = np.zeros((m, 2, 3))
        self.growth = np.zeros(m)

    def __len__(self) -> int:
        return len(self.radii)


def _as_float(x: np.ndarray) -> np.ndarray:
    """``x`` as a C-ordered float array (itself when it is one): one kernel type per input."""
    return x if x.dtype == np.float64 and x.flags.c_contiguous else np.ascontiguousarray(x, dtype=float)


class TickInput:
    """The robot state, the goal and the person at this tick. ``contact`` (M,) bool, or
    None: the human capsules the robot may touch (contact mode, a delivery to the hand:
    the receiving hand and forearm); their pairs leave d(q, E), every other part of the
    body stays guarded (see ``rt_loop.contact`` for why the whole robot)."""

    __slots__ = ("q", "dq", "ddq", "goal", "human", "contact")

    def __init__(self, n: int, human: HumanState) -> None:
        self.q = np.zeros(n)
        self.dq = np.zeros(n)
        self.ddq = np.zeros(n)
        self.goal = np.zeros(n)
        self.human = human
        self.contact: np.ndarray | None = None


class TickOutput:
    """Next state, the applied and nominal control, and what tracking and safety did."""

    __slots__ = ("q", "dq", "ddq", "u", "u_ref", "tracking", "safety", "min_distance",
                 "phi_max", "active", "max_slack")

    def __init__(self, n: int) -> None:
        self.q = np.zeros(n)
        self.dq = np.zeros(n)
        self.ddq = np.zeros(n)
        self.u = np.zeros(n)
        self.u_ref = np.zeros(n)
        self.tracking = 0
        self.safety = SafetyResult.INACTIVE
        self.min_distance = np.inf
        self.phi_max = -np.inf
        self.active = 0
        self.max_slack = 0.0


class _Tick:
    HUMAN_ESTIMATE: dict = {}      # HumanMotionEstimator options for this filter's person

    def __init__(self, robot, k_pairs: int, with_jerk: bool, rows: int = 0) -> None:
        self.robot = robot
        self.n = robot.nq
        self.k_pairs = k_pairs
        self.kin = RelativeKinematics(robot, with_jerk=with_jerk)
        # the pair query places the robot capsules from the kinematics' own pass
        self.query = PairQuery(robot, self.kin.pin_data)
        self.closest = ClosestPairs(k_pairs)
        self.pairs = PairKinematics(k_pairs, self.n)
        self.s_in = SafetyInput(self.n, self.pairs, rows)
        self.s_out = SafetyOutput(self.n, k_pairs)

    def _distance(self, inp: TickInput, ddq: np.ndarray) -> float:
        """d(q, E) and the kinematics of the k closest pairs; the minimum distance to the
        person as perceived (the pairs' distances plus their capsule's ``growth``).

        One Pinocchio pass (placements, J, J') serves the pair query and the pair
        kinematics; the caller has checked that the state is finite."""
        h = inp.human
        self.kin.update(inp.q, inp.dq)
        self.query.run(_as_float(h.segments), _as_float(h.radii), self.closest, inp.contact)
        self.kin.fill_updated(self.closest, _as_float(h.radii), _as_float(h.velocity),
                              _as_float(h.acceleration), inp.q, inp.dq, ddq, self.pairs)
        c = self.closest
        growth = h.growth
        if c.count == 0 or not math.isfinite(c.min_distance) or not growth.any():
            return c.min_distance
        return min(float(c.distance[i] + growth[c.human_capsule[i]]) for i in range(c.count))

    def _filter(self, safety_filter, inp: TickInput, ddq, u_ref, lo, hi, out: TickOutput) -> None:
        """Run the safety filter on u_ref inside [lo, hi] and the fixed rows (``s_in.row_lo``/
        ``row_hi``, filled by the caller); disabled: only the box and the rows."""
        si = self.s_in
        si.u_ref[:] = u_ref
        si.q[:] = inp.q
        si.dq[:] = inp.dq
        si.ddq[:] = ddq
        si.lo[:] = lo
        si.hi[:] = hi
        if self.safety:
            out.safety = safety_filter.step(si, self.s_out)
        else:
            out.safety = safety_filter.within_limits(si, self.s_out)
            self.s_out.phi[:] = -np.inf
            self.s_out.active = 0
            self.s_out.max_slack = 0.0
        out.u[:] = self.s_out.u

    @staticmethod
    def _bad_state(out: TickOutput) -> SafetyResult:
        """A non-finite robot state: nothing here can be trusted; the caller stops the robot."""
        out.u[:] = 0.0
        out.safety = SafetyResult.ERROR_INPUT
        out.min_distance = -np.inf
        return out.safety

    def _report(self, out: TickOutput, min_distance: float) -> None:
        so = self.s_out
        out.min_distance = min_distance
        out.phi_max = float(so.phi.max())
        out.active = so.active
        out.max_slack = so.max_slack


class FanucTick(_Tick):
    """JPC + distance + JSSA at 8 ms; ``safety=False`` runs the same tick unfiltered (the
    box and the linear limits still hold). ``linear``: limits on joint combinations
    (default: the robot's own, ``linear_limits_for``); a ``jpc`` built without them is
    kept inside them by the projection here.

    ``filter_box``: the viable jerk box the filter may use, when it is to be wider than
    the planner's own (``jpc.box``: the rt loop slows the planner near the person, and a
    retreat from a person coming on should not be held to that). It must contain the
    planner's box: same limits, a speed limit at least as high."""

    # the person's stillness judged on the measured jitter too (control/human_motion.py)
    HUMAN_ESTIMATE = {"still_sigmas": 4.0}

    def __init__(self, robot, *, jpc=None, params: JSSAParams | None = None, safety: bool = True,
                 dt: float = FANUC_CYCLE_S, limits: JointLimits | None = None,
                 linear: tuple[LinearLimit, ...] | None = None) -> None:
        params = params or JSSAParams()
        linear = linear_limits_for(robot) if linear is None else tuple(linear)
        super().__init__(robot, params.candidates, with_jerk=True, rows=len(linear))
        self.dt = dt
        self.limits = limits or JointLimits.from_robot(robot)
        self.linear = linear
        self.rows = LinearJerkRows(self.limits, linear, dt)
        self.jpc = jpc or RuckigJPC(self.limits, dt, linear=linear)
        self.jssa = JSSA(params, self.limits, dt, fixed_rows=self.rows.K)
        self.safety = safety
        self._jin = JPCInput(self.n)
        self._jout = JPCOutput(self.n)
        from handover.control import kernels    # numba: loaded by the first tick built
        self._next_state = kernels.next_state
        self.sample_refused = False     # this step's planner sample was no jerk-limited step
        self.filter_box: JerkBox | None = None
        self._lo = np.zeros(self.n)
        self._hi = np.zeros(self.n)
        self.warm_up()

    def warm_up(self) -> None:
        """Compile or load every kernel of the tick now (each part ran its own at
        construction; these are the tick's own), so that none compiles in a real tick."""
        self.jssa.warm_up(self.s_in, self.s_out)
        z = self._jout
        self._next_state(z.jerk, z.jerk, z.q, z.dq, z.ddq, z.q, z.dq, z.ddq, self.limits.j_max,
                         self.dt, z.q.copy(), z.dq.copy(), z.ddq.copy())

    def step(self, inp: TickInput, out: TickOutput) -> SafetyResult:
        jin, jout = self._jin, self._jout
        self.sample_refused = False
        jin.set_state(inp.q, inp.dq, inp.ddq)
        jin.goal[:] = inp.goal
        out.tracking = self.jpc.step(jin, jout)
        out.u_ref[:] = jout.jerk
        if out.tracking == JPCResult.ERROR_INPUT:
            return self._bad_state(out)
        dist = self._distance(inp, inp.ddq)
        lo, hi = jout.jerk_lower, jout.jerk_upper
        if self.filter_box is not None:
            lo, hi = self._lo, self._hi
            self.filter_box.compute(inp.q, inp.dq, inp.ddq, lo, hi)
        self.rows.compute(inp.q, inp.dq, inp.ddq, lo, hi, self.s_in.row_lo, self.s_in.row_hi)
        # a refused goal gives a braking jerk: it is filtered like any other nominal jerk
        self._filter(self.jssa, inp, inp.ddq, jout.jerk, lo, hi, out)
        # the filter changed the jerk: the robot goes where the safe jerk takes it
        step = self._next_state(out.u, jout.jerk, jout.q, jout.dq, jout.ddq, inp.q, inp.dq,
                                inp.ddq, self.limits.j_max, self.dt, out.q, out.dq, out.ddq)
        self.sample_refused = step == 2
        self._report(out, dist)
        return out.safety


class KinovaTick(_Tick):
    """PD + distance + SSA at ~30 Hz; ``out.dq`` is the joint speed command.
    ``HUMAN_ESTIMATE``: how the person's motion is estimated for this filter
    (``HumanMotionEstimator`` options; see there why SSA takes a quiet slope)."""

    HUMAN_ESTIMATE = {"window": 6, "with_acceleration": False}

    def __init__(self, robot, *, params: SSAParams | None = None, safety: bool = True,
                 dt: float = KINOVA_CYCLE_S, limits: JointLimits | None = None,
                 kp: float = 4.0, kd: float = 4.0) -> None:
        params = params or SSAParams()
        super().__init__(robot, params.candidates, with_jerk=False)
        self.dt = dt
        self.limits = limits or JointLimits.from_robot(robot)
        self.pd = PDTracker(self.limits, dt, kp=kp, kd=kd, continuous=robot.continuous)
        self.ssa = SSA(params, self.limits, dt)
        self.safety = safety
        self._pin = PDInput(self.n)
        self._pout = PDOutput(self.n)
        self._zero = np.zeros(self.n)
        self.warm_up()

    def warm_up(self) -> None:
        """Compile or load every kernel of the tick now (see ``FanucTick.warm_up``)."""
        self.ssa.warm_up(self.s_in, self.s_out)

    def step(self, inp: TickInput, out: TickOutput) -> SafetyResult:
        pin_, pout = self._pin, self._pout
        pin_.q[:] = inp.q
        pin_.dq[:] = inp.dq
        pin_.goal[:] = inp.goal
        out.tracking = self.pd.step(pin_, pout)
        out.u_ref[:] = pout.accel
        if out.tracking == PDResult.ERROR_INPUT:
            return self._bad_state(out)
        dist = self._distance(inp, self._zero)
        self._filter(self.ssa, inp, self._zero,
                     pout.accel, pout.accel_lower, pout.accel_upper, out)
        integrate_accel(inp.q, inp.dq, out.u, self.dt, out.q, out.dq)
        out.ddq[:] = out.u
        self._report(out, dist)
        return out.safety

