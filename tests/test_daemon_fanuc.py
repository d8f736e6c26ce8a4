"""The daemon driving the FANUC emulator: real processes, real UDP, real Zenoh on loopback.

Processes: ``handover sim-robot fanuc`` (the controller), ``handover daemon`` (which
starts the rt-loop process), a perception stand-in publishing a person 2.5 m away, and
this test as the client, talking to the daemon only through Zenoh RPC and the state and
event streams.
"""

from __future__ import annotations

import math
import signal
import threading
import time

import pytest

from conftest import zenoh_peer
from daemon_support import DaemonRig, at_rest, pid_alive, standing_person, wait_for
from fanuc_support import EmulatorProcess
from handover.clients import RequestRejected
from handover.proto import codec
from handover.proto.keys import RobotKeys
from handover.proto.messages import EventKind, HumanFrame, Motion
from handover.proto.rpc import ErrorCode

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

ROBOT = "fanuc"
HOME = (0.0, 0.0, 0.0, 0.0, -0.5, 0.0)
GOAL_A = (0.3, 0.2, -0.1, 0.2, -0.6, 0.4)
GOAL_B = (-0.3, 0.1, 0.1, -0.2, -0.4, -0.4)
FAR = (1.2, 0.5, 0.4, 1.0, -1.2, 1.5)


class Rig(DaemonRig):
    def __init__(self, tmp_path) -> None:
        self.emulator = EmulatorProcess(tmp_path)
        super().__init__(tmp_path, "fanuc_lrmate200id7l", ROBOT, *self.emulator.address)

    def close(self) -> None:
        super().close()
        self.emulator.kill()


@pytest.fixture
def rig(tmp_path):
    r = Rig(tmp_path)
    yield r
    r.close()


def _reached(client, goal, goal_id, timeout_s=10.0):
    """The first state reporting ``goal_id`` reached; the robot must be at ``goal``, at rest."""
    state = client.wait_for_goal(goal_id, timeout_s=timeout_s)
    assert _close_to(state.q, goal, 1e-3) and at_rest(state, 1e-3), state
    return state


def _underway(client, timeout_s=5.0):
    return wait_for(client, lambda s: s.motion is Motion.MOVING and max(map(abs, s.dq)) > 0.1,
                    timeout_s, "motion under way")


def _close_to(q, goal, tol=0.02):
    return all(abs(a - b) < tol for a, b in zip(q, goal))


def test_moves_through_goals_rejects_bad_ones_and_stops_estops_resets(rig):
    client = rig.client
    for goal in (GOAL_A, GOAL_B):
        state = _reached(client, goal, client.move(goal, speed_scale=1.0).goal_id)
        assert state.motion is Motion.IDLE

    before = client.status().state
    bad = [((0.0, math.nan, 0.0, 0.0, 0.0, 0.0), ErrorCode.NOT_FINITE, "q[1]"),
           ((0.0,) * 5, ErrorCode.WRONG_LENGTH, "q"),
           ((2.5, 0.0, 0.0, 0.0, 0.0, 0.0), ErrorCode.OUT_OF_LIMITS, "q[0]")]
    for q, code, field in bad:
        with pytest.raises(RequestRejected) as err:
            client.move(q)
        assert err.value.reply.code is code and err.value.reply.field == field
    time.sleep(0.3)
    after = client.status().state
    assert after.goal_id == before.goal_id and after.motion is Motion.IDLE
    assert _close_to(after.q, before.q, 1e-6) and at_rest(after, 1e-6)
    assert after.counters.rejected_commands == before.counters.rejected_commands

    # stop mid-motion: the robot comes to rest short of the goal and holds there
    goal = client.move(FAR, speed_scale=1.0).goal_id
    _underway(client)
    client.stop()
    rest = wait_for(client, lambda s: at_rest(s) and s.motion is Motion.IDLE, 5, "rest")
    assert not _close_to(rest.q, FAR) and not rest.goal_reached
    time.sleep(0.3)
    assert _close_to(client.status().state.q, rest.q, 1e-5)

    # estop latches: moves are refused until reset
    client.move(GOAL_A, speed_scale=1.0)
    _underway(client)
    client.estop()
    wait_for(client, lambda s: s.motion is Motion.ESTOPPED and at_rest(s), 5, "estop")
    with pytest.raises(RequestRejected) as err:
        client.move(GOAL_B)
    assert err.value.reply.code is ErrorCode.INVALID_OPERATION
    client.reset()
    wait_for(client, lambda s: s.motion is Motion.IDLE, 5, "reset")
    assert _reached(client, GOAL_B, client.move(GOAL_B, speed_scale=1.0).goal_id).goal_id > goal


