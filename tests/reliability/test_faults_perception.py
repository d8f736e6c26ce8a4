"""Perception faults on the daemon's human input, with the FANUC arm moving past a person.

- dropout (no frames at all) -> protective stop, the arm brakes to rest; frames again ->
  the motion resumes and completes;
- frozen frames (the same frame, same capture time, sent on and on) count as stale: the
  daemon refuses them once older than the staleness bound, and the arm stops the same way;
- a skeleton jittering while the arm passes beside the person: every keypoint moved back and
  forth ten times a second by 6 cm (a tracker's jitter, 1.8 m/s between two frames: a
  person can move so). No filter can act before a measurement: a jump toward the arm can
  land the person inside the margin at once (counted as a breach in the report). The bar
  is what the filter does next: from ``REACT_STATES`` states after the landing on, the arm
  only moves away until it is outside the margin again or the person jumps back; before
  that it comes no closer past the landing than its own closing speed carries it in those
  states (plus ``TURN_M``); and it never touches the person. How long the way out takes is
  the arm's: a jump deeper inside needs longer under the same jerk bounds, so the length of
  a run is reported, not bounded. Measured on this rig: before the filter stopped
  crediting the person's phantom retreat, 5 of 14 jitter runs had the arm run on into the
  margin after a landing (at up to 0.5 m/s, once into contact); with the current filter,
  none of 6 runs on a quiet machine landed inside it (at load average 5, with the
  controller faulting on late commands, one came to 4 mm);
- a skeleton teleporting: every keypoint 0.3 m back and forth ten times a second (9 m/s
  between two frames: no person moves so, a tracker switching people does). The daemon's
  track gate (daemon/track_gate.py) refuses those frames, the human data ages and the arm
  comes to a protective stop on the last person it believed, with no state inside the
  margin; once the track is continuous again (the person clear of the path) the same
  goal resumes to its end. Before
  the gate, the same jumps in a 9-goal run put 55 states inside the margin, down to
  -0.054 m. The feed makes the jumps itself, counted in frames: when the test thread
  made them, a pause of that thread under load (in a CI run; reproduced with 0.35 s
  before asking the status) left the skeleton still for longer than the gate's settle
  time, the gate rightly trusted it again and the arm moved on.

For dropout and frozen frames the bar is the staleness rule itself, read from the states
the daemon published: the arm is never MOVING on human data older than ``human_max_age_s``.
"""

from __future__ import annotations

import time

import pytest

from reliability.faults_support import (FANUC_MARGIN_M, FULL, GOAL_A, GOAL_B, NEAR_PELVIS,
                                        FaultRig, limit_alarms, record_fault, wait_state)
from handover.proto.messages import EventKind, Motion

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

HUMAN_MAX_AGE_S = 0.2            # [rt] human_max_age_s of the shipped FANUC profile
# Pelvis positions the skeleton jumps between. At 1.05 m the B -> A path under the
# safety filter runs just outside the margin (0.055 m, measured); at 1.35 m the arm moves
# freely, so a jump back to 1.05 m can land the person inside the margin at once.
REACT_STATES = 3    # 24 ms: the frame's way to the rt loop and the next 8 ms control step
TURN_M = 0.002      # beyond the arm's own closing over those states
# A state's distance is to the person as the rt loop extrapolates it between frames, so
# it also falls when the estimate moves the person toward a retreating arm: 0.2 mm in one
# 8 ms state with the frames late under the full suite's load. A decrease up to 0.5 mm
# (6 cm/s for one state) is that drift; more is the arm approaching.
CREEP_M = 5e-4
JITTER = ((1.12, 0.0, 0.1), (1.18, 0.0, 0.1))
TELEPORT = ((1.05, 0.0, 0.1), (1.35, 0.0, 0.1))
TELEPORT_S = 2.0    # of jumps, while the arm is on its way


def _moving(state) -> bool:
    return state.motion is Motion.MOVING and max(map(abs, state.dq)) > 0.05


def _at_rest(state) -> bool:
    return max(map(abs, state.dq)) < 1e-3


def _moving_on_stale_data(states) -> int:
    """States in which the arm was tracking with human data older than the bound."""
    return sum(1 for s in states if s.motion is Motion.MOVING
               and (s.human_age_s is None or s.human_age_s > HUMAN_MAX_AGE_S))


