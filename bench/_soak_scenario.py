"""The soak's person: the shipped handover scenario with its handover repeated.

The scenario format has no repeat construct and needs none for a lab's scenarios; the
soak writes the repetition out instead. The shipped scenario's timeline is cut in three:
the approach (everything before the first ``request``), the handover block (from that
``request`` through the action after the last ``hand_back``: the person staying in view
while the robot puts the tool away and goes home) and the way out. The block is written
``count`` times. ``take`` and ``hand_back`` wait for the robot, so the person stays in
step with the planner however long a cycle takes; the block's fixed durations are a
lower bound of one cycle.

Only the wait for the robot to put the tool away and go home is a fixed time (a stand),
and the planner takes no request before it is back in IDLE: a palm raised and lowered
while it is still going home is not seen. The shipped 12 s covers a typical return; in
the first 3-minute soak a 32 s cycle was followed by a take the person gave up on (most
likely that lost request), so the soak's person stands at least ``rest_s`` before
asking again, as a person waits for a busy robot.
"""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import msgspec.structs

from handover.task.scenario import (HandBack, Request, Scenario, Stand, action_duration,
                                    load_scenario)

__all__ = ["HandoverTimeline", "repeated_handovers"]


class HandoverTimeline:
    """The three parts of a scenario's timeline that one handover is made of."""

    def __init__(self, scenario: Scenario, rest_s: float = 0.0) -> None:
        actions = list(scenario.timeline)
        first = next((i for i, a in enumerate(actions) if isinstance(a, Request)), None)
        backs = [i for i, a in enumerate(actions) if isinstance(a, HandBack)]
        if first is None or not backs or backs[-1] < first:
            raise ValueError(f"scenario '{scenario.name}' has no request ... hand_back block")
        end = min(backs[-1] + 2, len(actions))
        self.approach = actions[:first]
        self.block = actions[first:end]
        self.leave = actions[end:]
        last = self.block[-1]
        if isinstance(last, Stand) and last.duration_s < rest_s:
            self.block[-1] = msgspec.structs.replace(last, duration_s=float(rest_s))

    def block_s(self) -> float:
        """The block's fixed durations (s): how long one handover takes at least."""
        return sum(action_duration(a, (0.0, 0.0)) for a in self.block)


def repeated_handovers(source: Path, count: int, rest_s: float = 0.0) -> str:
    """The text of ``source`` with its handover block ``count`` times in the timeline,
    the stand closing each block at least ``rest_s`` long."""
    if count < 1:
        raise ValueError(f"count {count} must be >= 1")
    text = source.read_text(encoding="utf-8")
    header = text[:text.index("[[timeline]]")]
    parts = HandoverTimeline(load_scenario(source), rest_s)
    actions = parts.approach + parts.block * count + parts.leave
    return header + "".join(_timeline_entry(a) for a in actions)


def _timeline_entry(action) -> str:
    """One ``[[timeline]]`` table; JSON spells strings, numbers, booleans and arrays of
    numbers the way TOML does, and an unset (None) field is left out."""
    fields = msgspec.to_builtins(action)
    lines = ["[[timeline]]"] + [f"{key} = {json.dumps(value)}"
                                for key, value in fields.items() if value is not None]
    return "\n".join(lines) + "\n\n"
