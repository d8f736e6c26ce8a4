"""Speed and separation: the goal's speed scale lowered as the arm nears the person.

The safety filter alone cannot keep the margin against a person standing in the arm's
path when the arm arrives fast: its index wakes at a distance that grows with the
closing speed (the lab's FANUC gains: 0.3 m at 1 m/s), while the jerk-limited arm needs
about as much to stop (J1-J3 jerk bounds of 17-32 rad/s^3: 0.45 s and 0.2-0.3 m of
tool travel from 1.5 rad/s). A run drove the gripper to 5 mm of the torso of a person
leaning over the arm's way home. ISO/TS 15066 answers this with speed and separation
monitoring: the closer the person, the slower the robot. Here the tracking speed scale
falls linearly from 1 at ``slow_m`` of surface distance to ``min_scale`` at the margin,
so the arm is already slow where the filter takes over; the filter still decides.

The distance is the one the margin applies to (``TickOutputs.body_distance``: every
pair but a delivery's contact parts), from the update before. The scale is quantised
to ``STEP`` so that the planners of every level can be built before the first tick.
"""

from __future__ import annotations

import math

__all__ = ["SeparationSpeed"]

STEP = 0.05


class SeparationSpeed:
    """``scale(distance)``: the speed scale the separation allows (1.0 when off)."""

    def __init__(self, margin_m: float, slow_m: float, min_scale: float) -> None:
        self.margin_m = float(margin_m)
        self.slow_m = float(slow_m)
        self.min_scale = float(min_scale)
        self.enabled = self.slow_m > self.margin_m

    @classmethod
    def from_safety(cls, safety) -> SeparationSpeed:
        """From a profile's ``[safety]`` (``daemon.profile.SafetyConfig``)."""
        return cls(safety.margin_m, safety.separation_slow_m, safety.separation_min_scale)

    def levels(self) -> list[float]:
        """Every scale ``scale`` can return."""
        if not self.enabled:
            return [1.0]
        lowest = self._quantise(self.min_scale)
        return [round(lowest + i * STEP, 2) for i in range(round((1.0 - lowest) / STEP) + 1)]

    def scale(self, distance: float) -> float:
        if not self.enabled or distance >= self.slow_m:
            return 1.0
        if not math.isfinite(distance) or distance <= self.margin_m:
            return self._quantise(self.min_scale)      # NaN counts as close
        fraction = (distance - self.margin_m) / (self.slow_m - self.margin_m)
        return self._quantise(self.min_scale + (1.0 - self.min_scale) * fraction)

    @staticmethod
    def _quantise(scale: float) -> float:
        """Down to the next ``STEP`` (never faster than the line), at least one step."""
        return round(max(math.floor(scale / STEP + 1e-9) * STEP, STEP), 2)
