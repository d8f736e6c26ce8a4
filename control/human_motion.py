"""Velocity and acceleration of the human capsules, estimated from their recent history.

Perception delivers capsule endpoints at ~30 Hz with noise; SSA/JSSA need the human's
velocity (and, for the jerk index, acceleration). Each new frame is fitted with a
weighted least-squares quadratic over the last ``window`` frames (irregular time stamps
are fine), which is the standard low-lag polynomial (Savitzky-Golay-like) differentiator;
the velocity and acceleration of every endpoint come from the fit's coefficients at the
newest frame. The position itself is the newest measurement (no smoothing lag on the
quantity that decides the distance). Between frames ``state_at`` extrapolates with the
fitted velocity/acceleration, up to ``max_age``; older data is stale and the caller must
stop the robot.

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

    def __init__(self, n_capsules: int, *, window: int = 6, max_age: float = 0.2,
                 max_speed: float = 3.0, max_acceleration: float = 30.0,
                 forgetting: float = 0.7) -> None:
        if window < 3:
            raise ConfigError(f"window = {window} must be >= 3 frames (a quadratic fit)", field="window")
        if not 0.0 < forgetting <= 1.0:
            raise ConfigError(f"forgetting = {forgetting} is outside 0 < forgetting <= 1", field="forgetting")
        self.m = int(n_capsules)
        self.window = int(window)
        self.max_age = float(max_age)
        self.max_speed = float(max_speed)
        self.max_acceleration = float(max_acceleration)
        self._w = forgetting ** np.arange(window)[::-1]     # newest frame weighs 1
        self._t = np.full(window, np.nan)
        self._y = np.zeros((window, self.m * 6))
        self._count = 0
        self.t_last = -math.inf
        self.position = np.zeros((self.m, 2, 3))
        self.velocity = np.zeros((self.m, 2, 3))
        self.acceleration = np.zeros((self.m, 2, 3))

    def reset(self) -> None:
        self._count = 0
        self.t_last = -math.inf
        self.velocity[:] = 0.0
        self.acceleration[:] = 0.0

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
        self._count = min(self._count + 1, self.window)
        self.t_last = float(t)
        self.position[:] = seg
        self._fit()

    def _fit(self) -> None:
        k = self._count
        if k < 2:
            self.velocity[:] = 0.0
            self.acceleration[:] = 0.0
            return
        tau = self._t[-k:] - self._t[-1]
        y = self._y[-k:]
        w = self._w[-k:]
        if k == 2:
            vel = (y[1] - y[0]) / (tau[1] - tau[0])
            acc = np.zeros_like(vel)
        else:
            X = np.stack([np.ones(k), tau, 0.5 * tau * tau], axis=1)
            XtW = X.T * w
            coef = np.linalg.solve(XtW @ X, XtW @ y)
            vel, acc = coef[1], coef[2]
        self.velocity[:] = vel.reshape(self.m, 2, 3)
        self.acceleration[:] = acc.reshape(self.m, 2, 3)
        self._cap(self.velocity, self.max_speed)
        self._cap(self.acceleration, self.max_acceleration)

    @staticmethod
    def _cap(x: np.ndarray, limit: float) -> None:
        norms = np.linalg.norm(x, axis=2, keepdims=True)
        scale = np.minimum(1.0, limit / np.maximum(norms, 1e-12))
        x *= scale

    def is_fresh(self, t: float) -> bool:
        """A frame exists and is at most ``max_age`` old (1 us of clock skew tolerated)."""
        return self._count > 0 and -1e-6 <= t - self.t_last <= self.max_age

    def state_at(self, t: float, seg_out: np.ndarray, vel_out: np.ndarray, acc_out: np.ndarray) -> bool:
        """Extrapolated endpoints, velocity, acceleration at ``t``; False if stale/empty."""
        if not self.is_fresh(t):
            return False
        age = max(0.0, t - self.t_last)
        np.multiply(self.acceleration, age, out=vel_out)
        vel_out += self.velocity
        seg_out[:] = self.position + (self.velocity + 0.5 * age * self.acceleration) * age
        acc_out[:] = self.acceleration
        return True
