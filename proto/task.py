"""The planner's part of the wire contract: phase changes, adaptation reports, its RPC.

    handover/<robot>/task/events          PhaseChange, one per state-machine transition
    handover/<robot>/task/adaptation      Adaptation, one per delivery goal from g() and f()
    handover/<robot>/task/rpc/<verb>      queryables of the planner: handover, cancel, status

The schema-evolution rules of ``handover.proto.messages`` apply. Replies reuse the
daemon's ``ErrorReply`` for refusals, so one client decoder handles both servers.
"""

from __future__ import annotations

from typing import Final, Union

import msgspec

from handover.errors import ValidationError
from handover.proto import codec
from handover.proto.keys import RobotKeys
from handover.proto.messages import SCHEMA_VERSION, NonNegativeInt, Point
from handover.proto.rpc import ErrorReply

__all__ = ["TASK_RPC_VERBS", "TaskKeys", "PhaseChange", "Adaptation", "HandoverRequest",
           "CancelRequest", "TaskStatusRequest", "TaskRequest", "TASK_REQUEST_TYPES",
           "HandoverAccepted", "CancelReply", "TaskStatusReply", "TaskReply"]

TASK_RPC_VERBS: Final = ("handover", "cancel", "status")


class TaskKeys:
    """Key expressions of one robot's planner."""

    __slots__ = ("robot", "events", "adaptation", "rpc_prefix")

    def __init__(self, robot: str) -> None:
        base = RobotKeys(robot).prefix + "/task"
        self.robot = robot
        self.events = f"{base}/events"
        self.adaptation = f"{base}/adaptation"
        self.rpc_prefix = f"{base}/rpc"

    def rpc(self, verb: str) -> str:
        if verb not in TASK_RPC_VERBS:
            raise ValidationError(f"unknown planner verb {verb!r}; known: {', '.join(TASK_RPC_VERBS)}",
                                  field="verb", value=verb, allowed=", ".join(TASK_RPC_VERBS))
        return f"{self.rpc_prefix}/{verb}"


class _Message(msgspec.Struct, frozen=True, kw_only=True, array_like=True):
    v: int = SCHEMA_VERSION


class PhaseChange(_Message, tag="phase", kw_only=True):
    """The handover state machine moved from ``previous`` to ``phase`` (names of
    ``handover.task.handover_fsm.Phase``); ``band`` is the profile band (idle, grab,
    deliver, return) of the new phase; ``cycle`` counts completed handovers."""

    seq: NonNegativeInt
    t: float
    phase: str
    band: str
    previous: str
    reason: str
    object: str | None = None
    cycle: NonNegativeInt = 0


class Adaptation(_Message, tag="adaptation", kw_only=True):
    """One delivery goal, from the hand to the joint goal: the audit trail of g() and f().

    ``hand`` the wrist/hand keypoint used; ``sigma`` its 10-frame std (m);
    ``nominal_position`` p_G' (hand + configured offset); ``goal_position`` p_G after
    the lighting adaptation; ``q_nominal`` plain IK; ``q_adapted`` after Algorithm 1;
    distances are the minimum robot-human surface distances of each (m).
    """

    seq: NonNegativeInt
    t: float
    hand: Point
    sigma: Point
    nominal_position: Point
    goal_position: Point
    q_nominal: tuple[float, ...]
    q_adapted: tuple[float, ...]
    d_nominal: float
    d_adapted: float
    position_error_m: float
    solve_ms: float
    iterations: NonNegativeInt = 0


class _Request(msgspec.Struct, frozen=True, kw_only=True, tag_field="verb"):
    v: int = SCHEMA_VERSION


class HandoverRequest(_Request, tag="handover", kw_only=True):
    """Start a handover of ``object`` (a name of the profile's object table; None = default)."""

    object: str | None = None


class CancelRequest(_Request, tag="cancel", kw_only=True):
    """Cancel the running handover (tool back to its place, then home); ``abort`` stops
    where the robot is instead and waits for a reset."""

    abort: bool = False


class TaskStatusRequest(_Request, tag="status", kw_only=True):
    """Ask where the handover is."""


TaskRequest = Union[HandoverRequest, CancelRequest, TaskStatusRequest]
TASK_REQUEST_TYPES: Final = {"handover": HandoverRequest, "cancel": CancelRequest,
                             "status": TaskStatusRequest}


class _Reply(msgspec.Struct, frozen=True, kw_only=True, tag_field="reply"):
    v: int = SCHEMA_VERSION


class HandoverAccepted(_Reply, tag="handover", kw_only=True):
    object: str
    cycle: NonNegativeInt


class CancelReply(_Reply, tag="cancel", kw_only=True):
    phase: str
    abort: bool


class TaskStatusReply(_Reply, tag="task_status", kw_only=True):
    phase: str
    band: str
    object: str | None
    holding: bool
    busy: bool
    completed_cycles: NonNegativeInt
    last_adaptation: Adaptation | None = None


TaskReply = Union[HandoverAccepted, CancelReply, TaskStatusReply, ErrorReply]

_ENCODER = msgspec.msgpack.Encoder()
_JSON_ENCODER = msgspec.json.Encoder()
_PHASE = msgspec.msgpack.Decoder(PhaseChange)
_ADAPTATION = msgspec.msgpack.Decoder(Adaptation)
_REPLY = msgspec.msgpack.Decoder(TaskReply)
_REPLY_JSON = msgspec.json.Decoder(TaskReply)


def encode(message: msgspec.Struct, *, json: bool = False) -> bytes:
    return (_JSON_ENCODER if json else _ENCODER).encode(message)


def decode_phase(payload: bytes) -> PhaseChange:
    return _PHASE.decode(payload)


def decode_adaptation(payload: bytes) -> Adaptation:
    return _ADAPTATION.decode(payload)


def decode_task_reply(payload: bytes) -> TaskReply:
    return (_REPLY_JSON if payload[:1] == b"{" else _REPLY).decode(payload)


def decode_task_request(verb: str, payload: bytes) -> TaskRequest:
    """Decode a request sent to ``task/rpc/<verb>``; empty = the verb's defaults.

    The daemon's request decoder, so a refusal is the same as the daemon's: the field it
    names (``$.abort``), a request sent to the wrong verb, an unknown schema version."""
    return codec.decode_request(verb, payload, TASK_REQUEST_TYPES, prefix="task/rpc")
