"""Processes dying and links dropping around the FANUC daemon.

- the daemon SIGKILLed mid-motion: its rt process notices the silent heartbeat, brings the
  arm to rest and ends the Stream Motion session cleanly (the emulator sees last_data
  and Stop, no alarm); a new daemon on the same profile brings the robot up again where
  it stood, accepts goals and reaches them; the client's and perception's Zenoh sessions
  reconnect to it on their own;
- a client process (``handover ctl move --wait``) SIGKILLed while its goal runs, and a
  client session closed and reopened: the daemon keeps controlling, the goal completes,
  the next client is served;
- perception's Zenoh session closed (link lost) and a new one opened: protective stop,
  then the motion resumes.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from reliability.faults_support import (FANUC, FANUC_MARGIN_M, GOAL_A, GOAL_B, FaultRig,
                                        PersonFeed, limit_alarms, record_fault, wait_state)
from reliability.rig import close_to
from handover.models.fanuc_coupling import urdf_to_fanuc
from handover.proto.messages import Lifecycle, Motion

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]


def _moving(state) -> bool:
    return state.motion is Motion.MOVING and max(map(abs, state.dq)) > 0.1


def _moving_to(goal_id: int):
    """Under way to goal ``goal_id`` (not the tail of the motion before it)."""
    return lambda s: s.goal_id == goal_id and _moving(s)


def _pid_alive(pid: int) -> bool:
    """Alive and not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.fixture
def rig(tmp_path):
    r = FaultRig(tmp_path)
    yield r
    r.close()


def test_daemon_sigkill_stops_the_arm_and_a_new_daemon_takes_over(rig):
    w = rig.watcher
    rig.move_and_wait(GOAL_A)
    goal_id = rig.client.move(GOAL_B, speed_scale=1.0).goal_id
    at_kill = wait_state(w, _moving_to(goal_id), 5, "motion under way")
    rt_pid = rig.client.status().rt_pid
    rig.daemon.proc.send_signal(signal.SIGKILL)
    rig.daemon.proc.wait(timeout=5)
    deadline = time.monotonic() + 10
    while _pid_alive(rt_pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _pid_alive(rt_pid), "the rt process outlived its daemon"

    rig.restart_daemon()                  # same profile, same Zenoh port
    first = wait_state(w, lambda s: s.t > at_kill.t and s.lifecycle is Lifecycle.ACTIVE, 10,
                       "a state from the new daemon")
    assert max(map(abs, first.dq)) == 0.0 and not close_to(first.q, GOAL_B)
    rig.move_and_wait(GOAL_B)             # the new daemon accepts and reaches goals
    rig.move_and_wait(GOAL_A)
    final = wait_state(w, lambda s: max(map(abs, s.dq)) < 1e-4, 10, "rest")
    report = rig.finish()
    kinds = [e["kind"] for e in report["events"]]
    # session 1 ended by the rt process (last_data, clean Stop), session 2 by SIGTERM
    assert kinds.count("start") == 2 and kinds.count("last_data") == 2, kinds
    assert report["counters"]["clean_stops"] == 2 and report["counters"]["unclean_stops"] == 0
    held = np.allclose(np.rad2deg(urdf_to_fanuc(np.asarray(final.q))), report["joints_deg"],
                       atol=1e-3)
    entry = record_fault("daemon-sigkill-restart", "stopped_and_recovered", w,
                         FANUC_MARGIN_M, lost_state=int(not held),
                         sessions=report["counters"]["sessions"],
                         alarms=[a["code"] for a in report["alarms"]],
                         restart_q=list(first.q), kill_speed_rad_s=max(map(abs, at_kill.dq)))
    print(entry)
    assert report["alarms"] == [], report["alarms"]
    assert held and entry["distance_breaches"] == 0


def _ctl(rig: FaultRig, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "handover.clients.cli.main", "ctl", "--robot", FANUC,
         "--connect", rig.endpoint, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True)


def _q_arg(q) -> str:
    return ",".join(f"{x:.6f}" for x in q)


def test_clients_lost_mid_motion_leave_the_daemon_in_control(rig):
    w = rig.watcher
    at_a = rig.move_and_wait(GOAL_A)
    # a client process killed while its goal runs: the goal still completes
    proc = _ctl(rig, "move", "--wait", "--", _q_arg(GOAL_B))
    wait_state(w, _moving_to(at_a.goal_id + 1), 30, "the killed client's goal under way")
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=5)
    wait_state(w, lambda s: close_to(s.q, GOAL_B), 15, "its goal reached anyway")
    # the next client process is served
    proc = _ctl(rig, "move", "--wait", "--", _q_arg(GOAL_A))
    assert proc.wait(timeout=30) == 0, proc.stdout.read()
    # this test's own session closed mid-motion and a new one opened
    goal_id = rig.client.move(GOAL_B, speed_scale=1.0).goal_id
    wait_state(w, _moving_to(goal_id), 5, "motion under way")
    w.stop()
    rig.client.close()
    rig.client = rig.daemon.client()
    state = rig.client.status().state
    assert state.goal_id == goal_id and state.motion in (Motion.MOVING, Motion.IDLE)
    rig.watcher = w.start(rig.client)
    reached = wait_state(w, lambda s: close_to(s.q, GOAL_B), 15, "arrival after reconnect")
    report = rig.finish()
    entry = record_fault("client-process-and-session-lost", "completed", w, FANUC_MARGIN_M,
                         count=2, lost_state=int(reached.goal_id != goal_id),
                         alarms=[a["code"] for a in report["alarms"]],
                         faults_seen=[s.motion.value for s in w.states
                                      if s.motion is Motion.FAULT][:1])
    print(entry)
    assert report["alarms"] == [] and not entry["faults_seen"]
    assert entry["lost_state"] == 0 and entry["distance_breaches"] == 0


def test_perception_link_lost_stops_the_arm_and_a_new_session_resumes_it(rig):
    w = rig.watcher
    rig.move_and_wait(GOAL_A)
    goal_id = rig.client.move(GOAL_B, speed_scale=1.0).goal_id
    wait_state(w, _moving_to(goal_id), 5, "motion under way")
    rig.person.close()                     # perception's session and link gone
    stopped = wait_state(w, lambda s: s.motion is Motion.PROTECTIVE_STOP
                         and max(map(abs, s.dq)) < 1e-3, 5, "protective stop at rest")
    rig.person = PersonFeed(rig.endpoint, FANUC)
    reached = wait_state(w, lambda s: s.goal_id == goal_id and close_to(s.q, GOAL_B), 15,
                         "the goal resumed and reached")
    report = rig.finish()
    entry = record_fault("perception-session-lost", "stopped_and_resumed", w,
                         FANUC_MARGIN_M, lost_state=int(reached.goal_id != goal_id),
                         stop_age_s=stopped.human_age_s,
                         alarms=[a["code"] for a in report["alarms"]])
    print(entry)
    assert not close_to(stopped.q, GOAL_B)
    assert limit_alarms(report) == [] and report["alarms"] == []
    assert entry["distance_breaches"] == 0
