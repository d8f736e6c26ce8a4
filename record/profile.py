"""From a recording to the paper's figures: the handover profile and the capsule scene.

A recording holds the robot state (joints, minimum distance, the goal being tracked), the
joint goals, the human frames and the planner's phase changes and adaptation reports.
The end-effector path and the capsules are recomputed from the joints with the robot
model, so the figures show exactly the geometry the controllers used.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from handover.errors import HandoverError
from handover.record.mcap_file import read_recording
from handover.record.plot import BandSpan, Profile, plot_capsule_scene, plot_profile

if TYPE_CHECKING:
    from handover.record.clearance import Clearance

__all__ = ["RunRecording", "load_run", "profile_of", "render_figures"]


@dataclass
class RunRecording:
    """The streams of one robot in a recording, as decoded JSON objects in time order."""

    robot: str
    states: list[dict]
    goals: list[dict]
    humans: list[dict]
    phases: list[dict]
    adaptations: list[dict]
    events: list[dict]
    truths: list[dict] = field(default_factory=list)   # the simulated person's true poses


def load_run(path: str | Path, robot: str | None = None) -> RunRecording:
    """Read a recording; ``robot`` picks one robot when several were recorded."""
    streams: dict[str, dict[str, list]] = {}
    for message in read_recording(path):
        parts = message.topic.split("/", 2)
        if len(parts) < 3 or parts[0] != "handover":
            continue
        streams.setdefault(parts[1], {}).setdefault(parts[2], []).append(message.data)
    if not streams:
        raise HandoverError(f"{path}: no handover messages in this recording")
    if robot is None:
        if len(streams) > 1:
            raise HandoverError(f"{path}: several robots recorded ({', '.join(sorted(streams))}); "
                                "choose one with --robot")
        robot = next(iter(streams))
    if robot not in streams:
        raise HandoverError(f"{path}: robot '{robot}' is not in this recording "
                            f"(it has {', '.join(sorted(streams))})")
    s = streams[robot]
    run = RunRecording(robot, s.get("state", []), s.get("goal", []), s.get("human", []),
                       s.get("task/events", []), s.get("task/adaptation", []), s.get("events", []),
                       s.get("sim/truth", []))
    if not run.states:
        raise HandoverError(f"{path}: no state messages of robot '{robot}'")
    return run


def _bands(run: RunRecording, t0: float, t_end: float) -> list[BandSpan]:
    spans: list[BandSpan] = []
    band, start = "idle", t0
    for change in run.phases:
        if change["band"] != band:
            if change["t"] > start:
                spans.append(BandSpan(start - t0, change["t"] - t0, band))
            band, start = change["band"], change["t"]
    spans.append(BandSpan(start - t0, t_end - t0, band))
    return spans


def profile_of(run: RunRecording, robot_id: str, margin: float, *,
               max_points: int = 4000, clearance: Clearance | None = None) -> Profile:
    """The handover profile of ``run``; ``robot_id`` selects the kinematic model.
    ``clearance``: the run's true clearance if the caller has it (computed otherwise)."""
    from handover.models import load_robot

    robot = load_robot(robot_id)
    data = robot.make_data()
    step = max(1, len(run.states) // max_points)
    states = run.states[::step]
    t0 = states[0]["t"]
    goals = {g["goal_id"]: np.asarray(g["q"], float) for g in run.goals}
    n = len(states)
    q = np.array([s["q"] for s in states], float)
    q_ref = np.full_like(q, np.nan)
    ee = np.zeros((n, 3))
    ee_goal = np.full((n, 3), np.nan)
    goal_ee: dict[int, np.ndarray] = {}
    for i, s in enumerate(states):
        data.update(q[i])
        ee[i] = data.frame_position(robot.ee_frame)
        goal = goals.get(s["goal_id"])
        if goal is not None and goal.shape == q[i].shape:
            q_ref[i] = goal
            if s["goal_id"] not in goal_ee:
                data.update(goal)
                goal_ee[s["goal_id"]] = data.frame_position(robot.ee_frame).copy()
            ee_goal[i] = goal_ee[s["goal_id"]]
    distance = np.array([np.nan if s["min_distance"] is None else s["min_distance"] for s in states])
    t = np.array([s["t"] for s in states]) - t0
    return Profile(t=t, min_distance=distance, margin=margin, q=q, q_ref=q_ref, ee=ee,
                   ee_goal=ee_goal, bands=_bands(run, t0, states[-1]["t"]),
                   joint_names=robot.joint_names, title=f"{run.robot} ({robot_id})",
                   true_distance=_true_distance(run, robot_id, t + t0, clearance))


def _true_distance(run: RunRecording, robot_id: str, t: np.ndarray,
                   clearance: Clearance | None) -> np.ndarray | None:
    """The guarded distance to the true person at the profile's times (NaN outside)."""
    if clearance is None and run.truths:
        from handover.record.clearance import true_clearance

        clearance = true_clearance(run, robot_id)
    if clearance is None:
        return None
    return np.interp(t, clearance.t, clearance.guarded, left=np.nan, right=np.nan)


def _capsules_at(robot, data, q) -> tuple[np.ndarray, np.ndarray]:
    data.update(np.asarray(q, float))
    return np.array(data.capsule_segments), np.array(data.capsule_radii)


def _human_before(run: RunRecording, t: float):
    from handover.models import human_from_keypoints

    frames = [h for h in run.humans if h["t_capture"] <= t] or run.humans[:1]
    if not frames:
        return None
    frame = frames[-1]
    keypoints = [kp if c > 0 else None for kp, c in zip(frame["keypoints"], frame["confidence"])]
    human = human_from_keypoints(frame["layout"], keypoints)
    return np.asarray(human.segments), np.asarray(human.radii)


def render_figures(source: str | Path | RunRecording, out_dir: str | Path, *, robot_id: str,
                   margin: float, robot: str | None = None,
                   clearance: Clearance | None = None) -> list[Path]:
    """Write ``profile.png`` and, when the run has an adaptation, ``capsules.png``.
    ``source``: an MCAP file, or a recording already read (the demo has read it for its
    summary, as it has computed the true ``clearance``: neither is done twice)."""
    from handover.models import load_robot

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run = source if isinstance(source, RunRecording) else load_run(source, robot)
    written = [plot_profile(profile_of(run, robot_id, margin, clearance=clearance),
                            out / "profile.png")]
    if run.adaptations:
        model = load_robot(robot_id)
        data = model.make_data()
        adaptation = max(run.adaptations, key=lambda a: a["d_adapted"] - a["d_nominal"])
        human = _human_before(run, adaptation["t"])
        if human is not None:
            written.append(plot_capsule_scene(
                out / "capsules.png", human=human,
                robot_initial=_capsules_at(model, data, adaptation["q_nominal"]),
                robot_adapted=_capsules_at(model, data, adaptation["q_adapted"]),
                goal=np.asarray(adaptation["goal_position"]),
                title=(f"d: {adaptation['d_nominal']:.3f} m (IK) -> "
                       f"{adaptation['d_adapted']:.3f} m (adapted)")))
    return written
