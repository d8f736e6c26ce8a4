"""Semantic checks on decoded messages: finite, inside limits, fresh, consistent.

msgspec's typed decode guarantees shapes and types; these checks guarantee meaning.
Each failure raises ``ProtocolError`` carrying an ``ErrorCode`` and the field, value and
allowed range, so the daemon can send it back as an ``ErrorReply`` unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from handover.errors import ValidationError
from handover.proto.messages import KEYPOINT_LAYOUTS, SCHEMA_VERSION, HumanFrame
from handover.proto.rpc import ErrorCode, ErrorReply

__all__ = ["ProtocolError", "check_version", "check_joint_vector", "check_speed_scale",
           "check_fresh", "check_human_frame"]

# A message may be stamped "sent" up to this long before its own capture/creation time
# (both on the sender's one clock, so this only absorbs float rounding and stamping order).
_FUTURE_TOLERANCE_S = 0.005


class ProtocolError(ValidationError):
    """A message or request that decoded but failed a check; ``code`` says which kind."""

    def __init__(self, code: ErrorCode, message: str, *, field: str | None = None,
                 value: object = None, allowed: str | None = None) -> None:
        super().__init__(message, field=field, value=value, allowed=allowed)
        self.code = code

    def to_reply(self) -> ErrorReply:
        """The ``ErrorReply`` telling a caller exactly this."""
        return ErrorReply(code=self.code, message=str(self), field=self.field,
                          value=None if self.value is None else repr(self.value),
                          allowed=self.allowed)


def check_version(v: int, what: str) -> None:
    """Refuse a schema major version this build does not speak."""
    if v != SCHEMA_VERSION:
        raise ProtocolError(ErrorCode.UNSUPPORTED_VERSION,
                            f"{what}: schema version {v} is not supported (this build "
                            f"speaks version {SCHEMA_VERSION})",
                            field="v", value=v, allowed=str(SCHEMA_VERSION))


def check_joint_vector(q: Sequence[float], *, names: Sequence[str], lower: Sequence[float],
                       upper: Sequence[float], field: str = "q") -> None:
    """Length equals the robot's joint count; every entry finite and inside its limits."""
    n = len(names)
    if len(q) != n:
        raise ProtocolError(ErrorCode.WRONG_LENGTH,
                            f"{field} has {len(q)} joints, this robot has {n} "
                            f"({', '.join(names)})",
                            field=field, value=len(q), allowed=str(n))
    for i, (value, lo, hi) in enumerate(zip(q, lower, upper)):
        if not math.isfinite(value):
            raise ProtocolError(ErrorCode.NOT_FINITE,
                                f"{field}[{i}] ({names[i]}) is {value}, must be finite",
                                field=f"{field}[{i}]", value=value, allowed="finite")
        if not lo <= value <= hi:
            raise ProtocolError(ErrorCode.OUT_OF_LIMITS,
                                f"{field}[{i}] ({names[i]}) = {value:.6g} rad is outside "
                                f"its limits {lo:.6g} <= q <= {hi:.6g}",
                                field=f"{field}[{i}]", value=value,
                                allowed=f"[{lo:.6g}, {hi:.6g}]")


def check_speed_scale(speed_scale: float, field: str = "speed_scale") -> None:
    """A speed scale is finite and in (0, 1]."""
    if not math.isfinite(speed_scale):
        raise ProtocolError(ErrorCode.NOT_FINITE, f"{field} is {speed_scale}, must be finite",
                            field=field, value=speed_scale, allowed="(0, 1]")
    if not 0.0 < speed_scale <= 1.0:
        raise ProtocolError(ErrorCode.OUT_OF_LIMITS,
                            f"{field} = {speed_scale:.6g} is outside (0, 1]",
                            field=field, value=speed_scale, allowed="(0, 1]")


