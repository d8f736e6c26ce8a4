"""The rt loop machinery on a fake clock: timing, overruns, supervision, shutdown.

The pipeline here is a test double (like ros2_control's mock system): it moves its joints
toward the goal at a fixed speed while tracking and decelerates to rest in a few ticks
otherwise, records the modes it was given, and can be told to fail.
"""

from __future__ import annotations

import numpy as np
import pytest

from handover.rt_loop.bridge import Bridge, EventKind, Lifecycle, Motion, Verb
from handover.rt_loop.clock import FakeClock
from handover.rt_loop.config import RtConfig
from handover.rt_loop.loop import LoopEnd, RtLoop
from handover.rt_loop.pipeline import Mode, Pipeline, Result, TickOutputs

NQ = 3
PERIOD = 0.01
LOWER = np.full(NQ, -2.0)
UPPER = np.full(NQ, 2.0)


class MirrorPipeline(Pipeline):
    nq = NQ

    def __init__(self, clock: FakeClock, speed: float = 1.0, stop_ticks: int = 3) -> None:
        self.clock = clock
        self.speed = speed
        self.stop_ticks = stop_ticks
        self.outputs = TickOutputs(NQ)
        self.modes: list[Mode] = []
        self.compute_s = 0.0
        self.fail_with: Exception | None = None
        self.result = Result.OK
        self.finished = 0
        self.resets = 0
        self.reset_ok = True
        self._braking = 0

    def activate(self) -> None:
        pass

    def read(self, t, period):
        return Result.OK

    def update(self, t, period, inputs):
        self.clock.advance(self.compute_s)
        self.modes.append(inputs.mode)
        if self.fail_with is not None:
            raise self.fail_with
        out = self.outputs
        if inputs.mode == Mode.TRACK and inputs.goal_active:
            step = np.clip(inputs.goal_q - out.q, -self.speed * inputs.speed_scale * period,
                           self.speed * inputs.speed_scale * period)
            out.q += step
            out.dq[:] = step / period
            self._braking = self.stop_ticks
        elif self._braking > 0:       # come to rest over a few ticks
            self._braking -= 1
            out.dq *= 0.5 if self._braking else 0.0
        else:
            out.dq[:] = 0.0
        out.at_rest = not np.any(out.dq)
        out.goal_reached = bool(inputs.goal_active and np.allclose(out.q, inputs.goal_q)
                                and out.at_rest)
        out.min_distance = 0.4 if inputs.human_n else float("inf")
        return self.result

    def write(self, t, period):
        return Result.OK

    def reset(self) -> str | None:
        self.resets += 1
        return None if self.reset_ok else "the mirror robot refuses"

    def finish(self) -> None:
        self.finished += 1


class Rig:
    """A bridge, a fake clock, the mirror pipeline and a loop, with daemon-side helpers."""

    def __init__(self, **config) -> None:
        self.bridge = Bridge.create(None, NQ, max_human_capsules=4, event_capacity=64)
        self.clock = FakeClock()
        self.pipeline = MirrorPipeline(self.clock)
        cfg = dict(period=PERIOD, priority=0, lock_memory=False, policy="ignore",
                   heartbeat_timeout_s=0.5, human_max_age_s=0.2)
        cfg.update(config)
        self.config = RtConfig(**cfg).validate()
        self.loop = RtLoop(self.pipeline, self.bridge, self.config, self.clock,
                           q_lower=LOWER, q_upper=UPPER)
        self.loop.start()
        self._counter = 0
        self._goal_id = 0

    def close(self) -> None:
        self.bridge.close()
        self.bridge.unlink()

    # daemon side
    def heartbeat(self) -> None:
        self.bridge.daemon_heartbeat.write(t_mono=self.clock.now(), pid=1)

    def human(self, age_s: float = 0.0) -> None:
        segs = np.zeros((4, 2, 3))
        segs[0] = [[0.5, 0, 0], [0.5, 0, 1]]
        self.bridge.human.write(t_capture_mono=self.clock.now() - age_s, n=1, segments=segs,
                                radii=np.full(4, 0.1))

    def goal(self, q, speed_scale: float = 1.0) -> int:
        self._goal_id += 1
        self.bridge.goal.write(goal_id=self._goal_id, t_mono=self.clock.now(),
                               q=np.asarray(q, dtype=float), speed_scale=speed_scale)
        return self._goal_id

    def command(self, verb: Verb) -> None:
        self._counter += 1
        self.bridge.command.write(counter=self._counter, verb=verb, t_mono=self.clock.now())

    def run(self, ticks: int, feed: bool = True, age_s: float = 0.0) -> LoopEnd | None:
        """Up to ``ticks`` ticks; the daemon side feeds heartbeat and human data before each
        one when ``feed``. Returns the LoopEnd if the loop asked to end."""
        for _ in range(ticks):
            if feed:
                self.heartbeat()
                self.human(age_s)
            end = self.loop.tick()
            if end is not None:
                return end
        return None

    def state(self) -> dict:
        return self.bridge.state.snapshot()

    def events(self) -> list:
        return self.bridge.events.drain()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def kinds(events) -> list[EventKind]:
    return [e.kind for e in events]


