"""Velocity and acceleration of the human capsules, estimated from their recent history.

Perception delivers capsule endpoints at ~30 Hz with noise; SSA/JSSA need the human's
velocity (and, for the jerk index, acceleration). Two least-squares fits per frame
(irregular time stamps are fine):

- acceleration: the curvature of a quadratic over the last ``accel_window`` frames
  (default 10, 0.33 s);
- velocity: the slope of a straight line over the last ``window`` frames (default 6),
  which is the velocity at the window's mean time, moved to the newest frame with that
  acceleration (exact for any motion of constant acceleration, so no lag for a person
  speeding up).

Why not the velocity of one short quadratic (a Savitzky-Golay derivative at the newest
frame, what this did before): its noise gain is large. Measured on a demo recording of
the simulated Kinect person against the true pose (6-frame quadratic, forgetting 0.7):
velocity error median 0.24 m/s, p95 0.47 m/s for a person standing still, acceleration
median 2.8 m/s^2. With JSSA's k1 = 2 s and k2 = 0.6 s^2 that phantom motion engaged the
constraints at 15 cm and kept the arm from settling next to a still hand. The two fits,
same recording: velocity p95 0.12 m/s standing still, median 0.17 m/s while moving
(0.24 before); acceleration error median 0.68 m/s^2, p95 1.5 m/s^2. Longer windows are
quieter still but lag: a 15-frame acceleration outlives a person's stop by half a second,
and its "moving away" reading let the arm into a person who had just stopped in the
closed-loop suite (tests/test_control_sim_fanuc.py; 10 frames keep every run clear).

``with_acceleration=False``: acceleration zero, velocity the plain slope (the window's
mean velocity). For an acceleration-level filter (SSA: phi = d_min^2 - d|d| - k d') the
human's acceleration only enters the constraint row, where its noise (a 10-frame
quadratic: 0.7 m/s^2 median) kept the Gen3 from settling; a 10-frame slope is the
quiet estimate there.

Below ``still_speed`` (default 0.12 m/s, the p95 of that noise for a person standing
still), or below ``still_sigmas`` standard deviations of the velocity that the measured
``noise`` gives (0: not used; the FANUC tick uses 4; the velocity is linear in the
frames, the slope's weights less t_mean times the curvature's: 0.127 m/s per axis for
1 cm of white jitter), at most ``still_speed_max`` (0.3 m/s: a noisy track must not hide
a walking person), an endpoint counts as still: velocity and acceleration zero. The second
threshold is the measured one: a person standing 0.1 m from the FANUC's home pose read as
moving at 0.14-0.33 m/s now and then (the Kinect model's jitter), each reading woke the
JSSA, and the arm hunted around its home for 10 s and more instead of settling (a replay
with the velocity zeroed settled exactly, and so did one with this threshold at 4
sigmas; at 3 it still hunted). The Gen3 does without it: with it, a delivery to a hand
held out slowly stalled once for 60 s, arm at rest short of the goal (one run of
``leave_during_grab_kinova``; without it the same run completed). JSSA's index
anticipates (k1 = 2 s): with the noise alone it read a person standing 14 cm from the
tool as approaching, and jerked the tool away from the hand closing on it. A person who
sets off at 2 m/s^2 is past 0.12 m/s within 0.06 s and past 0.3 m/s within 0.15 s; one creeping slower than it is
still kept out of the margin by the filter's distance term.

The position itself is the newest measurement (no smoothing lag on the quantity that
decides the distance). Between frames ``state_at`` extrapolates at constant velocity, up
to ``max_age``; older data is stale and the caller must stop the robot. The fitted
acceleration is handed on for the index but not integrated: it is mostly noise, and
integrated over a late frame it grows into motion nobody made. Measured on the simulated
Kinect person (no dropouts), the largest endpoint speed read for a person standing still,
0.2 s after the last frame: median 0.51 m/s, p99 0.79 m/s with the acceleration
integrated, 0.24 / 0.36 m/s without. For a person walking in at 1.6 m/s and reaching,
the prediction 0.2 s ahead was off by p50 / p99 0.089 / 0.58 m (position) and 0.53 /
5.0 m/s (velocity) with it, 0.061 / 0.46 m and 0.24 / 3.1 m/s without; one frame ahead
(33 ms) the two are equal in position and the constant velocity is closer in velocity
(p99 1.5 against 1.7 m/s). Next to a person the filter had pushed the arm at up to
0.45 rad/s on such phantom motion while frames were late.

``noise`` (M, 2): per endpoint, the measurement noise the straight-line fit leaves: the
largest per-axis standard deviation of its residuals (the window's frames, corrected for
the two fitted parameters; 0 with fewer than 3 frames). It is detrended, so a person
walking steadily reads as quiet, and a turning or accelerating one as somewhat noisy,
which errs on the safe side; ``rt_loop.human_feed`` grows the capsules by it. A rise
counts at once, a fall only as fast as ``noise_decay_s`` lets the held value decay: six
frames of a jumping skeleton give a residual that swings with the jumps' phase in the
window, and a capsule whose radius swung by centimetres every frame pushed the arm about
at 0.2-0.3 m from the person (it never settled at its goal; held, it does).

Caps: |v| <= ``max_speed``, |a| <= ``max_acceleration`` per endpoint, only to reject
tracking glitches; the defaults are well above human motion (ISO 13855 uses 1.6 m/s
walking and 2.0 m/s hand speed), so they never reduce a real estimate.
"""

