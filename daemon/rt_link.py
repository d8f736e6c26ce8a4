"""The daemon's side of the shared-memory bridge: proto messages in, proto messages out.

The daemon never calls into the rt process; it only writes the ``goal``, ``human``,
``command`` and ``daemon_heartbeat`` slots and reads ``state``, ``rt_heartbeat`` and the
event ring. All writes happen on the daemon's asyncio thread, so every slot keeps the
single writer its seqlock needs.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict

import numpy as np

from handover.proto.messages import (Counters, Event, EventKind, Lifecycle, LoopStats, Motion,
                                     RobotState)
from handover.rt_loop.bridge import PACKET_COUNTERS, Bridge, GripperState, Verb
from handover.rt_loop.bridge import Lifecycle as RtLifecycle
from handover.rt_loop.bridge import Motion as RtMotion

__all__ = ["RtLink", "DaemonCounters"]

# Goals whose q the state can still report: the rt loop tracks the newest accepted one,
# or refuses it and keeps an earlier one, so a few suffice.
_GOALS_REMEMBERED = 16


class DaemonCounters:
    """What the daemon itself refused or lost, reported in the state's counters."""

    __slots__ = ("goals_rejected", "human_frames_rejected")

    def __init__(self) -> None:
        self.goals_rejected = 0
        self.human_frames_rejected = 0


_GRIPPER = {int(GripperState.CLOSED): True, int(GripperState.OPEN): False}


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


