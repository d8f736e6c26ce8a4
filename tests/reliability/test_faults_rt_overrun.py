"""Compute spikes inside the rt loop (``HANDOVER_RT_INJECT_STALL``, rt_loop/stall.py).

- Short spikes (4 ms, every 0.25 s, so a status packet now and then waits for its answer
  past its own tick): every motion between two goals past the person arrives, the loop
  counts the overruns, no alarm, no state inside the margin.
- One spike far longer than the controller buffers (120 ms, 15 statuses unanswered): the
  controller stops on its buffer underflow (MOTN-603), the daemon reports the FAULT, the
  arm is at rest where the emulated controller holds it, and no limit alarm is ever
  raised by a command of ours.
"""

from __future__ import annotations

import numpy as np
import pytest

from reliability.faults_support import (FANUC_MARGIN_M, FULL, GOAL_A, GOAL_B, FaultRig,
                                        limit_alarms, record_fault, wait_state)
from handover.models.fanuc_coupling import urdf_to_fanuc
from handover.proto.messages import EventKind, Motion
from handover.rt_loop.stall import ENV, stall_from_env

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]


def test_the_injection_is_read_checked_and_bounded():
    assert stall_from_env({}) is None
    stall = stall_from_env({ENV: "250:4:2"})
    assert (stall.every_ticks, stall.stall_s, stall.remaining) == (250, 0.004, 2)
    for tick in range(1, 1001):
        stall.after_tick(tick)
    assert stall.injected == 2 and stall.remaining == 0
    for bad in ("4", "0:4", "250:0", "250:4:0", "x:y"):
        with pytest.raises(Exception, match=ENV):
            stall_from_env({ENV: bad})


def test_short_compute_spikes_are_overruns_the_motion_survives(tmp_path, monkeypatch):
    monkeypatch.setenv(ENV, "250:4")
    rig = FaultRig(tmp_path)
    try:
        motions = 4 if FULL else 2
        for k in range(motions):
            rig.move_and_wait(GOAL_B if k % 2 == 0 else GOAL_A, timeout_s=20)
        last = rig.watcher.last()
        report = rig.finish()
    finally:
        rig.close()
    assert last.counters.overruns > 0                      # the spikes were there
    assert EventKind.FAULT not in rig.watcher.kinds()
    assert report["alarms"] == []
    assert rig.watcher.breaches(FANUC_MARGIN_M) == 0
    record_fault("rt_overrun/4ms_every_250", "completed", rig.watcher, FANUC_MARGIN_M,
                 count=int(last.counters.overruns), motions=motions)


def test_a_spike_longer_than_the_controller_buffers_ends_in_a_fault_at_rest(tmp_path,
                                                                            monkeypatch):
    monkeypatch.setenv(ENV, "1500:120:1")                   # 1.5 s in, once
    rig = FaultRig(tmp_path)
    try:
        rig.client.move(GOAL_B, speed_scale=1.0)
        fault = wait_state(rig.watcher, lambda s: s.motion is Motion.FAULT, 20,
                           "the fault after the long spike")
        rest = wait_state(rig.watcher, lambda s: s.motion is Motion.FAULT
                          and max(map(abs, s.dq)) < 1e-6, 5, "the arm at rest in FAULT")
        report = rig.emulator.finish()
    finally:
        rig.close()
    assert [a["code"] for a in report["alarms"]] == ["MOTN-603"]   # buffer underflow only
    assert limit_alarms(report) == []
    assert EventKind.FAULT in rig.watcher.kinds()
    assert rig.watcher.breaches(FANUC_MARGIN_M) == 0
    # at rest where the controller holds it (its report's position, degrees)
    held_deg = np.rad2deg(urdf_to_fanuc(np.asarray(rest.q)))
    assert np.allclose(held_deg, report["joints_deg"], atol=1e-3), (held_deg, report["joints_deg"])
    record_fault("rt_overrun/120ms_once", "fault_at_rest", rig.watcher, FANUC_MARGIN_M,
                 count=1, fault_state_q=list(fault.q))
