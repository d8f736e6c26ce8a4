"""The planner SIGKILLed mid-delivery and started again.

Real processes: ``handover sim-robot fanuc`` (the arm at the planner's home, as in
``handover demo``), ``handover daemon`` with its rt process, ``handover planner`` and the
simulated person ``handover perception --source sim``, all on loopback Zenoh; this test
is the client.

The fault: a handover is started through the client; when the planner publishes
``deliver`` and the arm is under way to the hand with the tool (a contact-mode goal), the
planner gets SIGKILL. There is no goal lease: the daemon keeps tracking the last goal it
accepted, under the safety filter (the person is still seen), so the arm must come to
rest *at that goal* and hold, within the time that motion takes. A new planner then
finds the gripper still closed on the tool away from its place; it must answer its
status RPC, report a state that matches the robot (holding the tool while it puts it
back: ``return_tool -> place -> home -> idle``), open the gripper only at the tool's
place, and (in the full run, ``make reliability``; a whole cycle of 20-30 s that the
demo tests already play) then run a new handover to the end. The bar of the issue: no limit alarm,
no distance breach, state recovered on restart. Breaches are judged on the distance the
margin applies to (in contact mode without the tool against the receiving arm) over the
fault's span, from the kill until the recovered arm rests at home; the ordinary cycle
after it is recorded beside them (its margin is the scenario suite's subject, and its
perceived distance dips below the margin in some runs, as the demo's perceived one does).

The first person holds a hand out and never takes (a take needs a released tool);
before the second handover a second person process plays a full cycle: reaches out,
takes the tool once it rests at the hand, hands it back.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import zenoh_peer
from daemon_support import DaemonProcess
from fanuc_support import EmulatorProcess
from handover.clients import NoServerError
from handover.clients.client import HandoverFailed
from handover.models.fanuc_coupling import urdf_to_fanuc
from handover.proto import task
from handover.proto.messages import EventKind, Motion
from handover.task.planner import default_home
from reliability.faults_support import (FANUC, FANUC_MARGIN_M, FULL, Watcher, limit_alarms,
                                        record_fault, wait_state)
from reliability.rig import close_to, fanuc_profile

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]

HOME = default_home("fanuc_lrmate200id7l")
_SCENE = """robot = "fanuc_lrmate200id7l"
sensor = "kinect_v2"
lighting = "bright"
seed = {seed}

[person]
position = [0.95, 0.0]
facing = [0.0, 0.0]

[noise]                 # the sensor's noise, but no dropouts or false detections
dropout_rate = 0.0
false_detection_rate = 0.0

[[objects]]
name = "drill"
position = [0.45, -0.35, 0.08]
"""
# The hand offered to the right (as in the demo's scenario) and held there: a delivery
# to follow, and nobody who takes the tool.
OFFERING = _SCENE.format(seed=3) + """
[[timeline]]
action = "stand"
duration_s = 1.0

[[timeline]]
action = "reach"
target = [0.70, 0.28, 0.25]
duration_s = 600.0
"""
# A full cycle: the hand out, the take once the tool rests there, the hand-back, and in
# view while the robot puts the drill back and goes home.
FULL_CYCLE = _SCENE.format(seed=4) + """
[[timeline]]
action = "stand"
duration_s = 1.0

[[timeline]]
action = "reach"
target = [0.70, 0.28, 0.25]
duration_s = 2.0

[[timeline]]
action = "take"
object = "drill"
duration_s = 1.0
timeout_s = 60.0

[[timeline]]
action = "stand"
duration_s = 2.0

[[timeline]]
action = "hand_back"
object = "drill"
timeout_s = 60.0

