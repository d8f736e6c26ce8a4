"""The daemon's per-keypoint hold: a missed keypoint stays at its last detection for at most
``hold_s``, every part built from it grown by how far the body can have moved since."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handover.daemon.human_hold import KeypointHold
from handover.models import human_from_keypoints, load_robot, robot_human_distance
from handover.models.human import LAYOUTS, PART_NAMES, default_radii
from handover.task.perception import to_message
from handover.task.planner import default_home
from handover.task.scenario import load_scenario
from handover.task.sim_human import SimulatedPerson
from handover.task.skeleton import StdTracker

ROOT = Path(__file__).resolve().parents[1]
HANDOVER = ROOT / "deploy/scenarios/fanuc_tool_handover.toml"      # Kinect, bright
DARK_REALSENSE = ROOT / "tests/scenarios/dark_realsense_kinova.toml"  # body_25, dark
SPEED = 2.0
HOLD_S = 0.3
GATE = 0.3
DT = 1.0 / 30.0
RADII = default_radii()
KINECT = "kinect_v2"
ELBOW = LAYOUTS[KINECT].index("ElbowLeft")


def _body(scenario: Path, t: float = 3.0) -> np.ndarray:
    person = SimulatedPerson(load_scenario(scenario), seed=1)
    points, visible = person.truth(t)
    assert visible
    return points


def _kinect_body() -> tuple[np.ndarray, np.ndarray]:
    """The handover scenario's person seen whole by the Kinect: keypoints, confidences."""
    full = _body(HANDOVER)
    return full, np.full(len(full), 0.9)


def _hold() -> KeypointHold:
    return KeypointHold(HOLD_S, SPEED, GATE)


def _capsules(hold: KeypointHold, layout, points, conf, t):
    return hold.capsules(hold.fill(layout, points, conf, t, t))


def _today(layout, points, conf):
    """The capsules the daemon built before the hold."""
    return human_from_keypoints(layout, [(*p, c) for p, c in zip(points, conf)],
                                missing="inflate", min_confidence=GATE)


def _dropped(points, conf, *indices):
    points, conf = points.copy(), conf.copy()
    points[list(indices)] = np.nan
    conf[list(indices)] = 0.0
    return points, conf


def _by_name(capsules):
    return {n: (s, float(r)) for n, s, r in zip(capsules.names, capsules.segments,
                                                 capsules.radii)}


def _distance_to_segment(x, a, b) -> float:
    ab = b - a
    s = 0.0 if not ab.any() else float(np.clip(np.dot(x - a, ab) / np.dot(ab, ab), 0.0, 1.0))
    return float(np.linalg.norm(x - (a + s * ab)))


def _contains(outer, inner) -> bool:
    """Capsule ``outer`` (segment, radius) contains ``inner``: the distance to a segment is
    convex, so checking the inner segment's two ends suffices."""
    (q, rq), (p, rp) = outer, inner
    return all(_distance_to_segment(end, q[0], q[1]) + rp <= rq + 1e-9 for end in p)


def test_a_keypoint_dropped_right_after_a_full_frame_is_held_and_its_parts_grown():
    layout, elbow = KINECT, ELBOW
    full, conf = _kinect_body()
    hold = _hold()
    first = _by_name(_capsules(hold, layout, full, conf, 10.0))
    rng = np.random.default_rng(4)
    step = rng.normal(size=full.shape)                  # everyone moves at the limit speed
    moved = full + SPEED * DT * step / np.linalg.norm(step, axis=1, keepdims=True)
    points, c = _dropped(moved, conf, elbow)
    today = _today(layout, points, c)
    assert "upper_arm_left+forearm_left" in today.names  # the defect: one sphere for the arm
    held = _by_name(_capsules(hold, layout, points, c, 10.0 + DT))
    assert set(held) == set(first) == set(PART_NAMES)   # no sphere: the same twelve parts
    for part, (seg, r) in held.items():
        seg0, r0 = first[part]
        touches = part in ("upper_arm_left", "forearm_left")
        assert r == pytest.approx(RADII[part] + (SPEED * DT if touches else 0.0))
        # within human_speed x age of the full frame's capsule ...
        assert np.linalg.norm(seg - seg0, axis=1).max() <= SPEED * DT + 1e-9
        assert r - r0 <= SPEED * DT + 1e-9
        if touches:    # ... never smaller than the true one at the last detection ...
            assert _contains((seg, r), (seg0, r0))
    now = _by_name(_today(layout, moved, conf))
    for part, capsule in held.items():                  # ... and holding the true one now
        assert _contains(capsule, now[part])


