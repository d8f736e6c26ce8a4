"""Stream Motion faults under the daemon: UDP loss, duplicates, reordering and delay spikes
injected by the emulator in both directions while the arm moves past a person.

Real processes: ``handover sim-robot fanuc`` with its seeded fault options, ``handover
daemon`` with its rt process, a perception stand-in with a person 1.1 m in front of the
robot (the path between the goals runs a few centimetres outside the margin, so the
safety filter is at work), and this test as the client over Zenoh.

The bar for every fault: each motion completes, or the robot stops safely (FAULT, at
rest) on a network alarm and a new daemon brings it back; no limit alarm caused by our
commands; the published distance never below the margin; and the state the daemon reports
at the end is the position the controller actually holds.
"""

from __future__ import annotations

import numpy as np
import pytest

from reliability.faults_support import (FANUC_MARGIN_M, FULL, GOAL_A, GOAL_B, FaultRig,
                                        limit_alarms, record_fault, wait_state)
from reliability.rig import close_to
from handover.models.fanuc_coupling import urdf_to_fanuc
from handover.proto.messages import Motion

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

# name, emulator options. CI runs the two combined ones; HANDOVER_RELIABILITY=full each
# fault alone as well, with more motions.
CI_FAULTS = [
    ("loss5-dup-reorder", ("--drop", "0.05", "--duplicate", "0.05", "--reorder", "0.05",
                           "--seed", "5")),
    ("loss10-delay", ("--drop", "0.10", "--delay-prob", "0.02", "--delay-ms", "20",
                      "--seed", "10")),
]
FULL_FAULTS = [
    ("loss1", ("--drop", "0.01", "--seed", "1")),
    ("loss5", ("--drop", "0.05", "--seed", "2")),
    ("loss10", ("--drop", "0.10", "--seed", "3")),
    ("duplicate10", ("--duplicate", "0.10", "--seed", "4")),
    ("reorder10", ("--reorder", "0.10", "--seed", "6")),
    ("delay-spikes", ("--delay-prob", "0.05", "--delay-ms", "30", "--seed", "7")),
]
FAULTS = CI_FAULTS + (FULL_FAULTS if FULL else [])
MOTIONS = (GOAL_A, GOAL_B, GOAL_A) * (3 if FULL else 1)
# float32 degrees on the wire and the emulator's 6-decimal report
_POSITION_TOLERANCE_DEG = 1e-3


@pytest.mark.parametrize("name,options", FAULTS, ids=[f[0] for f in FAULTS])
def test_motion_past_a_person_survives_udp_faults(tmp_path, name, options):
    rig = FaultRig(tmp_path, *options)
    try:
        arrived, stopped_safely = 0, 0
        for goal in MOTIONS:
            try:
                rig.move_and_wait(goal)
                arrived += 1
            except AssertionError:
                stopped_safely += _stopped_then_recovered(rig, goal)
        final = wait_state(rig.watcher, lambda s: max(map(abs, s.dq)) < 1e-4, 10, "rest")
        watcher = rig.watcher
        report = rig.finish()
    finally:
        rig.close()
    injected = {k: report["faults_in"][k] + report["faults_out"][k]
                for k in report["faults_in"]}
    held_deg = np.rad2deg(urdf_to_fanuc(np.asarray(final.q)))
    held_matches = bool(np.allclose(held_deg, report["joints_deg"],
                                    atol=_POSITION_TOLERANCE_DEG))
    entry = record_fault(
        f"fanuc-udp-{name}", "completed" if stopped_safely == 0 else "stopped_safely",
        watcher, FANUC_MARGIN_M, count=sum(injected.values()), lost_state=int(not held_matches),
        injected=injected, motions=len(MOTIONS), arrived=arrived,
        stopped_safely=stopped_safely, alarms=[a["code"] for a in report["alarms"]],
        max_active_constraints=max(s.active_constraints for s in watcher.states),
        emulator_interpolated=report["counters"]["missed"],
        missed_replies=final.counters.missed_replies)
    print(entry)
    assert sum(injected.values()) > 0, "the emulator injected nothing"
    assert arrived + stopped_safely == len(MOTIONS)
    assert limit_alarms(report) == [], report["alarms"]
    assert entry["distance_breaches"] == 0, f"distance breach: {watcher.min_distance():.4f} m"
    assert held_matches, (held_deg, report["joints_deg"])


def _stopped_then_recovered(rig: FaultRig, goal) -> int:
    """A motion that did not arrive must have ended in a safe stop on a network alarm
    (the controller's underflow, never a limit alarm); a new daemon session then completes
    it. Returns 1, or raises AssertionError."""
    state = wait_state(rig.watcher, lambda s: s.motion is Motion.FAULT
                       and max(map(abs, s.dq)) < 1e-3, 5, "a safe stop")
    assert state.motion is Motion.FAULT
    rig.daemon.terminate()
    rig.restart_daemon()
    assert close_to(rig.move_and_wait(goal).q, goal)
    return 1
