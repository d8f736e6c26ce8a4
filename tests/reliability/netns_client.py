"""A client on its own test host: the library's ``HandoverClient``, driven over stdin/stdout.

Run inside a network namespace by the cross-host test. It prints one JSON line per
state and event it receives (``{"type": "state", ...}``) and obeys one JSON command per
stdin line: ``{"op": "move", "q": [...]}`` answers ``{"type": "reply", ...}`` or
``{"type": "refused", ...}``. The session's Zenoh config (lease) comes from a file, so
the test controls how soon a lost link is noticed; reconnecting is Zenoh's own.

    python netns_client.py ROBOT ENDPOINT ZENOH_CONFIG
"""

from __future__ import annotations

import json
import sys
import threading

from handover.clients import Connection, HandoverClient
from handover.errors import HandoverError

_out_lock = threading.Lock()


def _emit(**fields) -> None:
    with _out_lock:
        sys.stdout.write(json.dumps(fields) + "\n")
        sys.stdout.flush()


def _on_state(state) -> None:
    _emit(type="state", t=state.t, motion=state.motion.value, q=state.q, dq=state.dq,
          human_age_s=state.human_age_s, min_distance=state.min_distance,
          goal_id=state.goal_id, reached=state.goal_reached)


def _on_event(event) -> None:
    _emit(type="event", t=event.t, kind=event.kind.value, text=event.text)


def main(robot: str, endpoint: str, config_file: str) -> int:
    connection = Connection(connect=(endpoint,), config_file=config_file)
    with HandoverClient(robot, connection, timeout_s=3.0) as client:
        client.on_state(_on_state)
        client.on_event(_on_event)
        _emit(type="ready")
        for line in sys.stdin:
            command = json.loads(line)
            try:
                if command["op"] == "move":
                    reply = client.move(command["q"], speed_scale=command.get("speed", 1.0))
                    _emit(type="reply", op="move", goal_id=reply.goal_id)
            except HandoverError as exc:
                _emit(type="refused", op=command["op"], error=str(exc))
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:4]))
