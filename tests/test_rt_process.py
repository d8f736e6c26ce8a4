"""The rt process as the daemon starts it: a real child process on a shared-memory bridge.

The test plays the daemon (a thread writing heartbeats and human capsules); robots are
the fake Gen3 inside the child and the FANUC emulator in a third process over UDP.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import msgspec
import numpy as np
import pytest

from handover.daemon.profile import load_profile
from handover.errors import CommunicationError
from handover.rt_loop.bridge import Bridge, EventKind, Lifecycle, Motion
from handover.rt_loop.loop import LoopEnd
from handover.rt_loop.process import start_rt_process

from rt_helpers import emulator, wait_for  # noqa: F401 - emulator is a fixture

pytestmark = pytest.mark.integration


class DaemonSide(threading.Thread):
    """Heartbeat and human frames at 50 Hz until ``silence()``."""

    def __init__(self, bridge: Bridge) -> None:
        super().__init__(daemon=True)
        self.bridge = bridge
        self.quiet = threading.Event()
        self.segments = np.zeros((bridge.max_human_capsules, 2, 3))
        self.segments[0] = [[1.2, 0.6, 0.0], [1.2, 0.6, 1.6]]

    def run(self) -> None:
        while not self.quiet.wait(0.02):
            now = time.monotonic()
            self.bridge.daemon_heartbeat.write(t_mono=now, pid=os.getpid())
            self.bridge.human.write(t_capture_mono=now, n=1, segments=self.segments,
                                    radii=np.full(self.bridge.max_human_capsules, 0.15))

    def silence(self) -> None:
        self.quiet.set()
        self.join()


def rt_profile(robot_id: str, **rt):
    profile = load_profile(robot_id)
    settings = dict(priority=0, lock_memory=False, cpu=None, spin_us=0.0)
    settings.update(rt)
    return msgspec.structs.replace(profile, rt=msgspec.structs.replace(profile.rt, **settings))


def kinova_profile(**rt):
    profile = rt_profile("kinova_gen3_7dof", **rt)
    return msgspec.structs.replace(
        profile, kortex=msgspec.structs.replace(profile.kortex, backend="fake"))


@pytest.fixture
def bridge7():
    b = Bridge.create(None, 7)
    yield b
    b.close()
    b.unlink()


def test_kinova_rt_process_becomes_ready_tracks_and_stops_cleanly_on_sigterm(bridge7):
    daemon = DaemonSide(bridge7)
    daemon.start()
    rt = start_rt_process(kinova_profile(), bridge7.name, allow_non_rt=True)
    try:
        assert rt.wait_ready(bridge7, timeout_s=60) == Lifecycle.ACTIVE
        assert rt.is_alive() and rt.pid > 0
        goal = np.array([0.2, 0.2, 0.0, 0.4, 0.0, 0.2, 0.1])
        bridge7.goal.write(goal_id=5, t_mono=time.monotonic(), q=goal, speed_scale=1.0)
        state = wait_for(lambda: (s := bridge7.state.snapshot())["goal_reached"] and s, 30)
        assert state["goal_id"] == 5 and state["motion"] == Motion.IDLE
        np.testing.assert_allclose(state["q"], goal, atol=0.0175)
        assert state["ticks"] > 0 and state["sched_fifo"] == 0
        assert rt.stop(timeout_s=20) == LoopEnd.SHUTDOWN
        assert bridge7.state.snapshot()["lifecycle"] == Lifecycle.FINALIZED
        events = bridge7.events.drain()
        kinds = [e.kind for e in events]
        assert kinds[0] == EventKind.STARTED and kinds[-1] == EventKind.STOPPED
        assert "SCHED_OTHER" in events[0].text          # the real-time report
        assert "SIGTERM; at rest: True" in events[-1].text
    finally:
        rt.kill()
        daemon.silence()


def test_rt_process_ends_the_session_by_itself_when_the_daemon_falls_silent(bridge7):
    daemon = DaemonSide(bridge7)
    daemon.start()
    rt = start_rt_process(kinova_profile(heartbeat_timeout_s=0.3), bridge7.name,
                          allow_non_rt=True)
    try:
        rt.wait_ready(bridge7, timeout_s=60)
        bridge7.goal.write(goal_id=1, t_mono=time.monotonic(),
                           q=np.array([0.0, 0.6, 0.0, 0.6, 0.0, 0.0, 0.0]), speed_scale=1.0)
        wait_for(lambda: bridge7.state.snapshot()["q"][1] > 0.1, 30)
        daemon.silence()                       # as if the daemon were SIGKILLed
        assert wait_for(lambda: not rt.is_alive(), 30)
        assert rt.exitcode == LoopEnd.HEARTBEAT_LOST
        stopped = [e for e in bridge7.events.drain() if e.kind == EventKind.STOPPED]
        assert stopped and "daemon heartbeat lost" in stopped[0].text
        assert bridge7.state.snapshot()["lifecycle"] == Lifecycle.FINALIZED
    finally:
        rt.kill()


def test_enforce_policy_refuses_to_drive_without_real_time(bridge7):
    rt = start_rt_process(kinova_profile(policy="enforce"), bridge7.name, allow_non_rt=False)
    try:
        with pytest.raises(CommunicationError, match="failed to start"):
            rt.wait_ready(bridge7, timeout_s=60)
        assert wait_for(lambda: not rt.is_alive(), 30) and rt.exitcode == 2
        faults = [e for e in bridge7.events.drain() if e.kind == EventKind.FAULT]
        assert faults and "RealtimeError: refusing to drive" in faults[0].text
        assert bridge7.state.snapshot()["lifecycle"] == Lifecycle.ERROR
    finally:
        rt.kill()


def test_the_rt_process_never_imports_zenoh():
    code = ("import sys\n"
            "import handover.rt_loop.process, handover.rt_loop.fanuc_pipeline\n"
            "import handover.rt_loop.kinova_pipeline, handover.rt_loop.loop\n"
            "import handover.daemon.profile, handover.models\n"
            "sys.exit(3 if 'zenoh' in sys.modules else 0)\n")
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0


def test_fanuc_daemon_death_ends_in_rest_last_data_and_stop_at_the_robot(emulator):
    profile = emulator.profile(priority=0, lock_memory=False, cpu=None, heartbeat_timeout_s=0.3)
    bridge = Bridge.create(None, 6)
    daemon = DaemonSide(bridge)
    daemon.start()
    rt = start_rt_process(profile, bridge.name, allow_non_rt=True)
    try:
        rt.wait_ready(bridge, timeout_s=60)
        bridge.goal.write(goal_id=1, t_mono=time.monotonic(),
                          q=np.array([0.8, 0.3, -0.3, 0.5, 0.5, 1.5]), speed_scale=0.05)
        assert wait_for(lambda: bridge.state.snapshot()["q"][0] > 0.05, 30)
        daemon.silence()                       # mid-motion
        assert wait_for(lambda: not rt.is_alive(), 30)
        assert rt.exitcode == LoopEnd.HEARTBEAT_LOST
        state = bridge.state.snapshot()
        assert np.abs(state["dq"]).max() < 1e-4 and state["q"][0] < 0.7    # stopped short
    finally:
        rt.kill()
        bridge.close()
        bridge.unlink()
    report = emulator.finish()
    assert report["alarms"] == []
    assert report["counters"]["clean_stops"] == 1
    assert report["counters"]["ignored_after_last"] >= 0 and report["counters"]["underflows"] == 0
