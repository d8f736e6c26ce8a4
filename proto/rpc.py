"""RPC requests and replies of the daemon: tagged unions, one queryable per verb.

A request is sent as the payload of a Zenoh ``get`` on ``handover/<robot>/rpc/<verb>``;
an empty payload means the verb's request with all defaults (so ``zenoh get`` works
without a payload for ``status``, ``stop``, ``estop``, ``reset`` and ``config``). The
tag field ``verb`` must match the key the request was sent to.

Every reply is one of the ``Reply`` union, tag field ``reply``. Success comes back as a
Zenoh ``reply``; an ``ErrorReply`` comes back as a Zenoh ``reply_err``, so a client can
tell the two apart without decoding and still decode both with one decoder.
The schema-evolution rules are those of ``handover.proto.messages``.
"""

from __future__ import annotations

import enum
from typing import Any, Final, Union

import msgspec

from handover.proto.messages import SCHEMA_VERSION, RobotState

__all__ = [
    "StatusRequest", "MoveRequest", "StopRequest", "EstopRequest", "ResetRequest",
    "ConfigRequest", "GripperRequest", "Request", "REQUEST_TYPES",
    "ErrorCode", "StatusReply", "MoveReply", "CommandReply", "ConfigReply", "ErrorReply",
    "Reply",
]


class _Request(msgspec.Struct, frozen=True, kw_only=True, tag_field="verb"):
    v: int = SCHEMA_VERSION


class StatusRequest(_Request, tag="status", kw_only=True):
    """Ask for the latest state, the daemon's view of the rt loop and its recent errors."""


class MoveRequest(_Request, tag="move", kw_only=True):
    """Move to joint goal ``q`` (rad, URDF order); ``speed_scale`` in (0, 1] caps the speed.

    ``contact_parts``: the human parts the tool may approach during this move, as in
    ``handover.proto.messages.JointGoal``."""

    q: tuple[float, ...]
    speed_scale: float = 1.0
    t_sent: float = 0.0
    contact_parts: tuple[str, ...] = ()


class StopRequest(_Request, tag="stop", kw_only=True):
    """Controlled stop within the jerk limits; the robot stays enabled."""


class EstopRequest(_Request, tag="estop", kw_only=True):
    """Software emergency stop: fastest stop, latched until ``reset``."""


class ResetRequest(_Request, tag="reset", kw_only=True):
    """Clear a latched estop or fault once the cause is gone."""


class ConfigRequest(_Request, tag="config", kw_only=True):
    """Ask for the active robot profile (read-only: the profile is fixed for a run)."""


class GripperRequest(_Request, tag="gripper", kw_only=True):
    """Close (``close=True``) or open the gripper, through the robot adapter: a digital
    output in the FANUC's Stream Motion command, ``SendGripperCommand`` on the Gen3."""

    close: bool


Request = Union[StatusRequest, MoveRequest, StopRequest, EstopRequest, ResetRequest,
                ConfigRequest, GripperRequest]
REQUEST_TYPES: Final = {cls.__struct_config__.tag: cls
                        for cls in (StatusRequest, MoveRequest, StopRequest, EstopRequest,
                                    ResetRequest, ConfigRequest, GripperRequest)}


class ErrorCode(str, enum.Enum):
    """Why a request was refused. Each names a cause a caller can act on."""

    MALFORMED = "malformed"              # not decodable as the verb's request type
    WRONG_VERB = "wrong_verb"            # the request's tag does not match the key
    UNSUPPORTED_VERSION = "unsupported_version"
    WRONG_LENGTH = "wrong_length"        # joint vector of the wrong size
    NOT_FINITE = "not_finite"            # NaN or inf
    OUT_OF_LIMITS = "out_of_limits"      # outside the joint limits or an allowed range
    STALE = "stale"                      # timestamp too old
    INVALID_OPERATION = "invalid_operation"  # not allowed in the current state
    UNAVAILABLE = "unavailable"          # rt loop not running or robot not up


class _Reply(msgspec.Struct, frozen=True, kw_only=True, tag_field="reply"):
    v: int = SCHEMA_VERSION


class StatusReply(_Reply, tag="status", kw_only=True):
    """The latest state plus what the daemon knows about the rt loop."""

    robot: str
    robot_id: str
    state: RobotState | None
    rt_alive: bool
    rt_pid: int | None
    realtime: dict[str, Any] = {}
    recent_errors: tuple[str, ...] = ()
    rpc_refused: dict[str, int] = {}        # per verb: requests answered with an ErrorReply


class MoveReply(_Reply, tag="move", kw_only=True):
    """The goal was checked and handed to the rt loop under ``goal_id``; ``speed_scale``
    is the one applied (a contact goal's is capped by the profile's
    ``safety.contact_speed_scale``)."""

    goal_id: int
    q: tuple[float, ...]
    speed_scale: float
    contact_parts: tuple[str, ...] = ()


class CommandReply(_Reply, tag="command", kw_only=True):
    """A stop, estop or reset was handed to the rt loop (``counter`` orders commands)."""

    verb: str
    counter: int


class ConfigReply(_Reply, tag="config", kw_only=True):
    """The active profile as plain data, and the joint table goals are checked against
    (``lower``/``upper`` in rad, None for a continuous joint)."""

    profile: dict[str, Any]
    joint_names: tuple[str, ...]
    lower: tuple[float | None, ...]
    upper: tuple[float | None, ...]


class ErrorReply(_Reply, tag="error", kw_only=True):
    """A refused request: ``code`` says why, ``message`` says it in words.

    ``field`` names the offending field (e.g. ``q[3]``), ``value`` the given value and
    ``allowed`` the allowed range or set, as text.
    """

    code: ErrorCode
    message: str
    field: str | None = None
    value: str | None = None
    allowed: str | None = None


Reply = Union[StatusReply, MoveReply, CommandReply, ConfigReply, ErrorReply]
