"""A run's clearance to the real person: the recorded robot states against the simulated
person's true pose (``handover/<robot>/sim/truth``, published by ``perception --source sim``).

Why a second distance: the state's ``min_distance`` is what the controller measured to the
person it *perceives*: sensor noise, and parts that the keypoint hold grows while a
keypoint is missing (a one-frame dropout grows a part by 2 m/s x 33 ms = 6.7 cm at once,
so the perceived distance can drop below the margin in one frame with nobody moving).
That is the right quantity for the controller to keep. Whether the robot came too close to
the person is answered against the person, which a simulated run knows exactly.

The pairs are judged as the controller judges them: nominal capsule radii, every robot
capsule against every part, except the goal's contact parts (the receiving hand and
forearm) while contact mode is on, where the controller allows transient contact at a
capped speed (``handover.rt_loop.contact``). Each state is
compared with the true pose interpolated to the state's time (both stamped on the host's
monotonic clock).

Who closed the gap: each state's guarded distance is also measured with the previous
state's joints against the same true pose. Where the robot's own step brought it closer
(``robot_closing``), a dip below the margin is the robot's doing; where it held still or
moved away, the person walked or leaned into it (ISO/TS 15066 speed and separation asks
the robot to be stopped or moving away when the person reaches it, which a person
faster than the arm can always beat). The summary gives both; the margin counts both.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from handover.record.profile import RunRecording

__all__ = ["Clearance", "true_clearance"]

_HOLD_S = 0.1        # a state holds until the next one, at most this long
_TRUTH_GAP_S = 0.1   # states farther than this from any true pose are not judged
_CLOSING_M = 1e-4    # the robot's step brought it at least this much closer


@dataclass
class Clearance:
    """Per judged state: time, distance over every pair, and over the guarded pairs."""

    t: np.ndarray            # state times (s, the recording's clock)
    full: np.ndarray         # every robot capsule x every part (m; < 0: penetration)
    guarded: np.ndarray      # the pairs the margin applies to (contact pairs left out)
    contact: np.ndarray      # contact mode on
    robot_closing: np.ndarray  # the robot's own step since the last state closed the gap

    def time_below(self, margin: float, where: np.ndarray | None = None) -> float:
        """Seconds the guarded distance was below ``margin`` (each state holds until the
        next, at most ``_HOLD_S``), in the states ``where`` marks (default: all)."""
        if len(self.t) < 2:
            return 0.0
        hold = np.minimum(np.diff(self.t), _HOLD_S)
        below = self.guarded[:-1] < margin
        if where is not None:
            below &= where[:-1]
        return float(hold[below].sum())

    def summary(self, margin: float) -> dict:
        """The figures a run reports about the real person."""
        if len(self.t) == 0:
            return {"judged_states": 0, "min_m": None, "min_guarded_m": None,
                    "time_below_margin_s": 0.0, "breached": False,
                    "min_guarded_robot_closing_m": None,
                    "time_below_margin_robot_closing_s": 0.0,
                    "breached_by_robot_motion": False}
        closing = self.guarded[self.robot_closing]
        return {"judged_states": int(len(self.t)),
                "min_m": round(float(self.full.min()), 4),
                "min_guarded_m": round(float(self.guarded.min()), 4),
                "time_below_margin_s": round(self.time_below(margin), 4),
                "breached": bool((self.guarded < margin).any()),
                "min_guarded_robot_closing_m": (round(float(closing.min()), 4)
                                                if closing.size else None),
                "time_below_margin_robot_closing_s": round(
                    self.time_below(margin, self.robot_closing), 4),
                "breached_by_robot_motion": bool((closing < margin).any())}


def true_clearance(run: RunRecording, robot_id: str) -> Clearance | None:
    """The clearance of ``run``'s states to its true poses (``run.truths``, decoded
    HumanFrames of ``sim/truth`` in time order); None when the run has none."""
    from handover.models import human_from_keypoints, load_robot
    from handover.models.distance import capsule_distances

    poses = [p for p in run.truths if all(c > 0.0 for c in p["confidence"])]
    if not poses:
        return None
    robot = load_robot(robot_id)
    data = robot.make_data()
    layout = poses[0]["layout"]
    times = np.array([p["t_capture"] for p in poses])
    keypoints = np.array([p["keypoints"] for p in poses], float)
    contact_parts = {g["goal_id"]: tuple(g.get("contact_parts", ())) for g in run.goals}
    def distances(q, human, exempt):
        data.update(np.asarray(q, float))
        d, _, _ = capsule_distances(data.capsule_segments, data.capsule_radii,
                                    human.segments, human.radii)
        return float(d.min()), float(np.where(exempt, np.inf, d).min())

    rows: list[tuple[float, float, float, bool, bool]] = []
    previous_q = None
    for state in run.states:
        pose = _pose_at(times, keypoints, state["t"])
        if pose is None:
            previous_q = state["q"]
            continue
        human = human_from_keypoints(layout, pose)
        parts = contact_parts.get(state["goal_id"], ()) if state.get("contact") else ()
        exempt = np.array([bool(parts) and set(name.split("+")) <= set(parts)
                           for name in human.names])
        full, guarded = distances(state["q"], human, exempt)
        closing = (previous_q is not None
                   and guarded < distances(previous_q, human, exempt)[1] - _CLOSING_M)
        rows.append((state["t"], full, guarded, bool(parts), closing))
        previous_q = state["q"]
    if not rows:
        return None
    t, full, guarded, contact, closing = (np.array(col) for col in zip(*rows))
    return Clearance(t=t, full=full, guarded=guarded, contact=contact.astype(bool),
                     robot_closing=closing.astype(bool))


def _pose_at(times: np.ndarray, keypoints: np.ndarray, t: float) -> np.ndarray | None:
    """The true keypoints at ``t``, linear between the two poses around it; None when
    no pose is within ``_TRUTH_GAP_S``."""
    i = bisect.bisect_right(times, t)
    if i == 0:
        return keypoints[0] if times[0] - t <= _TRUTH_GAP_S else None
    if i == len(times):
        return keypoints[-1] if t - times[-1] <= _TRUTH_GAP_S else None
    t0, t1 = times[i - 1], times[i]
    if t1 - t0 > 2 * _TRUTH_GAP_S:
        return None
    s = (t - t0) / (t1 - t0) if t1 > t0 else 0.0
    return keypoints[i - 1] + s * (keypoints[i] - keypoints[i - 1])
