"""The running system the reliability tests attack: FANUC emulator + daemon + perception.

Built from the daemon tests' helpers (``daemon_support``, ``fanuc_support``): real
processes, real UDP between the rt loop and the emulator, Zenoh on loopback. On top of
them: raw RPC (any payload, the decoded reply back), the daemon's counters, a watch on
alarms and faults, and ``check_still_controlling``: the bar after every batch of bad
input (a valid goal is still reached, no alarm, no fault).
"""

from __future__ import annotations

import time
from pathlib import Path

from daemon_support import (DaemonProcess, HumanPublisher, connect_when_listening,
                            stand_in_profile, wait_for)
from fanuc_support import EmulatorProcess
from handover.bench.reliability import full_run
from handover.proto import codec
from handover.proto.messages import Counters, EventKind, Motion
from handover.proto.rpc import Reply

__all__ = ["ROBOT", "PROFILE_ID", "POSES", "FanucRig", "fanuc_profile", "examples",
           "close_to", "connect_when_listening"]

ROBOT = "fanuc"
PROFILE_ID = "fanuc_lrmate200id7l"
# Two nearby poses inside every limit (rad, URDF order): a check move between them is short.
POSES = ((0.1, 0.1, 0.0, 0.1, -0.6, 0.1), (-0.1, 0.05, 0.05, -0.1, -0.5, -0.1))
_BAD_EVENTS = (EventKind.ALARM, EventKind.FAULT, EventKind.RT_LOOP_LOST)


def examples(ci: int, full: int) -> int:
    """How many cases to try: the CI subset, or the full count under ``make reliability``."""
    return full if full_run() else ci


def close_to(q, goal, tol: float = 0.02) -> bool:
    return all(abs(a - b) < tol for a, b in zip(q, goal))


def fanuc_profile(tmp_path: Path, emulator: EmulatorProcess,
                  extra: dict[str, str] | None = None) -> tuple[Path, str]:
    """The shipped FANUC profile pointed at ``emulator`` and a free Zenoh port."""
    return stand_in_profile(tmp_path, PROFILE_ID, *emulator.address, extra)


class FanucRig:
    """Emulator, daemon, a person 2.5 m away at 30 Hz, and a client; ``close()`` checks
    that the daemon ended cleanly and the emulator saw no alarm."""

    def __init__(self, tmp_path: Path, *, extra_profile: dict[str, str] | None = None) -> None:
        self.client = self.human = self.daemon = None
        self.bad_events: list = []
        self.rejections: list = []     # REJECTED events (the daemon sends at most 1/s per input)
        self._next_pose = 0
        self.emulator = EmulatorProcess(tmp_path)
        try:
            self.profile, self.endpoint = fanuc_profile(tmp_path, self.emulator, extra_profile)
            self.daemon = DaemonProcess(self.profile, self.endpoint, ROBOT,
                                        tmp_path / "daemon.log")
            self.client = connect_when_listening(self.daemon,
                                                 lambda: self.daemon.client(timeout_s=5.0))
            self.daemon.wait_ready(self.client)
            self._events = self.client.on_event(self._watch)
            self.human = HumanPublisher(self.endpoint, ROBOT)
            config = self.client.config()
            self.lower, self.upper = config.lower, config.upper
        except BaseException:
            self._stop()
            raise

    def _watch(self, event) -> None:
        if event.kind in _BAD_EVENTS:
            self.bad_events.append(event)
        elif event.kind is EventKind.REJECTED:
            self.rejections.append(event)

    # -- raw access ----------------------------------------------------------------
    def rpc(self, verb: str, payload: bytes) -> Reply:
        """Send any payload to ``rpc/<verb>``; the decoded reply (success or ErrorReply)."""
        return codec.decode_reply(self.client.request(self.client.keys.rpc(verb), payload))

    def counters(self) -> Counters:
        return self.client.status().state.counters

    def recent_errors(self) -> tuple[str, ...]:
        return self.client.status().recent_errors

    def wait_counter(self, name: str, at_least: int, timeout_s: float = 5.0) -> int:
        """Poll the state until counter ``name`` reaches ``at_least``; its value."""
        deadline = time.monotonic() + timeout_s
        while True:
            value = getattr(self.counters(), name)
            if value >= at_least or time.monotonic() > deadline:
                return value
            time.sleep(0.01)

    # -- the bar -------------------------------------------------------------------
    def check_still_controlling(self) -> None:
        """A valid goal is accepted and reached; nothing alarmed or faulted meanwhile."""
        state = self.client.status().state
        if state.motion is Motion.ESTOPPED:
            self.client.reset()
            wait_for(self.client, lambda s: s.motion is not Motion.ESTOPPED, 5, "reset")
        goal = POSES[self._next_pose]
        self._next_pose = 1 - self._next_pose
        reply = self.client.move(goal, speed_scale=1.0)
        reached = wait_for(self.client, lambda s: close_to(s.q, goal), 15, f"arrival at {goal}")
        assert reached.goal_id == reply.goal_id
        assert reached.motion in (Motion.MOVING, Motion.IDLE), reached.motion
        assert not self.bad_events, self.bad_events

    def close(self) -> dict | None:
        """Stop everything, the daemon by SIGTERM (it must exit 0); the emulator's report
        (None if the emulator had died)."""
        code, report = self._stop()
        assert code in (0, None), \
            f"daemon exit {code}:\n{self.daemon.log_path.read_text()[-3000:]}"
        return report

    def _stop(self) -> tuple[int | None, dict | None]:
        if self.human is not None:
            self.human.close()
            self.human = None
        if self.client is not None:
            self.client.close()
        code = None
        if self.daemon is not None:
            code = self.daemon.terminate() if self.daemon.proc.poll() is None else None
            self.daemon.close()
        report = self.emulator.finish() if self.emulator.proc.poll() is None else None
        self.emulator.kill()
        return code, report

