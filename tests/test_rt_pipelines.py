"""The two tick pipelines against their robots: the FANUC emulator over real UDP (its own
process) and the fake Gen3 behind the Kortex backend interface, run by the real loop.

The test plays the daemon: between ticks it writes the heartbeat, human capsules,
goals and commands into the shared-memory bridge. Loops run at normal priority without
the final spin; every loop is bounded in ticks and nothing asserts wall-clock time.
"""

from __future__ import annotations

import contextlib
import os
import time

import msgspec
import numpy as np
import pytest

from handover.daemon.profile import load_profile
from handover.errors import RobotError
from handover.models import load_robot
from handover.rt_loop.bridge import Bridge, EventKind, Lifecycle, Motion, Verb
from handover.rt_loop.clock import MonotonicClock
from handover.rt_loop.loop import LoopEnd, RtLoop

from rt_helpers import emulator  # noqa: F401 - a fixture

pytestmark = pytest.mark.integration

FAR_AWAY = [[1.2, 0.6, 0.0], [1.2, 0.6, 1.6]]     # a person standing clear of the arm


class Daemon:
    """The daemon's side of the bridge, driven by the test between ticks."""

    def __init__(self, bridge: Bridge) -> None:
        self.bridge = bridge
        self.counter = 0
        self.goal_id = 0
        self.segments = np.zeros((bridge.max_human_capsules, 2, 3))
        self.segments[0] = FAR_AWAY
        self.radii = np.full(bridge.max_human_capsules, 0.15)

    def beat(self, human: bool = True) -> None:
        self.bridge.daemon_heartbeat.write(t_mono=time.monotonic(), pid=os.getpid())
        if human:
            self.bridge.human.write(t_capture_mono=time.monotonic(), n=1,
                                    segments=self.segments, radii=self.radii)

    def goal(self, q) -> int:
        self.goal_id += 1
        self.bridge.goal.write(goal_id=self.goal_id, t_mono=time.monotonic(),
                               q=np.asarray(q, float), speed_scale=1.0)
        return self.goal_id

    def command(self, verb: Verb) -> None:
        self.counter += 1
        self.bridge.command.write(counter=self.counter, verb=verb, t_mono=time.monotonic())

    def state(self) -> dict:
        return self.bridge.state.snapshot()


def run_until(loop: RtLoop, daemon: Daemon, done, max_ticks: int, human: bool = True):
    """Tick (feeding the bridge) until ``done(state)`` or ``max_ticks``; the last state."""
    for _ in range(max_ticks):
        daemon.beat(human)
        end = loop.tick()
        assert end is None, f"loop ended early: {end!r}"
        state = daemon.state()
        if done(state):
            return state
    return daemon.state()


def shut_down(loop: RtLoop, daemon: Daemon, max_ticks: int):
    """SIGTERM's path: tick until the loop has the robot at rest; the LoopEnd (or None)."""
    loop.request_shutdown("SIGTERM")
    for _ in range(max_ticks):
        daemon.beat()
        end = loop.tick()
        if end is not None:
            return end
    return None


def make_loop(profile, pipeline, model, nq):
    bridge = Bridge.create(None, nq)
    rt = msgspec.structs.replace(profile.rt, policy="ignore", priority=0, lock_memory=False)
    loop = RtLoop(pipeline, bridge, rt, MonotonicClock(), q_lower=model.q_lower,
                  q_upper=model.q_upper)
    return bridge, loop


# --- FANUC ----------------------------------------------------------------------------

def fanuc_rig(emulator):
    """(profile, pipeline, bridge, loop, daemon) on the emulator; the caller activates the
    pipeline and starts the loop inside its try, and finishes and unlinks in finally."""
    from handover.rt_loop.fanuc_pipeline import FanucPipeline
    profile = emulator.profile()
    model = load_robot(profile.robot.id)
    pipeline = FanucPipeline.from_profile(profile, model)
    bridge, loop = make_loop(profile, pipeline, model, 6)
    return profile, pipeline, bridge, loop, Daemon(bridge)


