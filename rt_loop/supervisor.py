"""The rt side's judgement of its inputs: commands, goals, human data, the daemon's heartbeat.

Once per tick ``poll(now)`` reads the bridge slots (never waiting), checks every input
again (the daemon validated them, but the rt process does not trust shared memory any
more than a socket), and decides the tick's ``Mode``:

- human capsules absent, or captured longer ago than ``human_max_age_s`` -> protective
  stop (HOLD, motion PROTECTIVE_STOP); fresh data again -> RESUMED, tracking goes on;
- contact mode (``inputs.contact``): the tracked goal carries the contact flag and the
  newest capsules mark contact parts (the daemon marks those of its latest goal: a
  capsule is exempt only while both say so, so a lag of either side exempts nothing);
  the pipelines then leave every robot pair with those capsules out of the safety
  filter (they may touch it, at the capped contact speed); the rest of the body stays
  guarded;
- ESTOP latches until RESET; STOP drops the goal (the robot comes to rest and holds);
- GRIPPER (``arg`` 1.0 close, 0.0 open) is handed to the pipeline for this tick, unless
  the robot is ESTOPPED or in FAULT (refused: nothing moves until RESET);
- a pipeline ERROR latches FAULT until RESET;
- no new daemon heartbeat for ``heartbeat_timeout_s`` (measured on this process's own
  clock, from when the heartbeat last *changed*) -> SHUTDOWN, as does ``request_shutdown``
  (SIGTERM).

Every transition is pushed to the event ring; a rejected input is counted and reported
with an event naming the problem, and the last accepted goal stays in force.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from handover.rt_loop.bridge import Bridge, EventKind, Motion, Verb
from handover.rt_loop.config import RtConfig
from handover.rt_loop.pipeline import Mode, Result, TickInputs, TickOutputs

__all__ = ["Supervisor"]

_MAX_HUMAN_RADIUS_M = 2.0
_MAX_FUTURE_CAPTURE_S = 0.05  # capture stamps this far ahead of our clock are bogus


class Supervisor:
    """Inputs -> ``Mode`` for the pipeline, plus motion state, events and counters."""

    def __init__(self, bridge: Bridge, config: RtConfig, inputs: TickInputs,
                 q_lower: np.ndarray, q_upper: np.ndarray, now: float,
                 reset_robot: Callable[[], str | None]) -> None:
        self.bridge = bridge
        self.config = config
        self.inputs = inputs
        self.q_lower = np.asarray(q_lower, dtype=float)
        self.q_upper = np.asarray(q_upper, dtype=float)
        self._reset_robot = reset_robot
        self.motion = Motion.IDLE  # the first poll without human data stops it, loudly
        self.human_age_s = math.inf
        self.human_t_capture = -math.inf
        self.rejected = 0
        self.command_ack = 0
        self.goal_reached = False
        self.shutdown_reason: str | None = None
        self._heartbeat_changed_at = now
        self._heartbeat_version = bridge.daemon_heartbeat.version
        self._goal_version = bridge.goal.version
        self._human_version = bridge.human.version
        self._last_counter = 0
        self._stopped_for = ""
        self._fault_codes: set[int] = set()   # the kinds reported since the latch

    # -- events ----------------------------------------------------------------------
    def emit(self, now: float, kind: EventKind, text: str = "", code: int = 0) -> None:
        self.bridge.events.try_push(now, kind, code, text)

    def _reject(self, now: float, text: str) -> None:
        self.rejected += 1
        self.emit(now, EventKind.REJECTED, text)

    @property
    def torn_reads(self) -> int:
        b = self.bridge
        return (b.goal.torn_reads + b.human.torn_reads + b.command.torn_reads
                + b.daemon_heartbeat.torn_reads)

    # -- inputs ------------------------------------------------------------------------
    def restart_heartbeat_timer(self, now: float) -> None:
        """Count the daemon's silence from ``now`` (the loop's start, after the robot's
        bring-up, which may take seconds)."""
        self._heartbeat_changed_at = now

    def request_shutdown(self, reason: str) -> None:
        if self.shutdown_reason is None:
            self.shutdown_reason = reason

    def _poll_command(self, now: float) -> None:
        slot = self.bridge.command
        slot.read()
        counter = int(slot.value["counter"])
        self.inputs.gripper_new = False
        if counter == self._last_counter:
            return
        self._last_counter = counter
        self.command_ack = counter
        try:
            verb = Verb(int(slot.value["verb"]))
        except ValueError:
            self._reject(now, f"command {counter}: unknown verb {int(slot.value['verb'])}")
            return
        if verb == Verb.ESTOP:
            if self.motion != Motion.ESTOPPED:
                self.motion = Motion.ESTOPPED
                self._fault_codes.clear()    # a fault after the e-stop is news
                self.emit(now, EventKind.ESTOP, f"e-stop (command {counter})")
            self.inputs.goal_active = False
        elif verb == Verb.STOP:
            self.inputs.goal_active = False
            if self.motion == Motion.MOVING:
                self.motion = Motion.IDLE
        elif verb == Verb.RESET:
            self._reset(now, counter)
        elif verb == Verb.GRIPPER:
            self._gripper(now, counter, float(slot.value["arg"]))

    def _gripper(self, now: float, counter: int, arg: float) -> None:
        if arg not in (0.0, 1.0):
            self._reject(now, f"gripper command {counter}: arg = {arg} is not 0 (open) or "
                         "1 (close)")
        elif self.motion in (Motion.ESTOPPED, Motion.FAULT):
            self._reject(now, f"gripper command {counter} rejected: robot is "
                         f"{self.motion.name}; reset first")
        else:
            self.inputs.gripper_close = arg == 1.0
            self.inputs.gripper_new = True

    def _reset(self, now: float, counter: int) -> None:
        if self.motion not in (Motion.ESTOPPED, Motion.FAULT):
            self.emit(now, EventKind.RESET, f"reset (command {counter}): nothing latched")
            return
        refusal = self._reset_robot()
        if refusal is None:
            self.motion = Motion.IDLE
            self.inputs.goal_active = False
            self._fault_codes.clear()
            self.emit(now, EventKind.RESET, f"reset (command {counter}): motion enabled")
        else:
            self.emit(now, EventKind.FAULT, f"reset (command {counter}) refused: {refusal}")

    def _goal_problem(self, q: np.ndarray, speed_scale: float) -> str | None:
        if not np.all(np.isfinite(q)):
            bad = int(np.flatnonzero(~np.isfinite(q))[0])
            return f"q[{bad}] = {q[bad]} is not finite"
        outside = np.flatnonzero((q < self.q_lower) | (q > self.q_upper))
        if outside.size:
            j = int(outside[0])
            return (f"q[{j}] = {q[j]:.4f} rad is outside "
                    f"[{self.q_lower[j]:.4f}, {self.q_upper[j]:.4f}]")
        if not (math.isfinite(speed_scale) and 0.0 < speed_scale <= 1.0):
            return f"speed_scale = {speed_scale} is outside (0, 1]"
        return None

    def _poll_goal(self, now: float) -> None:
        slot = self.bridge.goal
        slot.read()
        self.inputs.goal_new = False
        if slot.version == self._goal_version:
            return
        self._goal_version = slot.version
        rec = slot.value
        goal_id = int(rec["goal_id"])
        speed_scale = float(rec["speed_scale"])
        problem = self._goal_problem(rec["q"], speed_scale)
        if problem is None and self.motion in (Motion.ESTOPPED, Motion.FAULT):
            problem = f"robot is {self.motion.name}; reset first"
        if problem is not None:
            self._reject(now, f"goal {goal_id} rejected: {problem}")
            return
        inp = self.inputs
        inp.goal_q[:] = rec["q"]
        inp.goal_id = goal_id
        inp.speed_scale = speed_scale
        inp.goal_contact = bool(rec["contact"])
        inp.goal_active = True
        inp.goal_new = True
        self.goal_reached = False
        if self.motion == Motion.IDLE:
            self.motion = Motion.MOVING

    def _human_problem(self, n: int, t_capture: float, now: float) -> str | None:
        inp = self.inputs
        if not 0 <= n <= inp.human_radii.size:
            return f"n = {n} capsules is outside [0, {inp.human_radii.size}]"
        if not math.isfinite(t_capture) or t_capture > now + _MAX_FUTURE_CAPTURE_S:
            return f"capture time {t_capture} is not a past monotonic time (now {now:.3f})"
        rec = self.bridge.human.value
        if not np.all(np.isfinite(rec["segments"][:n])):
            return "a capsule endpoint is not finite"
        radii = rec["radii"][:n]
        if not np.all((radii >= 0.0) & (radii <= _MAX_HUMAN_RADIUS_M)):
            return f"a capsule radius is outside [0, {_MAX_HUMAN_RADIUS_M}] m"
        return None

    def _poll_human(self, now: float) -> None:
        slot = self.bridge.human
        slot.read()
        inp = self.inputs
        inp.human_new = False
        if slot.version != self._human_version:
            self._human_version = slot.version
            rec = slot.value
            n = int(rec["n"])
            t_capture = float(rec["t_capture_mono"])
            problem = self._human_problem(n, t_capture, now)
            if problem is not None:
                self._reject(now, f"human capsules rejected: {problem}")
            else:
                inp.human_segments[:n] = rec["segments"][:n]
                inp.human_radii[:n] = rec["radii"][:n]
                inp.human_contact[:n] = rec["contact"][:n]
                inp.human_n = n
                inp.human_new = True
                inp.human_t_capture = t_capture
                self.human_t_capture = t_capture
        self.human_age_s = now - self.human_t_capture

    def _poll_heartbeat(self, now: float) -> None:
        slot = self.bridge.daemon_heartbeat
        slot.read()
        if slot.version != self._heartbeat_version:
            self._heartbeat_version = slot.version
            self._heartbeat_changed_at = now
        elif now - self._heartbeat_changed_at > self.config.heartbeat_timeout_s:
            self.request_shutdown(f"daemon heartbeat lost for "
                                  f"{now - self._heartbeat_changed_at:.3f} s")

    # -- the tick ------------------------------------------------------------------------
    def poll(self, now: float) -> Mode:
        """Read every input and decide this tick's mode (also written to ``inputs.mode``)."""
        self._poll_command(now)
        self._poll_goal(now)
        self._poll_human(now)
        self._poll_heartbeat(now)
        inp = self.inputs
        inp.contact = bool(inp.goal_active and inp.goal_contact
                           and inp.human_contact[:inp.human_n].any())
        inp.mode = mode = self._decide(now)
        return mode

    def _decide(self, now: float) -> Mode:
        if self.shutdown_reason is not None:
            return Mode.SHUTDOWN
        if self.motion == Motion.ESTOPPED:
            return Mode.ESTOP
        if self.motion == Motion.FAULT:
            return Mode.HOLD
        fresh = self.human_age_s <= self.config.human_max_age_s
        if not fresh:
            what = ("no human data" if math.isinf(self.human_age_s)
                    else f"human data {self.human_age_s * 1e3:.0f} ms old")
            self._protective_stop(now, "stale", f"{what} (limit "
                                  f"{self.config.human_max_age_s * 1e3:.0f} ms)")
            return Mode.HOLD
        if self.motion == Motion.PROTECTIVE_STOP:
            self.motion = Motion.MOVING if self._moving_goal() else Motion.IDLE
            self.emit(now, EventKind.RESUMED,
                      f"human data fresh ({self.human_age_s * 1e3:.0f} ms old)")
        return Mode.TRACK

    def _protective_stop(self, now: float, cause: str, text: str) -> None:
        """Enter (or stay in) PROTECTIVE_STOP; one event per entry or change of cause."""
        if self.motion != Motion.PROTECTIVE_STOP or self._stopped_for != cause:
            self.motion = Motion.PROTECTIVE_STOP
            self._stopped_for = cause
            self.emit(now, EventKind.PROTECTIVE_STOP, text)

    def _moving_goal(self) -> bool:
        return self.inputs.goal_active and not self.goal_reached

    def observe(self, now: float, result: Result, out: TickOutputs) -> None:
        """Take the pipeline's verdict on the tick: faults, goal reached. An error of
        another kind (``fault_code``) while a fault is latched is reported too: a call
        that timed out, then the link taken as lost, are two things the operator must
        know; each kind is one event until the latch clears, however the errors repeat
        or alternate."""
        if result == Result.ERROR:
            latched = self.motion in (Motion.FAULT, Motion.ESTOPPED)
            if not latched:
                self.motion = Motion.FAULT
                self.inputs.goal_active = False
                self._fault_codes.clear()
            if out.fault_code not in self._fault_codes:
                self._fault_codes.add(out.fault_code)
                self.emit(now, EventKind.FAULT, out.fault_text or "pipeline error",
                          out.fault_code)
            return
        if (self.motion == Motion.MOVING and self.inputs.goal_active and out.goal_reached
                and not self.goal_reached):
            self.goal_reached = True
            self.motion = Motion.IDLE
            self.emit(now, EventKind.GOAL_REACHED, f"goal {self.inputs.goal_id} reached",
                      self.inputs.goal_id)
