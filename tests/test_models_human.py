"""Human capsules from every keypoint layout; missing keypoints; radii; human files."""

import json

import numpy as np
import pytest

from handover.errors import ValidationError
from handover.models import (LAYOUTS, PART_NAMES, HumanCapsules, default_radii, human_from_keypoints,
                             load_human_file)
from handover.models.robot import DATA_DIR

SAMPLE = json.loads((DATA_DIR / "sample_human_kinect_v2.json").read_text())["keypoints"]
K = {k: np.array(v) for k, v in SAMPLE.items()}

# The sample person in each layout's names (same body, so the same capsules).
_SIDES = {"Left": ("L", "left"), "Right": ("R", "right")}


def _layout_keypoints(layout: str) -> dict:
    out = {}
    for side, (op, lower) in _SIDES.items():
        for joint in ("Shoulder", "Elbow", "Wrist", "Hip", "Knee", "Ankle"):
            p = K[f"{joint}{side}"].tolist()
            if layout in ("body_25", "coco_18"):
                out[f"{op}{joint}"] = p
            else:
                out[f"{lower}_{joint.lower()}"] = p
    if layout in ("body_25", "coco_18"):
        out["Nose"], out["Neck"] = K["Head"].tolist(), K["Neck"].tolist()
        if layout == "body_25":
            out["MidHip"] = K["SpineBase"].tolist()
    else:
        out["nose"] = K["Head"].tolist()
    return out


def test_every_layout_lists_its_keypoints_in_order():
    assert {n: len(v) for n, v in LAYOUTS.items()} == \
        {"kinect_v2": 25, "body_25": 25, "coco_18": 18, "coco_17": 17, "mediapipe_33": 33}
    assert LAYOUTS["kinect_v2"][10] == "WristRight" and LAYOUTS["body_25"][4] == "RWrist"
    assert LAYOUTS["coco_17"][10] == "right_wrist" and LAYOUTS["mediapipe_33"][16] == "right_wrist"


def test_kinect_builds_all_twelve_parts_with_the_default_radii():
    h = human_from_keypoints("kinect_v2", SAMPLE)
    assert h.names == PART_NAMES and h.absent == ()
    radii = default_radii()
    assert radii["torso"] == 0.22 and radii["hand_left"] == 0.08 and radii["head"] == 0.12
    assert np.allclose(h.radii, [radii[n] for n in PART_NAMES])
    seg = dict(zip(h.names, h.segments))
    assert np.allclose(seg["torso"], [K["Neck"], K["SpineBase"]])
    assert np.allclose(seg["hand_right"], [K["WristRight"], K["HandTipRight"]])   # wrist -> hand tip
    assert np.allclose(seg["shin_left"], [K["KneeLeft"], K["AnkleLeft"]])


@pytest.mark.parametrize("layout", ["body_25", "coco_18", "coco_17", "mediapipe_33"])
def test_other_layouts_give_the_same_body_and_extrapolate_the_hands(layout):
    h = human_from_keypoints(layout, _layout_keypoints(layout))
    assert h.names == PART_NAMES
    seg = dict(zip(h.names, h.segments))
    ref = dict(zip(PART_NAMES, human_from_keypoints("kinect_v2", SAMPLE).segments))
    for part in ("upper_arm_left", "forearm_right", "thigh_right", "shin_left"):
        assert np.allclose(seg[part], ref[part]), part
    assert np.allclose(seg["head"][1], K["Head"])             # the nose keypoint here
    forearm = K["WristRight"] - K["ElbowRight"]
    assert np.allclose(seg["hand_right"][1], K["WristRight"] + 0.10 * forearm / np.linalg.norm(forearm))
    pelvis = 0.5 * (K["HipLeft"] + K["HipRight"]) if layout != "body_25" else K["SpineBase"]
    assert np.allclose(seg["torso"][1], pelvis)
    if layout in ("coco_17", "mediapipe_33"):                  # no neck keypoint: mid-shoulders
        assert np.allclose(seg["torso"][0], 0.5 * (K["ShoulderLeft"] + K["ShoulderRight"]))


def test_a_sequence_in_layout_order_equals_the_mapping_and_names_ignore_case():
    names = LAYOUTS["kinect_v2"]
    rows = [SAMPLE[n] for n in names]
    a = human_from_keypoints("kinect_v2", SAMPLE)
    b = human_from_keypoints("kinect_v2", rows)
    c = human_from_keypoints("kinect_v2", {k.upper(): v for k, v in SAMPLE.items()})
    assert np.array_equal(a.segments, b.segments) and np.array_equal(a.segments, c.segments)


@pytest.mark.parametrize("missing_value", [None, [0.0, 0.0, 0.0], [float("nan"), 1.0, 1.0],
                                           [1.0, 1.0, 1.0, 0.0]])
def test_missing_keypoints_drop_their_parts_and_never_sit_at_the_origin(missing_value):
    kp = dict(SAMPLE)
    kp["ElbowRight"] = missing_value
    h = human_from_keypoints("kinect_v2", kp)
    assert set(h.absent) == {"upper_arm_right", "forearm_right"}
    assert "hand_right" in h.names                           # wrist -> hand tip still known
    assert np.linalg.norm(h.segments, axis=2).min() > 0.1     # nothing at (or near) the origin


def test_absent_keys_drop_parts_too_and_the_hand_falls_back():
    kp = {k: v for k, v in SAMPLE.items() if k not in ("HandTipLeft", "HandLeft")}
    seg = dict(zip(*(lambda h: (h.names, h.segments))(human_from_keypoints("kinect_v2", kp))))
    forearm = K["WristLeft"] - K["ElbowLeft"]
    assert np.allclose(seg["hand_left"][1], K["WristLeft"] + 0.10 * forearm / np.linalg.norm(forearm))
    kp.pop("ElbowLeft")
    h = human_from_keypoints("kinect_v2", kp)
    assert {"upper_arm_left", "forearm_left", "hand_left"} <= set(h.absent)


