"""Encoding and decoding: one encoder and one typed decoder per message type, built once.

Decoding never lets a msgspec error escape: a payload that does not decode as its type
raises ``ProtocolError(MALFORMED)`` whose message keeps msgspec's words and path, with
field names where msgspec gives array positions (``Expected `float`, got `str` - at
`$.keypoints[2]``` rather than ``$[7][2]``, ``handover.proto.paths``); its ``field`` is
that path. A decoded message of a schema version this build does not speak raises
``UNSUPPORTED_VERSION``. Semantic checks (finite, in limits, fresh) are in
``handover.proto.checks`` because they need the robot and a clock.

RPC payloads may be msgpack (what the client library sends) or JSON (handy from the
``zenoh`` command line): a payload starting with ``{`` is JSON, and the reply is encoded
the way the request was. The planner's requests (``handover.proto.task``) are decoded
by the same ``decode_request``, so both servers refuse bad input in the same words.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Generic, TypeVar

import msgspec

from handover.proto.checks import ProtocolError, check_version
from handover.proto.messages import Event, HumanFrame, JointGoal, RobotState
from handover.proto.paths import name_fields
from handover.proto.rpc import REQUEST_TYPES, ErrorCode, Reply, Request

__all__ = ["MessageCodec", "HUMAN", "GOAL", "STATE", "EVENT", "decode_request",
           "encode_request", "encode_reply", "decode_reply", "is_json", "malformed"]

T = TypeVar("T")
R = TypeVar("R", bound=msgspec.Struct)

_MSGPACK_ENCODER = msgspec.msgpack.Encoder()
_JSON_ENCODER = msgspec.json.Encoder()


class MessageCodec(Generic[T]):
    """Typed msgpack codec for one message type; ``decode`` also checks the version."""

    __slots__ = ("type", "name", "_decoder")

    def __init__(self, type_: type[T], name: str) -> None:
        self.type = type_
        self.name = name
        self._decoder = msgspec.msgpack.Decoder(type_)

    def encode(self, message: T) -> bytes:
        return _MSGPACK_ENCODER.encode(message)

    def decode(self, payload: bytes | bytearray | memoryview) -> T:
        try:
            message = self._decoder.decode(payload)
        except msgspec.DecodeError as exc:
            raise malformed(exc, self.type, self.name) from None
        check_version(message.v, self.name)
        return message


HUMAN: MessageCodec[HumanFrame] = MessageCodec(HumanFrame, "human frame")
GOAL: MessageCodec[JointGoal] = MessageCodec(JointGoal, "joint goal")
STATE: MessageCodec[RobotState] = MessageCodec(RobotState, "robot state")
EVENT: MessageCodec[Event] = MessageCodec(Event, "event")

_REPLY_MSGPACK = msgspec.msgpack.Decoder(Reply)
_REPLY_JSON = msgspec.json.Decoder(Reply)


def is_json(payload: bytes) -> bool:
    """True when an RPC payload is JSON text (an object) rather than msgpack."""
    return payload[:1] == b"{"


@functools.lru_cache(maxsize=None)
def _request_decoder(cls: type, as_json: bool) -> msgspec.json.Decoder | msgspec.msgpack.Decoder:
    return msgspec.json.Decoder(cls) if as_json else msgspec.msgpack.Decoder(cls)


def decode_request(verb: str, payload: bytes,
                   types: Mapping[str, type[R]] = REQUEST_TYPES,  # type: ignore[assignment]
                   *, prefix: str = "rpc") -> R:
    """Decode the request sent to ``<prefix>/<verb>``; empty means the verb's defaults.

    ``types`` maps each verb to its request type (tag field ``verb``): the daemon's by
    default, the planner's for ``task/rpc``."""
    cls = types[verb]
    if not payload:
        try:
            return cls()
        except TypeError:
            raise ProtocolError(ErrorCode.MALFORMED,
                                f"{verb}: an empty request is not enough, "
                                f"fields {list(_required_fields(cls))} are required",
                                field=", ".join(_required_fields(cls))) from None
    try:
        request = _request_decoder(cls, is_json(payload)).decode(payload)
    except msgspec.DecodeError as exc:
        text = str(exc)
        if _wrong_tag(text):
            raise ProtocolError(ErrorCode.WRONG_VERB,
                                f"request sent to {prefix}/{verb} is not a '{verb}' request "
                                f"({text})",
                                field="verb", allowed=verb) from None
        raise malformed(exc, cls, f"{verb} request") from None
    check_version(request.v, f"{verb} request")
    return request


def encode_request(request: Request, *, json: bool = False) -> bytes:
    return (_JSON_ENCODER if json else _MSGPACK_ENCODER).encode(request)


def encode_reply(reply: Reply, *, json: bool = False) -> bytes:
    return (_JSON_ENCODER if json else _MSGPACK_ENCODER).encode(reply)


def decode_reply(payload: bytes) -> Reply:
    """Decode any daemon reply (success or ``ErrorReply``), msgpack or JSON."""
    decoder = _REPLY_JSON if is_json(payload) else _REPLY_MSGPACK
    try:
        return decoder.decode(payload)
    except msgspec.DecodeError as exc:
        raise malformed(exc, Reply, "reply") from None


def malformed(exc: msgspec.DecodeError, message_type: object, what: str) -> ProtocolError:
    """The refusal of a payload that is not a ``message_type``: msgspec's reason, its path
    naming fields (``handover.proto.paths``), under ``what`` the payload was meant to be."""
    text = name_fields(str(exc), message_type)
    return ProtocolError(ErrorCode.MALFORMED, f"{what}: {text}", field=_path_of(text))


def _path_of(text: str) -> str | None:
    """The ``$...`` path msgspec appends to its messages, if any."""
    marker = " - at `"
    if marker in text:
        return text.rsplit(marker, 1)[1].rstrip("`")
    return None


def _wrong_tag(text: str) -> bool:
    return text.startswith("Invalid value") and text.endswith("- at `$.verb`")


def _required_fields(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in msgspec.structs.fields(cls) if f.required)
