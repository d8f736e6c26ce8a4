"""The human as the safety filters need it: newest capsules plus their velocity and acceleration.

The supervisor hands over each accepted frame of human capsules (``TickInputs``); this
feeds them to ``HumanMotionEstimator`` (the filtered velocity / acceleration of every
capsule endpoint) and, each control step, fills the ``HumanState`` the control ticks read
with the state extrapolated to that step's time. A change in the number of capsules
(a person partly out of view) starts a new estimate; that allocates, once per change.
A change of radii alone (a held keypoint's part grown for a frame, then back) keeps the
estimate: the same parts move as before, and restarting would zero the person's velocity
exactly when the data is least certain.

Every capsule's radius is grown by ``noise_sigmas`` times its endpoints' measurement
noise (``HumanMotionEstimator.noise``, the larger of the two ends). The filters keep the
margin to the person they are given; with a jittering skeleton that person is off the
real one by about the noise, so the real clearance dipped below the margin by it (the
FANUC demo: a forearm held at 0.0495 m from the perceived torso was 0.0475 m from the
true one, Kinect noise of a few millimetres). Two sigmas of the detrended noise cover
a frame's jitter along any one direction in about 98 % of frames (the held estimate
reads high, about 1.4 sigma for one); an arm passing a torso at the margin for a hundred
frames still meets the rest now and then (one FANUC demo run in five came 0.8 mm inside
the margin of the true torso). Three sigmas, capped at 3 cm, made the torso too wide for
the arm to take the tool back from a hand in front of it (the return gave up).

The growth stops at ``noise_max_m``: jitter beyond it (a tracker jumping by 6 cm ten
times a second reads as centimetres of noise) is a broken track, not a person to keep 7 cm
more room from, and growing by all of it left the arm pushed about 0.2-0.3 m from the
person by the track's phantom approach velocities, never settling at its goal. The
published distance (``d(q, E)`` of the state) stays the one to the capsules as perceived.
"""

from __future__ import annotations

import numpy as np

from handover.control.human_motion import HumanMotionEstimator
from handover.control.pipeline import HumanState
from handover.rt_loop.pipeline import TickInputs

__all__ = ["HumanFeed"]


class HumanFeed:
    """``take(inputs, t_capture)`` on new frames, ``state_at(t)`` once per control step."""

    def __init__(self, max_age_s: float, estimate: dict | None = None, *,
                 noise_sigmas: float = 2.0, noise_max_m: float = 0.03) -> None:
        self.max_age_s = max_age_s
        self.noise_sigmas = float(noise_sigmas)
        self.noise_max_m = float(noise_max_m)
        self._options = dict(estimate or {})     # HumanMotionEstimator options
        self.state = HumanState(0, [])
        self._radii = np.zeros(0)                # as perceived, before the noise growth
        self._estimator: HumanMotionEstimator | None = None
        self.ignored_frames = 0

    def take(self, inputs: TickInputs, t_capture: float) -> None:
        """Add the frame in ``inputs`` (call when ``inputs.human_new``)."""
        n = inputs.human_n
        if n == 0:
            self.state = HumanState(0, [])
            self._estimator = None
            return
        est = self._estimator
        if est is None or est.m != n:
            self.state = HumanState(n, inputs.human_radii[:n])
            self._radii = np.array(inputs.human_radii[:n], dtype=float)
            est = self._estimator = HumanMotionEstimator(n, max_age=self.max_age_s,
                                                         **self._options)
        else:
            self._radii[:] = inputs.human_radii[:n]
        if t_capture <= est.t_last:        # not newer than what we have: keep the estimate
            self.ignored_frames += 1
            return
        est.update(t_capture, inputs.human_segments[:n])

    def state_at(self, t: float) -> bool:
        """Fill ``state`` for time ``t``; False (and an empty state) when there is no fresh
        human: the supervisor then holds the robot anyway."""
        est = self._estimator
        s = self.state
        if est is None:
            return False
        if not est.state_at(t, s.segments, s.velocity, s.acceleration):
            return False
        np.max(est.noise, axis=1, out=s.growth)
        s.growth *= self.noise_sigmas
        np.minimum(s.growth, self.noise_max_m, out=s.growth)
        np.add(self._radii, s.growth, out=s.radii)
        return True
