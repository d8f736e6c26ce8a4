"""g(): the delivery point from the skeleton, pushed away by the perception uncertainty.

Paper section 3.1, eq. 3:  x_G = p_G' + (lambda .* sigma) .* u_safe, orientation kept.

Frames and terms (all in the robot base frame, metres):
- ``p_G'`` (nominal goal) = the handover hand's wrist keypoint + ``nominal_offset``; with
  ``nominal_offset = None`` it is ``nominal_distance_m`` from the wrist horizontally toward
  the robot's base axis, where an object held by the gripper meets an open palm.
- ``sigma`` = the wrist's per-axis std over the last 10 frames (``SkeletonFrame.std``),
  i.e. the paper's Table-1 uncertainty, measured live.
- ``u_safe`` = a configured unit vector, or (default) the unit vector *away from the
  human*: from the closest point of the person's trunk segment (neck -> mid hip) to
  ``p_G'``. Bright light gives sigma of a few mm and the goal stays at the hand; in the
  dark sigma grows to 1-10 cm and the goal moves away by ``lambda .* sigma .* u_safe``.
- The offset is bounded: its norm is scaled down to ``max_offset_m`` (reported as
  ``saturated``) so that a burst of false detections cannot send the goal across the
  workspace; the planner's reachability and f() still check the result.

``adapt_goal`` is pure: same frame and parameters, same goal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from handover.errors import ValidationError
from handover.task.skeleton import SkeletonFrame, wrist_name

__all__ = ["LightingParams", "GoalAdaptation", "GoalUnavailable", "adapt_goal",
           "away_from_human", "nominal_goal"]


class GoalUnavailable(ValidationError):
    """The frame does not (yet) allow a goal: wrist not detected, or its std unknown."""


# The trunk axis per layout: (top, bottom), each a keypoint or a pair to take the middle of.
_TRUNK = {
    "kinect_v2": ("SpineShoulder", "SpineBase"),
    "body_25": ("Neck", "MidHip"),
    "coco_18": ("Neck", ("RHip", "LHip")),
    "coco_17": (("right_shoulder", "left_shoulder"), ("right_hip", "left_hip")),
    "mediapipe_33": (("right_shoulder", "left_shoulder"), ("right_hip", "left_hip")),
}


def _point(frame: SkeletonFrame, spec) -> np.ndarray | None:
    if isinstance(spec, str):
        return frame.position(spec)
    a, b = frame.position(spec[0]), frame.position(spec[1])
    return None if a is None or b is None else 0.5 * (a + b)


@dataclass(frozen=True)
class LightingParams:
    """Tuning of g(). ``lam`` per base axis (dimensionless), ``u_safe`` None = away from
    the human, offsets in metres, ``min_confidence`` gates the wrist detection."""

    lam: tuple[float, float, float] = (1.0, 1.0, 1.0)
    u_safe: tuple[float, float, float] | None = None
    nominal_offset: tuple[float, float, float] | None = None
    nominal_distance_m: float = 0.10
    max_offset_m: float = 0.25
    hand: str = "right"
    min_confidence: float = 0.3

    def __post_init__(self) -> None:
        lam = np.asarray(self.lam, float)
        if lam.shape != (3,) or not np.all(np.isfinite(lam)) or np.any(lam < 0):
            raise ValidationError(f"lambda must be 3 finite values >= 0, got {self.lam}",
                                  field="lam", value=self.lam, allowed=">= 0")
        if self.u_safe is not None:
            u = np.asarray(self.u_safe, float)
            if u.shape != (3,) or not np.all(np.isfinite(u)) or np.linalg.norm(u) < 1e-9:
                raise ValidationError(f"u_safe must be a non-zero 3-vector, got {self.u_safe}",
                                      field="u_safe", value=self.u_safe)
        if not 0.0 < self.max_offset_m <= 1.0:
            raise ValidationError(f"max_offset_m must lie in (0, 1] m, got {self.max_offset_m}",
                                  field="max_offset_m", value=self.max_offset_m,
                                  allowed="(0, 1]")
        if not 0.0 <= self.nominal_distance_m <= 0.5:
            raise ValidationError("nominal_distance_m must lie in [0, 0.5] m",
                                  field="nominal_distance_m", value=self.nominal_distance_m,
                                  allowed="[0, 0.5]")


@dataclass(frozen=True)
class GoalAdaptation:
    """What g() decided: the goal, its parts, and the inputs it used."""

    position: np.ndarray   # x_G position, base frame
    nominal: np.ndarray    # p_G'
    wrist: np.ndarray
    sigma: np.ndarray      # wrist std per base axis
    u_safe: np.ndarray
    offset: np.ndarray     # x_G - p_G' (after the bound)
    saturated: bool


def away_from_human(frame: SkeletonFrame, point: np.ndarray) -> np.ndarray | None:
    """Unit vector from the closest point of the person's trunk to ``point`` (None if no
    trunk keypoints were detected or the point is on the trunk axis)."""
    top_spec, bottom_spec = _TRUNK[frame.layout]
    top, bottom = _point(frame, top_spec), _point(frame, bottom_spec)
    if top is None:
        return None
    if bottom is None:
        closest = top
    else:
        axis = bottom - top
        s = float(np.clip((point - top) @ axis / max(axis @ axis, 1e-12), 0.0, 1.0))
        closest = top + s * axis
    d = point - closest
    n = float(np.linalg.norm(d))
    return d / n if n > 1e-6 else None


def nominal_goal(wrist: np.ndarray, params: LightingParams = LightingParams()) -> np.ndarray:
    """p_G': the configured offset from the wrist (default: toward the robot's base axis)."""
    if params.nominal_offset is not None:
        return wrist + np.asarray(params.nominal_offset, float)
    toward = -np.array([wrist[0], wrist[1], 0.0])
    n = float(np.linalg.norm(toward))
    return wrist + (toward / n) * params.nominal_distance_m if n > 1e-6 else wrist.copy()


def adapt_goal(frame: SkeletonFrame, params: LightingParams = LightingParams()
               ) -> GoalAdaptation:
    """x_G from one tracked frame (``frame.std`` filled by ``StdTracker``).

    Raises ``GoalUnavailable`` when the wrist is missing, below the confidence gate, or its
    10-frame std is not known yet: the planner then waits for the next frame.
    """
    name = wrist_name(frame.layout, params.hand)
    i = frame.index(name)
    if not frame.valid[i] or frame.confidence[i] < params.min_confidence:
        raise GoalUnavailable(
            f"{name} not detected (confidence {frame.confidence[i]:.2f}, gate "
            f"{params.min_confidence:.2f})", field=name, value=float(frame.confidence[i]),
            allowed=f">= {params.min_confidence}")
    sigma = frame.std[i]
    if not np.all(np.isfinite(sigma)):
        raise GoalUnavailable(f"the std of {name} is not known yet (too few frames)",
                              field=f"std.{name}", value=sigma.tolist())
    wrist = frame.positions[i].copy()
    nominal = nominal_goal(wrist, params)
    if params.u_safe is not None:
        u = np.asarray(params.u_safe, float) / np.linalg.norm(params.u_safe)
    else:
        u = away_from_human(frame, nominal)
        if u is None:
            raise GoalUnavailable("no trunk keypoints to tell which way is away from the "
                                  "person; configure u_safe", field="u_safe")
    offset = np.asarray(params.lam, float) * sigma * u
    norm = float(np.linalg.norm(offset))
    saturated = norm > params.max_offset_m
    if saturated:
        offset *= params.max_offset_m / norm
    return GoalAdaptation(nominal + offset, nominal, wrist, sigma.copy(), u, offset,
                          saturated)