def check_fresh(t_origin: float, t_sent: float, *, received: float, now: float,
                max_age_s: float, field: str) -> float:
    """Return a message's age (s) on the receiver's clock; refuse it if stale or from the future.

    Sender and receiver may be different hosts whose ``CLOCK_MONOTONIC`` readings have
    nothing in common, so the two clocks are never compared. The age is the message's
    age when it was sent, ``t_sent - t_origin`` (both on the sender's clock), plus the
    time since it was ``received`` (both on the receiver's clock). The time on the wire
    in between (one Zenoh hop) is invisible to both clocks and not counted.
    ``t_origin`` after ``t_sent`` (a capture that happened after its own sending) is
    refused as from the future. The origin time on the receiver's clock is ``now - age``.
    """
    for name, value in ((field, t_origin), ("t_sent", t_sent)):
        if not math.isfinite(value):
            raise ProtocolError(ErrorCode.NOT_FINITE, f"{name} is {value}, must be finite",
                                field=name, value=value, allowed="finite")
    age_at_sending = t_sent - t_origin
    if age_at_sending < -_FUTURE_TOLERANCE_S:
        raise ProtocolError(ErrorCode.STALE,
                            f"{field} = {t_origin:.6f} s lies {-age_at_sending * 1e3:.1f} ms "
                            f"after t_sent = {t_sent:.6f} s on the sender's clock: the message "
                            f"claims to come from the future",
                            field=field, value=t_origin, allowed=f"<= t_sent ({t_sent:.6f})")
    age = max(age_at_sending, 0.0) + max(now - received, 0.0)
    if age > max_age_s:
        raise ProtocolError(ErrorCode.STALE,
                            f"{field} is {age * 1e3:.1f} ms old ({age_at_sending * 1e3:.1f} ms "
                            f"when sent, {(now - received) * 1e3:.1f} ms since received), "
                            f"older than the {max_age_s * 1e3:.0f} ms allowed",
                            field=field, value=t_origin, allowed=f"age <= {max_age_s:g} s")
    return age


BASE_FRAME = "base_link"     # the only frame human keypoints may be given in


def check_human_frame(frame: HumanFrame, *, now: float, max_age_s: float,
                      received: float | None = None) -> float:
    """Check a decoded human frame completely; return its age in seconds (``check_fresh``:
    ``t_sent - t_capture`` plus the time since it was ``received``, default ``now``)."""
    check_version(frame.v, "human frame")
    if frame.frame != BASE_FRAME:
        # keypoints are used as robot-base coordinates: a frame in any other one (a camera
        # frame, another robot's base) would put the person somewhere they are not
        raise ProtocolError(ErrorCode.OUT_OF_LIMITS,
                            f"frame {frame.frame!r} is not the robot base frame "
                            f"{BASE_FRAME!r}; transform the keypoints before sending",
                            field="frame", value=frame.frame, allowed=BASE_FRAME)
    expected = KEYPOINT_LAYOUTS.get(frame.layout)
    if expected is None:
        raise ProtocolError(ErrorCode.OUT_OF_LIMITS,
                            f"unknown keypoint layout {frame.layout!r}; known: "
                            f"{', '.join(KEYPOINT_LAYOUTS)}",
                            field="layout", value=frame.layout,
                            allowed=", ".join(KEYPOINT_LAYOUTS))
    for field, seq in (("keypoints", frame.keypoints), ("confidence", frame.confidence),
                       ("std", frame.std)):
        if len(seq) != expected:
            raise ProtocolError(ErrorCode.WRONG_LENGTH,
                                f"{field} has {len(seq)} entries, layout {frame.layout} has "
                                f"{expected} keypoints",
                                field=field, value=len(seq), allowed=str(expected))
    for i, (point, conf, std) in enumerate(zip(frame.keypoints, frame.confidence, frame.std)):
        if not (math.isfinite(conf) and 0.0 <= conf <= 1.0):
            raise ProtocolError(ErrorCode.OUT_OF_LIMITS,
                                f"confidence[{i}] = {conf} is outside [0, 1]",
                                field=f"confidence[{i}]", value=conf, allowed="[0, 1]")
        if conf > 0.0 and not all(math.isfinite(c) for c in point):
            raise ProtocolError(ErrorCode.NOT_FINITE,
                                f"keypoints[{i}] = {point} is not finite although its "
                                f"confidence is {conf}",
                                field=f"keypoints[{i}]", value=point, allowed="finite")
        if conf > 0.0 and not all(math.isfinite(s) and s >= 0.0 for s in std):
            raise ProtocolError(ErrorCode.OUT_OF_LIMITS,
                                f"std[{i}] = {std} must be finite and >= 0",
                                field=f"std[{i}]", value=std, allowed=">= 0")
    return check_fresh(frame.t_capture, frame.t_sent,
                       received=now if received is None else received, now=now,
                       max_age_s=max_age_s, field="t_capture")
