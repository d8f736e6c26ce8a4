"""Recordings as MCAP files: one channel per key expression, JSON messages, JSON Schemas.

MCAP with the ``json`` message encoding and ``jsonschema`` schemas opens in Foxglove, in
``mcap`` (the CLI) and in any MCAP reader without our code: the file describes itself.
The mcap library does the container format; this module only chooses the channels.

``log_time`` is the host's wall clock (what MCAP tools show as a date); each message's
own ``t``/``t_capture`` fields keep the monotonic time the system itself works on.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import msgspec
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from handover import __version__
from handover.record.json_view import object_schema, to_named

__all__ = ["McapRecorder", "RecordedMessage", "read_recording"]


class McapRecorder:
    """Write msgspec messages to an MCAP file, registering schemas and channels on first use."""

    def __init__(self, path: str | Path, *, metadata: dict[str, str] | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO = open(self.path, "wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"safe-handover {__version__}")
        if metadata:
            self._writer.add_metadata("handover", dict(metadata))
        self._schemas: dict[type, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence = 0
        self.count = 0

    def write(self, topic: str, message: msgspec.Struct, *, log_time_ns: int | None = None) -> None:
        """Record ``message`` on channel ``topic`` (a key expression such as handover/r/state)."""
        channel = self._channel(topic, type(message))
        now = time.time_ns() if log_time_ns is None else log_time_ns
        data = json.dumps(to_named(message), allow_nan=True, separators=(",", ":")).encode()
        self._sequence += 1
        self._writer.add_message(channel_id=channel, log_time=now, publish_time=now,
                                 data=data, sequence=self._sequence)
        self.count += 1

    def close(self) -> None:
        if self._file.closed:
            return
        self._writer.finish()
        self._file.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _channel(self, topic: str, message_type: type) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            schema = self._schemas.get(message_type)
            if schema is None:
                schema = self._writer.register_schema(
                    name=f"handover.{message_type.__name__}", encoding="jsonschema",
                    data=json.dumps(object_schema(message_type)).encode())
                self._schemas[message_type] = schema
            channel = self._writer.register_channel(topic=topic, message_encoding="json",
                                                    schema_id=schema)
            self._channels[topic] = channel
        return channel


@dataclass(frozen=True)
class RecordedMessage:
    topic: str
    schema: str
    log_time_ns: int
    data: dict[str, Any]


def read_recording(path: str | Path, topics: list[str] | None = None) -> Iterator[RecordedMessage]:
    """Every message of a recording in log-time order, decoded from JSON."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
            yield RecordedMessage(channel.topic, schema.name if schema else "",
                                  message.log_time, json.loads(message.data))
