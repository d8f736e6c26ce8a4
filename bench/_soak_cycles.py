"""Handover cycles of a soak run, as the planner and the person tell them.

The planner publishes every phase change (``handover/<robot>/task/events``). A cycle
starts when the state machine leaves IDLE and ends when it is back in IDLE from HOME:
completed when the change's ``cycle`` count went up (the state machine counts only a
handover the person took and gave back), failed with the change's reason otherwise
(``home: nobody took the tool``). ABORTED ends a cycle too; the planner then waits for a
reset, so the soak stops there. Durations are the planner's own timestamps.

The planner cannot see a person who gave up (a release into a hand that never closed
still ends in HOME): the simulated person says so on its log, one JSON line per
reaction, which the soak reads as it grows. A "gave up" while a cycle runs fails that
cycle, as ``handover demo`` judges its one cycle. One between cycles is a handover the
person wanted and no cycle ran for (a request the planner never took): a failure of its
own, with no duration.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from handover.errors import HandoverError

__all__ = ["Cycle", "CycleLog", "PersonLog"]


@dataclass
class Cycle:
    """One handover cycle: when it started (s into the soak), how long, how it ended."""

    started_s: float
    duration_s: float | None      # None: the person's, no cycle ran
    outcome: str

    @property
    def completed(self) -> bool:
        return self.outcome == "completed"


class CycleLog:
    """The cycles the planner's phase changes tell, kept as they end (Zenoh thread)."""

    def __init__(self, t0: float) -> None:
        self.t0 = t0
        self.lock = threading.Lock()
        self.cycles: list[Cycle] = []
        self.phase = "idle"
        self.aborted = False
        self._started: tuple[float, float] | None = None   # (planner t, local monotonic)
        self._verdict: str | None = None      # the person's, for the running cycle
        self._counted = 0
        self._sub = None

    def follow(self, session, robot_name: str) -> None:
        """Subscribe to the planner's phase changes of ``robot_name``."""
        from handover.proto.task import TaskKeys

        self._sub = session.declare_subscriber(TaskKeys(robot_name).events, self._on_sample)

    def _on_sample(self, sample) -> None:
        from handover.proto.task import decode_phase

        try:
            change = decode_phase(sample.payload.to_bytes())
        except (HandoverError, ValueError):
            return
        with self.lock:
            self.take(change)

    def take(self, change) -> None:
        """Follow one phase change (``PhaseChange``); called with ``lock`` held."""
        self.phase = change.phase
        if change.previous == "idle" and change.phase != "idle" and self._started is None:
            self._started = (change.t, time.monotonic())
        if change.phase == "aborted":
            self.aborted = True
            self._end(change.t, f"aborted: {change.reason}")
        elif change.phase == "idle" and self._started is not None:
            counted = change.previous == "home" and change.cycle > self._counted
            self._counted = max(self._counted, change.cycle)
            self._end(change.t, "completed" if counted else f"failed: {change.reason}")

    def _end(self, t: float, outcome: str) -> None:
        if self._started is None:
            return
        t_start, local = self._started
        self._started = None
        if outcome == "completed" and self._verdict is not None:
            outcome = self._verdict
        self._verdict = None
        self.cycles.append(Cycle(round(local - self.t0, 2), round(t - t_start, 2), outcome))

    def running_since(self) -> float | None:
        """Local monotonic time the running cycle started; None between cycles."""
        with self.lock:
            return None if self._started is None else self._started[1]

    def ended(self) -> list[Cycle]:
        with self.lock:
            return list(self.cycles)

    def end_running(self, outcome: str) -> None:
        """End the running cycle now with ``outcome`` (it overran: the soak gives up)."""
        with self.lock:
            if self._started is not None:
                t_start, local = self._started
                self._end(t_start + time.monotonic() - local, outcome)

    def person_gave_up(self, verdict: str) -> None:
        """The person gave up: the running cycle fails, or, between cycles, the handover
        the person wanted is a failure of its own."""
        with self.lock:
            if self._started is not None:
                self._verdict = self._verdict or verdict
            else:
                self.cycles.append(Cycle(round(time.monotonic() - self.t0, 2), None,
                                         f"{verdict} (no cycle ran)"))

    def close(self) -> None:
        sub, self._sub = self._sub, None
        if sub is not None:
            sub.undeclare()


class PersonLog:
    """The simulated person's reactions, read from its log as it grows."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._offset = 0

    def gave_up(self) -> list[str]:
        """The "gave up" reactions logged since the last call, as verdicts."""
        try:
            with self.path.open("rb") as f:
                f.seek(self._offset)
                data = f.read()
        except OSError:
            return []
        complete = data[:data.rfind(b"\n") + 1]
        self._offset += len(complete)
        verdicts = []
        for line in complete.decode("utf-8", "replace").splitlines():
            event = _person_event(line)
            if event and str(event.get("outcome", "")).startswith("gave up"):
                verdicts.append(f"failed: the person's {event.get('person')} {event['outcome']}")
        return verdicts


def _person_event(line: str) -> dict | None:
    if not line.startswith('{"person"'):
        return None
    try:
        return json.loads(line)
    except ValueError:
        return None