def test_the_growth_follows_the_age_and_ends_after_hold_s():
    layout, elbow = KINECT, ELBOW
    full, conf = _kinect_body()
    points, c = _dropped(full, conf, elbow)
    hold = _hold()
    _capsules(hold, layout, full, conf, 0.0)
    for k in range(1, 12):
        t = k * DT
        capsules = _capsules(hold, layout, points, c, t)
        if t <= HOLD_S:
            r = _by_name(capsules)["forearm_left"][1]
            assert r == pytest.approx(RADII["forearm_left"] + SPEED * t)
        else:   # missing as without the hold: the inflated sphere of today
            today = _today(layout, points, c)
            assert capsules.names == today.names and "forearm_left" not in capsules.names
            np.testing.assert_allclose(capsules.radii, today.radii)
            np.testing.assert_allclose(capsules.segments, today.segments)


def test_a_keypoint_below_the_confidence_gate_is_held_like_a_missing_one():
    layout, wrist = KINECT, LAYOUTS[KINECT].index("WristRight")
    full, conf = _kinect_body()
    hold = _hold()
    _capsules(hold, layout, full, conf, 0.0)
    doubtful = full.copy()
    doubtful[wrist] += (0.0, 0.3, 0.0)                   # a false detection, low confidence
    low = conf.copy()
    low[wrist] = GATE
    held = hold.fill(layout, doubtful, low, DT, DT)
    assert held.filled.tolist() == [i == wrist for i in range(len(full))]
    np.testing.assert_array_equal(held.points[wrist], full[wrist])
    grown = {n for n, r in zip(hold.capsules(held).names, hold.capsules(held).radii)
             if r > RADII[n]}
    assert grown == {"forearm_right", "hand_right"}


def test_nothing_is_held_across_streams_or_before_the_first_detection():
    layout = KINECT
    full, conf = _kinect_body()
    none = np.zeros(len(full))
    blank = np.full_like(full, np.nan)
    hold = _hold()
    first = hold.fill(layout, blank, none, 5.0, 5.0)    # warm-up frame: std not known yet
    assert not first.anything_known and not first.filled.any()
    hold.fill(layout, full, conf, 5.1, 5.1)
    assert hold.fill(layout, blank, none, 5.2, 5.2).filled.all()
    # an earlier capture time: perception restarted (or another host): a new stream
    restarted = hold.fill(layout, blank, none, 5.15, 5.2)
    assert not restarted.anything_known
    hold.fill(layout, full, conf, 6.0, 6.0, source="camera A")
    assert hold.fill(layout, blank, none, 6.1, 6.1, source="camera A").filled.all()
    assert not hold.fill(layout, blank, none, 6.1, 6.1, source="camera B").anything_known


def test_a_late_delivery_cannot_make_a_held_keypoint_younger():
    layout, elbow = KINECT, ELBOW
    full, conf = _kinect_body()
    points, c = _dropped(full, conf, elbow)
    hold = _hold()
    hold.fill(layout, full, conf, 100.0, 7.0)            # sender's clock, ours
    later_on_ours = hold.fill(layout, points, c, 100.0 + DT, 7.0 + 0.1)
    assert later_on_ours.age_s[elbow] == pytest.approx(0.1)
    hold = _hold()
    hold.fill(layout, full, conf, 100.0, 7.0)
    later_on_theirs = hold.fill(layout, points, c, 100.0 + 0.1, 7.0 + DT)
    assert later_on_theirs.age_s[elbow] == pytest.approx(0.1)