[[timeline]]
action = "stand"
duration_s = 600.0
"""
RECOVERY = ["return_tool", "place", "home", "idle"]
# After the kill the arm finishes the motion under way, capped at [safety]
# contact_speed_scale (0.2; at 0.3 the whole delivery from the drill's place to the
# offered hand took 2.2 s from rest to rest, peak 1.1 rad/s), so what is left of it at
# the kill is shorter. The bound allows the safety filter to slow it to well under half that
# speed; the time measured on the daemon's clock is recorded.
REST_BOUND_S = 6.0


class Child:
    """One ``handover`` command in its own process, its output in a log file."""

    def __init__(self, name: str, log_dir: Path, *args: str) -> None:
        self.name = name
        self.log_path = log_dir / f"{name}.log"
        self._log = self.log_path.open("w")
        self.proc = subprocess.Popen([sys.executable, "-m", "handover.clients.cli.main", *args],
                                     stdout=self._log, stderr=subprocess.STDOUT)

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=5)

    def stop(self) -> int | None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                return self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        return self.proc.wait(timeout=5)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)
        self._log.close()


class PhaseLog:
    """Every phase change any planner of the robot publishes (a Zenoh subscription)."""

    def __init__(self, endpoint: str, robot: str) -> None:
        self.changes: list[task.PhaseChange] = []
        self._lock = threading.Lock()
        self._session = zenoh_peer(connect=[endpoint])
        self._sub = self._session.declare_subscriber(task.TaskKeys(robot).events, self._take)

    def _take(self, sample) -> None:
        change = task.decode_phase(sample.payload.to_bytes())
        with self._lock:
            self.changes.append(change)

    def since(self, start: int) -> list[task.PhaseChange]:
        with self._lock:
            return self.changes[start:]

    def wait_for(self, phase: str, start: int, timeout_s: float,
                 context=lambda: "") -> task.PhaseChange:
        """The first change to ``phase`` after change #``start``; AssertionError (with
        ``context()``, e.g. the robot's alarms) on timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for change in self.since(start):
                if change.phase == phase:
                    return change
            time.sleep(0.02)
        raise AssertionError(f"no phase '{phase}' within {timeout_s:g} s; after #{start}: "
                             f"{[c.phase for c in self.since(start)]}; {context()}")

    def close(self) -> None:
        """Undeclare and close (once): a callback subscriber left under traffic hangs the
        interpreter's exit."""
        if self._sub is not None:
            self._sub.undeclare()
            self._session.close()
            self._sub = None


class HandoverRig:
    """Emulator at the planner's home, daemon, client, watcher, phase log; planners and
    people are started by the test."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp_path = tmp_path
        self.children: list[Child] = []
        home_deg = ",".join(f"{v:.6f}" for v in np.degrees(urdf_to_fanuc(HOME)))
        self.emulator = EmulatorProcess(tmp_path, "--initial-joints-deg", home_deg)
        # The shipped SCHED_FIFO priority, unpinned (daemon_support.stand_in_profile): at
        # normal priority the planner's f() solves and the simulated person pre-empted the
        # 1 kHz loop for several 8 ms periods on 2 cores, and the controller stopped on a
        # buffer underflow (MOTN-603: 4 of 6 runs at load 3-6).
        self.profile, self.endpoint = fanuc_profile(tmp_path, self.emulator)
        self.daemon = DaemonProcess(self.profile, self.endpoint, FANUC,
                                    tmp_path / "daemon.log")
        self.client = self.daemon.client(timeout_s=5.0)
        self.daemon.wait_ready(self.client)
        self.watcher = Watcher().start(self.client)
        self.phases = PhaseLog(self.endpoint, FANUC)

    def start(self, name: str, *args: str) -> Child:
        child = Child(name, self.tmp_path, *args)
        self.children.append(child)
        return child

    def start_planner(self, name: str) -> Child:
        planner = self.start(name, "planner", "--profile", str(self.profile),
                             "--connect", self.endpoint)
        deadline = time.monotonic() + 60
        while not self.client.is_alive("planner"):
            assert planner.proc.poll() is None and time.monotonic() < deadline, \
                planner.log_path.read_text()
            time.sleep(0.1)
        return planner

    def start_person(self, name: str, scene: str) -> Child:
        """A simulated person; returns once the daemon publishes fresh human data."""
        path = self.tmp_path / f"{name}.toml"
        path.write_text(scene)
        person = self.start(name, "perception", "--source", "sim", "--scenario", str(path),
                            "--robot", FANUC, "--connect", self.endpoint)
        since = self.watcher.last().t
        wait_state(self.watcher, lambda s: s.t > since and s.human_age_s is not None
                   and s.human_age_s < 0.1, 30, f"frames of {name}")
        return person

    def trouble(self) -> str:
        """The daemon's alarm and fault events so far (why a phase may never come)."""
        bad = [f"{e.kind.value}: {e.text}" for e in list(self.watcher.events)
               if e.kind in (EventKind.ALARM, EventKind.FAULT)]
        return f"robot alarms/faults: {bad}" if bad else "no robot alarm or fault"

    def task_status(self, timeout_s: float = 30.0) -> task.TaskStatusReply:
        """The planner's status, as soon as one answers."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return self.client.task_status()
            except NoServerError:
                assert time.monotonic() < deadline, "no planner answers its status RPC"
                time.sleep(0.05)

    def finish(self) -> dict:
        """Every child stopped, the daemon by SIGTERM; the emulator's report."""
        for child in reversed(self.children):
            child.stop()
        self.watcher.stop()
        self.phases.close()
        self.daemon.terminate()
        return self.emulator.finish()

    def close(self) -> None:
        """Everything down; a failed run prints the controller's alarms (the report is
        written when the emulator ends on SIGTERM)."""
        self.watcher.stop()
        self.phases.close()
        for child in self.children:
            child.close()
        self.client.close()
        self.daemon.close()
        if self.emulator.proc.poll() is None:
            print("controller alarms:", self.emulator.finish()["alarms"])
        self.emulator.kill()