def test_fanuc_tracks_holds_on_stale_human_data_resumes_and_ends_cleanly(emulator):
    profile, pipeline, bridge, loop, daemon = fanuc_rig(emulator)
    try:
        pipeline.activate()
        loop.start()
        goal = np.array([0.4, 0.2, -0.2, 0.3, 0.3, 0.6])
        gid = daemon.goal(goal)
        state = run_until(loop, daemon, lambda s: s["q"][5] > 0.1, 4000)
        assert state["motion"] == Motion.MOVING
        # the person's data stops coming: protective stop, the arm brakes to rest short of
        # the goal and holds there
        state = run_until(loop, daemon, lambda s: np.abs(s["dq"]).max() < 1e-5, 3000,
                          human=False)
        assert state["motion"] == Motion.PROTECTIVE_STOP
        held = state["q"].copy()
        assert np.abs(held - goal).max() > 0.1
        run_until(loop, daemon, lambda s: False, 100, human=False)
        np.testing.assert_allclose(daemon.state()["q"], held, atol=1e-4)   # held, settled
        # fresh data again: it resumes and reaches the goal
        state = run_until(loop, daemon, lambda s: s["goal_reached"] == 1, 6000)
        assert state["goal_reached"] == 1 and state["goal_id"] == gid
        np.testing.assert_allclose(state["q"], goal, atol=profile.tracking.goal_tolerance_rad)
        assert state["min_distance"] > 0.1 and np.isfinite(state["min_distance"])
        kinds = [e.kind for e in bridge.events.drain()]
        assert kinds.count(EventKind.PROTECTIVE_STOP) == 1
        assert EventKind.RESUMED in kinds and EventKind.GOAL_REACHED in kinds
        end = shut_down(loop, daemon, 3000)
        assert end == LoopEnd.SHUTDOWN
        loop.end_session(end)
        assert daemon.state()["lifecycle"] == Lifecycle.FINALIZED
    finally:
        pipeline.finish()
        bridge.close()
        bridge.unlink()
    report = emulator.finish()
    assert report["alarms"] == []
    assert report["counters"]["clean_stops"] == 1 and report["counters"]["unclean_stops"] == 0
    assert report["counters"]["underflows"] == 0
    np.testing.assert_allclose(np.deg2rad(report["joints_deg"][:2]), goal[:2], atol=0.02)


def test_fanuc_a_refused_command_is_a_fault_explained_by_the_steps_before_it(emulator, capfd):
    """A jump in the commanded sequence (here made by hand) is refused by the client, the
    loop faults, and stderr (the daemon's log) carries the control steps before it. The
    brake starts from the last command the robot took: the arm comes to rest under our
    commands, with no controller alarm, and the session ends cleanly."""
    _, pipeline, bridge, loop, daemon = fanuc_rig(emulator)
    try:
        pipeline.activate()
        loop.start()
        daemon.goal(np.array([0.4, 0.2, -0.2, 0.3, 0.3, 0.6]))
        run_until(loop, daemon, lambda s: s["q"][5] > 0.05, 4000)
        pipeline.q[1] += 0.002              # q2 jumps 2 mrad between two commands
        state = run_until(loop, daemon, lambda s: s["motion"] == Motion.FAULT, 200)
        assert state["motion"] == Motion.FAULT
        state = run_until(loop, daemon, lambda s: np.abs(s["dq"]).max() < 1e-6, 3000)
        assert np.abs(state["dq"]).max() < 1e-6 and pipeline.client.latest.sysrdy
    finally:
        with contextlib.suppress(RobotError):
            pipeline.finish()
        bridge.close()
        bridge.unlink()
    report = emulator.finish()
    assert report["alarms"] == [] and report["counters"]["underflows"] == 0
    err = capfd.readouterr().err
    line = next(x for x in err.splitlines() if "refused" in x)
    assert "not sent" not in line and "J2 " in line and "the steps up to it: seq " in line, line
    assert line.count(" track: q ") >= 4, line           # the steps, with q2's numbers


# --- Kinova ---------------------------------------------------------------------------

