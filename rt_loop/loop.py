"""The fixed-rate loop: sleep to an absolute deadline, supervise, read / update / write, publish.

Timing follows ros2_control's node: deadlines are absolute (``deadline += period``), the
wake latency and the compute time of every tick are recorded, and a tick that ends after
the next deadline is an overrun: counted, the missed periods are skipped (no burst of
catch-up ticks), and the loop resumes at the next future deadline.

Safety at the tick boundary (libfranka's rule): an exception escaping a stage becomes
``Result.ERROR``; the supervisor latches FAULT and the pipeline brings the robot to rest.
If the pipeline keeps failing for ``error_budget_s`` the loop leaves and ends the
session. A SHUTDOWN (SIGTERM, or the daemon's heartbeat lost) runs until the pipeline
reports the robot at rest (at most ``stop_budget_s``), then ``finish()`` ends the session
(FANUC last-data + Stop, Kortex Stop).
"""

from __future__ import annotations

import enum

import numpy as np

from handover.rt_loop.bridge import (PACKET_COUNTERS, STATE_TIMING, Bridge, EventKind,
                                     Lifecycle)
from handover.rt_loop.clock import Clock
from handover.rt_loop.config import RtConfig
from handover.rt_loop.pipeline import Mode, Pipeline, Result, TickInputs
from handover.rt_loop.realtime import RealtimeReport
from handover.rt_loop.stats import LoopStats
from handover.rt_loop.supervisor import Supervisor

__all__ = ["RtLoop", "LoopEnd"]

_FIGURES_EVERY_S = 0.1


class LoopEnd(enum.IntEnum):
    """Why ``RtLoop.run`` returned (also the rt process's exit code)."""

    SHUTDOWN = 0          # SIGTERM / request_shutdown: robot brought to rest
    MAX_TICKS = 1         # the caller's tick bound was reached (tests, benchmarks)
    HEARTBEAT_LOST = 3    # the daemon fell silent: robot brought to rest
    ROBOT_ENDED = 4       # the robot ended the session (DEACTIVATE)
    FAILED = 5            # the pipeline kept failing: session ended where it stood


