"""HumanFeed: the person's motion estimate survives a part growing for a frame, and the
filter's person is grown by the skeleton's jitter.

A keypoint held over a one-frame dropout grows its part's radius for that frame (the
keypoint hold); the parts themselves are the same and keep moving, so the velocity the
safety filter reads must not drop to zero then. A change in the number of parts is a
different person model and starts a new estimate. A person walking steadily is not
grown; a jittering one is, by ``noise_sigmas`` standard deviations of the jitter.
"""

from __future__ import annotations

import numpy as np

from handover.rt_loop.human_feed import HumanFeed
from handover.rt_loop.pipeline import TickInputs

SPEED = np.array([-1.0, 0.0, 0.0])      # walking toward the robot, m/s
DT = 1.0 / 30.0


def _frame(inputs: TickInputs, t: float, radii: list[float]) -> None:
    base = np.array([[[1.0, 0.0, 0.0], [1.0, 0.0, 1.0]], [[1.2, 0.0, 0.0], [1.2, 0.0, 1.0]]])
    n = len(radii)
    inputs.human_n = n
    inputs.human_segments[:n] = base[:n] + SPEED * t
    inputs.human_radii[:n] = radii


def test_a_grown_radius_keeps_the_velocity_estimate():
    inputs, feed = TickInputs(6, 8), HumanFeed(max_age_s=0.2)
    for i in range(8):
        _frame(inputs, i * DT, [0.15, 0.05])
        feed.take(inputs, i * DT)
    assert feed.state_at(7 * DT)
    np.testing.assert_allclose(feed.state.velocity[0, 0], SPEED, atol=1e-6)
    _frame(inputs, 8 * DT, [0.15 + 2.0 * DT, 0.05])     # a held keypoint grew the first part
    feed.take(inputs, 8 * DT)
    assert feed.state_at(8 * DT)
    np.testing.assert_allclose(feed.state.radii, [0.15 + 2.0 * DT, 0.05], atol=1e-9)
    np.testing.assert_allclose(feed.state.velocity[0, 0], SPEED, atol=1e-6)
    _frame(inputs, 9 * DT, [0.15, 0.05])                # detected again
    feed.take(inputs, 9 * DT)
    assert feed.state_at(9 * DT)
    np.testing.assert_allclose(feed.state.radii, [0.15, 0.05], atol=1e-9)
    np.testing.assert_allclose(feed.state.velocity[1, 1], SPEED, atol=1e-6)


def test_a_change_in_the_number_of_parts_starts_a_new_estimate():
    inputs, feed = TickInputs(6, 8), HumanFeed(max_age_s=0.2)
    for i in range(8):
        _frame(inputs, i * DT, [0.15, 0.05])
        feed.take(inputs, i * DT)
    _frame(inputs, 8 * DT, [0.15])
    feed.take(inputs, 8 * DT)
    assert feed.state_at(8 * DT)
    assert len(feed.state) == 1
    np.testing.assert_array_equal(feed.state.velocity, 0.0)


def _jittering(feed: HumanFeed, sigma: float, frames: int = 10) -> np.ndarray:
    """Feed a standing two-part person with Gaussian jitter; the radii the filter sees."""
    inputs = TickInputs(6, 8)
    rng = np.random.default_rng(4)
    base = np.array([[[1.0, 0.0, 0.0], [1.0, 0.0, 1.0]], [[1.2, 0.0, 0.0], [1.2, 0.0, 1.0]]])
    grown = []
    for i in range(frames * 20):
        inputs.human_n = 2
        inputs.human_segments[:2] = base + rng.normal(scale=sigma, size=base.shape)
        inputs.human_radii[:2] = [0.15, 0.05]
        feed.take(inputs, i * DT)
        assert feed.state_at(i * DT)
        if i >= frames:
            grown.append(feed.state.radii - [0.15, 0.05])
    return np.array(grown)


def test_jitter_grows_the_filters_person_by_two_sigmas():
    grown = _jittering(HumanFeed(max_age_s=0.2), sigma=0.005)
    # the largest of six per-axis std estimates (two ends, three axes) from six frames,
    # held: on average above the true 5 mm, never far from it
    assert 2 * 0.005 < np.median(grown) < 2 * 0.0095
    assert (grown > 0.0).all()


def test_no_growth_without_jitter_or_when_turned_off():
    inputs, feed = TickInputs(6, 8), HumanFeed(max_age_s=0.2)
    for i in range(12):                              # walking steadily at 1 m/s
        _frame(inputs, i * DT, [0.15, 0.05])
        feed.take(inputs, i * DT)
    assert feed.state_at(11 * DT)
    np.testing.assert_allclose(feed.state.radii, [0.15, 0.05], atol=1e-9)
    grown = _jittering(HumanFeed(max_age_s=0.2, noise_sigmas=0.0), sigma=0.005)
    np.testing.assert_array_equal(grown, 0.0)


def test_the_growth_stops_at_its_cap():
    grown = _jittering(HumanFeed(max_age_s=0.2, noise_max_m=0.012), sigma=0.02)
    np.testing.assert_allclose(grown, 0.012, atol=1e-12)


def test_noise_rises_at_once_and_falls_only_as_the_hold_decays():
    """A burst of jitter, then a still person: the growth falls by the decay, not at the
    next quiet frame (a radius swinging frame to frame pushes the arm about)."""
    from handover.control.human_motion import HumanMotionEstimator
    est = HumanMotionEstimator(1, noise_decay_s=1.0)
    rng = np.random.default_rng(1)
    seg = np.array([[[1.0, 0.0, 0.0], [1.0, 0.0, 1.0]]])
    for i in range(12):
        est.update(i * DT, seg + rng.normal(scale=0.02, size=seg.shape))
    burst = est.noise.max()
    assert burst > 0.01
    for i in range(12, 18):                  # six still, noise-free frames: a clean window
        est.update(i * DT, seg)
    held = est.noise.max()
    assert held > 0.5 * burst                # a clean window alone does not drop it
    for i in range(18, 18 + 15):             # 0.5 s more: the hold decays, exactly
        est.update(i * DT, seg)
    np.testing.assert_allclose(est.noise.max(), held * np.exp(-15 * DT / 1.0), rtol=1e-9)


def test_the_tick_reports_the_distance_to_the_person_as_perceived():
    """The filter keeps its margin to the grown person; the distance it reports (and the
    state publishes) is to the perceived one, so the states of control and monitor ticks
    tell one story."""
    from handover.control.pipeline import FanucTick, TickInput, TickOutput
    from handover.models import load_robot
    robot = load_robot("fanuc_lrmate200id7l")
    feed = HumanFeed(max_age_s=0.2)
    _jittering(feed, sigma=0.005)
    state = feed.state
    assert (state.growth > 0.005).all()
    tick = FanucTick(robot)
    inp, out = TickInput(robot.nq, state), TickOutput(robot.nq)
    tick.step(inp, out)
    grown = tick.closest.min_distance
    assert out.min_distance > grown + 0.005        # reported without the growth
    state.growth[:] = 0.0
    state.radii[:] = [0.15, 0.05]
    tick.step(inp, out)
    assert out.min_distance == tick.closest.min_distance