@settings(max_examples=60, deadline=None)
@given(layout_case=st.sampled_from([("kinect_v2", HANDOVER), ("body_25", DARK_REALSENSE)]),
       seed=st.integers(0, 2**32 - 1), frames=st.integers(2, round(HOLD_S / DT)),
       drop_rate=st.floats(0.05, 0.6))
def test_held_capsules_contain_the_true_body_whenever_it_moves_within_human_speed(
        layout_case, seed, frames, drop_rate):
    """Every keypoint moves up to SPEED x DT a frame in any direction, keypoints drop at
    random; each part the hold builds as a capsule contains the true part (the capsule of
    the true keypoints), the extrapolated hand of body_25 included. Within the hold
    (HOLD_S): past it a keypoint is no longer held, and a Kinect hand then ends at the
    next source (HandLeft for a lost HandTipLeft), which this test's keypoints, moving
    independently, may have carried anywhere (hypothesis found a tip 0.13 m from its
    palm after 10 frames lost)."""
    layout, scenario = layout_case
    rng = np.random.default_rng(seed)
    truth = _body(scenario)
    conf = np.full(len(truth), 0.9)
    hold = _hold()
    _capsules(hold, layout, truth, conf, 0.0)
    for k in range(1, frames):
        step = rng.normal(size=truth.shape)
        step *= rng.uniform(0, SPEED * DT, (len(truth), 1)) / np.linalg.norm(step, axis=1,
                                                                           keepdims=True)
        truth = truth + step
        drop = np.flatnonzero(rng.random(len(truth)) < drop_rate)
        points, c = _dropped(truth, conf, *drop)
        held = _by_name(_capsules(hold, layout, points, c, k * DT))
        true = _by_name(_today(layout, truth, conf))
        for part in set(held) & set(PART_NAMES):
            assert _contains(held[part], true[part]), (part, k)


def _distances(scenario: Path, seconds: float):
    """Per frame of the simulated person seen through ``scenario``'s sensor: the robot-at-
    home distance to the truth, to the capsules of today (inflate) and to the held ones."""
    sc = load_scenario(scenario)
    person = SimulatedPerson(sc, seed=1)
    robot = load_robot(sc.robot)
    data = robot.make_data()
    data.update(default_home(sc.robot))
    tracker, hold = StdTracker(sc.layout), _hold()

    def distance(capsules):
        if capsules.absent or not len(capsules):
            return math.nan
        return robot_human_distance(data, capsules, k=1).min_distance

    out = []
    for i, frame in enumerate(person.frames(end_s=seconds)):
        m = to_message(tracker.update(frame), seq=i, t_capture=frame.capture_time,
                       t_sent=frame.capture_time)
        points, conf = np.asarray(m.keypoints), np.asarray(m.confidence)
        truth, _ = person.truth(frame.capture_time)
        out.append((distance(human_from_keypoints(sc.layout, [(*p, 1.0) for p in truth])),
                    distance(_today(sc.layout, points, conf)),
                    distance(_capsules(hold, sc.layout, points, conf, frame.capture_time))))
    return np.array(out)


def test_the_handover_scenario_worst_distance_is_the_true_one_not_a_dropout():
    """/tmp/neg.py's scenario: the Kinect's rare dropouts made the robot at home read
    about -0.3 m; held, the worst distance is the true one within the sensor's noise."""
    true, today, held = _distances(HANDOVER, 20.0).T
    seen = ~np.isnan(held)
    assert seen.sum() >= len(held) - 2       # only the warm-up frames have nothing to hold
    assert np.nanmin(today) < np.min(true) - 0.3          # the defect, reproduced
    assert abs(np.nanmin(held) - np.min(true[seen])) < 0.02
    assert np.max(np.abs(held[seen] - true[seen])) < 0.03
