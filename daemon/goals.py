"""Checking joint goals before they reach the rt loop.

A goal from ``rpc/move`` or from the ``goal`` topic passes the same checks: schema version,
joint count, finite, inside the model's joint limits, the FANUC's J2/J3 interaction limit,
speed scale in (0, 1], contact parts among the human model's parts, and (for published
goals) freshness: a goal's age is the time since
the daemon received it (its age at sending is nil by definition; the sender's clock is
never compared with the daemon's, so a planner on another host is judged the same). The
rt loop checks again, but only this side can tell the sender what was wrong.
"""

from __future__ import annotations

import numpy as np

from handover.errors import ValidationError
from handover.models.fanuc_coupling import check_j2_j3_interaction
from handover.models.human import PART_NAMES
from handover.proto.checks import (ProtocolError, check_fresh, check_joint_vector,
                                   check_speed_scale, check_version)
from handover.proto.rpc import ErrorCode

__all__ = ["GoalChecker", "check_contact_parts", "contact_speed_scale"]


def check_contact_parts(parts) -> frozenset[str]:
    """The goal's contact parts as a set; an unknown or repeated name is refused, naming it."""
    for i, part in enumerate(parts):
        if part not in PART_NAMES:
            raise ProtocolError(ErrorCode.OUT_OF_LIMITS,
                                f"contact_parts[{i}] = {part!r} is not a human part",
                                field=f"contact_parts[{i}]", value=part,
                                allowed=", ".join(PART_NAMES))
        if part in parts[:i]:
            raise ProtocolError(ErrorCode.OUT_OF_LIMITS,
                                f"contact_parts[{i}] = {part!r} is given twice",
                                field=f"contact_parts[{i}]", value=part,
                                allowed="each part once")
    return frozenset(parts)


def contact_speed_scale(speed_scale: float, contact_parts, cap: float) -> float:
    """The speed scale a goal runs at: a contact goal (a delivery to the hand, which the
    safety filter lets the tool approach) is capped at the profile's ``cap``."""
    return min(speed_scale, cap) if contact_parts else speed_scale


class GoalChecker:
    """Joint table of one robot plus the checks; ``check`` raises ``ProtocolError``."""

    def __init__(self, robot_id: str, joint_names, lower, upper) -> None:
        self.robot_id = robot_id
        self.joint_names = tuple(joint_names)
        self.lower = tuple(float(x) for x in lower)
        self.upper = tuple(float(x) for x in upper)
        self._fanuc = robot_id.startswith("fanuc")

    @classmethod
    def for_robot(cls, model, profile) -> GoalChecker:
        """The model's joint limits (``handover.models.robot.RobotModel``), narrowed by the
        adapter's own position limits where it has them (the FANUC client refuses any
        command outside ``joint_lower_rad``/``joint_upper_rad``), so that a goal accepted
        here is one the robot can reach."""
        lower = np.asarray(model.q_lower, dtype=float)
        upper = np.asarray(model.q_upper, dtype=float)
        adapter = profile.adapter
        adapter_lower = getattr(adapter, "joint_lower_rad", None)
        adapter_upper = getattr(adapter, "joint_upper_rad", None)
        if adapter_lower is not None and adapter_upper is not None:
            lower = np.maximum(lower, np.asarray(adapter_lower, dtype=float))
            upper = np.minimum(upper, np.asarray(adapter_upper, dtype=float))
        return cls(model.id, model.joint_names, lower, upper)

    def check(self, q, speed_scale: float, *, v: int, what: str,
              t_sent: float | None = None, received: float | None = None,
              now: float | None = None, max_age_s: float | None = None) -> np.ndarray:
        """Return ``q`` as an array if every check passes; a published goal passes its
        ``t_sent`` with ``received`` / ``now`` on the daemon's clock and ``max_age_s``."""
        check_version(v, what)
        check_joint_vector(q, names=self.joint_names, lower=self.lower, upper=self.upper)
        check_speed_scale(speed_scale)
        if self._fanuc:
            try:
                check_j2_j3_interaction(np.asarray(q, dtype=float))
            except ValidationError as exc:
                raise ProtocolError(ErrorCode.OUT_OF_LIMITS, str(exc), field=exc.field or "q",
                                    value=exc.value, allowed=exc.allowed) from None
        if t_sent is not None and max_age_s is not None and now is not None:
            check_fresh(t_sent, t_sent, received=now if received is None else received,
                        now=now, max_age_s=max_age_s, field="t_sent")
        return np.asarray(q, dtype=float)