def test_loop_publishes_active_then_tracks_a_goal_to_the_end(rig):
    assert rig.state()["lifecycle"] == Lifecycle.ACTIVE
    assert EventKind.STARTED in kinds(rig.events())
    rig.run(2)
    gid = rig.goal([0.3, -0.2, 0.1])
    rig.run(1)
    assert rig.state()["motion"] == Motion.MOVING
    rig.run(60)
    state = rig.state()
    np.testing.assert_allclose(state["q"], [0.3, -0.2, 0.1])
    assert state["goal_reached"] == 1 and state["goal_id"] == gid
    assert state["motion"] == Motion.IDLE
    events = rig.events()
    assert EventKind.GOAL_REACHED in kinds(events)
    assert state["ticks"] == rig.loop.ticks and state["min_distance"] == pytest.approx(0.4)


def test_no_human_data_is_a_protective_stop_and_fresh_data_resumes(rig):
    rig.goal([1.0, 0.0, 0.0])
    rig.run(5, feed=False)
    rig.heartbeat()
    assert rig.state()["motion"] == Motion.PROTECTIVE_STOP
    assert set(rig.pipeline.modes) == {Mode.HOLD}
    assert rig.state()["q"][0] == 0.0
    assert kinds(rig.events()).count(EventKind.PROTECTIVE_STOP) == 1
    rig.run(10)
    assert rig.state()["motion"] == Motion.MOVING
    assert rig.state()["q"][0] > 0.0
    assert EventKind.RESUMED in kinds(rig.events())


def test_human_data_older_than_the_limit_stops_and_newer_data_resumes(rig):
    rig.goal([1.0, 0.0, 0.0])
    rig.run(10)
    q_before = rig.state()["q"][0]
    assert q_before > 0
    rig.run(10, age_s=0.25)                 # captured 250 ms ago: over the 200 ms limit
    assert rig.state()["motion"] == Motion.PROTECTIVE_STOP
    assert rig.pipeline.modes[-1] == Mode.HOLD
    assert rig.state()["human_age_s"] == pytest.approx(0.25 + PERIOD)  # written a tick ago
    held = rig.state()["q"][0]
    rig.run(5, age_s=0.25)
    assert rig.state()["q"][0] == held     # at rest and held
    rig.run(3, age_s=0.15)
    assert rig.state()["motion"] == Motion.MOVING
    assert rig.state()["q"][0] > held
    ev = kinds(rig.events())
    assert ev.count(EventKind.PROTECTIVE_STOP) == 1 and ev.count(EventKind.RESUMED) == 1


def test_human_data_that_simply_stops_arriving_ages_out(rig):
    rig.goal([1.0, 0.0, 0.0])
    rig.run(3)
    for _ in range(int(0.2 / PERIOD) + 3):  # heartbeat only: the last frame gets older
        rig.heartbeat()
        rig.loop.tick()
    assert rig.state()["motion"] == Motion.PROTECTIVE_STOP


