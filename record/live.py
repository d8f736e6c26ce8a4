"""Record everything one robot's processes publish, live from Zenoh, into an MCAP file.

One subscription on ``handover/<robot>/**`` sees state, goals, human frames, events and
the planner's phase changes and adaptation reports; each sample is decoded with the
catalog's typed decoder and written with its key as the channel. Samples that do not
decode are counted, not written: a recording holds only what the system could read.
"""

from __future__ import annotations

import threading
from pathlib import Path

from handover.errors import HandoverError
from handover.proto.catalog import STREAM_DECODERS, split_key
from handover.proto.keys import RobotKeys
from handover.record.mcap_file import McapRecorder

__all__ = ["LiveRecorder"]


class LiveRecorder:
    """Subscribe to one robot and write every decodable stream sample to ``path``."""

    def __init__(self, session, robot: str, path: str | Path,
                 metadata: dict[str, str] | None = None) -> None:
        self.keys = RobotKeys(robot)
        self._recorder = McapRecorder(path, metadata={"robot": robot, **(metadata or {})})
        self._lock = threading.Lock()
        self.undecodable = 0
        self._closed = False
        self._subscriber = session.declare_subscriber(self.keys.everything, self._on_sample)

    @property
    def path(self) -> Path:
        return self._recorder.path

    @property
    def count(self) -> int:
        return self._recorder.count

    def _on_sample(self, sample) -> None:
        key = str(sample.key_expr)
        split = split_key(key)
        decode = STREAM_DECODERS.get(split[1]) if split else None
        if decode is None:
            return
        try:
            message = decode(sample.payload.to_bytes())
        except (HandoverError, ValueError):
            with self._lock:
                self.undecodable += 1
            return
        with self._lock:
            if not self._closed:
                self._recorder.write(key, message)

    def close(self) -> None:
        """Stop listening, then finish the file (its index and statistics)."""
        self._subscriber.undeclare()
        with self._lock:
            self._closed = True
            self._recorder.close()

    def __enter__(self) -> LiveRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
