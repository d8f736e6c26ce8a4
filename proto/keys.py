"""The key-expression layout: where every message of one robot lives on Zenoh.

    handover/<robot>/human            skeleton frames (perception -> daemon, planner)
    handover/<robot>/goal             joint goals (planner -> daemon)
    handover/<robot>/state            robot state + min distance + phase (daemon, decimated)
    handover/<robot>/events           alarms, faults, stops, resumes (daemon)
    handover/<robot>/rpc/<verb>       queryables (daemon): status, move, stop, estop, reset, config,
                                      gripper
    handover/<robot>/alive/<process>  liveliness tokens (daemon, planner, perception, ...)
    handover/<robot>/sim/truth        the simulated person's true pose (``perception --source
                                      sim`` only; for judging a run, never read by a controller)

``<robot>`` is the robot's *name* in the lab (profile ``[robot] name``), one path segment.
Every key of one robot is under ``handover/<robot>/**``, so one ACL rule or one recorder
subscription covers a robot, and ``handover/*/state`` watches all of them.
"""

from __future__ import annotations

import re
from typing import Final

from handover.errors import ValidationError

__all__ = ["ROOT", "RPC_VERBS", "RobotKeys", "check_segment"]

ROOT: Final = "handover"
RPC_VERBS: Final = ("status", "move", "stop", "estop", "reset", "config", "gripper")

# One key-expression chunk: no separators, no wildcards ('*', '$*', '**'), no selector
# characters ('?', '#') and no whitespace, so a name can never widen a subscription.
_SEGMENT = re.compile(r"[A-Za-z0-9_.\-]+")


def check_segment(value: str, what: str) -> str:
    """Return ``value`` if it is one safe key-expression chunk, else raise ``ValidationError``."""
    if not isinstance(value, str) or not _SEGMENT.fullmatch(value):
        raise ValidationError(
            f"{what} {value!r} is not a valid key segment (letters, digits, '_', '.', '-')",
            field=what, value=value, allowed="[A-Za-z0-9_.-]+")
    return value


class RobotKeys:
    """All key expressions of one robot, built once (no string formatting per message)."""

    __slots__ = ("robot", "prefix", "human", "goal", "state", "events", "rpc_prefix",
                 "alive_prefix", "truth")

    def __init__(self, robot: str) -> None:
        self.robot = check_segment(robot, "robot name")
        self.prefix = f"{ROOT}/{robot}"
        self.human = f"{self.prefix}/human"
        self.goal = f"{self.prefix}/goal"
        self.state = f"{self.prefix}/state"
        self.events = f"{self.prefix}/events"
        self.rpc_prefix = f"{self.prefix}/rpc"
        self.alive_prefix = f"{self.prefix}/alive"
        self.truth = f"{self.prefix}/sim/truth"

    def rpc(self, verb: str) -> str:
        """Key of the queryable serving ``verb`` (one of ``RPC_VERBS``)."""
        if verb not in RPC_VERBS:
            raise ValidationError(f"unknown RPC verb {verb!r}; known: {', '.join(RPC_VERBS)}",
                                  field="verb", value=verb, allowed=", ".join(RPC_VERBS))
        return f"{self.rpc_prefix}/{verb}"

    def alive(self, process: str) -> str:
        """Key of the liveliness token of ``process`` (e.g. ``daemon``, ``planner``)."""
        return f"{self.alive_prefix}/{check_segment(process, 'process name')}"

    @property
    def everything(self) -> str:
        """Key expression matching every key of this robot."""
        return f"{self.prefix}/**"

    def __repr__(self) -> str:
        return f"RobotKeys({self.robot!r})"