def test_bad_goals_are_rejected_with_reasons_and_the_last_good_goal_stays(rig):
    rig.run(2)
    good = rig.goal([0.5, 0.0, 0.0])
    rig.run(2)
    rig.goal([np.nan, 0.0, 0.0])
    rig.run(1)
    rig.goal([0.0, 2.5, 0.0])
    rig.run(1)
    rig.goal([0.1, 0.0, 0.0], speed_scale=0.0)
    rig.run(60)
    state = rig.state()
    assert state["rejected_commands"] == 3
    assert state["goal_id"] == good
    np.testing.assert_allclose(state["q"], [0.5, 0.0, 0.0])
    texts = [e.text for e in rig.events() if e.kind == EventKind.REJECTED]
    assert "q[0] = nan is not finite" in texts[0]
    assert "q[1] = 2.5000 rad is outside [-2.0000, 2.0000]" in texts[1]
    assert "speed_scale = 0.0 is outside (0, 1]" in texts[2]


def test_bad_human_frames_are_rejected_and_do_not_count_as_fresh(rig):
    rig.run(3)
    segs = np.zeros((4, 2, 3))
    segs[0, 0, 0] = np.inf
    for _ in range(int(0.2 / PERIOD) + 3):
        rig.heartbeat()
        rig.bridge.human.write(t_capture_mono=rig.clock.now(), n=1, segments=segs,
                               radii=np.full(4, 0.1))
        rig.loop.tick()
    assert rig.state()["motion"] == Motion.PROTECTIVE_STOP
    texts = [e.text for e in rig.events() if e.kind == EventKind.REJECTED]
    assert texts and "endpoint is not finite" in texts[0]


def test_estop_latches_until_reset_and_rejects_goals_meanwhile(rig):
    rig.goal([1.0, 0.0, 0.0])
    rig.run(5)
    rig.command(Verb.ESTOP)
    rig.run(3)
    assert rig.state()["motion"] == Motion.ESTOPPED
    assert rig.pipeline.modes[-1] == Mode.ESTOP
    assert rig.state()["command_ack"] == 1
    rig.goal([0.5, 0.0, 0.0])
    rig.run(3)
    assert rig.state()["motion"] == Motion.ESTOPPED
    assert rig.state()["rejected_commands"] == 1
    rig.command(Verb.RESET)
    rig.run(2)
    assert rig.pipeline.resets == 1
    assert rig.state()["motion"] == Motion.IDLE
    ev = rig.events()
    assert EventKind.ESTOP in kinds(ev) and EventKind.RESET in kinds(ev)
    assert any("reset first" in e.text for e in ev if e.kind == EventKind.REJECTED)


def test_stop_drops_the_goal_and_the_robot_comes_to_rest(rig):
    rig.goal([1.5, 0.0, 0.0])
    rig.run(10)
    rig.command(Verb.STOP)
    rig.run(10)
    state = rig.state()
    assert state["motion"] == Motion.IDLE
    assert not np.any(state["dq"])
    q = state["q"][0]
    rig.run(5)
    assert rig.state()["q"][0] == q


def test_an_exception_in_a_stage_is_a_fault_until_reset(rig):
    rig.goal([1.0, 0.0, 0.0])
    rig.run(3)
    rig.pipeline.fail_with = ZeroDivisionError("float division by zero")
    assert rig.run(1) is None
    rig.pipeline.fail_with = None
    rig.run(3)
    state = rig.state()
    assert state["motion"] == Motion.FAULT and state["fault_code"] == -1
    assert rig.pipeline.modes[-1] == Mode.HOLD
    faults = [e for e in rig.events() if e.kind == EventKind.FAULT]
    assert faults and "ZeroDivisionError: float division by zero" in faults[0].text
    rig.command(Verb.RESET)
    rig.run(1)
    assert rig.state()["motion"] == Motion.IDLE


