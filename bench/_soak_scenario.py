"""The soak's person: the shipped handover scenario with its handover repeated.

The scenario format has no repeat construct and needs none for a lab's scenarios; the
soak writes the repetition out instead. The shipped scenario's timeline is cut in three:
the approach (everything before the first ``request``), the handover block (from that
``request`` through the action after the last ``hand_back``: the person staying in view
while the robot puts the tool away and goes home) and the way out. The block is written
``count`` times. ``take`` and ``hand_back`` wait for the robot, so the person stays in
step with the planner however long a cycle takes; the block's fixed durations are a
lower bound of one cycle.
"""

from __future__ import annotations

import json
from pathlib import Path

import msgspec

from handover.task.scenario import HandBack, Request, Scenario, action_duration, load_scenario

__all__ = ["HandoverTimeline", "repeated_handovers"]


class HandoverTimeline:
    """The three parts of a scenario's timeline that one handover is made of."""

    def __init__(self, scenario: Scenario) -> None:
        actions = list(scenario.timeline)
        first = next((i for i, a in enumerate(actions) if isinstance(a, Request)), None)
        backs = [i for i, a in enumerate(actions) if isinstance(a, HandBack)]
        if first is None or not backs or backs[-1] < first:
            raise ValueError(f"scenario '{scenario.name}' has no request ... hand_back block")
        end = min(backs[-1] + 2, len(actions))
        self.approach = actions[:first]
        self.block = actions[first:end]
        self.leave = actions[end:]

    def block_s(self) -> float:
        """The block's fixed durations (s): how long one handover takes at least."""
        return sum(action_duration(a, (0.0, 0.0)) for a in self.block)


def repeated_handovers(source: Path, count: int) -> str:
    """The text of ``source`` with its handover block ``count`` times in the timeline."""
    if count < 1:
        raise ValueError(f"count {count} must be >= 1")
    text = source.read_text(encoding="utf-8")
    header = text[:text.index("[[timeline]]")]
    parts = HandoverTimeline(load_scenario(source))
    actions = parts.approach + parts.block * count + parts.leave
    return header + "".join(_timeline_entry(a) for a in actions)


def _timeline_entry(action) -> str:
    """One ``[[timeline]]`` table; JSON spells strings, numbers, booleans and arrays of
    numbers the way TOML does, and an unset (None) field is left out."""
    fields = msgspec.to_builtins(action)
    lines = ["[[timeline]]"] + [f"{key} = {json.dumps(value)}"
                                for key, value in fields.items() if value is not None]
    return "\n".join(lines) + "\n\n"
