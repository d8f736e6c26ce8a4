"""Speed and separation: the goal's speed scale bounded so that the arm can stop in time.

The safety filter alone cannot keep the margin against a person standing in the arm's
path when the arm arrives fast: its index wakes at a distance that grows with the
closing speed (the lab's FANUC gains: 0.3 m at 1 m/s), while the jerk-limited arm needs
about as much to stop (J1-J3 jerk bounds of 17-32 rad/s^3: 0.45 s and 0.2-0.3 m of
tool travel from 1.5 rad/s). ISO/TS 15066 answers this with speed and separation
monitoring: the robot moves no faster than it can stop within the separation it has.

Per robot/human pair within ``slow_m``, the speed it may close at is the one from which
it stops before the margin: ``v T + v^2 / (2 b) <= d - margin`` (reaction time ``T``,
deceleration ``b`` of the closing point). The fastest it could close at speed scale
``s`` is ``s * sum_j |n^T J|_j v_max_j``: every joint at its scaled limit, each in the
direction that closes the pair, so the bound holds whichever way the planner moves. The
scale is the smallest such bound over the pairs (at least ``min_scale``); the filter
still decides.

The person's own approach counts as in ISO/TS 15066's protective separation distance
(its S_h): a body part closing the pair at ``u`` m/s takes ``u T`` of it during the
reaction and ``u v / b`` more while the arm brakes from ``v``, so the arm may close at
the ``v`` with ``v T + v^2 / (2 b) + u v / b <= d - u T - margin``. ``u`` is the part of
the pair's rate ``n . v_rel`` that is not the arm's (``n^T J dq``), closing only: the
estimate the filter uses, which already drops a phantom retreat. Without it a person
walking at 0.5 m/s into the FANUC's delivery met an arm still at the arm-only bound's
speed and came to 0.031 m of it; with it 0.078 and 0.081 m (docs/reliability.md).

``d`` is the pair's distance one reaction time ahead at the arm's present closing speed
and acceleration (``n^T J dq``, ``n^T J ddq``): a jerk-limited joint that is
accelerating when its limit drops keeps gaining speed until its acceleration has turned
(J1 at 7.7 rad/s^2 and 30 rad/s^3: 1 rad/s more over 0.25 s). In the simulator, an arm
swinging home hard past a person 0.3 m from its base reached 1.9 rad/s on J1 with the
distance now, and cut 0.034 m into the torso; with the distance ahead it kept the margin.

Why not a scale linear in the distance (the first version): it ignored how fast the
arm can close a pair. On the way home past a person's torso it still allowed 0.58 of
full speed at 0.29 m, the forearm reached 1.5 rad/s on J1 toward the torso and the lab's
gains woke only at 0.1 m: 0.027 m of true clearance. The bound here allowed 0.3 there,
0.1 from 0.1 m, and the same scenario kept 0.085 m (docs/reliability.md).

The pairs are the filter's own (``PairKinematics`` of the tick before: its closest
candidates, distance with the perceived jitter's growth, ``n^T J``). The scale is
quantised down to ``STEP`` so that the planners of every level can be built before the
first tick.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["SeparationSpeed"]

STEP = 0.05


class SeparationSpeed:
    """``scale(pairs, v_max, dq, ddq)``: the speed scale the separation allows (1.0 when
    off).

    ``margin_m``: the filter's margin; ``slow_m``: pairs farther than this do not bound
    (0, or not outside the margin: off); ``min_scale``: the lowest scale it returns;
    ``reaction_s`` and ``decel_mps2``: the stopping model above.
    """

    def __init__(self, margin_m: float, slow_m: float, min_scale: float,
                 reaction_s: float = 0.1, decel_mps2: float = 2.0) -> None:
        self.margin_m = float(margin_m)
        self.slow_m = float(slow_m)
        self.min_scale = float(min_scale)
        self.reaction_s = float(reaction_s)
        self.decel_mps2 = float(decel_mps2)
        self.enabled = self.slow_m > self.margin_m
        self._gain = np.zeros(0)           # |n^T J| of one pair (no allocation per tick)

    @classmethod
    def from_safety(cls, safety) -> SeparationSpeed:
        """From a profile's ``[safety]`` (``daemon.profile.SafetyConfig``)."""
        return cls(safety.margin_m, safety.separation_slow_m, safety.separation_min_scale,
                   safety.separation_reaction_s, safety.separation_decel_mps2)

    def levels(self) -> list[float]:
        """Every scale ``scale`` can return."""
        if not self.enabled:
            return [1.0]
        lowest = self._quantise(self.min_scale)
        return [round(lowest + i * STEP, 2) for i in range(round((1.0 - lowest) / STEP) + 1)]

    def allowed_speed(self, distance: float, approach: float = 0.0) -> float:
        """The closing speed (m/s) from which the arm stops before the margin, the person
        closing the pair at ``approach`` m/s while it brakes (``distance`` is the one a
        reaction time ahead: the person's part of that is already in it)."""
        room = distance - self.margin_m
        if not room > 0.0:                 # NaN counts as no room
            return 0.0
        b = self.decel_mps2
        c = self.reaction_s + approach / b
        return b * (math.sqrt(c * c + 2.0 * room / b) - c)

    def scale(self, pairs, v_max: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> float:
        """The scale for the ``pairs.count`` pairs of ``pairs`` (``distance``, ``nJ``) at
        the unscaled joint speed limits ``v_max``, the arm moving at ``dq``, ``ddq``."""
        if not self.enabled:
            return 1.0
        bound = 1.0
        gain = self._gain
        if gain.shape != v_max.shape:
            gain = self._gain = np.zeros(v_max.shape)
        for i in range(pairs.count):
            nJ = pairs.nJ[i]
            rate = float(nJ @ dq)
            approach = _person_approach(pairs.p[i], pairs.v[i], rate)
            d = self._ahead(float(pairs.distance[i]), rate, float(nJ @ ddq), approach)
            if d >= self.slow_m:
                continue
            np.abs(nJ, out=gain)
            closing = float(gain @ v_max)                    # m/s at scale 1
            if not math.isfinite(d) or not math.isfinite(closing):
                return self._quantise(self.min_scale)
            if closing > 0.0:
                bound = min(bound, self.allowed_speed(d, approach) / closing)
        return self._quantise(max(bound, self.min_scale))

    def _ahead(self, d: float, rate: float, accel: float, approach: float) -> float:
        """The pair's distance one reaction time ahead, the arm closing it as it does now
        (only the closing parts of its rate and acceleration: opening counts for nothing)
        and the person at ``approach``."""
        t = self.reaction_s
        return d + (min(rate, 0.0) - approach) * t + 0.5 * min(accel, 0.0) * t * t

    @staticmethod
    def _quantise(scale: float) -> float:
        """Down to the next ``STEP`` (never faster than the bound), at least one step."""
        return round(max(math.floor(scale / STEP + 1e-9) * STEP, STEP), 2)


def _person_approach(p: np.ndarray, v: np.ndarray, arm_rate: float) -> float:
    """How fast (m/s, >= 0) the person closes a pair: its rate ``p . v / |p|`` (relative
    witness position and velocity) less the arm's part ``arm_rate``. ``arm_rate`` is at the
    arm's present speed, the pair's rate at the step before's: one step's change of the
    arm's speed (a few cm/s) is the error. A pair with no normal (|p| = 0 or not finite)
    gives 0; a non-finite velocity gives NaN, which ``scale`` turns into its floor."""
    norm = math.sqrt(float(p @ p))
    if not 1e-9 < norm < math.inf:
        return 0.0
    rate = float(p @ v) / norm
    return max(arm_rate - rate, 0.0) if math.isfinite(rate) else math.nan
