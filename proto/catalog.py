"""Which message type lives on which key: one table for every tool that reads the bus.

The recorder, the ``zenoh`` CLI codec and ``handover ctl watch`` all need to turn a
sample on ``handover/<robot>/...`` back into a typed message; this is the only place
that knows the mapping.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from handover.proto import codec, task

__all__ = ["STREAM_DECODERS", "decoder_for_key", "split_key"]

# <suffix after handover/<robot>/> -> decoder of the stream published there
STREAM_DECODERS: dict[str, Callable[[bytes], Any]] = {
    "human": codec.HUMAN.decode,
    "goal": codec.GOAL.decode,
    "state": codec.STATE.decode,
    "events": codec.EVENT.decode,
    "task/events": task.decode_phase,
    "task/adaptation": task.decode_adaptation,
    "sim/truth": codec.HUMAN.decode,
}


def split_key(key: str) -> tuple[str, str] | None:
    """``handover/<robot>/<rest>`` -> ``(robot, rest)``; None for a foreign key."""
    parts = str(key).split("/", 2)
    if len(parts) < 3 or parts[0] != "handover":
        return None
    return parts[1], parts[2]


def decoder_for_key(key: str) -> Callable[[bytes], Any] | None:
    """The decoder for samples (or RPC replies) on ``key``; None when nothing of ours lives there."""
    split = split_key(key)
    if split is None:
        return None
    rest = split[1]
    if rest in STREAM_DECODERS:
        return STREAM_DECODERS[rest]
    if rest.startswith("rpc/"):
        return codec.decode_reply
    if rest.startswith("task/rpc/"):
        return task.decode_task_reply
    return None
