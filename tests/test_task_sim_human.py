"""The simulated person: body geometry, timeline, and the paper's Table-1 sensor noise."""

from pathlib import Path

import numpy as np
import pytest

from handover.task import scenario as sc
from handover.task.sim_human import TABLE1_STD_M, SimulatedPerson, camera_rotation

SCENARIOS = Path(__file__).parent / "scenarios"


def _scenario(*actions, sensor="realsense_openpose", lighting="bright", **kw):
    return sc.Scenario(robot="kinova_gen3_7dof", sensor=sensor, lighting=lighting,
                       timeline=tuple(actions), **kw)


def _point(person, name, t):
    kp, _ = person.truth(t)
    return kp[person._names.index(name)]


def test_camera_rotation_is_a_right_handed_optical_frame():
    R = camera_rotation((2.0, 0.0, 0.5), (0.0, 0.0, 0.5))
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], [-1, 0, 0], atol=1e-12)   # looks along -x
    np.testing.assert_allclose(R[:, 1], [0, 0, -1], atol=1e-12)   # image y points down


@pytest.mark.parametrize("sensor, lighting", sorted(TABLE1_STD_M))
def test_noise_of_a_still_keypoint_matches_table_1(sensor, lighting):
    """Per-axis std of a still keypoint over many frames = Table 1 rotated into base."""
    s = _scenario(sc.Stand(duration_s=60.0), sensor=sensor, lighting=lighting,
                  noise=sc.Noise(dropout_rate=0.0, false_detection_rate=0.0))
    person = SimulatedPerson(s)
    idx = person._names.index("RWrist" if person.layout == "body_25" else "WristRight")
    samples = np.array([f.positions[idx] for f in person.frames(start_s=2.0)])
    measured = samples.std(axis=0, ddof=1)
    np.testing.assert_allclose(measured, person.expected_std_base(), rtol=0.1)
    # with the camera looking along the base axes, the base std is Table 1 permuted
    np.testing.assert_allclose(sorted(person.expected_std_base()), sorted(TABLE1_STD_M[(sensor, lighting)]),
                               rtol=0.25)


def test_dark_realsense_has_dropouts_and_false_detections_bright_hardly():
    def counts(lighting):
        person = SimulatedPerson(_scenario(sc.Stand(duration_s=30.0), lighting=lighting))
        frames = list(person.frames())
        idx = person._names.index("RWrist")
        truth = _point(person, "RWrist", 10.0)
        missing = sum(not f.valid[idx] for f in frames)
        far = sum(f.valid[idx] and np.linalg.norm(f.positions[idx] - truth) > 0.3
                  for f in frames)
        jumps = sum(1 for f in frames for i in person._arm_idx
                    if f.valid[i] and f.confidence[i] <= 0.5 and
                    np.linalg.norm(f.positions[i] - person.truth(f.capture_time)[0][i]) > 0.09)
        return missing / len(frames), jumps, far
    dark_missing, dark_jumps, _ = counts("dark")
    bright_missing, bright_jumps, bright_far = counts("bright")
    assert 0.03 < dark_missing < 0.08          # 5 % per keypoint and frame
    assert dark_jumps >= 10                    # ~3 % of 900 frames
    assert bright_missing < 0.015 and bright_jumps <= 5 and bright_far == 0


