"""Skeleton frames and the 10-frame std (the paper's perception uncertainty)."""

import math

import numpy as np
import pytest

from handover.errors import ValidationError
from handover.task.skeleton import SkeletonFrame, StdTracker, keypoint_names, wrist_name


def _frame(pos, conf=None, valid=None, t=0.0, i=0, layout="body_25"):
    k = len(keypoint_names(layout))
    pos = np.broadcast_to(np.asarray(pos, float), (k, 3))
    conf = np.full(k, 0.9) if conf is None else conf
    valid = np.ones(k, bool) if valid is None else valid
    return SkeletonFrame(layout, pos, conf, valid, t, i, "test")


def test_std_over_the_last_ten_frames_matches_numpy():
    rng = np.random.default_rng(0)
    tracker = StdTracker("body_25")
    samples = rng.normal(0.0, 0.02, (25, 3)) + [1.0, 0.2, 0.3]
    for i, s in enumerate(samples):
        out = tracker.update(_frame(s, t=i / 30, i=i))
    expected = np.std(samples[-10:], axis=0, ddof=1)
    np.testing.assert_allclose(out.std[4], expected, rtol=1e-12)


def test_low_confidence_and_missing_samples_are_left_out():
    tracker = StdTracker("body_25", min_confidence=0.3)
    k = len(keypoint_names("body_25"))
    for i in range(10):
        conf = np.full(k, 0.9)
        pos = np.full((k, 3), 1.0 + 0.001 * i)
        if i % 3 == 0:              # false detection far away with a low confidence
            conf[4] = 0.1
            pos[4] = [5.0, 5.0, 5.0]
        out = tracker.update(SkeletonFrame("body_25", pos, conf, np.ones(k, bool), i, i, "t"))
    kept = [1.0 + 0.001 * i for i in range(10) if i % 3 != 0]
    assert out.std[4, 0] == pytest.approx(np.std(kept, ddof=1))


def test_std_is_unknown_until_enough_samples():
    tracker = StdTracker("kinect_v2", min_samples=3)
    first = tracker.update(_frame([1, 0, 0], layout="kinect_v2"))
    second = tracker.update(_frame([1, 0, 0], layout="kinect_v2", i=1))
    third = tracker.update(_frame([1, 0, 0], layout="kinect_v2", i=2))
    assert np.isnan(first.std).all() and np.isnan(second.std).all()
    assert np.all(third.std == 0.0)


def test_invalid_keypoints_have_nan_positions_and_json_null():
    k = len(keypoint_names("body_25"))
    valid = np.ones(k, bool)
    valid[4] = False
    f = _frame([1.0, 2.0, 3.0], valid=valid)
    assert f.position("RWrist") is None
    assert np.isnan(f.positions[4]).all()
    record = f.to_json_dict()
    assert record["keypoints"]["RWrist"] is None
    assert record["keypoints"]["Neck"] == [1.0, 2.0, 3.0]


def test_bad_input_is_rejected_with_the_field_named():
    with pytest.raises(ValidationError, match="unknown keypoint layout"):
        _frame([0, 0, 0], layout="nope")
    k = len(keypoint_names("body_25"))
    with pytest.raises(ValidationError, match="confidence"):
        _frame([0, 0, 0], conf=np.full(k, 1.5))
    with pytest.raises(ValidationError, match="capture_time"):
        _frame([0, 0, 0], t=math.inf)
    with pytest.raises(ValidationError, match="not in layout"):
        SkeletonFrame.from_keypoints("body_25", {"WristRight": [0, 0, 0]}, capture_time=0.0,
                                     frame_id=0, source="t")
    with pytest.raises(ValidationError, match="differs"):
        StdTracker("kinect_v2").update(_frame([0, 0, 0]))


def test_wrist_names_per_layout():
    assert wrist_name("kinect_v2") == "WristRight"
    assert wrist_name("body_25", "left") == "LWrist"
    assert wrist_name("mediapipe_33") == "right_wrist"
    with pytest.raises(ValidationError):
        wrist_name("body_25", "middle")