@pytest.fixture
def rig(tmp_path):
    r = HandoverRig(tmp_path)
    yield r
    r.close()


def _delivering(state) -> bool:
    """Well under way to the hand with the tool: a contact-mode goal, the arm moving at
    a fair part of its peak speed (a FANUC delivery peaked near 1.1 rad/s; with speed and
    separation slowing it near the torso, one run here never passed 0.5 rad/s)."""
    return state.contact and state.motion is Motion.MOVING and max(map(abs, state.dq)) > 0.25


def _at_rest(state) -> bool:
    return max(map(abs, state.dq)) < 1e-4


def _settled_at_home(state) -> bool:
    return close_to(state.q, HOME, 0.04) and max(map(abs, state.dq)) < 0.1


def _wait_rest(watcher: Watcher, t0: float, timeout_s: float, hold_s: float = 0.25):
    """The first state after ``t0`` from which the arm stays at rest for ``hold_s`` (a
    single slow state may be a velocity passing through zero)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        states = [s for s in list(watcher.states) if s.t > t0]
        for i, s in enumerate(states):
            if not _at_rest(s):
                continue
            after = states[i:]
            if after[-1].t < s.t + hold_s:
                break                      # at rest so far: wait for more states
            if all(_at_rest(x) for x in after if x.t <= s.t + hold_s):
                return s
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for the arm at rest "
                         f"after the kill; last state: {watcher.last()}")


def _moves_after(watcher: Watcher, t0: float, t1: float) -> str:
    """The states between two times that moved: what held the arm from holding."""
    moving = [s for s in _window(watcher, t0, t1).states if max(map(abs, s.dq)) >= 1e-4]
    return "; ".join(f"t+{s.t - t0:.2f} s {s.motion.name} |dq| {max(map(abs, s.dq)):.3f} "
                     f"rows {s.active_constraints} body {_metres(s.body_distance)}"
                     for s in moving[:: max(1, len(moving) // 8)]) or "no moving state"


# How far the filter may ease the held arm off the offered hand: it moved 0.007 rad
# in a full-suite run, with the hand 0.13 m from the arm
HOLD_EASE_RAD = 0.03


def _check_held(watcher: Watcher, rest, held) -> None:
    """The arm holds the last goal: no other goal, no motion that the safety filter did
    not start (the person's hand jitters next to it), never far from the goal."""
    window = _window(watcher, rest.t, held.t).states
    assert all(s.goal_id == rest.goal_id for s in window), {s.goal_id for s in window}
    moving = [s for s in window if max(map(abs, s.dq)) >= 1e-4]
    assert not moving or moving[0].active_constraints >= 1, (
        f"the arm moved off its rest with no safety row active: "
        f"{_moves_after(watcher, rest.t, held.t)}")
    worst = max(max(abs(a - b) for a, b in zip(s.q, rest.goal_q)) for s in window)
    assert worst < HOLD_EASE_RAD, (
        f"the arm did not hold at the last goal: {worst:.4f} rad off it within a second; "
        f"after the rest: {_moves_after(watcher, rest.t, held.t)}")


def _metres(d: float | None) -> str:
    return "--" if d is None else f"{d:.3f} m"


def _window(watcher: Watcher, t0: float, t1: float) -> Watcher:
    """What the watcher saw between two state times (the fault's own span)."""
    return Watcher(states=[s for s in list(watcher.states) if t0 <= s.t <= t1],
                   events=[e for e in list(watcher.events) if t0 <= e.t <= t1])


def _next_cycle(rig) -> list[str]:
    """A whole handover with a person who takes the tool and hands it back: its phases,
    or why the person did not take (the planner must still end the cycle)."""
    rig.start_person("person-full-cycle", FULL_CYCLE)
    try:
        phases = [c.phase for c in rig.client.handover().wait(timeout_s=90)]
        assert phases[-1] == "idle" and rig.task_status().completed_cycles == 1
    except HandoverFailed as exc:
        # Whether the simulated person takes the presented tool is the take rule's and the
        # person's, not the restart's (the soak measures about 1 take in 5 timing out):
        # the new planner must still drive that cycle to its end, tool back, arm home.
        assert "nobody took the tool" in str(exc), exc
        deadline = time.monotonic() + 60
        status = rig.task_status()
        while time.monotonic() < deadline and (status.phase, status.holding) != ("idle", False):
            time.sleep(0.2)
            status = rig.task_status()
        assert (status.phase, status.holding) == ("idle", False), status
        phases = ["not taken: " + str(exc)]
    return phases


def test_planner_sigkill_mid_delivery_then_a_new_planner_recovers_and_hands_over(rig):
    w = rig.watcher
    planner = rig.start_planner("planner-1")
    person = rig.start_person("person-offering", OFFERING)
    rig.client.handover()
    rig.phases.wait_for("deliver", 0, 30, rig.trouble)
    object_q = next(s for s in list(w.states) if s.gripper is True).goal_q   # grasped there
    at_kill = wait_state(w, _delivering, 15, "the arm under way to the hand")
    planner.kill()

    # No goal lease: the daemon keeps the last goal, so the arm finishes that motion and
    # rests there, the safety filter still at work (fresh human data, a distance in
    # every state), and holds.
    rest = _wait_rest(w, at_kill.t, REST_BOUND_S)
    assert rest.goal_id == at_kill.goal_id and close_to(rest.q, rest.goal_q)
    assert rest.motion in (Motion.IDLE, Motion.MOVING) and rest.gripper is True
    assert all(s.body_distance is not None and s.human_age_s is not None
               for s in _window(w, at_kill.t, rest.t).states)
    held = wait_state(w, lambda s: s.t > rest.t + 1.0, 5, "a second later")
    _check_held(w, rest, held)

    # A new planner: its status answers and matches the robot; it puts the tool back.
    n_before = len(rig.phases.since(0))
    rig.start_planner("planner-2")
    status = rig.task_status()
    assert status.completed_cycles == 0
    assert status.phase in RECOVERY and status.holding == (status.phase == "return_tool")
    rig.phases.wait_for("idle", n_before, 40, rig.trouble)
    recovery = rig.phases.since(n_before)
    assert [c.phase for c in recovery] == RECOVERY, [(c.phase, c.reason) for c in recovery]
    assert recovery[-1].reason == "home: recovered after a planner restart"
    opened = next(s for s in list(w.states) if s.t > held.t and s.gripper is False)
    put_back = close_to(opened.q, object_q)      # judged at the end, once recorded
    status = rig.task_status()
    assert (status.phase, status.holding, status.busy) == ("idle", False, False)
    # home as the planner judges it (settled within 0.04 rad): with the person's hand held
    # out 8 cm from the arm there, the filter keeps easing the arm off the jittering hand
    # at a few hundredths of a rad/s, so it is settled, not necessarily still
    home = wait_state(w, _settled_at_home, 10, "the arm settled at home")
    fault = _window(w, at_kill.t, home.t)

    # A new handover, with a person who takes the tool and hands it back (full run).
    person.stop()
    cycle_start = w.last().t
    phases = _next_cycle(rig) if FULL else ["not run: the full run plays it"]
    report = rig.finish()

    cycle = _window(w, cycle_start, math.inf)
    entry = record_fault(
        "planner-sigkill-mid-delivery", "stopped_and_recovered", fault, FANUC_MARGIN_M,
        lost_state=int(not put_back), rest_after_kill_s=round(rest.t - at_kill.t, 3),
        kill_speed_rad_s=round(max(map(abs, at_kill.dq)), 3),
        recovery=[c.phase for c in recovery], alarms=[a["code"] for a in report["alarms"]],
        min_guarded_distance_m=fault.min_guarded_distance(),
        next_cycle=phases,
        next_cycle_breaches=cycle.breaches(FANUC_MARGIN_M),
        next_cycle_min_guarded_distance_m=cycle.min_guarded_distance())
    print(entry)
    assert put_back, f"the gripper opened at {opened.q}, away from the tool's place"
    assert limit_alarms(report) == [] and report["alarms"] == [], report["alarms"]
    assert entry["distance_breaches"] == 0, fault.min_guarded_distance()
