"""Skeleton frames in the robot base frame, and the paper's 10-frame uncertainty.

Every perception source (simulated person, replay, RealSense) produces the same thing: a
``SkeletonFrame`` holding, per keypoint of one named layout, a position in the robot
base frame (metres), a detection confidence in [0, 1] and a validity flag. A dropout is
``valid = False`` with a NaN position, never a stale value.

``StdTracker`` adds the uncertainty the paper uses (section 3.1, Table 1): the standard
deviation of each keypoint, per base-frame axis, over the last ``window`` (10) frames.
Samples below the confidence gate or invalid are left out; with fewer than
``min_samples`` accepted samples in the window the std is NaN, meaning "unknown", which
g() treats as "no goal yet". The std includes real motion: a person walking has a large
std, which is what the paper's metric does too (see docs/task.md).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from handover.errors import ValidationError
from handover.models.human import LAYOUTS

__all__ = ["SkeletonFrame", "StdTracker", "LAYOUT_KEYPOINTS", "keypoint_names", "wrist_name"]

# Keypoint orders of the layouts the sources produce: the models' tables (robots.md
# section 3.3), so a frame's keypoints feed human_from_keypoints unchanged.
LAYOUT_KEYPOINTS: dict[str, tuple[str, ...]] = dict(LAYOUTS)

_WRISTS = {
    "kinect_v2": {"right": "WristRight", "left": "WristLeft"},
    "body_25": {"right": "RWrist", "left": "LWrist"},
    "coco_18": {"right": "RWrist", "left": "LWrist"},
    "coco_17": {"right": "right_wrist", "left": "left_wrist"},
    "mediapipe_33": {"right": "right_wrist", "left": "left_wrist"},
}


def keypoint_names(layout: str) -> tuple[str, ...]:
    """The keypoint names of ``layout`` in order; a ValidationError names the known ones."""
    try:
        return LAYOUT_KEYPOINTS[layout]
    except KeyError:
        raise ValidationError(
            f"unknown keypoint layout '{layout}'; known: {', '.join(LAYOUT_KEYPOINTS)}",
            field="layout", value=layout, allowed=", ".join(LAYOUT_KEYPOINTS)) from None


def wrist_name(layout: str, side: str = "right") -> str:
    """The name of the person's right (or left) wrist keypoint in ``layout``."""
    keypoint_names(layout)
    if side not in ("right", "left"):
        raise ValidationError(f"hand side must be 'right' or 'left', got '{side}'",
                              field="hand", value=side, allowed="right, left")
    return _WRISTS[layout][side]


