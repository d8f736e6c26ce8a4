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
neither a late delivery nor a slow clock makes a held keypoint look younger. The hold
belongs to one stream: a frame of another ``source`` or layout, or with a capture time
earlier than the previous frame's (perception restarted, or another host), starts a new
one with nothing held.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

# _PARTS, _SOURCES, _HAND_EXTRAPOLATION: which keypoints each part's ends are built from,
# and how. models/human.py keeps them private; they are read here, not copied, so the
# hold follows any change of a layout.
from handover.models.human import (_HAND_EXTRAPOLATION, _PARTS, _SOURCES, LAYOUTS,
                                   HumanCapsules, default_radii, human_from_keypoints)

__all__ = ["DEFAULT_HOLD_S", "DEFAULT_HUMAN_SPEED_MPS", "HeldKeypoints", "KeypointHold",
           "part_growth"]

DEFAULT_HOLD_S = 0.3            # 9 frames at 30 Hz: a tracker's usual coasting time
DEFAULT_HUMAN_SPEED_MPS = 2.0   # ISO 13855 hand/arm approach speed (K = 2000 mm/s)
_HELD_CONFIDENCE = 1.0          # a filled row must pass the gate; its doubt is in the radius


class HeldKeypoints:
    """One frame after the hold, per keypoint of ``layout``: ``points`` (K, 3) (NaN where
    missing), ``confidence`` (K,) (a held keypoint passes the gate: its doubt is in the
    radius), ``age_s`` (K,) (0 detected now, the time since its last detection when
    ``filled`` from the hold, inf missing)."""

    __slots__ = ("layout", "points", "confidence", "age_s", "filled")

    def __init__(self, layout: str, points: np.ndarray, confidence: np.ndarray,
                 age_s: np.ndarray, filled: np.ndarray) -> None:
        self.layout = layout
        self.points = points
        self.confidence = confidence
        self.age_s = age_s
        self.filled = filled

    @property
    def rows(self) -> list[tuple[float, float, float, float]]:
        """(x, y, z, confidence) per keypoint, as ``human_from_keypoints`` takes them."""
        return [(*p, c) for p, c in zip(self.points.tolist(), self.confidence.tolist())]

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

    def reset(self, layout: str | None = None, source: str = "") -> None:
        """Forget every detection (a new stream)."""
        self._stream = (layout, source)
        self._last_capture = -math.inf
        k = len(LAYOUTS[layout]) if layout is not None else 0
        self._position = np.zeros((k, 3))
        self._seen_sender = np.full(k, -math.inf)   # capture times of the last detections
        self._seen_local = np.full(k, -math.inf)

    def fill(self, layout: str, keypoints: Sequence[Sequence[float]],
             confidence: Sequence[float], t_capture: float, t_local: float,
             source: str = "") -> HeldKeypoints:
        """Remember this frame's detections and fill its missing keypoints from the hold.

        ``t_capture``: the frame's capture time on the sender's clock; ``t_local``: the
        same instant on ours; ``source``: the frame's sender (``HumanFrame.source``). The
        frame must already be checked (layout known, lengths)."""
        if (layout, source) != self._stream or t_capture < self._last_capture:
            self.reset(layout, source)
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
        out_points = np.where(detected[:, None], points, np.nan)
        out_points[filled] = self._position[filled]
        out_conf = np.where(detected, conf, np.where(filled, _HELD_CONFIDENCE, 0.0))
        return HeldKeypoints(layout, out_points, out_conf, age, filled)

    def capsules(self, held: HeldKeypoints) -> HumanCapsules:
        """The human of ``held`` (missing limbs inflated), each part built from a held
        keypoint grown by how far its ends can have moved since (``part_growth``)."""
        radii = {part: self._radii[part] + growth
                 for part, growth in part_growth(held, self.speed_mps).items() if growth > 0.0}
        return human_from_keypoints(held.layout, held.rows, radii=radii, missing="inflate",
                                    min_confidence=self.min_confidence)


def part_growth(held: HeldKeypoints, speed_mps: float) -> dict[str, float]:
    """How far (m) each part's capsule can be from the real part now, from its ends.

    An end is built from the first of its sources whose keypoints are all known (detected
    or held), the rule ``human_from_keypoints`` applies to the same rows. An end read from
    keypoints (or their midpoint) is at most ``speed_mps`` times the oldest one's age off.
    The extrapolated hand end (layouts without hand keypoints: ``_HAND_EXTRAPOLATION`` past
    the wrist along elbow -> wrist) also turns with the forearm: moving elbow and wrist by
    ``shift`` each turns that direction by at most ``4 shift / forearm length`` (a unit
    vector changes by at most ``2 |a - b| / |a|``), and by at most 2 in any case.
    A part with an end that cannot be built takes the other (an inflated limb's anchor).
    """
    out = {}
    for part, ends in _ends_by_index(held.layout).items():
        growth = 0.0
        for sources in ends:
            for indices, extrapolated in sources:
                ages = held.age_s[list(indices)]
                if np.isfinite(ages).all():
                    shift = speed_mps * float(ages.max())
                    if extrapolated and shift > 0.0:
                        elbow, wrist = held.points[list(indices)]
                        length = float(np.linalg.norm(wrist - elbow))
                        turn = 2.0 if length < 1e-6 else min(2.0, 4.0 * shift / length)
                        shift += _HAND_EXTRAPOLATION * turn
                    growth = max(growth, shift)
                    break
        out[part] = growth
    return out


_Source = tuple[tuple[int, ...], bool]        # keypoint indices it reads, extrapolated?
_ENDS_CACHE: dict[str, dict[str, tuple[tuple[_Source, ...], tuple[_Source, ...]]]] = {}


def _ends_by_index(layout: str) -> dict[str, tuple[tuple[_Source, ...], tuple[_Source, ...]]]:
    """part -> (sources of its proximal end, sources of its distal end), in the order
    ``human_from_keypoints`` tries them."""
    cached = _ENDS_CACHE.get(layout)
    if cached is None:
        index = {name: i for i, name in enumerate(LAYOUTS[layout])}

        def source(spec) -> _Source:
            if isinstance(spec, str):
                return (index[spec],), False
            kind, a, b = spec
            return (index[a], index[b]), kind == "beyond"

        sources = _SOURCES[layout]
        cached = {part: tuple(tuple(source(s) for s in sources[point]) for point in points)
                  for part, points in _PARTS.items()}
        _ENDS_CACHE[layout] = cached
    return cached
