"""The ``handover`` codec for the Zenoh command line (PyPI ``zenoh-cli``).

Installed as an entry point, so with safe-handover in the same environment

    zenoh --connect tcp/127.0.0.1:7447 subscribe -k 'handover/**' --decoder handover
    zenoh --connect tcp/127.0.0.1:7447 get -s 'handover/*/rpc/status' --decoder handover
    zenoh --connect tcp/127.0.0.1:7447 put -k 'handover/cell1/goal' --encoder handover \\
        -v '{"goal_id": 1, "t_sent": 0, "q": [0, 0, 0, 0, -1.57, 0]}'

prints our msgpack messages as one-line JSON with field names, and turns JSON typed at the
prompt into the wire format. The message type is chosen by the key (``.../state``,
``.../rpc/<verb>``, ...); a payload that does not decode is shown as an error object
instead of being dropped, so a bad publisher is visible.
"""

from __future__ import annotations

import base64
import json

import msgspec
from handover.proto import codec
from handover.proto.catalog import decoder_for_key, split_key
from handover.proto.checks import ProtocolError

__all__ = ["decode", "encode"]

_STREAMS: dict[str, codec.MessageCodec] = {
    "human": codec.HUMAN, "goal": codec.GOAL, "state": codec.STATE, "events": codec.EVENT,
}


def _to_named(value):
    # The recorder's JSON view; imported lazily so the codec has no dependency on record/.
    from handover.record.json_view import to_named

    return to_named(value)


def decode(key, payload: bytes) -> str:
    """zenoh-cli decoder: our message on ``key`` as one line of JSON."""
    key = str(key)
    decoder = decoder_for_key(key)
    if decoder is None:
        return json.dumps({"undecoded": base64.b64encode(payload).decode()})
    try:
        message = decoder(payload)
    except (ProtocolError, msgspec.DecodeError) as exc:
        return json.dumps({"error": str(exc), "payload_b64": base64.b64encode(payload).decode()})
    return json.dumps(_to_named(message), separators=(",", ":"))


def encode(key, value: str) -> bytes:
    """zenoh-cli encoder: JSON typed by a person -> the wire format of ``key``'s type.

    RPC requests are accepted as JSON by the daemon, so they pass through unchanged.
    """
    key = str(key)
    split = split_key(key)
    stream = split[1] if split else None
    if stream not in _STREAMS:
        return value.encode()
    stream_codec = _STREAMS[stream]
    fields = json.loads(value)
    if not isinstance(fields, dict):
        raise ValueError(f"{key}: expected a JSON object with the fields of "
                         f"{stream_codec.type.__name__}")
    # Build, encode, then decode with the typed decoder: the decode is what checks types
    # and constraints, exactly as the daemon will, and its refusal names the field.
    try:
        message = stream_codec.type(**fields)
    except TypeError as exc:
        raise ValueError(f"{key}: {exc}") from None
    payload = stream_codec.encode(message)
    try:
        stream_codec.decode(payload)
    except ProtocolError as exc:
        raise ValueError(f"{key}: {exc}") from None
    return payload
