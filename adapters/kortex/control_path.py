"""The Kinova control path: one ~30 Hz cycle from arm feedback to a joint-speed command.

    feedback (RPC) -> unwrap -> KinovaTick: PD -> d(q, E) -> SSA on the acceleration
                   -> joint speeds = commanded speed + safe acceleration x period
                   -> send_joint_speeds (RPC)

The math is ``handover.control.pipeline.KinovaTick`` (``PDTracker`` + distance + ``SSA``);
this class adds only what the arm's interface needs around it:

- the speed and acceleration limits handed to the tick are the model's, lowered to the
  Gen3 firmware hard speed limit and the profile's ``[kortex]`` limits, so the viable box
  inside the SSA projection already keeps every command legal; nothing is clipped after
  the safety filter (a command over the hard limit would be a bug and is refused);
- the velocity state is the commanded joint speed (what the arm is asked to hold; its
  measured speed lags it by the 25 ms command handling) and is re-seeded from the
  measurement at activation and after every fault or error; the positions are measured,
  with continuous joints unwrapped cycle to cycle (the arm reports them in [0, 360) deg);
- each cycle's wall time (feedback round trip + compute + command round trip) is measured;
  a cycle longer than the period is an overrun: flagged in the report and counted;
- expected outcomes are ``CycleResult`` values: a faulted arm gets no command (FAULT); a
  failed or refused call ends in a best-effort ``stop()`` (ERROR). The backend's deadman
  covers a loop that stops calling ``cycle`` at all;
- a lost link (``KortexDisconnected``, or ``UNANSWERED_CYCLES_LOST`` cycles in a row in
  which a call and its Stop both timed out) is LINK_LOST, and stays so without another call to
  the backend until ``adopt_link(open_new_link())``: every call would fail the same way,
  and the arm may still run its last speeds, so the first thing a new link does is
  ``stop()``.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable

import numpy as np

from handover.adapters.kortex.backend import (
    CONTINUOUS_JOINTS, GEN3_HARD_SPEED_LIMIT, N_JOINTS, Backend, Feedback,
    KortexCommunicationError, KortexDisconnected, KortexRobotError, KortexRobotInFault,
    KortexTimeout, validate_joint_speeds,
)
from handover.adapters.kortex.config import KortexConfig
from handover.control.joint_bounds import JointLimits
from handover.control.pipeline import HumanState, KinovaTick, TickInput, TickOutput
from handover.control.safe_set import SafetyResult
from handover.control.ssa import SSAParams
from handover.errors import ConfigError

__all__ = ["CycleResult", "CycleReport", "KinovaControlPath", "UNANSWERED_CYCLES_LOST",
           "gen3_limits"]

#: Cycles in a row in which a call and the Stop after it both timed out, before the link
#: is taken as lost: at the shipped 100 ms call timeout, at least four calls and 0.4 s unanswered.
UNANSWERED_CYCLES_LOST = 2


class CycleResult(enum.IntEnum):
    OK = 0
    OVERRUN = 1      # command sent, but the cycle took longer than the period
    FAULT = 2        # the arm reports a fault: nothing sent
    ERROR = 3        # a call failed or was refused: stop() attempted, error_text says why
    LINK_LOST = 4    # the link is gone: nothing reaches the arm until a new link


class CycleReport:
    """What one cycle did (one instance, refilled every cycle). Times in seconds."""

    __slots__ = ("result", "q", "dq_measured", "dq_command", "u", "u_ref", "safety",
                 "tracking", "min_distance", "active_constraints", "feedback_s", "compute_s",
                 "command_s", "cycle_s", "overrun", "error_text")

    def __init__(self) -> None:
        self.result = CycleResult.OK
        self.q = np.zeros(N_JOINTS)
        self.dq_measured = np.zeros(N_JOINTS)
        self.dq_command = np.zeros(N_JOINTS)
        self.u = np.zeros(N_JOINTS)
        self.u_ref = np.zeros(N_JOINTS)
        self.safety = SafetyResult.INACTIVE
        self.tracking = 0
        self.min_distance = float("inf")
        self.active_constraints = 0
        self.feedback_s = 0.0
        self.compute_s = 0.0
        self.command_s = 0.0
        self.cycle_s = 0.0
        self.overrun = False
        self.error_text = ""


def gen3_limits(robot, config: KortexConfig | None = None) -> JointLimits:
    """The model's joint limits lowered to the Gen3 hard speed limit and the profile's."""
    config = config or KortexConfig()
    v = np.minimum(np.asarray(robot.v_max, float), GEN3_HARD_SPEED_LIMIT)
    a = np.asarray(robot.a_max, float).copy()
    if config.joint_speed_limit_rad_s is not None:
        v = np.minimum(v, config.joint_speed_limit_rad_s)
    if config.joint_accel_limit_rad_s2 is not None:
        a = np.minimum(a, config.joint_accel_limit_rad_s2)
    return JointLimits(q_lower=robot.q_lower, q_upper=robot.q_upper, v_max=v, a_max=a,
                       j_max=robot.j_max)


class KinovaControlPath:
    """``activate()``, then ``cycle(goal)`` once per period (or its stages ``read()``,
    ``update(goal)``, ``write()`` for a loop that runs them apart), ``deactivate()``.

    ``tick`` defaults to a ``KinovaTick`` built from ``robot``, ``ssa`` and the PD gains at
    the profile's rate with ``gen3_limits``; a given tick must use limits within them.
    """

    def __init__(self, robot, backend: Backend, *, config: KortexConfig | None = None,
                 ssa: SSAParams | None = None, kp: float = 4.0, kd: float = 4.0,
                 tick: KinovaTick | None = None, human: HumanState | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if robot.nq != N_JOINTS:
            raise ConfigError(f"the Kinova control path needs the 7-DoF Gen3 model, got "
                              f"{robot.id} with {robot.nq} joints", field="robot.id")
        self.config = config or KortexConfig()
        self.period_s = self.config.period_s
        self.limits = gen3_limits(robot, self.config)
        self.tick = tick or KinovaTick(robot, params=ssa, dt=self.period_s, limits=self.limits,
                                       kp=kp, kd=kd)
        if np.any(self.tick.limits.v_max > self.limits.v_max + 1e-12):
            raise ConfigError("the tick's speed limits exceed the Gen3 / profile limits "
                              f"{self.limits.v_max.tolist()} rad/s", field="kortex.joint_speed_limit_rad_s")
        self.backend = backend
        self._clock = clock
        self._in = TickInput(N_JOINTS, human if human is not None else HumanState(0, []))
        self._out = TickOutput(N_JOINTS)
        self._q_prev: np.ndarray | None = None
        self._v_cmd = np.zeros(N_JOINTS)
        self._reseed = True
        self._pending = False
        self._t0 = 0.0
        self.report = CycleReport()
        self.cycles = 0
        self.overruns = 0
        self.errors = 0
        self._unanswered = 0         # consecutive cycles in which nothing got an answer
        self.active = False
        self.link_up = False

    @property
    def human(self) -> HumanState:
        """The human capsules the next ``update`` sees (fill in place, or assign a new
        ``HumanState`` when the number of capsules changes)."""
        return self._in.human

    @human.setter
    def human(self, value: HumanState) -> None:
        self._in.human = value

    @property
    def contact(self) -> np.ndarray | None:
        """The human capsules the robot may touch (contact mode, ``TickInput.contact``):
        their pairs leave SSA's distance; None: every pair counts."""
        return self._in.contact

    @contact.setter
    def contact(self, value: np.ndarray | None) -> None:
        self._in.contact = value

    # --- lifecycle -----------------------------------------------------------------------

    def activate(self) -> Feedback:
        """Connect, check the arm is not in fault, seed the state from its feedback."""
        self.backend.connect()
        fb = self.backend.refresh_feedback()
        if fb.in_fault:
            raise KortexRobotInFault(f"the arm is in fault ({fb.fault_summary()}); clear the "
                                     "faults before activating")
        self.link_up = True
        self._restart_from(fb)
        self.active = True
        return fb

    def open_new_link(self) -> Feedback:
        """After LINK_LOST: drop the dead link, open a new one, stop the arm (its last
        speeds may still be running) and read its feedback. Touches only the backend, so
        it may run on another thread while the cycle calls nothing (``LinkRestorer``);
        raises what the backend raises while the arm cannot be reached, with the backend
        left closed. ``adopt_link`` with the feedback then resumes the cycles."""
        self.backend.close()
        try:
            self.backend.connect()
            self.backend.stop()
            return self.backend.refresh_feedback()
        except BaseException:
            self.backend.close()
            raise

    def adopt_link(self, fb: Feedback) -> None:
        """Resume the cycles on the link ``open_new_link`` opened: the state is re-seeded
        from its feedback (the arm stopped where it ran to)."""
        self.link_up = True
        self._restart_from(fb)

    def deactivate(self) -> None:
        """Stop the arm (speeds persist otherwise) and close the backend; over a lost
        link only close it, since no Stop can get through."""
        link_up, self.active, self.link_up = self.link_up, False, False
        try:
            if link_up:
                self.backend.stop()
        finally:
            self.backend.close()

    # --- the cycle -----------------------------------------------------------------------

    def cycle(self, goal_q=None, speed_scale: float = 1.0) -> CycleReport:
        """One period: ``read()``, ``update(goal_q, speed_scale)``, ``write()``; the human
        is read from ``self.human`` (fill its segments/velocity/acceleration before calling)."""
        if self.read() == CycleResult.OK:
            self.update(goal_q, speed_scale)
            self.write()
        return self.report

    def read(self) -> CycleResult:
        """Start a cycle: the arm's feedback (one round trip). OK, FAULT or ERROR."""
        rep = self.report
        rep.error_text = ""
        rep.overrun = False
        rep.feedback_s = rep.compute_s = rep.command_s = 0.0
        self._pending = False
        if not self.link_up:
            rep.result = CycleResult.LINK_LOST
            return rep.result
        self._t0 = t0 = self._clock()
        try:
            fb = self.backend.refresh_feedback()
        except (KortexCommunicationError, KortexRobotError) as exc:
            self._fail(exc)
            self._finish()
            return rep.result
        rep.feedback_s = self._clock() - t0
        self._unanswered = 0
        self._take_feedback(fb)
        if fb.in_fault:
            rep.result = CycleResult.FAULT
            rep.error_text = fb.fault_summary()
            self._reseed = True
            self._finish()
            return rep.result
        if self._reseed:
            self._seed(fb)
        rep.result = CycleResult.OK
        return rep.result

    def update(self, goal_q=None, speed_scale: float = 1.0) -> None:
        """PD + distance + SSA toward ``goal_q``; None brings the arm to rest where it is
        (the PD goal is the measured position, so only the damping term acts).
        ``speed_scale`` in (0, 1]: the goal's share of the speed limits for the PD's
        nominal motion (the SSA keeps the full limits to evade)."""
        if self.report.result != CycleResult.OK:      # read() failed: nothing to compute
            return
        t1 = self._clock()
        self.tick.pd.speed_scale = speed_scale
        self._compute(self.report.q if goal_q is None else goal_q)
        self._pending = True
        self.report.compute_s = self._clock() - t1

    def write(self) -> CycleResult:
        """Send the computed joint speeds (one round trip) and close the cycle's timing."""
        rep = self.report
        if not self._pending:
            return rep.result
        self._pending = False
        t2 = self._clock()
        try:
            command = validate_joint_speeds(self._out.dq, self.limits.v_max)
            self.backend.send_joint_speeds(command)
        except (KortexCommunicationError, KortexRobotError) as exc:
            self._fail(exc)
            self._finish()
            return rep.result
        rep.command_s = self._clock() - t2
        self._v_cmd[:] = command
        rep.dq_command[:] = command
        rep.result = CycleResult.OK
        self._finish()
        return rep.result

    # --- internals -----------------------------------------------------------------------

    def _restart_from(self, fb: Feedback) -> None:
        """Positions and velocity state from ``fb`` alone (a new link: the continuous
        joints may have turned any distance since the last feedback)."""
        self._q_prev = None
        self._take_feedback(fb)
        self._seed(fb)

    def _seed(self, fb: Feedback) -> None:
        """Velocity state from the measurement (after activation, a fault or an error)."""
        self._v_cmd[:] = np.clip(fb.dq, -self.limits.v_max, self.limits.v_max)
        self._reseed = False

    def _take_feedback(self, fb: Feedback) -> None:
        q = fb.q.copy()
        if self._q_prev is not None:        # continuous joints: the branch nearest the last
            c = CONTINUOUS_JOINTS
            step = (q[c] - self._q_prev[c] + np.pi) % (2 * np.pi) - np.pi
            q[c] = self._q_prev[c] + step
        self._q_prev = q
        self.report.q[:] = q
        self.report.dq_measured[:] = fb.dq

    def _compute(self, goal_q) -> None:
        inp, out, rep = self._in, self._out, self.report
        inp.q[:] = rep.q
        inp.dq[:] = self._v_cmd
        inp.goal[:] = goal_q
        rep.safety = self.tick.step(inp, out)
        rep.tracking = int(out.tracking)
        rep.u[:] = out.u
        rep.u_ref[:] = out.u_ref
        rep.min_distance = float(out.min_distance)
        rep.active_constraints = int(out.active)

    def _fail(self, exc: Exception) -> None:
        rep = self.report
        rep.result = CycleResult.ERROR
        rep.error_text = f"{type(exc).__name__}: {exc}"
        self.errors += 1
        stop_unanswered = closed = False
        try:
            self.backend.stop()
        except (KortexCommunicationError, KortexRobotError) as stop_exc:
            rep.error_text += f"; stop failed too: {stop_exc}"
            stop_unanswered = isinstance(stop_exc, KortexTimeout)
            closed = isinstance(stop_exc, KortexDisconnected)
        self._unanswered = self._unanswered + 1 \
            if isinstance(exc, KortexTimeout) and stop_unanswered else 0
        if isinstance(exc, KortexDisconnected) or closed \
                or self._unanswered >= UNANSWERED_CYCLES_LOST:
            self._lose_link()
        self._reseed = True
        rep.dq_command[:] = 0.0

    def _lose_link(self) -> None:
        """LINK_LOST: a closed connection, or an arm that answered nothing (a call and its
        Stop, timed out) in ``UNANSWERED_CYCLES_LOST`` cycles in a row. A pulled cable
        shows as the latter: calling on would be an ERROR every cycle, and the rt loop,
        with the daemon, would end within its error budget, leaving the arm on its last
        speeds with nobody to stop it once it answers again."""
        rep = self.report
        if self._unanswered >= UNANSWERED_CYCLES_LOST:
            rep.error_text = (f"no answer from the arm in {self._unanswered} cycles in a row "
                              f"(each call and its Stop timed out): the link is taken as "
                              f"lost; last: {rep.error_text}")
        rep.result = CycleResult.LINK_LOST
        self.link_up = False
        self._unanswered = 0

    def _finish(self) -> None:
        rep = self.report
        rep.cycle_s = self._clock() - self._t0
        self.cycles += 1
        if rep.cycle_s > self.period_s:
            rep.overrun = True
            self.overruns += 1
            if rep.result == CycleResult.OK:
                rep.result = CycleResult.OVERRUN