def test_timeline_moves_the_body():
    s = _scenario(sc.Stand(duration_s=1.0), sc.Request(duration_s=2.0),
                  sc.Reach(target=(0.5, -0.1, 0.25), duration_s=2.0),
                  sc.LeanIn(distance_m=0.2, duration_s=1.0),
                  sc.RestArm(point=(0.45, 0.25), duration_s=1.5),
                  sc.Walk(to=(1.5, 0.0), speed_mps=1.0),
                  sc.Leave(to=(2.5, 1.0)),
                  person=sc.Person(position=(0.9, 0.0)))
    person = SimulatedPerson(s)
    # request: the palm is raised above the elbow, in front of the shoulder
    assert _point(person, "RWrist", 2.9)[2] > _point(person, "RElbow", 2.9)[2] + 0.1
    # reach: the hand is at the target (within the arm's reach)
    np.testing.assert_allclose(_point(person, "RWrist", 4.9), (0.5, -0.1, 0.25), atol=0.06)
    # lean: the neck moves 0.2 m toward the robot, the hips stay
    neck_up, neck_lean = _point(person, "Neck", 4.9), _point(person, "Neck", 5.9)
    assert neck_up[0] - neck_lean[0] == pytest.approx(0.2, abs=0.01)
    np.testing.assert_allclose(_point(person, "MidHip", 5.9), _point(person, "MidHip", 4.9))
    # rest the left arm: the wrist lies on the table
    assert _point(person, "LWrist", 7.4)[2] == pytest.approx(s.room.table_z + 0.04, abs=0.03)
    # upper arm and forearm keep their lengths through every pose
    for t in (0.5, 2.9, 4.9, 7.4):
        upper = np.linalg.norm(_point(person, "RElbow", t) - _point(person, "RShoulder", t))
        assert upper == pytest.approx(0.186 * 1.75, abs=0.01)
    # walk: the person arrives; leave: no detections afterwards
    t_walked = 7.5 + 0.6
    assert _point(person, "MidHip", t_walked + 0.01)[0] == pytest.approx(1.5, abs=0.02)
    assert person.truth(person.duration)[1] is False
    assert not person.frame(person.duration, 0).valid.any()


def test_same_seed_same_frames():
    s = sc.load_scenario(SCENARIOS / "e1_kinova_dark.toml")
    a = [f.positions for f in SimulatedPerson(s).frames(end_s=1.0)]
    b = [f.positions for f in SimulatedPerson(s).frames(end_s=1.0)]
    c = [f.positions for f in SimulatedPerson(s, seed=99).frames(end_s=1.0)]
    np.testing.assert_array_equal(np.nan_to_num(a), np.nan_to_num(b))
    assert not np.allclose(np.nan_to_num(a), np.nan_to_num(c))


def test_walking_with_the_arms_kept_carries_the_offered_hand_along():
    s = _scenario(sc.Reach(target=(0.8, -0.15, 0.25), duration_s=1.0),
                  sc.Walk(to=(0.9, 0.0), speed_mps=0.5, arms="keep"),
                  person=sc.Person(position=(1.2, 0.0)))
    person = SimulatedPerson(s)
    assert person.duration == pytest.approx(1.0 + 0.6)
    start, end = _point(person, "RWrist", 1.0), _point(person, "RWrist", person.duration)
    np.testing.assert_allclose(end - start, (-0.3, 0.0, 0.0), atol=0.01)
    middle = _point(person, "RWrist", 1.3)
    assert end[0] < middle[0] < start[0]
    assert middle[2] == pytest.approx(start[2], abs=0.01)      # held out all the way


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.stem)
def test_a_walking_person_never_outpaces_the_walks_speed(path):
    """The scenario's speed is the person's: the hips move at the walk's speed throughout
    (the posture's blend on top may move the arms, not the body along the floor)."""
    person = SimulatedPerson(sc.load_scenario(path))
    hips = "MidHip" if person.layout == "body_25" else "SpineBase"
    walks = [seg for seg in person._timeline.segments if seg.walk and np.isfinite(seg.t1)]
    for seg in walks:
        speed = np.hypot(*np.subtract(seg.end.xy, seg.start.xy)) / (seg.t1 - seg.t0)
        t = np.linspace(seg.t0, seg.t1, max(int((seg.t1 - seg.t0) / 0.01), 2))
        xy = np.array([_point(person, hips, ti)[:2] for ti in t])
        moved = np.linalg.norm(np.diff(xy, axis=0), axis=1) / np.diff(t)
        assert moved.max() <= speed * 1.001 + 1e-9, (seg.action, seg.t0, moved.max(), speed)
