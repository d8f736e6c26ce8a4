"""Plausibility gate on the skeleton track: a person does not jump.

Why: the safety filters take the perceived person as the truth, and a tracker can be
wrong in a way no noise model covers: it re-associates to another person, or a depth
error moves the whole skeleton, by tens of centimetres between two frames. The filter
then keeps its margin from a body that is not there, and the next frame's jump reads as
a person coming at the arm at 9 m/s (a 0.3 m jump at 30 Hz): the JSSA throws the arm
around, and a jump toward it lands the person on the arm before any filter can act
(docs/reliability.md, the skeleton teleported in the full fault run). Such a track is not
followed: its frames are refused, the rt loop's human data ages, and the robot comes to a
protective stop, the safe outcome of perception that cannot be trusted.

The rule, per frame, against the previous frame of the same stream (refused or not):

- the skeleton's *common-mode shift* is the per-axis median of the displacements of the
  keypoints detected in both frames (at least ``MIN_COMMON``): one limb moving fast, or a
  single keypoint thrown off by a false detection, leaves the median where the body is;
  independent per-keypoint noise mostly cancels in it;
- the skeleton *jumped* when that shift exceeds ``max_speed_mps`` times the capture
  interval (sender's clock) plus ``tolerance_m`` (the common-mode noise of the sensor);
- a frame is refused while a jump is less than ``settle_s`` old: a track that jumped is
  trusted again only once it has followed a person continuously for that long. A gap in
  the stream widens the bound with the interval, so a person who reappears elsewhere
  after a dropout is accepted at once.

Defaults: 3.0 m/s for the body as a whole (ISO 13855 uses 1.6 m/s walking and 2.0 m/s for
a hand; the median moves with the trunk, not with a swinging hand) and 0.15 m for the
noise. Measured on the simulated sensors (task/sim_human.py, the paper's Table 1), the
largest frame-to-frame shift of the median: 0.18 m for the noisiest one, RealSense +
OpenPose in the dark (depth std 0.107 m per keypoint; 10 seeds x 60 s of a person
standing and reaching), 0.09 m, motion included, for a person walking in at 1.6 m/s seen
by the Kinect. The bound at 30 Hz is 0.25 m.

A frame of another ``source`` or layout, or captured before the previous one, starts a new
stream (as ``KeypointHold`` does): nothing to compare with, so it is judged from the next.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from handover.models.human import LAYOUTS
from handover.proto.checks import ProtocolError
from handover.proto.rpc import ErrorCode

__all__ = ["DEFAULT_MAX_SPEED_MPS", "DEFAULT_SETTLE_S", "DEFAULT_TOLERANCE_M", "MIN_COMMON",
           "TrackGate"]

DEFAULT_MAX_SPEED_MPS = 3.0
DEFAULT_TOLERANCE_M = 0.15
DEFAULT_SETTLE_S = 0.3      # as long as a missed keypoint may be held (keypoint_hold_s)
MIN_COMMON = 5              # fewer keypoints in common: no median worth judging


class TrackGate:
    """``check`` each frame of a stream in order; it raises on a frame of a jumped track."""

    def __init__(self, max_speed_mps: float = DEFAULT_MAX_SPEED_MPS,
                 tolerance_m: float = DEFAULT_TOLERANCE_M, settle_s: float = DEFAULT_SETTLE_S,
                 min_confidence: float = 0.0) -> None:
        self.max_speed_mps = float(max_speed_mps)
        self.tolerance_m = float(tolerance_m)
        self.settle_s = float(settle_s)
        self.min_confidence = float(min_confidence)
        self.jumps = 0                      # jumps seen, over every stream
        self.reset()

    def reset(self, layout: str | None = None, source: str = "") -> None:
        """Forget the stream (a new one starts with nothing to compare)."""
        self._stream = (layout, source)
        self._previous: tuple[float, np.ndarray, np.ndarray] | None = None
        self._jump: tuple[float, float, float] | None = None   # t_capture, shift, interval

    def check(self, layout: str, keypoints: Sequence[Sequence[float]],
              confidence: Sequence[float], t_capture: float, source: str = "",
              seq: int | None = None) -> None:
        """Judge one frame (already checked: layout known, lengths); raises
        ``ProtocolError`` (OUT_OF_LIMITS, field ``keypoints``) while the track is not to be
        followed. ``t_capture`` is on the sender's clock: only its intervals are used."""
        if (layout, source) != self._stream or (
                self._previous is not None and t_capture < self._previous[0]):
            self.reset(layout, source)
        points = np.asarray(keypoints, dtype=float).reshape(len(LAYOUTS[layout]), 3)
        conf = np.asarray(confidence, dtype=float)
        detected = (conf > self.min_confidence) & np.isfinite(points).all(axis=1) \
            & points.any(axis=1)
        previous, self._previous = self._previous, (t_capture, points, detected)
        if previous is not None:
            self._judge(previous, points, detected, t_capture)
        if self._jump is not None and t_capture - self._jump[0] < self.settle_s:
            raise ProtocolError(ErrorCode.OUT_OF_LIMITS, self._reason(t_capture, seq),
                                field="keypoints", value=round(self._jump[1], 3),
                                allowed=f"a common-mode shift <= {self.max_speed_mps:g} m/s "
                                        f"x interval + {self.tolerance_m:g} m")

    def _judge(self, previous: tuple[float, np.ndarray, np.ndarray], points: np.ndarray,
               detected: np.ndarray, t_capture: float) -> None:
        t_before, points_before, detected_before = previous
        common = detected & detected_before
        if int(common.sum()) < MIN_COMMON:
            return
        interval = t_capture - t_before
        shift = float(np.linalg.norm(np.median(points[common] - points_before[common], axis=0)))
        if shift > self.max_speed_mps * interval + self.tolerance_m:
            self._jump = (t_capture, shift, interval)
            self.jumps += 1

    def _reason(self, t_capture: float, seq: int | None) -> str:
        t_jump, shift, interval = self._jump
        speed = shift / interval if interval > 0.0 else math.inf
        frame = "human frame" if seq is None else f"human frame {seq}"
        when = "in this frame" if t_jump == t_capture else f"{t_capture - t_jump:.2f} s ago"
        return (f"{frame}: the skeleton jumped as a whole {when}, {shift:.3f} m in "
                f"{interval * 1e3:.0f} ms ({speed:.1f} m/s; a person moves at most "
                f"{self.max_speed_mps:g} m/s, noise allowed {self.tolerance_m:g} m); its "
                f"frames are refused until the track has been continuous for "
                f"{self.settle_s:g} s")
