"""The daemon driving the fake Gen3 served by ``handover sim-robot kinova`` (its own process).

The daemon's rt process reaches the fake over TCP (backend ``fake-remote``); this test is
the client over Zenoh, plus a perception stand-in; after the daemon is gone it connects
to the fake itself to see what the arm was left doing.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from daemon_support import DaemonRig, at_rest, pid_alive, wait_for
from handover.adapters.kortex.fake_server import RemoteFakeBackend
from handover.clients import RequestRejected
from handover.proto.messages import Motion
from handover.proto.rpc import ErrorCode

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

ROBOT = "gen3"
GOAL_A = (0.2, 0.3, 0.0, 1.2, 0.0, 0.6, 0.2)
GOAL_B = (-0.2, 0.4, 0.1, 1.0, -0.1, 0.8, -0.2)
FAR = (1.0, 0.8, 0.6, 1.8, 0.5, 1.2, 1.0)


class FakeGen3Process:
    def __init__(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "handover.clients.cli.main", "sim-robot", "kinova",
             "--port", "0", "--q0-deg", "0", "15", "0", "60", "0", "30", "0"],
            stdout=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        assert line.startswith("fake Gen3 listening on "), line
        host, port = line.split()[-1].rsplit(":", 1)
        self.address = (host, int(port))

    def feedback(self):
        """What the arm does now, read over a second connection of our own."""
        backend = RemoteFakeBackend(*self.address, deadman_timeout_s=5.0)
        backend.connect()
        try:
            return backend.refresh_feedback()
        finally:
            backend.deadman.close()
            backend._drop_socket()  # noqa: SLF001 - leave without sending our own Stop

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.wait(timeout=10)


class Rig(DaemonRig):
    def __init__(self, tmp_path) -> None:
        self.fake = FakeGen3Process()
        super().__init__(tmp_path, "kinova_gen3_7dof", ROBOT, *self.fake.address,
                         extra={r'^backend = "kortex"': 'backend = "fake-remote"'})

    def close(self) -> None:
        super().close()
        self.fake.close()


@pytest.fixture
def rig(tmp_path):
    r = Rig(tmp_path)
    yield r
    r.close()


def _wrapped_close(q, goal, tol=0.03):
    d = (np.asarray(q) - np.asarray(goal) + np.pi) % (2 * np.pi) - np.pi
    return bool(np.all(np.abs(d) < tol))


def _reached(client, goal, goal_id, timeout_s=15.0):
    """The first state reporting ``goal_id`` reached; the arm must be at ``goal``, at rest."""
    state = client.wait_for_goal(goal_id, timeout_s=timeout_s)
    assert _wrapped_close(state.q, goal) and at_rest(state, 1e-2), state
    return state


def _underway(client, timeout_s=5.0):
    return wait_for(client, lambda s: s.motion is Motion.MOVING and max(map(abs, s.dq)) > 0.1,
                    timeout_s, "motion under way")


def test_moves_rejects_bad_goals_estops_resets_and_stops_for_stale_human_data(rig):
    client = rig.client
    for goal in (GOAL_A, GOAL_B):
        _reached(client, goal, client.move(goal).goal_id)

    before = client.status().state
    for q, code, field in [((0.0, math.nan) + (0.0,) * 5, ErrorCode.NOT_FINITE, "q[1]"),
                           ((0.0,) * 6, ErrorCode.WRONG_LENGTH, "q"),
                           ((0.0, 2.5) + (0.0,) * 5, ErrorCode.OUT_OF_LIMITS, "q[1]")]:
        with pytest.raises(RequestRejected) as err:
            client.move(q)
        assert err.value.reply.code is code and err.value.reply.field == field
    after = client.status().state
    assert after.goal_id == before.goal_id and _wrapped_close(after.q, GOAL_B)

    client.move(FAR)
    _underway(client)
    client.estop()
    wait_for(client, lambda s: s.motion is Motion.ESTOPPED and at_rest(s, 1e-2), 5, "estop")
    with pytest.raises(RequestRejected) as err:
        client.move(GOAL_A)
    assert err.value.reply.code is ErrorCode.INVALID_OPERATION
    client.reset()
    wait_for(client, lambda s: s.motion is Motion.IDLE, 5, "reset")

    goal_id = client.move(GOAL_A).goal_id
    _underway(client)
    rig.human.pause()
    stopped = wait_for(client, lambda s: s.motion is Motion.PROTECTIVE_STOP
                       and at_rest(s, 1e-2), 5, "protective stop")
    assert not _wrapped_close(stopped.q, GOAL_A)
    rig.human.resume()
    _reached(client, GOAL_A, goal_id)


@pytest.mark.parametrize("how", ["sigterm", "sigkill"])
def test_the_arm_is_left_at_rest_when_the_daemon_ends_mid_motion(rig, how):
    client = rig.client
    client.move(FAR)
    _underway(client)
    rt_pid = client.status().rt_pid
    if how == "sigterm":
        assert rig.daemon.terminate() == 0
        assert "rt process ended with exit code 0" in rig.daemon.log()
    else:
        rig.daemon.proc.send_signal(signal.SIGKILL)
        rig.daemon.proc.wait(timeout=5)
    deadline = time.monotonic() + 10  # heartbeat timeout (0.5 s), braking, Stop
    while pid_alive(rt_pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not pid_alive(rt_pid), "the rt process outlived its daemon"
    fb = rig.fake.feedback()
    assert np.all(np.abs(fb.dq) < 1e-3), fb.dq
    time.sleep(0.3)
    assert np.allclose(rig.fake.feedback().q, fb.q, atol=1e-4)
