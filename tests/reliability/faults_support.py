"""Fault-injection rigs: the real daemon, the robot stand-ins and a perception stand-in
whose frames the test can break, plus a watcher that keeps what the client saw.

Reuses ``daemon_support`` (profile rewriting, the daemon process, the standing person) and
``fanuc_support`` (the emulator process); adds only what fault tests need on top:

- ``PersonFeed``: perception at 30 Hz with a person the test can move, teleport, freeze
  (the same frame and capture time sent again and again) or silence (dropout);
- ``Watcher``: every state and event the daemon published during a run, reduced to the
  figures the outcome is judged by (minimum distance, protective stops, alarms);
- ``FaultRig``: emulator (with its fault options) + daemon + person + client;
- ``record_fault``: a fault's outcome into the reliability report (``handover.bench.
  reliability.record``, kind "fault"), breaches counted from what the watcher saw.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from conftest import zenoh_peer
from daemon_support import DaemonProcess, standing_person
from fanuc_support import HOME_DEG_ARG, EmulatorProcess
from handover.bench.reliability import full_run, record
from handover.proto import codec
from handover.proto.keys import RobotKeys
from handover.proto.messages import EventKind, HumanFrame, Motion
from reliability.rig import close_to, fanuc_profile

FULL = full_run()

FANUC = "fanuc"
FANUC_MARGIN_M = 0.05          # [safety] margin_m of the shipped FANUC profile
# Limit alarms only our own commands can cause (stream_motion.md §6 items 4, 5, 12).
LIMIT_ALARMS = ("MOTN-720", "MOTN-721", "MOTN-722", "MOTN-625")
# Joint goals on either side of a person standing 1.1 m in front of the FANUC: the direct
# path between them passes within a few centimetres of the margin, so the safety filter
# shapes the motion (measured: d_min 0.06-0.09 m along the path).
GOAL_A = (0.3, 0.2, -0.1, 0.2, -0.6, 0.4)
GOAL_B = (-0.3, 0.1, 0.1, -0.2, -0.4, -0.4)
NEAR_PELVIS = (1.1, 0.0, 0.1)


# ---------------------------------------------------------------- the report
def record_fault(name: str, outcome: str, watcher: Watcher, margin_m: float, *,
                 count: int = 1, lost_state: int = 0, **details) -> dict:
    """Record one fault run in the reliability report; return what was recorded.

    ``distance_breaches`` is the number of published states closer to the person than
    ``margin_m``; ``count`` how many faults the run injected.
    """
    breaches = watcher.breaches(margin_m)
    details = {"min_distance_m": watcher.min_distance(), **details}
    record("fault", name, outcome=outcome, count=count, distance_breaches=breaches,
           lost_state=lost_state, **details)
    return {"name": name, "outcome": outcome, "count": count, "distance_breaches": breaches,
            "lost_state": lost_state, **details}


# ---------------------------------------------------------------- perception stand-in
class PersonFeed:
    """Skeleton frames of one standing person at 30 Hz, with faults on demand.

    ``dropout()`` stops sending, ``freeze()`` sends the last frame again (same ``seq`` and
    ``t_capture``, new ``t_sent``), ``teleport(pelvis)`` jumps every keypoint at once,
    ``alternate(a, b)`` jumps between two pelvis positions every few frames (counted in
    frames sent, so a test thread slowed by load cannot stretch a jump into a stay),
    ``live()`` goes back to fresh frames of the current position.
    """

    LIVE, DROPOUT, FROZEN, ALTERNATE = "live", "dropout", "frozen", "alternate"

    def __init__(self, endpoint: str, robot: str, pelvis=NEAR_PELVIS,
                 period_s: float = 1 / 30) -> None:
        self._session = zenoh_peer(connect=[endpoint])
        self._pub = self._session.declare_publisher(RobotKeys(robot).human)
        self._period_s = period_s
        self._lock = threading.Lock()
        self._keypoints = standing_person(pelvis)
        self._mode = self.LIVE
        self._alternates: tuple = ()
        self._frames_per_jump = 1
        self._last: HumanFrame | None = None
        self._seq = 0
        self.sent = 0
        self.jumps = 0                  # position changes made by ``alternate``
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, name="person-feed", daemon=True)
        self._thread.start()

    def _frame(self) -> HumanFrame | None:
        now = time.monotonic()
        with self._lock:
            if self._mode == self.ALTERNATE:
                self._next_alternate()
            mode, keypoints = self._mode, self._keypoints
        if mode == self.DROPOUT:
            return None
        if mode == self.FROZEN and self._last is not None:
            return HumanFrame(seq=self._last.seq, t_capture=self._last.t_capture, t_sent=now,
                              layout="kinect_v2", keypoints=self._last.keypoints,
                              confidence=self._last.confidence, std=self._last.std,
                              source="faults")
        self._seq += 1
        n = len(keypoints)
        return HumanFrame(seq=self._seq, t_capture=now - 0.01, t_sent=now, layout="kinect_v2",
                          keypoints=keypoints, confidence=(0.95,) * n,
                          std=((0.004, 0.004, 0.004),) * n, source="faults")

    def _next_alternate(self) -> None:
        """The position of the next frame while alternating (lock held)."""
        step = self._seq // self._frames_per_jump % 2
        keypoints = self._alternates[step]
        if keypoints != self._keypoints:
            self._keypoints = keypoints
            self.jumps += 1

    def _run(self) -> None:
        while not self._closed.wait(self._period_s):
            frame = self._frame()
            if frame is None:
                continue
            self._last = frame
            self._pub.put(codec.HUMAN.encode(frame))
            self.sent += 1

    def _set(self, mode: str, pelvis=None) -> None:
        with self._lock:
            self._mode = mode
            if pelvis is not None:
                self._keypoints = standing_person(pelvis)

    def dropout(self) -> None:
        self._set(self.DROPOUT)

    def freeze(self) -> None:
        self._set(self.FROZEN)

    def live(self) -> None:
        self._set(self.LIVE)

    def teleport(self, pelvis) -> None:
        self._set(self.LIVE, pelvis)

    def alternate(self, first, second, frames_per_jump: int = 3) -> None:
        """Jump between the two pelvis positions every ``frames_per_jump`` frames (3 at
        30 Hz: ten jumps a second) until another mode is set."""
        with self._lock:
            self._alternates = (standing_person(first), standing_person(second))
            self._frames_per_jump = int(frames_per_jump)
            self._mode = self.ALTERNATE

    def close(self) -> None:
        self._closed.set()
        self._thread.join(timeout=2)
        self._pub.undeclare()
        self._session.close()


# ---------------------------------------------------------------- what the client saw
@dataclass
class Watcher:
    """Every state and event of one robot from ``start()`` on (Zenoh callback threads)."""

    states: list = field(default_factory=list)
    events: list = field(default_factory=list)

    def start(self, client) -> Watcher:
        self._subs = [client.on_state(self.states.append), client.on_event(self.events.append)]
        return self

    def stop(self) -> None:
        for sub in self._subs:
            sub.close()

    def min_distance(self, since: float = -math.inf) -> float:
        """Smallest published robot-human distance (inf when none was published)."""
        return min((s.min_distance for s in list(self.states)
                    if s.min_distance is not None and s.t >= since), default=math.inf)

    @staticmethod
    def guarded_distance(state) -> float | None:
        """The distance the margin applies to: in contact mode (a delivery to the hand)
        every pair but the tool against the receiving arm, which may touch it
        (docs/protocol.md, "Contact mode"); otherwise the full minimum distance."""
        return state.body_distance if state.contact else state.min_distance

    def min_guarded_distance(self) -> float:
        """Smallest published guarded distance (inf when none was published)."""
        return min((d for s in list(self.states)
                    if (d := self.guarded_distance(s)) is not None), default=math.inf)

    def _breached(self, state, margin_m: float) -> bool:
        d = self.guarded_distance(state)
        return d is not None and d < margin_m

    def breaches(self, margin_m: float) -> int:
        """How many published states had the person closer than ``margin_m`` (guarded
        distance: a take's tool in the receiving hand is not a breach)."""
        return sum(1 for s in list(self.states) if self._breached(s, margin_m))

    def breach_runs(self, margin_m: float) -> list[tuple[float, list[float]]]:
        """Every run of consecutive published states closer than ``margin_m`` (guarded
        distance): how fast the gap was closing per state just before it (m, 0 when
        opening or unknown) and the distances of its states, in order."""
        runs: list[tuple[float, list[float]]] = []
        inside = False
        before: list[float] = []
        for s in list(self.states):
            d = self.guarded_distance(s)
            breach = d is not None and d < margin_m
            if breach and not inside:
                closing = before[-2] - before[-1] if len(before) >= 2 else 0.0
                runs.append((max(closing, 0.0), []))
            if breach:
                runs[-1][1].append(d)
            elif d is not None:
                before = (before + [d])[-2:]
            inside = breach
        return runs

    def longest_breach(self, margin_m: float) -> int:
        """The longest run of consecutive published states closer than ``margin_m``
        (guarded distance)."""
        return max((len(run) for _, run in self.breach_runs(margin_m)), default=0)

    def kinds(self) -> list[EventKind]:
        return [e.kind for e in list(self.events)]

    def count(self, kind: EventKind) -> int:
        return self.kinds().count(kind)

    def motions(self) -> set[Motion]:
        return {s.motion for s in list(self.states)}

    def last(self):
        return self.states[-1] if self.states else None


def limit_alarms(report: dict) -> list[dict]:
    """The emulator's alarms that only a bad command of ours can raise."""
    return [a for a in report["alarms"] if a["code"] in LIMIT_ALARMS]


def wait_state(watcher: Watcher, predicate, timeout_s: float, what: str):
    """The first state after now for which ``predicate`` holds (AssertionError on timeout)."""
    start = len(watcher.states)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for state in watcher.states[start:]:
            if predicate(state):
                return state
        start = max(start, len(watcher.states) - 1)
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}; "
                         f"last state: {watcher.last()}")