@pytest.fixture
def kinova():
    from handover.rt_loop.kinova_pipeline import KinovaPipeline
    profile = load_profile("kinova_gen3_7dof")
    profile = msgspec.structs.replace(
        profile, kortex=msgspec.structs.replace(profile.kortex, backend="fake"))
    model = load_robot(profile.robot.id)
    pipeline = KinovaPipeline.from_profile(profile, model)
    bridge, loop = make_loop(profile, pipeline, model, 7)
    pipeline.activate()
    loop.start()
    yield pipeline, loop, Daemon(bridge)
    pipeline.finish()
    bridge.close()
    bridge.unlink()


def test_kinova_tracks_and_stops_on_stale_human_data(kinova):
    pipeline, loop, daemon = kinova
    goal = np.array([0.3, 0.3, 0.0, 0.6, 0.0, 0.3, 0.2])
    daemon.goal(goal)
    state = run_until(loop, daemon, lambda s: s["q"][3] > 0.2, 60)
    assert state["motion"] == Motion.MOVING
    state = run_until(loop, daemon, lambda s: s["motion"] == Motion.PROTECTIVE_STOP
                      and np.abs(pipeline.backend.dq).max() == 0.0, 100, human=False)
    assert state["motion"] == Motion.PROTECTIVE_STOP
    assert np.abs(pipeline.backend.dq).max() == 0.0        # the fake arm is at rest
    assert abs(state["q"][3] - goal[3]) > 0.05
    state = run_until(loop, daemon, lambda s: s["goal_reached"] == 1, 200)
    assert state["goal_reached"] == 1
    kinds = [e.kind for e in daemon.bridge.events.drain()]
    assert EventKind.PROTECTIVE_STOP in kinds and EventKind.RESUMED in kinds


def test_kinova_estop_latches_the_arm_until_reset(kinova):
    pipeline, loop, daemon = kinova
    daemon.goal([0.0, 0.5, 0.0, 0.5, 0.0, 0.0, 0.0])
    run_until(loop, daemon, lambda s: s["q"][1] > 0.1, 60)
    daemon.command(Verb.ESTOP)
    state = run_until(loop, daemon, lambda s: False, 5)
    assert state["motion"] == Motion.ESTOPPED
    assert pipeline.backend.arm_state.name == "IN_FAULT"
    daemon.command(Verb.RESET)
    state = run_until(loop, daemon, lambda s: s["motion"] != Motion.ESTOPPED, 5)
    assert state["motion"] == Motion.IDLE
    assert pipeline.backend.arm_state.name != "IN_FAULT"
    end = shut_down(loop, daemon, 100)
    assert end == LoopEnd.SHUTDOWN
    stops = pipeline.backend.stops
    loop.end_session(end)
    assert pipeline.backend.stops > stops and not pipeline.backend.connected


def test_fanuc_command_limits_keep_the_coupled_forearm_axis_within_its_budget():
    from handover.adapters.fanuc.client import StreamMotionClient
    from handover.rt_loop.fanuc_pipeline import command_limits
    profile = load_profile("fanuc_lrmate200id7l")
    model = load_robot(profile.robot.id)
    client = StreamMotionClient(profile.fanuc)          # not configured: own bounds only
    limits = command_limits(client, model)
    own = np.array([profile.fanuc.velocity_limit, profile.fanuc.acceleration_limit,
                    profile.fanuc.jerk_limit])
    ours = np.array([limits.v_max, limits.a_max, limits.j_max])
    # |rate(J3_fanuc)| = |rate(q3) - rate(q2)| <= rate bound of q2 + that of q3
    assert np.all(ours[:, 1] + ours[:, 2] <= own[:, 2] + 1e-12)
    assert np.all(ours <= own + 1e-12)
    model_limits = np.array([model.v_max, model.a_max, model.j_max])
    assert np.all(ours <= model_limits + 1e-12)
    assert np.all(limits.q_lower >= np.array(profile.fanuc.joint_lower_rad) - 1e-12)
    assert np.all(limits.q_upper <= np.array(profile.fanuc.joint_upper_rad) + 1e-12)
