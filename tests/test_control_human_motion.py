"""Human capsule velocity/acceleration from 30 Hz frames; staleness."""

import numpy as np
import pytest

from handover.control.human_motion import HumanMotionEstimator
from handover.errors import ValidationError


def _segments(t, v, a):
    base = np.array([[[0.0, 0.0, 1.0], [0.0, 0.0, 0.5]], [[0.5, 0.2, 1.0], [0.8, 0.2, 1.0]]])
    return base + (v * t + 0.5 * a * t * t)[None, None, :]


def test_recovers_velocity_and_acceleration_of_a_smooth_motion():
    v = np.array([1.2, -0.4, 0.1])
    a = np.array([-2.0, 0.5, 0.0])
    est = HumanMotionEstimator(2)
    for k in range(10):
        est.update(k / 30, _segments(k / 30, v, a))
    t = 9 / 30
    assert np.allclose(est.velocity, v + a * t, atol=1e-9)
    assert np.allclose(est.acceleration, a, atol=1e-9)
    seg, vel, acc = np.zeros((2, 2, 3)), np.zeros((2, 2, 3)), np.zeros((2, 2, 3))
    assert est.state_at(t + 0.01, seg, vel, acc)
    # between frames: constant velocity, the fitted acceleration handed on, not integrated
    assert np.allclose(seg, _segments(t, v, a) + (v + a * t) * 0.01, atol=1e-9)
    assert np.allclose(vel, v + a * t, atol=1e-9) and np.allclose(acc, a, atol=1e-9)


def test_a_late_frame_does_not_grow_a_still_persons_noise_into_motion():
    """Kinect-like noise on a person standing still: the velocity read 0.19 s after the
    last frame is the one read at the frame, for every frame, and the position moved
    with it only (integrating the noisy acceleration had doubled the largest speed read
    at that age)."""
    rng = np.random.default_rng(3)
    est = HumanMotionEstimator(2, max_age=0.2)
    seg, vel, acc = np.zeros((2, 2, 3)), np.zeros((2, 2, 3)), np.zeros((2, 2, 3))
    for k in range(300):
        est.update(k / 30, _segments(0.0, np.zeros(3), np.zeros(3))
                   + rng.normal(scale=0.006, size=(2, 2, 3)))
        assert est.state_at(k / 30 + 0.19, seg, vel, acc)
        np.testing.assert_allclose(vel, est.velocity)
        np.testing.assert_allclose(seg, est.position + 0.19 * est.velocity)


def test_noise_is_filtered_and_glitches_are_capped():
    rng = np.random.default_rng(0)
    est = HumanMotionEstimator(2)
    v = np.array([0.5, 0.0, 0.0])
    errors = []
    for k in range(60):
        est.update(k / 30, _segments(k / 30, v, np.zeros(3)) + rng.normal(scale=0.003, size=(2, 2, 3)))
        if k > 10:
            errors.append(np.abs(est.velocity - v).max())
    assert np.median(errors) < 0.25          # 3 mm noise, 6-frame quadratic fit
    est.update(61 / 30, _segments(61 / 30, v, np.zeros(3)) + 1.0)     # a 1 m tracking jump
    assert np.linalg.norm(est.velocity, axis=2).max() <= est.max_speed + 1e-9


def test_stale_and_bad_frames():
    est = HumanMotionEstimator(2, max_age=0.2)
    seg = np.zeros((2, 2, 3))
    assert not est.state_at(0.0, seg, seg.copy(), seg.copy())
    est.update(0.0, _segments(0.0, np.zeros(3), np.zeros(3)))
    assert est.is_fresh(0.1) and not est.is_fresh(0.3)
    with pytest.raises(ValidationError):
        est.update(0.0, _segments(0.0, np.zeros(3), np.zeros(3)))     # not after the last
    with pytest.raises(ValidationError):
        est.update(0.1, np.full((2, 2, 3), np.nan))