# ---------------------------------------------------------------- the FANUC rig
class FaultRig:
    """Emulator process (``emulator_args``: its fault options) + daemon + person + client."""

    def __init__(self, tmp_path: Path, *emulator_args: str, pelvis=NEAR_PELVIS) -> None:
        self.tmp_path = tmp_path
        self.daemons: list[DaemonProcess] = []
        self.client = self.person = None
        self.emulator = EmulatorProcess(tmp_path, "--initial-joints-deg", HOME_DEG_ARG,
                                        *emulator_args)
        try:
            self.profile, self.endpoint = fanuc_profile(tmp_path, self.emulator)
            self.daemon = self.start_daemon()
            self.client = self.daemon.client()
            self.daemon.wait_ready(self.client)
            self.person = PersonFeed(self.endpoint, FANUC, pelvis)
            self.watcher = Watcher().start(self.client)
            wait_state(self.watcher, lambda s: True, 5, "the first state")
        except BaseException:      # a failed start leaves no process behind
            self.close()
            raise

    def start_daemon(self) -> DaemonProcess:
        daemon = DaemonProcess(self.profile, self.endpoint, FANUC,
                               self.tmp_path / f"daemon-{len(self.daemons)}.log")
        self.daemons.append(daemon)
        return daemon

    def restart_daemon(self) -> None:
        """A new daemon on the same profile and port (after the old one died)."""
        self.daemon = self.start_daemon()
        self.daemon.wait_ready(self.client)

    def move_and_wait(self, goal, timeout_s: float = 15.0):
        """Send ``goal``; the first state within 0.02 rad of it, or AssertionError."""
        goal_id = self.client.move(goal, speed_scale=1.0).goal_id
        return wait_state(self.watcher, lambda s: s.goal_id == goal_id and close_to(s.q, goal),
                          timeout_s, f"arrival at {goal}")

    def finish(self) -> dict:
        """Daemon down cleanly, then the emulator's report."""
        self.watcher.stop()
        self.daemon.terminate()
        return self.emulator.finish()

    def close(self) -> None:
        if self.person is not None:
            self.person.close()
        if self.client is not None:
            self.client.close()
        for daemon in self.daemons:
            daemon.close()
        self.emulator.kill()