class RtLink:
    """Typed access to the bridge for the daemon (one instance, one thread)."""

    def __init__(self, bridge: Bridge, period_s: float) -> None:
        self.bridge = bridge
        self.period_s = period_s
        self.counters = DaemonCounters()
        self._command_counter = 0
        self._state_seq = 0
        self._event_seq = 0
        self._last_rt_ticks = -1
        self._last_rt_progress = time.monotonic()
        self._goal_q: OrderedDict[int, tuple[float, ...]] = OrderedDict()

    # daemon -> rt -------------------------------------------------------------------------
    def write_goal(self, goal_id: int, q, speed_scale: float, t_mono: float, *,
                   contact: bool = False) -> None:
        """Hand a checked goal to the rt loop and remember its ``q`` for the state's
        ``goal_q`` (the rt loop reports only the id it tracks). ``contact``: the goal has
        contact parts (which capsules those are travels with the human capsules)."""
        self._goal_q[goal_id] = tuple(float(x) for x in q)
        self._goal_q.move_to_end(goal_id)
        while len(self._goal_q) > _GOALS_REMEMBERED:
            self._goal_q.popitem(last=False)
        rec = self.bridge.goal.begin_write()
        try:
            rec["goal_id"] = goal_id
            rec["t_mono"] = t_mono
            rec["q"] = q
            rec["speed_scale"] = speed_scale
            rec["contact"] = contact
        finally:
            self.bridge.goal.end_write()

    def write_human(self, t_capture: float, segments: np.ndarray, radii: np.ndarray, *,
                    contact=None) -> None:
        """Human capsules for the rt loop; ``contact[i]`` marks capsule i as a contact part
        of the latest goal (the rt loop exempts it only while the goal it tracks carries
        the contact flag)."""
        n = len(radii)
        if n > self.bridge.max_human_capsules:
            raise ValueError(f"{n} human capsules, the bridge holds "
                             f"{self.bridge.max_human_capsules}")
        rec = self.bridge.human.begin_write()
        try:
            rec["t_capture_mono"] = t_capture
            rec["n"] = n
            rec["segments"][:n] = segments
            rec["radii"][:n] = radii
            rec["contact"][:n] = False if contact is None else contact
        finally:
            self.bridge.human.end_write()

    def send_command(self, verb: Verb, arg: float = 0.0) -> int:
        """Write a command (``arg``: GRIPPER 1.0 close, 0.0 open); return its counter,
        which ``command_acked`` waits for."""
        self._command_counter += 1
        self.bridge.command.write(counter=self._command_counter, verb=int(verb),
                                  t_mono=time.monotonic(), arg=arg)
        return self._command_counter

    def command_acked(self, counter: int) -> bool:
        self.bridge.state.read()
        return int(self.bridge.state.value["command_ack"]) >= counter

    def heartbeat(self, now: float, pid: int) -> None:
        self.bridge.daemon_heartbeat.write(t_mono=now, pid=pid)

    # rt -> daemon -------------------------------------------------------------------------
    def rt_progressing(self, now: float, timeout_s: float) -> bool:
        """True while the rt loop's tick count has moved within ``timeout_s``."""
        self.bridge.rt_heartbeat.read()
        ticks = int(self.bridge.rt_heartbeat.value["ticks"])
        if ticks != self._last_rt_ticks:
            self._last_rt_ticks = ticks
            self._last_rt_progress = now
        return ticks > 0 and now - self._last_rt_progress <= timeout_s

    def lifecycle(self) -> Lifecycle | None:
        """The rt loop's lifecycle, None before its first state write."""
        self.bridge.state.read()
        if self.bridge.state.version == 0:
            return None
        return Lifecycle[RtLifecycle(int(self.bridge.state.value["lifecycle"])).name]

    def realtime_report(self) -> dict[str, bool]:
        self.bridge.state.read()
        v = self.bridge.state.value
        return {"sched_fifo": bool(v["sched_fifo"]), "memory_locked": bool(v["memory_locked"])}

    def read_state(self) -> RobotState | None:
        """The latest state as a proto message (None before the rt loop wrote any)."""
        slot = self.bridge.state
        slot.read()
        if slot.version == 0:
            return None
        v = slot.value
        self._state_seq += 1
        return RobotState(
            seq=self._state_seq, t=float(v["t_mono"]),
            lifecycle=Lifecycle[RtLifecycle(int(v["lifecycle"])).name],
            motion=Motion[RtMotion(int(v["motion"])).name],
            q=tuple(v["q"].tolist()), dq=tuple(v["dq"].tolist()), ddq=tuple(v["ddq"].tolist()),
            min_distance=_finite_or_none(float(v["min_distance"])),
            active_constraints=int(v["active_constraints"]),
            human_age_s=_finite_or_none(float(v["human_age_s"])),
            goal_id=int(v["goal_id"]), goal_reached=bool(v["goal_reached"]),
            stats=LoopStats(period_s=self.period_s, wake_p50_us=float(v["wake_p50_us"]),
                            wake_p99_us=float(v["wake_p99_us"]),
                            wake_max_us=float(v["wake_max_us"]),
                            compute_p50_us=float(v["compute_p50_us"]),
                            compute_p99_us=float(v["compute_p99_us"]),
                            compute_max_us=float(v["compute_max_us"])),
            counters=Counters(ticks=int(v["ticks"]), overruns=int(v["overruns"]),
                              missed_replies=int(v["missed_replies"]),
                              torn_reads=int(v["torn_reads"]),
                              rejected_commands=int(v["rejected_commands"]),
                              goals_rejected=self.counters.goals_rejected,
                              human_frames_rejected=self.counters.human_frames_rejected,
                              events_dropped=self.bridge.events.dropped,
                              **{name: int(v[name]) for name in PACKET_COUNTERS}),
            gripper=_GRIPPER.get(int(v["gripper"])),
            goal_q=self._goal_q.get(int(v["goal_id"])),
            contact=bool(v["contact"]),
            contact_distance=(_finite_or_none(float(v["contact_distance"]))
                              if v["contact"] else None),
            body_distance=_finite_or_none(float(v["body_distance"])))

    def drain_events(self, limit: int = 64) -> list[Event]:
        """Events the rt loop pushed since the last call, as proto messages."""
        return [self.make_event(EventKind[e.kind.name], e.text, code=e.code, t=e.t_mono,
                                source="rt")
                for e in self.bridge.events.drain(limit)]

    def make_event(self, kind: EventKind, text: str, *, code: int = 0, t: float | None = None,
                   source: str = "daemon") -> Event:
        """An event with the next sequence number (the daemon's and the rt's share one)."""
        self._event_seq += 1
        return Event(seq=self._event_seq, t=time.monotonic() if t is None else t, kind=kind,
                     code=code, text=text, source=source)