from __future__ import annotations

import math

import numpy as np

from handover.errors import ConfigError, ValidationError

__all__ = ["HumanMotionEstimator"]


class HumanMotionEstimator:
    """Filtered endpoint velocity/acceleration of M human capsules (segments (M, 2, 3))."""

    def __init__(self, n_capsules: int, *, window: int = 6, accel_window: int = 10,
                 max_age: float = 0.2, max_speed: float = 3.0, max_acceleration: float = 30.0,
                 forgetting: float = 1.0, still_speed: float = 0.12, still_sigmas: float = 0.0,
                 still_speed_max: float = 0.3,
                 with_acceleration: bool = True, noise_decay_s: float = 1.0) -> None:
        if window < 2:
            raise ConfigError(f"window = {window} must be >= 2 frames (a straight-line fit)", field="window")
        if accel_window < 3:
            raise ConfigError(f"accel_window = {accel_window} must be >= 3 frames (a quadratic fit)",
                              field="accel_window")
        if not 0.0 < forgetting <= 1.0:
            raise ConfigError(f"forgetting = {forgetting} is outside 0 < forgetting <= 1", field="forgetting")
        self.m = int(n_capsules)
        self.window = int(window)
        self.accel_window = int(accel_window)
        self.max_age = float(max_age)
        self.max_speed = float(max_speed)
        self.max_acceleration = float(max_acceleration)
        if not (math.isfinite(still_speed) and still_speed >= 0.0):
            raise ConfigError(f"still_speed = {still_speed} must be finite and >= 0", field="still_speed")
        self.still_speed = float(still_speed)
        if not (math.isfinite(still_sigmas) and still_sigmas >= 0.0):
            raise ConfigError(f"still_sigmas = {still_sigmas} must be finite and >= 0",
                              field="still_sigmas")
        self.still_sigmas = float(still_sigmas)
        if not (math.isfinite(still_speed_max) and still_speed_max >= still_speed):
            raise ConfigError(f"still_speed_max = {still_speed_max} must be finite and >= "
                              f"still_speed = {still_speed}", field="still_speed_max")
        self.still_speed_max = float(still_speed_max)
        self.with_acceleration = bool(with_acceleration)
        if not (math.isfinite(noise_decay_s) and noise_decay_s > 0.0):
            raise ConfigError(f"noise_decay_s = {noise_decay_s} must be finite and > 0",
                              field="noise_decay_s")
        self.noise_decay_s = float(noise_decay_s)
        depth = max(self.window, self.accel_window)
        self._depth = depth
        self._w = forgetting ** np.arange(depth)[::-1]     # newest frame weighs 1
        self._t = np.full(depth, np.nan)
        self._y = np.zeros((depth, self.m * 6))
        self._count = 0
        self.t_last = -math.inf
        self.position = np.zeros((self.m, 2, 3))
        self.velocity = np.zeros((self.m, 2, 3))
        self.acceleration = np.zeros((self.m, 2, 3))
        self.noise = np.zeros((self.m, 2))
        self._accel_weights = np.zeros(depth)   # the last curvature, as weights on frames

    def reset(self) -> None:
        self._count = 0
        self.t_last = -math.inf
        self.velocity[:] = 0.0
        self.acceleration[:] = 0.0
        self.noise[:] = 0.0

    def update(self, t: float, segments: np.ndarray) -> None:
        """Add a frame taken at time ``t`` (s, monotonic); segments (M, 2, 3) in metres."""
        seg = np.asarray(segments, dtype=float)
        if seg.shape != (self.m, 2, 3) or not np.isfinite(seg).all():
            raise ValidationError(f"human segments must be {self.m}x2x3 finite values",
                                  field="segments", value=seg.shape, allowed=f"({self.m}, 2, 3)")
        if not t > self.t_last:
            raise ValidationError(f"human frame time {t} is not after the previous {self.t_last}",
                                  field="t", value=t, allowed=f"> {self.t_last}")
        self._t[:-1] = self._t[1:]
        self._y[:-1] = self._y[1:]
        self._t[-1] = t
        self._y[-1] = seg.reshape(-1)
        self._count = min(self._count + 1, self._depth)
        self.t_last = float(t)
        self.position[:] = seg
        self._fit()

    def _fit(self) -> None:
        k = self._count
        if k < 2:
            self.velocity[:] = 0.0
            self.acceleration[:] = 0.0
            self.noise[:] = 0.0
            return
        acc = (self._curvature(min(k, self.accel_window)) if self.with_acceleration
               else np.zeros(self.m * 6))
        kv = min(k, self.window)
        tau = self._t[-kv:] - self._t[-1]
        w = self._w[-kv:]
        y = self._y[-kv:]
        t_mean = float(w @ tau) / float(w.sum())
        dt = tau - t_mean
        mean = (w @ y) / w.sum()
        spread = float(w @ (dt * dt))
        slope = (w * dt) @ (y - mean) / spread
        self._noise(kv, w, y - mean - np.outer(dt, slope), float(self._t[-1] - self._t[-2]))
        vel = slope - acc * t_mean          # the slope is the velocity at t_mean (<= 0)
        self.velocity[:] = vel.reshape(self.m, 2, 3)
        self.acceleration[:] = acc.reshape(self.m, 2, 3)
        self._cap(self.velocity, self.max_speed)
        self._cap(self.acceleration, self.max_acceleration)
        # the velocity's own noise per unit position noise: it is linear in the frames,
        # the slope's weights less t_mean times the curvature's (exact for white noise)
        weights = self._accel_weights * -t_mean
        weights[-kv:] += (w * dt) / spread
        gain = float(np.sqrt(weights @ weights))
        threshold = np.clip(self.still_sigmas * gain * self.noise,
                            self.still_speed, self.still_speed_max)
        still = np.linalg.norm(self.velocity, axis=2) < threshold
        self.velocity[still] = 0.0
        self.acceleration[still] = 0.0

    def _noise(self, k: int, w: np.ndarray, residuals: np.ndarray, dt: float) -> None:
        """``noise`` from the straight-line fit's ``residuals`` (k frames x M*6), ``dt``
        after the previous frame: the new value, or the held one decayed if larger."""
        if k < 3:
            self.noise[:] = 0.0
            return
        variance = (w @ (residuals * residuals)) / float(w.sum()) * (k / (k - 2))
        now = np.sqrt(variance.reshape(self.m, 2, 3).max(axis=2))
        np.maximum(now, self.noise * math.exp(-dt / self.noise_decay_s), out=self.noise)

    def _curvature(self, k: int) -> np.ndarray:
        """Acceleration of every coordinate: the quadratic fit over the last ``k`` frames
        (zero with fewer than 3)."""
        self._accel_weights[:] = 0.0
        if k < 3:
            return np.zeros(self.m * 6)
        tau = self._t[-k:] - self._t[-1]
        X = np.stack([np.ones(k), tau, 0.5 * tau * tau], axis=1)
        XtW = X.T * self._w[-k:]
        # the curvature as weights on the last k frames (kept for the velocity's noise)
        self._accel_weights[-k:] = np.linalg.solve(XtW @ X, XtW)[2]
        return self._accel_weights[-k:] @ self._y[-k:]

    @staticmethod
    def _cap(x: np.ndarray, limit: float) -> None:
        norms = np.linalg.norm(x, axis=2, keepdims=True)
        scale = np.minimum(1.0, limit / np.maximum(norms, 1e-12))
        x *= scale

    def is_fresh(self, t: float) -> bool:
        """A frame exists and is at most ``max_age`` old (1 us of clock skew tolerated)."""
        return self._count > 0 and -1e-6 <= t - self.t_last <= self.max_age

    def state_at(self, t: float, seg_out: np.ndarray, vel_out: np.ndarray, acc_out: np.ndarray) -> bool:
        """Endpoints at ``t`` extrapolated at constant velocity, the newest frame's velocity
        and acceleration; False if stale/empty (see the module docstring for why the
        acceleration is not integrated)."""
        if not self.is_fresh(t):
            return False
        age = max(0.0, t - self.t_last)
        np.multiply(self.velocity, age, out=seg_out)
        seg_out += self.position
        vel_out[:] = self.velocity
        acc_out[:] = self.acceleration
        return True
