"""Per-keypoint hold: a keypoint missing for a frame or two stays where it was last seen.

Why: ``human_from_keypoints(missing="inflate")`` covers a limb with an unknown joint by one
sphere that reaches the whole limb's length in any pose. That is right for a joint that is
really gone, and wrong for the single-frame dropouts every skeleton tracker has: one lost
elbow turns the arm into a ~0.7 m sphere, the robot at rest reads a negative distance and
the safety filter evades a body that did not move. A tracker instead holds the last
detection for a short while, and so does this module, without giving up the guarantee:

- a keypoint not detected in this frame (confidence at or below the gate, not finite, or
  the (0, 0, 0) "not detected" value) but detected ``age`` <= ``hold_s`` ago is filled
  with its last detected position;
- every part whose capsule is built from a filled keypoint has its radius grown by
  ``speed_mps * age``: no point of the body moves faster than ``speed_mps``, so the grown
  capsule contains every place the real part can have reached since its last detection;
- a keypoint older than ``hold_s`` is missing as before (inflated sphere, or the frame is
  refused when the head or torso cannot be built).

``speed_mps`` defaults to 2.0 m/s, the hand/arm approach speed ISO 13855 prescribes for
safety distances (its K = 2000 mm/s; 1600 mm/s is its walking speed), which is also what
``HumanMotionEstimator`` treats as real human motion.

Ages are intervals between the capture of this frame and of the keypoint's last detection,
measured twice: on the sender's clock (``t_capture`` of the same stream) and on ours (the
restamped capture times, which include the transport's jitter); the larger is used, so
neither a late delivery nor a slow clock makes a held keypoint look younger. A capture time
earlier than the previous frame's means a new stream (perception restarted, or another
host): everything held is forgotten, as it is when the layout changes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from handover.models.human import LAYOUTS, HumanCapsules, default_radii, human_from_keypoints
# Which keypoints each part's ends are built from. models/human.py keeps these tables
# private; they are read here, not copied, so the hold follows any change of a layout.
from handover.models.human import _PARTS, _SOURCES

__all__ = ["KeypointHold", "HeldKeypoints", "DEFAULT_HOLD_S", "DEFAULT_HUMAN_SPEED_MPS"]

DEFAULT_HOLD_S = 0.3            # 9 frames at 30 Hz: a tracker's usual coasting time
DEFAULT_HUMAN_SPEED_MPS = 2.0   # ISO 13855 hand/arm approach speed (K = 2000 mm/s)
_HELD_CONFIDENCE = 1.0          # a filled row must pass the gate; its doubt is in the radius


class HeldKeypoints:
    """One frame after the hold: ``rows`` for ``human_from_keypoints`` ((x, y, z, c) per
    keypoint of ``layout``), ``age_s`` per keypoint (0 detected now, the time since its
    last detection when ``filled`` from the hold, inf missing)."""

    __slots__ = ("layout", "rows", "age_s", "filled")

    def __init__(self, layout: str, rows: list[tuple[float, float, float, float]],
                 age_s: np.ndarray, filled: np.ndarray) -> None:
        self.layout = layout
        self.rows = rows
        self.age_s = age_s
        self.filled = filled

    @property
    def anything_known(self) -> bool:
        """Whether any keypoint is detected now or held."""
        return bool(np.isfinite(self.age_s).any())


class KeypointHold:
    """The last detection of every keypoint of one perception stream (see module doc).

    ``fill`` takes each frame in order and returns it with held keypoints filled in;
    ``capsules`` builds the human from that with the grown radii.
    """

    def __init__(self, hold_s: float = DEFAULT_HOLD_S,
                 speed_mps: float = DEFAULT_HUMAN_SPEED_MPS,
                 min_confidence: float = 0.0) -> None:
        self.hold_s = float(hold_s)
        self.speed_mps = float(speed_mps)
        self.min_confidence = float(min_confidence)
        self._radii = default_radii()
        self.reset()

    def reset(self, layout: str | None = None) -> None:
        """Forget every detection (a new stream)."""
        self._layout = layout
        self._last_capture = -math.inf
        k = len(LAYOUTS[layout]) if layout is not None else 0
        self._position = np.zeros((k, 3))
        self._seen_sender = np.full(k, -math.inf)   # capture times of the last detections
        self._seen_local = np.full(k, -math.inf)

    def fill(self, layout: str, keypoints: Sequence[Sequence[float]],
             confidence: Sequence[float], t_capture: float, t_local: float) -> HeldKeypoints:
        """Remember this frame's detections and fill its missing keypoints from the hold.

        ``t_capture``: the frame's capture time on the sender's clock; ``t_local``: the
        same instant on ours. The frame must already be checked (layout known, lengths)."""
        if layout != self._layout or t_capture < self._last_capture:
            self.reset(layout)
        self._last_capture = t_capture
        points = np.asarray(keypoints, dtype=float).reshape(-1, 3)
        conf = np.asarray(confidence, dtype=float)
        detected = (conf > self.min_confidence) & np.isfinite(points).all(axis=1) \
            & points.any(axis=1)
        self._position[detected] = points[detected]
        self._seen_sender[detected] = t_capture
        self._seen_local[detected] = t_local
        age = np.maximum(t_capture - self._seen_sender, t_local - self._seen_local)
        age = np.where(age <= self.hold_s, np.maximum(age, 0.0), math.inf)
        age[detected] = 0.0
        filled = ~detected & np.isfinite(age)
        rows = []
        for i in range(len(age)):
            if detected[i]:
                rows.append((*points[i].tolist(), float(conf[i])))
            elif filled[i]:
                rows.append((*self._position[i].tolist(), _HELD_CONFIDENCE))
            else:
                rows.append((math.nan, math.nan, math.nan, 0.0))
        return HeldKeypoints(layout, rows, age, filled)

    def capsules(self, held: HeldKeypoints) -> HumanCapsules:
        """The human of ``held`` (missing limbs inflated), each part built from a held
        keypoint grown by ``speed_mps`` times that keypoint's age."""
        radii = {part: self._radii[part] + self.speed_mps * age
                 for part, age in part_ages(held.layout, held.age_s).items() if age > 0.0}
        return human_from_keypoints(held.layout, held.rows, radii=radii, missing="inflate",
                                    min_confidence=self.min_confidence)


