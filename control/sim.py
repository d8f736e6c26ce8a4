"""A small closed-loop simulator, no I/O: robot + controller + safety filter + moving human.

Each cycle: the human moves along its path; perception frames reach
``HumanMotionEstimator`` at ``human_rate_hz`` (30 Hz like the camera pipeline, no
latency); the tick sees the human extrapolated from the estimator (what the real loop
sees), the robot state is the tick's output (the robot follows its command exactly).
The log records the *true* minimum robot-human surface distance every cycle, computed
against the human's real position, so the tests measure what matters.

``LinearApproach`` is the test human: a capsule body that walks along a direction at a
constant speed and stops at its destination with a finite deceleration.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from handover.control.human_motion import HumanMotionEstimator
from handover.control.pipeline import HumanState, TickInput, TickOutput
from handover.control.safe_set import SafetyResult
from handover.models import robot_human_distance

__all__ = ["LinearApproach", "SimLog", "simulate"]


@dataclass(frozen=True)
class LinearApproach:
    """Capsules ``segments`` (M, 2, 3) at their *final* pose; they start ``distance`` m
    back along ``direction`` and move toward the final pose at ``speed`` m/s, braking at
    ``deceleration`` m/s^2 to stop there; ``start_time`` delays the walk."""

    segments: np.ndarray
    radii: np.ndarray
    direction: np.ndarray
    speed: float
    distance: float
    deceleration: float = 4.0
    start_time: float = 0.0

    def __post_init__(self) -> None:
        d = np.asarray(self.direction, float)
        object.__setattr__(self, "direction", d / np.linalg.norm(d))
        object.__setattr__(self, "segments", np.asarray(self.segments, float))
        object.__setattr__(self, "radii", np.asarray(self.radii, float))

    def travelled(self, t: float) -> float:
        """Path length covered at ``t``; negative before ``start_time`` (walking already)."""
        v, a, D = self.speed, self.deceleration, self.distance
        t = t - self.start_time
        brake = v * v / (2 * a)
        t_cruise = max(0.0, (D - brake) / v)
        if t <= t_cruise:
            return v * t
        tau = min(t - t_cruise, v / a)
        return min(D, v * t_cruise + v * tau - 0.5 * a * tau * tau)

    def arrival_time(self) -> float:
        v, a, D = self.speed, self.deceleration, self.distance
        return self.start_time + max(0.0, (D - v * v / (2 * a)) / v) + v / a

    def segments_at(self, t: float) -> np.ndarray:
        offset = (self.travelled(t) - self.distance) * self.direction
        return self.segments + offset


class _HumanTruth:
    __slots__ = ("segments", "radii")

    def __init__(self, segments, radii) -> None:
        self.segments = segments
        self.radii = radii

    def __len__(self) -> int:
        return len(self.radii)


@dataclass
class SimLog:
    t: np.ndarray
    q: np.ndarray
    min_distance: np.ndarray          # true surface distance, m
    safety: np.ndarray                # SafetyResult per cycle
    u: np.ndarray
    max_slack: np.ndarray
    final_q: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def worst_distance(self) -> float:
        return float(self.min_distance.min())

    @property
    def worst_time(self) -> float:
        return float(self.t[int(np.argmin(self.min_distance))])

    def count(self, result: SafetyResult) -> int:
        return int((self.safety == int(result)).sum())


def simulate(tick, q0, goal, human: LinearApproach, duration: float, *,
             human_rate_hz: float = 30.0, goal_time: float = 0.0,
             before_step: Callable[[object, TickInput], None] | None = None) -> SimLog:
    """Run ``tick`` (``FanucTick``/``KinovaTick``) for ``duration`` s from rest at ``q0``;
    the goal is ``q0`` until ``goal_time``, then ``goal``. ``before_step(tick, inp)`` runs
    before every step, with the input it will take (what the rt loop does around the
    tick, e.g. speed and separation choosing the planner)."""
    robot = tick.robot
    n = robot.nq
    dt = tick.dt
    m = human.segments.shape[0]
    hs = HumanState(m, human.radii)
    inp = TickInput(n, hs)
    out = TickOutput(n)
    inp.q[:] = q0
    inp.goal[:] = q0
    est = HumanMotionEstimator(m, **tick.HUMAN_ESTIMATE)
    truth_data = robot.make_data()
    steps = int(math.ceil(duration / dt))
    log_t = np.zeros(steps)
    log_q = np.zeros((steps, n))
    log_d = np.zeros(steps)
    log_s = np.zeros(steps, dtype=int)
    log_u = np.zeros((steps, n))
    log_slack = np.zeros(steps)
    frame_dt = 1.0 / human_rate_hz
    # perception was already running before t = 0: the estimator starts warm
    next_frame = -est.window * frame_dt
    for k in range(steps):
        t = k * dt
        if t >= goal_time:
            inp.goal[:] = goal
        while next_frame <= t + 1e-12:
            est.update(next_frame, human.segments_at(next_frame))
            next_frame += frame_dt
        if not est.state_at(t, hs.segments, hs.velocity, hs.acceleration):
            raise RuntimeError(f"simulated perception is stale at t = {t:.3f} s")
        if before_step is not None:
            before_step(tick, inp)
        tick.step(inp, out)
        inp.q[:] = out.q
        inp.dq[:] = out.dq
        inp.ddq[:] = out.ddq
        # true distance after the move, against where the human really is then
        truth_data.update(inp.q)
        true_h = _HumanTruth(human.segments_at(t + dt), human.radii)
        log_d[k] = robot_human_distance(truth_data, true_h, k=1).min_distance
        log_t[k] = t + dt
        log_q[k] = inp.q
        log_s[k] = int(out.safety)
        log_u[k] = out.u
        log_slack[k] = out.max_slack
    return SimLog(t=log_t, q=log_q, min_distance=log_d, safety=log_s, u=log_u,
                  max_slack=log_slack, final_q=inp.q.copy())


HUMAN_PARTS = ("hand", "forearm", "upper_arm", "torso", "head")
HUMAN_RADII = (0.08, 0.07, 0.10, 0.22, 0.12)   # models/data/human.json defaults


def reaching_human(hand_tip, facing) -> tuple[np.ndarray, np.ndarray]:
    """A person reaching one horizontal arm toward the robot: (segments (5, 2, 3), radii).

    ``hand_tip`` is the fingertip position; ``facing`` the horizontal direction from the
    person toward the robot. Hand 0.12 m, forearm 0.28 m, upper arm 0.28 m, the torso
    axis 0.18 m to the side of the shoulder and 0.1 m behind it, the head above it.
    """
    h = np.asarray(hand_tip, float)
    f = np.asarray(facing, float)
    f = np.array([f[0], f[1], 0.0]) / np.linalg.norm(f[:2])
    back = -f
    side = np.cross(np.array([0.0, 0.0, 1.0]), f)
    wrist = h + 0.12 * back
    elbow = wrist + 0.28 * back
    shoulder = elbow + 0.28 * back
    mid = shoulder + 0.10 * back + 0.18 * side
    segs = np.array([
        [h, wrist],
        [wrist, elbow],
        [elbow, shoulder],
        [mid - np.array([0, 0, 0.55]), mid - np.array([0, 0, 0.05])],
        [mid + np.array([0, 0, 0.22]), mid + np.array([0, 0, 0.22])],
    ])
    return segs, np.array(HUMAN_RADII)


APPROACH_DIRECTIONS = {            # walking direction of the person (robot base frame)
    "front": (-1.0, 0.0, 0.0),
    "front-left": (-1.0, -1.0, 0.0),
    "left": (0.0, -1.0, 0.0),
    "front-right": (-1.0, 1.0, 0.0),
}

# The arm sweeps joint 1 from -1.2 to +1.2 rad in front of itself; the person walks
# 1.5 m and stops with the hand in the middle of the sweep, at the forearm's height,
# just before the arm gets there: without a safety filter the arm hits the hand.
_SWEEPS = {
    "fanuc_lrmate200id7l": dict(q0=(-1.2, 0.3, -0.2, 0.0, -1.2, 0.0), hand=(0.66, 0.0, 0.55),
                                t_pass=1.0, settle=3.0),
    "kinova_gen3_7dof": dict(q0=(-1.2, 0.5, 0.0, 1.8, 0.0, 0.8, 0.0), hand=(0.50, 0.0, 0.25),
                             t_pass=1.9, settle=3.0),
}


def sweep_scenario(robot_id: str, direction: str, speed: float) -> dict:
    """The closed-loop test case: q0, goal, the walking person and the run length."""
    spec = _SWEEPS[robot_id]
    q0 = np.array(spec["q0"])
    goal = q0.copy()
    goal[0] = -q0[0]
    segs, radii = reaching_human(spec["hand"], (-1.0, 0.0, 0.0))
    walk = np.array(APPROACH_DIRECTIONS[direction])
    probe = LinearApproach(segs, radii, walk, speed, distance=1.5)
    arrival = probe.arrival_time()
    lead = spec["t_pass"] - 0.2                 # the hand is there 0.2 s before the arm
    human = LinearApproach(segs, radii, walk, speed, distance=1.5, start_time=max(0.0, lead - arrival))
    goal_time = max(0.0, arrival - lead)
    return dict(q0=q0, goal=goal, human=human, goal_time=goal_time,
                duration=goal_time + spec["settle"])


def run_sweep(tick, robot_id: str, direction: str, speed: float, *,
              human_rate_hz: float = 30.0) -> SimLog:
    """``sweep_scenario`` run closed-loop with ``tick`` (a FanucTick or KinovaTick)."""
    sc = sweep_scenario(robot_id, direction, speed)
    return simulate(tick, sc["q0"], sc["goal"], sc["human"], sc["duration"],
                    human_rate_hz=human_rate_hz, goal_time=sc["goal_time"])