@pytest.fixture
def rig(tmp_path):
    r = FaultRig(tmp_path, pelvis=NEAR_PELVIS)
    yield r
    r.close()


def _stale_input_stops_then_resumes(rig: FaultRig, name: str, break_input) -> dict:
    """Break the human input mid-motion: protective stop to rest, then fresh frames resume
    the same goal to the end. Returns the figures."""
    rig.move_and_wait(GOAL_A)
    w = rig.watcher
    first = len(w.states)
    goal_id = rig.client.move(GOAL_B, speed_scale=1.0).goal_id
    wait_state(w, lambda s: s.goal_id == goal_id and _moving(s), 5, "motion under way")
    break_input()
    stopped = wait_state(w, lambda s: s.motion is Motion.PROTECTIVE_STOP and _at_rest(s), 5,
                         "protective stop at rest")
    time.sleep(0.3)                       # held, not creeping
    held = rig.client.status().state
    assert held.motion is Motion.PROTECTIVE_STOP
    assert max(abs(a - b) for a, b in zip(held.q, stopped.q)) < 1e-3
    rig.person.live()
    arrived = rig.move_and_wait(GOAL_B) if held.goal_id != goal_id else wait_state(
        w, lambda s: s.goal_id == goal_id and max(abs(a - b) for a, b in zip(s.q, GOAL_B))
        < 0.02, 15, "arrival after resume")
    states = w.states[first:]
    stale_moving = _moving_on_stale_data(states)
    entry = record_fault(f"perception-{name}", "stopped_and_resumed", w, FANUC_MARGIN_M,
                         lost_state=int(arrived.goal_id != goal_id),
                         stale_moving_states=stale_moving,
                         max_age_while_moving_s=max(s.human_age_s or 0.0 for s in states
                                                    if s.motion is Motion.MOVING),
                         stop_age_s=stopped.human_age_s)
    print(entry)
    assert stale_moving == 0, "the arm tracked on stale human data"
    assert entry["distance_breaches"] == 0
    assert arrived.goal_id == goal_id
    return entry


def test_dropout_stops_the_arm_and_frames_again_resume_it(rig):
    _stale_input_stops_then_resumes(rig, "dropout", rig.person.dropout)
    kinds = rig.watcher.kinds()
    stop = kinds.index(EventKind.PROTECTIVE_STOP, 1)   # the first one is the start-up's
    assert EventKind.RESUMED in kinds[stop:]
    report = rig.finish()
    assert report["alarms"] == [], report["alarms"]


def test_frozen_frames_count_as_stale(rig):
    rejected_before = rig.client.status().state.counters.human_frames_rejected
    _stale_input_stops_then_resumes(rig, "frozen-frames", rig.person.freeze)
    counters = rig.client.status().state.counters
    assert counters.human_frames_rejected > rejected_before
    report = rig.finish()
    assert report["alarms"] == [], report["alarms"]


def test_a_jittering_skeleton_never_brings_the_person_inside_the_margin(tmp_path):
    close, away = JITTER
    rig = FaultRig(tmp_path, pelvis=close)
    try:
        entry, report = _jumping(rig, "jitter", close, away)
    finally:
        rig.close()
    assert entry["count"] > 10 and entry["moving_states"], "no jump while the arm moved"
    assert entry["approach_past_reaction_m"] <= TURN_M, entry
    assert entry["closing_after_reaction_m"] <= CREEP_M, entry
    assert entry["min_distance_m"] > 0.0, f"contact: {entry['min_distance_m']:.4f} m"
    assert limit_alarms(report) == [], report["alarms"]


def _turned_around(runs: list[tuple[float, list[float]]]) -> tuple[float, float]:
    """How the filter answered the breach ``runs`` (``Watcher.breach_runs``): the furthest
    the arm came past a jump's landing beyond its own closing over ``REACT_STATES``, and
    the largest state-to-state approach once they had passed (both 0 when the arm only
    moved away)."""
    approach = max((run[0] - min(run) - REACT_STATES * closing for closing, run in runs),
                   default=0.0)
    closing = max((a - b for _, run in runs for a, b in zip(run[REACT_STATES:],
                                                             run[REACT_STATES + 1:])),
                  default=0.0)
    return max(approach, 0.0), max(closing, 0.0)