class RtLoop:
    """Runs one pipeline against the bridge at ``config.period``."""

    def __init__(self, pipeline: Pipeline, bridge: Bridge, config: RtConfig, clock: Clock,
                 *, q_lower: np.ndarray, q_upper: np.ndarray, stats: LoopStats | None = None,
                 realtime: RealtimeReport | None = None, stop_budget_s: float = 5.0,
                 error_budget_s: float = 0.1) -> None:
        self.pipeline = pipeline
        self.bridge = bridge
        self.config = config
        self.clock = clock
        self.period = config.period
        self.stats = stats or LoopStats(config.period)
        self.inputs = TickInputs(pipeline.nq, bridge.max_human_capsules)
        self.supervisor = Supervisor(bridge, config, self.inputs, q_lower, q_upper,
                                     clock.now(), pipeline.reset)
        self.realtime = realtime
        self.lifecycle = Lifecycle.ACTIVE
        self._stop_limit = max(1, int(stop_budget_s / config.period))
        self._error_limit = max(pipeline.min_error_ticks, int(error_budget_s / config.period))
        self._deadline = 0.0
        self._stopping_ticks = 0
        self._error_ticks = 0
        self._figures_every = max(1, int(_FIGURES_EVERY_S / config.period))
        self._figures = (0.0,) * len(STATE_TIMING)
        self.ticks = 0
        self.stall = None        # rt_loop.stall.StallInjection: the overrun fault, tests only

    def request_shutdown(self, reason: str) -> None:
        """Bring the robot to rest and end (safe to call from a signal handler)."""
        self.supervisor.request_shutdown(reason)

    # -- one tick ----------------------------------------------------------------------
    def _stages(self, t: float) -> Result:
        p, period = self.pipeline, self.period
        try:
            result = p.read(t, period)
            if result == Result.OK:
                result = p.update(t, period, self.inputs)
            if result == Result.OK:
                result = p.write(t, period)
            return result
        except Exception as exc:  # the tick boundary: anything unexpected is a fault
            p.outputs.fault_code = -1
            p.outputs.fault_text = f"{type(exc).__name__}: {exc}"[:200]
            return Result.ERROR

    def _publish(self, now: float) -> None:
        if self.ticks % self._figures_every == 0:
            self._figures = self.stats.figures().timing()
        out, sup, b = self.pipeline.outputs, self.supervisor, self.bridge
        rec = b.state.begin_write()
        rec["t_mono"] = now
        rec["q"] = out.q
        rec["dq"] = out.dq
        rec["ddq"] = out.ddq
        rec["lifecycle"] = self.lifecycle
        rec["motion"] = sup.motion
        rec["min_distance"] = out.min_distance
        rec["active_constraints"] = out.active_constraints
        rec["human_age_s"] = sup.human_age_s
        rec["goal_id"] = self.inputs.goal_id
        rec["goal_reached"] = sup.goal_reached
        rec["command_ack"] = sup.command_ack
        rec["fault_code"] = out.fault_code
        rec["sched_fifo"] = bool(self.realtime and self.realtime.sched_fifo)
        rec["memory_locked"] = bool(self.realtime and self.realtime.memory_locked)
        rec["gripper"] = out.gripper
        rec["contact"] = out.contact
        rec["contact_distance"] = out.contact_distance
        rec["body_distance"] = out.body_distance
        rec["ticks"] = self.ticks
        rec["overruns"] = self.stats.overruns
        rec["missed_deadlines"] = self.stats.missed_deadlines
        rec["missed_replies"] = out.missed_replies
        rec["torn_reads"] = sup.torn_reads
        rec["rejected_commands"] = sup.rejected
        rec["events_dropped"] = b.events.dropped
        for name in PACKET_COUNTERS:
            rec[name] = getattr(out, name)
        for name, value in zip(STATE_TIMING, self._figures):
            rec[name] = value
        b.state.end_write()
        hb = b.rt_heartbeat.begin_write()
        hb["ticks"] = self.ticks
        hb["t_mono"] = now
        b.rt_heartbeat.end_write()

    def publish_lifecycle(self, lifecycle: Lifecycle) -> None:
        self.lifecycle = lifecycle
        self._publish(self.clock.now())

    # -- the loop ----------------------------------------------------------------------
    def start(self) -> None:
        """Publish ACTIVE and a STARTED event; the first deadline is one period away."""
        now = self.clock.now()
        self.supervisor.restart_heartbeat_timer(now)
        self.supervisor.emit(now, EventKind.STARTED,
                             self.realtime.summary() if self.realtime else "started")
        self.publish_lifecycle(Lifecycle.ACTIVE)
        self._deadline = now + self.period
        self._stopping_ticks = 0
        self._error_ticks = 0

    def tick(self) -> LoopEnd | None:
        """Sleep to the next deadline and run one tick; a LoopEnd when the loop must end."""
        clock, period, sup, stats = self.clock, self.period, self.supervisor, self.stats
        deadline = self._deadline
        wake = clock.sleep_until(deadline)
        mode = sup.poll(wake)
        result = self._stages(wake)
        if self.stall is not None:
            self.stall.after_tick(self.ticks + 1)
        out = self.pipeline.outputs
        sup.observe(wake, result, out)
        if out.replied:
            stats.record_reply(out.status_to_command_s)
        self.ticks += 1
        self._error_ticks = self._error_ticks + 1 if result == Result.ERROR else 0
        if mode == Mode.SHUTDOWN:
            self.lifecycle = Lifecycle.STOPPING
            self._stopping_ticks += 1
        self._publish(wake)
        done = clock.now()
        stats.record(wake - deadline, done - wake)
        deadline += period
        if done > deadline:
            missed = int((done - deadline) / period) + 1
            stats.record_overrun(missed)
            deadline += missed * period
        self._deadline = deadline
        if result == Result.DEACTIVATE:
            return LoopEnd.ROBOT_ENDED
        if self._error_ticks >= self._error_limit:
            return LoopEnd.FAILED
        out = self.pipeline.outputs
        if mode == Mode.SHUTDOWN and (out.at_rest or not out.reachable
                                      or self._stopping_ticks >= self._stop_limit):
            return (LoopEnd.HEARTBEAT_LOST if sup.shutdown_reason.startswith("daemon")
                    else LoopEnd.SHUTDOWN)
        return None

    def run(self, max_ticks: int | None = None) -> LoopEnd:
        """``start``, ``tick`` until the loop must end (or ``max_ticks``), then
        ``end_session``. Returns why it ended."""
        self.start()
        end = None
        while end is None and (max_ticks is None or self.ticks < max_ticks):
            end = self.tick()
        end = LoopEnd.MAX_TICKS if end is None else end
        self.end_session(end)
        return end

    def end_session(self, end: LoopEnd) -> None:
        """``finish()`` the robot session, then the STOPPED event and the final lifecycle."""
        now = self.clock.now()
        try:
            self.pipeline.finish()
        finally:
            text = self.supervisor.shutdown_reason or end.name.lower().replace("_", " ")
            if end in (LoopEnd.FAILED, LoopEnd.ROBOT_ENDED):
                self.supervisor.emit(now, EventKind.FAULT,
                                     f"{text}: {self.pipeline.outputs.fault_text}")
            self.supervisor.emit(now, EventKind.STOPPED,
                                 f"{text}; at rest: {self.pipeline.outputs.at_rest}")
            self.publish_lifecycle(Lifecycle.ERROR if end in (LoopEnd.FAILED,
                                                               LoopEnd.ROBOT_ENDED)
                                   else Lifecycle.FINALIZED)