def test_a_new_kind_of_error_while_faulted_is_reported_and_a_repeated_one_is_not(rig):
    rig.goal([1.0, 0.0, 0.0])
    rig.run(3)
    out = rig.pipeline.outputs
    rig.pipeline.result = Result.ERROR
    out.fault_code, out.fault_text = 3, "a call timed out"
    rig.run(2)
    out.fault_code, out.fault_text = 4, "the link taken as lost"
    rig.run(2)
    for code in (3, 4, 3, 4):                 # alternating kinds: each was reported once
        out.fault_code = code
        rig.run(1)
    rig.pipeline.result = Result.OK
    rig.run(2)
    faults = [e.text for e in rig.events() if e.kind == EventKind.FAULT]
    assert faults == ["a call timed out", "the link taken as lost"]
    assert rig.state()["motion"] == Motion.FAULT


def test_persistent_errors_end_the_loop(rig):
    rig.pipeline.result = Result.ERROR
    end = rig.run(100)
    assert end == LoopEnd.FAILED
    assert rig.loop.ticks == 10    # 0.1 s error budget at 10 ms


def test_sigterm_brings_the_robot_to_rest_before_ending(rig):
    rig.goal([1.5, 0.0, 0.0])
    rig.run(20)
    rig.loop.request_shutdown("SIGTERM")
    ticks = rig.loop.ticks
    end = rig.run(50)
    assert end == LoopEnd.SHUTDOWN
    assert rig.loop.ticks - ticks == rig.pipeline.stop_ticks   # decelerated first
    assert rig.pipeline.modes[-1] == Mode.SHUTDOWN
    assert rig.state()["lifecycle"] == Lifecycle.STOPPING
    rig.loop.end_session(end)
    assert rig.pipeline.finished == 1
    assert rig.state()["lifecycle"] == Lifecycle.FINALIZED
    assert EventKind.STOPPED in kinds(rig.events())


def test_a_shutdown_does_not_wait_for_a_rest_on_a_robot_that_cannot_be_reached(rig):
    rig.goal([1.5, 0.0, 0.0])
    rig.run(20)
    rig.pipeline.stop_ticks = 10_000          # it would never report rest
    rig.pipeline.outputs.reachable = False    # a lost link: nothing of ours reaches it
    rig.loop.request_shutdown("SIGTERM")
    ticks = rig.loop.ticks
    assert rig.run(50) == LoopEnd.SHUTDOWN
    assert rig.loop.ticks - ticks == 1


def test_lost_daemon_heartbeat_brings_the_robot_to_rest_and_ends(rig):
    rig.goal([1.5, 0.0, 0.0])
    rig.run(10)
    end = None
    for _ in range(200):
        rig.human()                     # human data still flows, the daemon is silent
        end = rig.loop.tick()
        if end is not None:
            break
    assert end == LoopEnd.HEARTBEAT_LOST
    assert "daemon heartbeat lost" in rig.loop.supervisor.shutdown_reason
    # silent for more than 0.5 s, less than 0.5 s + the deceleration
    assert 0.5 / PERIOD < rig.loop.ticks - 10 <= 0.5 / PERIOD + rig.pipeline.stop_ticks + 2


def test_overruns_are_counted_and_missed_periods_skipped(rig):
    rig.run(5)
    rig.pipeline.compute_s = 2.5 * PERIOD     # this tick runs 2.5 periods
    sleeps = rig.clock.sleeps
    t0 = rig.clock.now()
    rig.run(1)
    rig.pipeline.compute_s = 0.0
    rig.run(1)
    s = rig.loop.stats
    assert s.overruns == 1 and s.missed_deadlines == 2
    # the next tick woke at the first deadline after the overrun, not in a catch-up burst
    assert rig.clock.sleeps - sleeps == 2
    assert rig.clock.now() == pytest.approx(t0 + 4 * PERIOD)   # d7, d8 skipped
    state = rig.state()
    assert state["overruns"] == 1 and state["missed_deadlines"] == 2


def test_wake_latency_and_compute_time_are_recorded(rig):
    rig.clock.wake_latency = 50e-6
    rig.pipeline.compute_s = 200e-6
    rig.run(50)
    f = rig.loop.stats.figures()
    assert f.ticks == 50
    assert f.wake_p50_us == pytest.approx(50, rel=0.01)
    assert f.compute_p99_us == pytest.approx(200, rel=0.01)
    assert f.overruns == 0