@dataclass(frozen=True, eq=False)
class SkeletonFrame:
    """One detection of one person, in the robot base frame.

    ``positions`` (K, 3) metres (NaN where not valid), ``confidence`` (K,) in [0, 1],
    ``valid`` (K,) bool, ``std`` (K, 3) metres over the last frames (NaN = unknown; all NaN
    until a tracker filled it). ``capture_time`` is the sensor's capture time in seconds on
    ``clock`` ("monotonic" for live sources, "recording" for replayed files, "sim" for the
    simulated person's timeline).
    """

    layout: str
    positions: np.ndarray
    confidence: np.ndarray
    valid: np.ndarray
    capture_time: float
    frame_id: int
    source: str
    clock: str = "monotonic"
    std: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        names = keypoint_names(self.layout)
        k = len(names)
        pos = np.asarray(self.positions, dtype=float).reshape(k, 3)
        conf = np.asarray(self.confidence, dtype=float).reshape(k)
        valid = np.asarray(self.valid, dtype=bool).reshape(k) & np.isfinite(pos).all(axis=1)
        pos = np.where(valid[:, None], pos, np.nan)
        std = (np.full((k, 3), np.nan) if self.std is None
               else np.asarray(self.std, dtype=float).reshape(k, 3))
        if not math.isfinite(self.capture_time):
            raise ValidationError("capture_time must be finite", field="capture_time",
                                  value=self.capture_time)
        if np.any((conf < 0) | (conf > 1) | ~np.isfinite(conf)):
            raise ValidationError("confidence must lie in [0, 1]", field="confidence",
                                  value=conf.tolist(), allowed="[0, 1]")
        for name, arr in (("positions", pos), ("confidence", conf), ("valid", valid),
                          ("std", std)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def names(self) -> tuple[str, ...]:
        return LAYOUT_KEYPOINTS[self.layout]

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise ValidationError(f"layout '{self.layout}' has no keypoint '{name}'",
                                  field="keypoint", value=name) from None

    def position(self, name: str) -> np.ndarray | None:
        """The keypoint's base-frame position, or None when it was not detected."""
        i = self.index(name)
        return self.positions[i].copy() if self.valid[i] else None

    def keypoint_dict(self, min_confidence: float = 0.0) -> dict[str, list[float]]:
        """{name: [x, y, z]} of the valid keypoints at or above ``min_confidence``."""
        return {n: self.positions[i].tolist() for i, n in enumerate(self.names)
                if self.valid[i] and self.confidence[i] >= min_confidence}

    def to_human(self, *, min_confidence: float = 0.3, missing: str = "inflate", radii=None):
        """The person as capsules (``handover.models.HumanCapsules``) for d(q, E): the
        keypoints at or above ``min_confidence``; parts with a missing end are inflated
        around the nearest known joint (or dropped, ``missing="drop"``)."""
        from handover.models import human_from_keypoints
        return human_from_keypoints(self.layout, self.keypoint_dict(min_confidence),
                                    radii=radii, missing=missing)

    def with_std(self, std: np.ndarray) -> SkeletonFrame:
        return SkeletonFrame(self.layout, self.positions, self.confidence, self.valid,
                             self.capture_time, self.frame_id, self.source, self.clock, std)

    def to_json_dict(self) -> dict:
        """The JSON-lines record (docs/task.md): NaN becomes null, names keyed."""
        def clean(v: np.ndarray) -> list | None:
            return None if not np.all(np.isfinite(v)) else [float(x) for x in v]
        return {
            "layout": self.layout, "frame_id": self.frame_id, "source": self.source,
            "clock": self.clock, "capture_time": self.capture_time,
            "keypoints": {n: clean(self.positions[i]) for i, n in enumerate(self.names)},
            "confidence": {n: float(self.confidence[i]) for i, n in enumerate(self.names)},
            "std": {n: clean(self.std[i]) for i, n in enumerate(self.names)},
        }

    @classmethod
    def from_keypoints(cls, layout: str, keypoints: Mapping[str, Sequence[float] | None],
                       confidence: Mapping[str, float] | None = None, *,
                       capture_time: float, frame_id: int, source: str,
                       clock: str = "monotonic") -> SkeletonFrame:
        """Build a frame from {name: xyz or None}; names not in the layout are an error."""
        names = keypoint_names(layout)
        unknown = sorted(set(keypoints) - set(names))
        if unknown:
            raise ValidationError(
                f"keypoints {unknown} are not in layout '{layout}'", field="keypoints",
                value=unknown, allowed=", ".join(names))
        pos = np.full((len(names), 3), np.nan)
        conf = np.zeros(len(names))
        for i, n in enumerate(names):
            v = keypoints.get(n)
            if v is not None:
                pos[i] = np.asarray(v, dtype=float).reshape(3)
                conf[i] = 1.0 if confidence is None else float(confidence.get(n, 0.0))
        return cls(layout, pos, conf, np.isfinite(pos).all(axis=1), capture_time, frame_id,
                   source, clock)


class StdTracker:
    """Per-keypoint, per-axis standard deviation over the last ``window`` frames.

    The paper's uncertainty (section 3.1: "calculated based on the detected right wrist
    position in 10 consecutive frames"). Population std (ddof=0) is not used: the sample
    std (ddof=1) is the unbiased variance estimate over so few frames.
    """

    def __init__(self, layout: str, window: int = 10, min_samples: int = 3,
                 min_confidence: float = 0.3) -> None:
        if window < 2:
            raise ValidationError("std window must be at least 2 frames", field="window",
                                  value=window, allowed=">= 2")
        if not 2 <= min_samples <= window:
            raise ValidationError(f"min_samples must lie in [2, {window}]",
                                  field="min_samples", value=min_samples)
        self.layout = layout
        self.window = window
        self.min_samples = min_samples
        self.min_confidence = min_confidence
        self._k = len(keypoint_names(layout))
        self._history: deque[np.ndarray] = deque(maxlen=window)

    def reset(self) -> None:
        self._history.clear()

    def update(self, frame: SkeletonFrame) -> SkeletonFrame:
        """Push ``frame`` and return it with ``std`` filled from the window ending at it."""
        if frame.layout != self.layout:
            raise ValidationError(
                f"frame layout '{frame.layout}' differs from the tracker's '{self.layout}'",
                field="layout", value=frame.layout, allowed=self.layout)
        accepted = frame.valid & (frame.confidence >= self.min_confidence)
        self._history.append(np.where(accepted[:, None], frame.positions, np.nan))
        stack = np.stack(self._history)                     # (n, K, 3)
        count = np.isfinite(stack[:, :, 0]).sum(axis=0)     # (K,)
        std = np.full((self._k, 3), np.nan)
        enough = count >= self.min_samples
        if np.any(enough):
            std[enough] = np.nanstd(stack[:, enough, :], axis=0, ddof=1)
        return frame.with_std(std)
