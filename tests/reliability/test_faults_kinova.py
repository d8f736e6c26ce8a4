"""Kortex faults under the daemon: the Gen3 stand-in (``handover sim-robot kinova``, its own
process) stops answering, or drops the link, mid-motion; the daemon's rt loop must stop the
arm and, after a reset, drive it again.

The faults travel on the fake's own test hook (``RemoteFakeBackend.inject``): dropped
replies, so the rt loop's Kortex calls time out (``call_timeout_ms``); or a disconnect,
which cuts every link to the fake (the daemon's as well) and refuses new ones for a while.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time

import pytest

from daemon_support import DaemonProcess, write_profile
from handover.adapters.kortex.fake_server import RemoteFakeBackend
from handover.proto.messages import Motion
from reliability.faults_support import PersonFeed, Watcher, record_fault, wait_state
from reliability.rig import close_to

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

GEN3 = "gen3"
GEN3_MARGIN_M = 0.05                       # [safety] margin_m of the shipped Gen3 profile
GOAL = (0.3, 0.2, 0.0, 0.5, 0.0, 0.3, 0.0)
OTHER = (-0.2, 0.1, 0.0, 0.3, 0.0, -0.2, 0.0)
_LISTENING = re.compile(r"listening on ([\d.]+):(\d+)")


class KinovaRig:
    def __init__(self, tmp_path) -> None:
        self.fake = subprocess.Popen(
            [sys.executable, "-m", "handover.clients.cli.main", "sim-robot", "kinova",
             "--port", "0"], stdout=subprocess.PIPE, text=True)
        match = _LISTENING.search(self.fake.stdout.readline())
        assert match, "the fake Gen3 did not start"
        self.address = (match.group(1), int(match.group(2)))
        profile, self.endpoint = write_profile(tmp_path, "kinova_gen3_7dof", {
            r'^backend = "[^"]*"': 'backend = "fake-remote"',
            r'^address = "[^"]*"': f'address = "{self.address[0]}"',
            r"^port = \d+": f"port = {self.address[1]}",
            r"^lock_memory = true": "lock_memory = false",
            # 100 ms per call and a 0.1 s deadman are the arm's budget; the fake is Python
            # on a shared 2-core VM, where a slow reply or a late tick under load must not
            # be mistaken for the injected fault (at 0.1 s the deadman tripped at the start
            # of the first motion in 2 of 3 runs at load average 6-11: reported)
            r"^call_timeout_ms = \d+": "call_timeout_ms = 300",
            r"^deadman_timeout_s = [\d.]+": "deadman_timeout_s = 0.3",
        })
        self.daemon = DaemonProcess(profile, self.endpoint, GEN3, tmp_path / "daemon.log")
        self.client = self.daemon.client()
        self.daemon.wait_ready(self.client)
        self.person = PersonFeed(self.endpoint, GEN3, pelvis=(2.5, 0.0, 0.1))
        self.watcher = Watcher().start(self.client)
        self.hook = RemoteFakeBackend(*self.address, call_timeout_s=1.0)
        self.hook.connect()

    def move_and_wait(self, goal, timeout_s: float = 20.0):
        goal_id = self.client.move(goal, speed_scale=1.0).goal_id
        return wait_state(self.watcher, lambda s: s.goal_id == goal_id
                          and close_to(s.q, goal, 0.03), timeout_s, f"arrival at {goal}")

    def faults(self) -> list[str]:
        return [e.text for e in self.watcher.events if e.kind.value == "fault"]

    def wait_event(self, predicate, timeout_s: float, what: str):
        """The first event so far or within ``timeout_s`` for which ``predicate`` holds."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for event in list(self.watcher.events):
                if predicate(event):
                    return event
            time.sleep(0.02)
        raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}; "
                             f"events: {[e.text for e in self.watcher.events][-5:]}")

    def close(self) -> None:
        self.watcher.stop()
        self.hook.close()
        self.person.close()
        self.client.close()
        self.daemon.terminate()
        self.daemon.close()
        self.fake.terminate()
        self.fake.wait(timeout=10)


@pytest.fixture
def rig(tmp_path):
    r = KinovaRig(tmp_path)
    yield r
    r.close()


def test_kortex_timeouts_mid_motion_stop_the_arm_and_a_reset_recovers(rig):
    w = rig.watcher
    rig.move_and_wait(OTHER)
    assert not rig.faults(), rig.faults()
    goal_id = rig.client.move(GOAL, speed_scale=1.0).goal_id
    wait_state(w, lambda s: s.goal_id == goal_id and s.motion is Motion.MOVING
               and max(map(abs, s.dq)) > 0.05, 10, "motion under way")
    rig.hook.inject(drop_replies=3)          # three Kortex calls of the rt loop time out
    stopped = wait_state(w, lambda s: s.motion is Motion.FAULT
                         and max(map(abs, s.dq)) < 1e-2, 10, "a stop on the timeouts")
    assert not close_to(stopped.q, GOAL, 0.03)
    time.sleep(0.5)
    held = rig.client.status().state
    assert held.motion is Motion.FAULT and close_to(held.q, stopped.q, 0.01)
    rig.client.reset()
    wait_state(w, lambda s: s.motion is Motion.IDLE, 10, "reset")
    reached = rig.move_and_wait(GOAL)
    entry = record_fault("kinova-kortex-timeouts", "stopped_and_recovered", w,
                         GEN3_MARGIN_M, count=3, stopped_q=list(stopped.q),
                         fault_texts=rig.faults())
    print(entry)
    assert reached.motion in (Motion.MOVING, Motion.IDLE)
    assert entry["distance_breaches"] == 0