def part_ages(layout: str, age_s: np.ndarray) -> dict[str, float]:
    """For each part, the age of the oldest keypoint its two ends are built from (0 when
    all are detected now; parts with an end that cannot be built take the known end).

    An end is built from the first of its sources whose keypoints are all known (detected
    or held), exactly the rule ``human_from_keypoints`` applies to the same rows."""
    ends = _ends_by_index(layout)
    out = {}
    for part, (proximal, distal) in ends.items():
        oldest = 0.0
        for sources in (proximal, distal):
            for indices in sources:
                ages = age_s[list(indices)]
                if np.isfinite(ages).all():
                    oldest = max(oldest, float(ages.max()))
                    break
        out[part] = oldest
    return out


_ENDS_CACHE: dict[str, dict[str, tuple[tuple[tuple[int, ...], ...], ...]]] = {}


def _ends_by_index(layout: str) -> dict[str, tuple[tuple[tuple[int, ...], ...], ...]]:
    """part -> (sources of its proximal end, sources of its distal end), each source the
    indices of the layout keypoints it reads, in the order they are tried."""
    cached = _ENDS_CACHE.get(layout)
    if cached is None:
        index = {name: i for i, name in enumerate(LAYOUTS[layout])}

        def keypoints_of(source) -> tuple[int, ...]:
            names = (source,) if isinstance(source, str) else source[1:]
            return tuple(index[n] for n in names)

        sources = _SOURCES[layout]
        cached = {part: tuple(tuple(keypoints_of(s) for s in sources[point]) for point in pts)
                  for part, pts in _PARTS.items()}
        _ENDS_CACHE[layout] = cached
    return cached