def _jumping(rig: FaultRig, name: str, close, away) -> tuple[dict, dict]:
    """Goals A, B, A with the skeleton jumping every 100 ms; (recorded entry, report)."""
    arrived = 0
    w = rig.watcher
    motions = (GOAL_A, GOAL_B, GOAL_A) * (3 if FULL else 1)
    rig.person.alternate(close, away)
    for goal in motions:
        goal_id = rig.client.move(goal, speed_scale=1.0).goal_id
        # 8 s: an unhindered motion takes 2-3 s; one the jittering person blocks ends
        # there, counted as not arrived (the bar is the distance, not the arrival)
        deadline = time.monotonic() + 8
        while time.monotonic() < deadline:
            last = w.last()
            if last.goal_id == goal_id and max(abs(a - b) for a, b in zip(last.q, goal)) < 0.02:
                arrived += 1
                break
            time.sleep(0.05)
    rig.person.teleport(close)
    jumps = rig.person.jumps
    report = rig.finish()
    moving = [s for s in w.states if _moving(s)]
    approach, closing = _turned_around(w.breach_runs(FANUC_MARGIN_M))
    entry = record_fault(f"perception-skeleton-{name}",
                         "completed" if arrived == len(motions) else "stopped_safely",
                         w, FANUC_MARGIN_M, count=jumps, arrived=arrived,
                         moving_states=len(moving),
                         longest_breach_states=w.longest_breach(FANUC_MARGIN_M),
                         approach_past_reaction_m=approach, closing_after_reaction_m=closing,
                         protective_stops=w.count(EventKind.PROTECTIVE_STOP),
                         max_active_constraints=max(s.active_constraints for s in w.states),
                         alarms=[a["code"] for a in report["alarms"]])
    print(entry)
    return entry, report


def test_a_teleporting_skeleton_is_refused_and_the_arm_stops_until_the_track_holds(tmp_path):
    close, away = TELEPORT
    rig = FaultRig(tmp_path, pelvis=close)
    try:
        rig.move_and_wait(GOAL_A)
        w, first = rig.watcher, len(rig.watcher.states)
        rejected_before = rig.client.status().state.counters.human_frames_rejected
        goal_id = rig.client.move(GOAL_B, speed_scale=1.0).goal_id
        wait_state(w, lambda s: s.goal_id == goal_id and _moving(s), 5, "motion under way")
        rig.person.alternate(close, away)
        time.sleep(TELEPORT_S)
        held = rig.client.status().state         # asked while the skeleton still jumps
        # continuous again, clear of the path: where it was believed (1.05 m) the filter
        # may hold the arm at the margin short of the goal, creeping (a full run: 15 s at
        # 0.0501 m, 1 mrad/s), which is the filter's business, not the gate's
        rig.person.teleport(away)
        jumps = rig.person.jumps
        arrived = wait_state(w, lambda s: s.goal_id == goal_id and max(
            abs(a - b) for a, b in zip(s.q, GOAL_B)) < 0.02, 15, "arrival after the track held")
        rejected = rig.client.status().state.counters.human_frames_rejected - rejected_before
        states = w.states[first:]
        entry = record_fault("perception-skeleton-teleport", "stopped_and_resumed", w,
                             FANUC_MARGIN_M, count=jumps, frames_refused=rejected,
                             stale_moving_states=_moving_on_stale_data(states),
                             protective_stops=w.count(EventKind.PROTECTIVE_STOP),
                             lost_state=int(arrived.goal_id != goal_id))
        print(entry)
        report = rig.finish()
    finally:
        rig.close()
    assert held.motion is Motion.PROTECTIVE_STOP and _at_rest(held), held
    assert rejected >= 0.8 * 30 * TELEPORT_S, f"{rejected} frames refused in {TELEPORT_S} s"
    assert entry["stale_moving_states"] == 0, "the arm tracked on stale human data"
    assert entry["distance_breaches"] == 0, entry
    assert report["alarms"] == [], report["alarms"]