def test_kortex_disconnect_mid_motion_stops_the_arm_once_the_link_is_back(rig):
    w = rig.watcher
    rig.move_and_wait(OTHER)
    assert not rig.faults(), rig.faults()
    goal_id = rig.client.move(GOAL, speed_scale=1.0).goal_id
    wait_state(w, lambda s: s.goal_id == goal_id and s.motion is Motion.MOVING
               and max(map(abs, s.dq)) > 0.05, 10, "motion under way")
    # 2 s: the reset below must land inside the window even on a loaded machine
    rig.hook.inject(disconnect_s=2.0)
    cut = wait_state(w, lambda s: s.motion is Motion.FAULT, 10, "a fault on the lost link")
    fault = rig.wait_event(lambda e: e.kind.value == "fault", 10, "the fault event")
    assert "KortexDisconnected" in fault.text and "lost" in fault.text, fault.text
    refused = rig.client.reset().counter      # the fake still refuses links: so must reset
    refusal = rig.wait_event(lambda e: f"reset (command {refused}) refused" in e.text, 10,
                             "the refused reset")
    assert "the arm cannot be reached: reconnecting every" in refusal.text, refusal.text
    assert rig.daemon.proc.poll() is None
    # no reset: the relink's Stop brings the arm to rest, and the fault stays latched
    stopped = wait_state(w, lambda s: s.motion is Motion.FAULT and max(map(abs, s.dq)) < 1e-3,
                         15, "the arm at rest on the new link, before any reset")
    assert not close_to(stopped.q, GOAL, 0.03)
    time.sleep(0.5)
    held = rig.client.status().state
    assert held.motion is Motion.FAULT and close_to(held.q, stopped.q, 0.01), held
    accepted = rig.client.reset().counter
    rig.wait_event(lambda e: e.text == f"reset (command {accepted}): motion enabled", 10,
                   "the reset on the new link")
    reached = rig.move_and_wait(GOAL)
    # joint travel from the last state before the fault to the rest on the new link: the
    # arm ran its last speeds while no link could reach it (the fake assumes the worst)
    drift = max(abs(a - b) for a, b in zip(stopped.q, cut.q))
    entry = record_fault("kinova-kortex-disconnect", "stopped_and_recovered", w,
                         GEN3_MARGIN_M, count=1, stopped_q=list(stopped.q),
                         drift_while_unreachable_rad=drift,
                         stopped_after_cut_s=stopped.t - cut.t, fault_texts=rig.faults())
    print(entry)
    assert reached.motion in (Motion.MOVING, Motion.IDLE)
    assert entry["distance_breaches"] == 0


def test_an_arm_that_stops_answering_is_a_lost_link_and_the_daemon_stays_up(rig):
    """A pulled cable: calls time out rather than fail. Two cycles without one answer
    take the link as lost, as a closed connection is, so the loop holds instead of
    ending (and the daemon with it) on an error every tick."""
    w = rig.watcher
    rig.move_and_wait(OTHER)
    goal_id = rig.client.move(GOAL, speed_scale=1.0).goal_id
    wait_state(w, lambda s: s.goal_id == goal_id and s.motion is Motion.MOVING
               and max(map(abs, s.dq)) > 0.05, 10, "motion under way")
    rig.hook.inject(drop_replies=12)         # every call of two cycles, then the relinks'
    first = rig.wait_event(lambda e: e.kind.value == "fault", 15, "the fault event")
    assert first.text.startswith("KortexTimeout"), first.text
    rig.wait_event(lambda e: e.kind.value == "fault" and e.text.startswith(
        "no answer from the arm in 2 cycles"), 15, "the link taken as lost")
    stopped = wait_state(w, lambda s: s.motion is Motion.FAULT and max(map(abs, s.dq)) < 1e-3,
                         20, "the arm at rest on the new link")
    assert rig.daemon.proc.poll() is None
    accepted = rig.client.reset().counter
    rig.wait_event(lambda e: e.text == f"reset (command {accepted}): motion enabled", 10,
                   "the reset on the new link")
    reached = rig.move_and_wait(GOAL)
    entry = record_fault("kinova-kortex-silent", "stopped_and_recovered", w, GEN3_MARGIN_M,
                         count=12, stopped_q=list(stopped.q), fault_texts=rig.faults())
    print(entry)
    assert reached.motion in (Motion.MOVING, Motion.IDLE)
    assert entry["distance_breaches"] == 0