def _inside(sphere_centre, sphere_radius, seg, radius):
    pts = seg[0] + np.linspace(0, 1, 50)[:, None] * (seg[1] - seg[0])
    return (np.linalg.norm(pts - sphere_centre, axis=1) + radius <= sphere_radius + 1e-9).all()


def test_inflate_covers_the_unknown_parts_of_a_limb_in_any_pose():
    truth = dict(zip(PART_NAMES, human_from_keypoints("kinect_v2", SAMPLE).segments))
    kp = dict(SAMPLE)
    kp["WristRight"] = None
    h = human_from_keypoints("kinect_v2", kp, missing="inflate")
    name = "forearm_right+hand_right"
    assert name in h.names and h.absent == ()
    seg, r = h.segments[h.names.index(name)], h.radii[h.names.index(name)]
    assert np.allclose(seg[0], seg[1]) and np.allclose(seg[0], K["ElbowRight"])
    mirror = np.linalg.norm(np.diff(truth["forearm_left"], axis=0)) + np.linalg.norm(np.diff(truth["hand_left"], axis=0))
    assert r == pytest.approx(0.08 + mirror)
    # the true right forearm and hand lie inside (the person's two arms are similar)
    assert _inside(seg[0], r, truth["forearm_right"], 0.07)
    assert _inside(seg[0], r, truth["hand_right"], 0.08)


def test_inflate_gives_up_when_the_other_side_is_unknown_too():
    kp = dict(SAMPLE)
    kp["KneeLeft"] = kp["KneeRight"] = None
    h = human_from_keypoints("kinect_v2", kp, missing="inflate")
    assert {"thigh_left", "shin_left", "thigh_right", "shin_right"} <= set(h.absent)
    kp = dict(SAMPLE)
    kp["Head"] = None
    assert "head" in human_from_keypoints("kinect_v2", kp, missing="inflate").absent


def test_radius_overrides_and_margins():
    h = human_from_keypoints("kinect_v2", SAMPLE, radii={"torso": 0.3, "hand_right": 0.1})
    assert h.radii[h.names.index("torso")] == 0.3 and h.radii[h.names.index("hand_right")] == 0.1
    assert h.radii[h.names.index("head")] == 0.12
    m = h.with_radius_margin(0.05)
    assert np.allclose(m.radii, h.radii + 0.05)
    t = h.translated([0.1, 0, 0])
    assert np.allclose(t.segments - h.segments, [0.1, 0, 0])
    sub = h.subset(["head", "torso"])
    assert sub.names == ("head", "torso") and len(sub.absent) == 10
    with pytest.raises(ValidationError, match="unknown human part 'tail'"):
        human_from_keypoints("kinect_v2", SAMPLE, radii={"tail": 0.1})
    with pytest.raises(ValidationError, match="radius of 'head'"):
        human_from_keypoints("kinect_v2", SAMPLE, radii={"head": -1})


@pytest.mark.parametrize("layout, keypoints, message", [
    ("kinect_v3", {}, "unknown keypoint layout 'kinect_v3'"),
    ("kinect_v2", {"Nose": [1, 2, 3]}, "unknown kinect_v2 keypoint 'Nose'"),
    ("kinect_v2", {"Head": [1, 2]}, "keypoint 'Head' must be"),
    ("kinect_v2", {"Head": "up"}, "keypoint 'Head' must be"),
    ("coco_17", [[1, 2, 3]] * 5, "coco_17 has 17 keypoints, got 5"),
])
def test_bad_keypoints_are_validation_errors(layout, keypoints, message):
    with pytest.raises(ValidationError, match=message):
        human_from_keypoints(layout, keypoints)


def test_capsules_are_validated_and_read_only():
    with pytest.raises(ValidationError):
        HumanCapsules(("a",), np.array([[[0, 0, np.nan], [0, 0, 1]]]), np.array([0.1]))
    h = human_from_keypoints("kinect_v2", SAMPLE)
    with pytest.raises(ValueError):
        h.segments[0, 0, 0] = 5.0


def test_load_human_file(tmp_path):
    h = load_human_file(DATA_DIR / "sample_human_kinect_v2.json")
    assert h.names == PART_NAMES
    f = tmp_path / "p.json"
    f.write_text(json.dumps({"layout": "coco_17", "keypoints": _layout_keypoints("coco_17"),
                             "radii": {"torso": 0.25}}))
    h = load_human_file(f)
    assert h.radii[h.names.index("torso")] == 0.25


@pytest.mark.parametrize("content, message", [
    ("{not json", "not valid JSON"),
    ("[1, 2]", "a human file is"),
    ('{"keypoints": {}}', "a human file is"),
    ('{"layout": "coco_17", "keypoints": 3}', "a human file is"),
    ('{"layout": "coco_17", "keypoints": {}, "colour": 1}', "unknown keys"),
    ('{"layout": "coco_99", "keypoints": {}}', "unknown keypoint layout"),
    ('{"layout": "coco_17", "keypoints": {"nose": [1, "a", 2]}}', "keypoint 'nose' must be"),
    ('{"layout": "coco_17", "keypoints": {}, "radii": {"torso": "big"}}', "radius of 'torso'"),
])
def test_malformed_human_files_name_the_file_and_the_problem(tmp_path, content, message):
    f = tmp_path / "bad.json"
    f.write_text(content)
    with pytest.raises(ValidationError, match=message) as info:
        load_human_file(f)
    assert str(f) in str(info.value)