def test_a_person_standing_still_does_not_look_like_moving():
    """Kinect-like noise (7 mm per axis) on a still person, the fastest of four endpoints:
    a 6-frame quadratic read 0.48 m/s at p95 and 5.2 m/s^2 at the median here; the fits
    the safety filter uses now read 0.30 m/s and 1.3 m/s^2."""
    rng = np.random.default_rng(1)
    est = HumanMotionEstimator(2)
    speeds, accels = [], []
    for k in range(300):
        est.update(k / 30, _segments(0.0, np.zeros(3), np.zeros(3))
                   + rng.normal(scale=0.007, size=(2, 2, 3)))
        if k >= 15:
            speeds.append(np.linalg.norm(est.velocity, axis=2).max())
            accels.append(np.linalg.norm(est.acceleration, axis=2).max())
    assert np.percentile(speeds, 95) < 0.35
    assert np.median(accels) < 2.0


def test_a_person_speeding_up_is_tracked_without_lag():
    """From rest to ISO 13855's 1.6 m/s at 2 m/s^2: the velocity at the newest frame, not
    at the middle of the fitting window."""
    a = np.array([-2.0, 0.0, 0.0])
    est = HumanMotionEstimator(2)
    for k in range(20):                          # 0.63 s, still accelerating
        t = k / 30
        est.update(t, _segments(t, np.zeros(3), a))
    np.testing.assert_allclose(est.velocity[0, 0], a * 19 / 30, atol=1e-6)


def test_below_the_noise_floor_an_endpoint_is_still_and_a_walk_is_not():
    rng = np.random.default_rng(2)
    still, walking = HumanMotionEstimator(2), HumanMotionEstimator(2)
    v = np.array([-0.5, 0.0, 0.0])
    zero_frames, errors = 0, []
    for k in range(120):
        noise = rng.normal(scale=0.004, size=(2, 2, 3))
        still.update(k / 30, _segments(0.0, np.zeros(3), np.zeros(3)) + noise)
        walking.update(k / 30, _segments(k / 30, v, np.zeros(3)) + noise)
        if k >= 15:
            zero_frames += int((~np.linalg.norm(still.velocity, axis=2).astype(bool)).sum())
            errors.append(np.abs(walking.velocity[0, 0] - v).max())
    assert zero_frames >= 0.8 * 4 * 105                       # endpoints read as still
    assert np.median(errors) < 0.08 and max(errors) < 0.25     # the walk is untouched
    with pytest.raises(Exception, match="still_speed"):
        HumanMotionEstimator(2, still_speed=-1.0)


def test_the_still_threshold_follows_the_measured_jitter_but_never_hides_a_walk():
    """4 mm of jitter: a person standing still reads as moving faster than the fixed
    0.12 m/s floor in 44 % of the frames; 4 sigmas of the velocity's own noise keep every
    endpoint still. A walk at 0.5 m/s under three times that jitter is still read (the
    threshold stops at 0.3 m/s, so no noisy track hides a walk)."""
    rng = np.random.default_rng(3)
    floor_only = HumanMotionEstimator(2)                  # the default: the floor alone
    measured = HumanMotionEstimator(2, still_sigmas=4.0)  # as the FANUC tick has it
    walking = HumanMotionEstimator(2, still_sigmas=4.0)
    v = np.array([-0.5, 0.0, 0.0])
    moving_floor, moving_measured, walk_read = 0, 0, 0
    for k in range(300):
        jitter = rng.normal(scale=0.004, size=(2, 2, 3))
        floor_only.update(k / 30, _segments(0.0, np.zeros(3), np.zeros(3)) + jitter)
        measured.update(k / 30, _segments(0.0, np.zeros(3), np.zeros(3)) + jitter)
        walking.update(k / 30, _segments(k / 30, v, np.zeros(3)) + 3 * jitter)
        if k >= 15:
            moving_floor += int(np.linalg.norm(floor_only.velocity, axis=2).astype(bool).any())
            moving_measured += int(np.linalg.norm(measured.velocity, axis=2).astype(bool).any())
            walk_read += int(np.linalg.norm(walking.velocity[0, 0]) > 0.0)
    assert moving_floor > 0.3 * 285
    assert moving_measured < 0.02 * 285
    assert walk_read > 0.9 * 285
    with pytest.raises(Exception, match="still_speed_max"):
        HumanMotionEstimator(2, still_speed=0.2, still_speed_max=0.1)