def test_stale_human_data_stops_the_robot_and_fresh_data_resumes_it(rig):
    client = rig.client
    events = []
    sub = client.on_event(events.append)
    goal = client.move(FAR, speed_scale=1.0).goal_id
    _underway(client)
    rig.human.pause()
    stopped = wait_for(client, lambda s: s.motion is Motion.PROTECTIVE_STOP
                       and at_rest(s, 1e-4), 5, "protective stop")
    assert stopped.human_age_s is None or stopped.human_age_s > 0.2
    time.sleep(0.3)
    held = client.status().state
    assert held.motion is Motion.PROTECTIVE_STOP and _close_to(held.q, stopped.q, 1e-4)
    rig.human.resume()
    _reached(client, FAR, goal)
    sub.close()
    kinds = [e.kind for e in events]
    assert EventKind.PROTECTIVE_STOP in kinds
    assert EventKind.RESUMED in kinds[kinds.index(EventKind.PROTECTIVE_STOP):]


def test_sigterm_mid_motion_brings_the_robot_to_rest_and_ends_the_session_cleanly(rig):
    client = rig.client
    client.move(FAR, speed_scale=1.0)
    _underway(client)
    rt_pid = client.status().rt_pid
    assert rig.daemon.terminate() == 0
    assert "stopping: bringing the robot to rest" in rig.daemon.log()
    assert not pid_alive(rt_pid)
    report = rig.emulator.finish()
    counters = report["counters"]
    assert counters["clean_stops"] == 1 and counters["unclean_stops"] == 0
    assert counters["alarms"] == 0, report["alarms"]
    kinds = [e["kind"] for e in report["events"]]
    assert "last_data" in kinds, kinds
    assert kinds.index("last_data") < len(kinds) - 1


def test_sigkill_of_the_daemon_ends_in_a_stop_by_the_rt_process(rig):
    client = rig.client
    client.move(FAR, speed_scale=1.0)
    _underway(client)
    rt_pid = client.status().rt_pid
    rig.daemon.proc.send_signal(signal.SIGKILL)
    rig.daemon.proc.wait(timeout=5)
    deadline = time.monotonic() + 10
    while pid_alive(rt_pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not pid_alive(rt_pid), "the rt process outlived its daemon"
    report = rig.emulator.finish()
    assert report["counters"]["alarms"] == 0, report["alarms"]
    assert report["counters"]["clean_stops"] == 1
    kinds = [e["kind"] for e in report["events"]]
    assert "last_data" in kinds, kinds


class _SkewedPerception:
    """Perception on a host whose monotonic clock reads ``offset_s`` more than ours:
    the standing person at 30 Hz, each frame ``age_at_sending_s`` old when sent."""

    def __init__(self, endpoint: str, offset_s: float, age_at_sending_s: float) -> None:
        self.age_at_sending_s = age_at_sending_s
        self._offset_s = offset_s
        self._session = zenoh_peer(connect=[endpoint])
        self._pub = self._session.declare_publisher(RobotKeys(ROBOT).human)
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        keypoints = standing_person()
        n = len(keypoints)
        seq = 0
        while not self._closed.wait(1 / 30):
            seq += 1
            now = time.monotonic() + self._offset_s
            self._pub.put(codec.HUMAN.encode(HumanFrame(
                seq=seq, t_capture=now - self.age_at_sending_s, t_sent=now,
                layout="kinect_v2", keypoints=keypoints, confidence=(0.95,) * n,
                std=((0.004, 0.004, 0.004),) * n, source="skewed")))

    def close(self) -> None:
        self._closed.set()
        self._thread.join(timeout=2)
        self._pub.undeclare()
        self._session.close()


def test_perception_on_a_host_with_another_clock_keeps_the_robot_tracking(rig):
    """Frames stamped three hours ahead of the daemon's clock are fresh by their own age;
    once they leave perception too old (0.5 s after capture) they are refused and the
    robot stops protectively."""
    client = rig.client
    rig.human.pause()
    events = []
    sub = client.on_event(events.append)
    skewed = _SkewedPerception(rig.daemon.endpoint, 3 * 3600.0, age_at_sending_s=0.02)
    try:
        goal = client.move(FAR, speed_scale=1.0).goal_id
        state = _reached(client, FAR, goal)
        assert state.human_age_s is not None and 0.02 <= state.human_age_s < 0.2
        assert state.counters.human_frames_rejected == 0
        skewed.age_at_sending_s = 0.5
        client.move(HOME, speed_scale=1.0)
        stopped = wait_for(client, lambda s: s.motion is Motion.PROTECTIVE_STOP
                           and at_rest(s, 1e-4), 5, "protective stop")
        assert stopped.counters.human_frames_rejected > 0
        assert not _close_to(stopped.q, HOME)
    finally:
        skewed.close()
        sub.close()
    refusals = [e.text for e in events if e.kind is EventKind.REJECTED]
    assert refusals and "[stale]" in refusals[0] and "500.0 ms when sent" in refusals[0]
