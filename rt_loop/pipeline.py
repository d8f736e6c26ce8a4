"""The tick pipeline interface: what the rt loop asks of a robot, once per tick.

A pipeline owns one robot adapter and the controllers for it. The loop calls, every
tick, ``read(t, period)`` (robot -> state), ``update(t, period, inputs)`` (tracking +
safety) and ``write(t, period)`` (answer the robot), each returning a ``Result`` as in
ros2_control: OK, ERROR (the loop brings the robot to rest and reports a fault) or
DEACTIVATE (the robot ended the session; the loop stops). Expected outcomes are Result
values; an exception escaping a stage is turned into ERROR by the loop.

``inputs.mode`` says what the supervisor wants this tick (``Mode``); ``TickInputs`` and
``TickOutputs`` are allocated once and filled in place.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod

import numpy as np

from handover.rt_loop.bridge import GripperState

__all__ = ["Result", "Mode", "TickInputs", "TickOutputs", "Pipeline"]


class Result(enum.IntEnum):
    OK = 0
    ERROR = 1
    DEACTIVATE = 2


class Mode(enum.IntEnum):
    """What the robot should do this tick, decided by the supervisor."""

    TRACK = 0      # follow the active goal (or hold position when there is none)
    HOLD = 1       # protective stop / STOP: come to rest within the limits, stay there
    ESTOP = 2      # come to rest as fast as the robot's limits allow, latch
    SHUTDOWN = 3   # come to rest, then the loop ends the session (last-data / Stop)


class TickInputs:
    """What the supervisor hands the pipeline each tick (preallocated, filled in place).

    ``human_segments[:human_n]`` / ``human_radii[:human_n]`` are the newest human capsules
    in the robot base frame (metres), captured at ``human_t_capture`` (monotonic s);
    ``human_n`` is 0 when there are none. ``goal_active``
    is False when there is no goal to track; ``goal_new`` is True on the tick a new goal
    was accepted. ``gripper_new`` is True on the tick a gripper command was accepted;
    ``gripper_close`` says which way (True: close, False: open).

    Contact mode: ``goal_contact`` is the tracked goal's contact flag,
    ``human_contact[:human_n]`` marks the capsules that are contact parts of the daemon's
    latest goal; ``contact`` (decided by the supervisor every tick) is True while the
    tracked goal carries the flag and some capsule is marked: the marked capsules are
    then kept clear of every robot capsule but the tool by the distance monitor (a
    protective stop), not by the safety filter. A goal whose contact parts differ from
    the previous goal's is not sent by the planner (always the receiving hand and
    forearm); if one were, the marks would follow with the next frame.
    """

    def __init__(self, nq: int, max_human_capsules: int) -> None:
        self.mode = Mode.HOLD
        self.goal_q = np.zeros(nq)
        self.goal_id = 0
        self.goal_active = False
        self.goal_new = False
        self.speed_scale = 1.0
        self.goal_contact = False
        self.human_segments = np.zeros((max_human_capsules, 2, 3))
        self.human_radii = np.zeros(max_human_capsules)
        self.human_n = 0
        self.human_new = False
        self.human_t_capture = float("-inf")
        self.human_contact = np.zeros(max_human_capsules, dtype=bool)
        self.contact = False
        self.gripper_close = False
        self.gripper_new = False


class TickOutputs:
    """What the pipeline reports after each tick (preallocated, filled in place).

    ``min_distance`` is +inf without human data; ``fault_code``/``fault_text`` describe
    the cause of the last ERROR; ``replied`` says whether a robot packet was answered this
    tick and ``missed_replies`` counts the robot packets left unanswered; ``gripper`` is
    a ``GripperState`` value: the gripper as the robot last confirmed it.

    Contact mode (``contact``): ``contact_distance`` is the tool-to-contact-capsules
    distance (never a reason to stop), ``body_distance`` the distance over every pair but
    those (the one the margin applies to; the safety filter guards them). Outside contact
    mode ``body_distance`` equals ``min_distance``.

    ``reachable`` is False while the robot cannot be reached at all (a lost Kortex link):
    ``at_rest`` is then unknown and stays False, and a shutdown need not wait for a rest
    that no command of ours can bring.

    ``foreign_packets``, ``malformed_packets``, ``missed_statuses``, ``stale_statuses``:
    the robot link's packet counters since the pipeline started (FANUC Stream Motion:
    the client's own counts, copied every tick so the published state shows bad robot
    traffic). A pipeline without such packets (Kinova) leaves them 0.
    """

    def __init__(self, nq: int) -> None:
        self.q = np.zeros(nq)
        self.dq = np.zeros(nq)
        self.ddq = np.zeros(nq)
        self.min_distance = float("inf")
        self.active_constraints = 0
        self.goal_reached = False
        self.at_rest = True
        self.reachable = True
        self.replied = False
        self.missed_replies = 0
        self.status_to_command_s = float("nan")
        self.fault_code = 0
        self.fault_text = ""
        self.gripper = int(GripperState.UNKNOWN)
        self.contact = False
        self.contact_distance = float("inf")
        self.body_distance = float("inf")
        self.foreign_packets = 0
        self.malformed_packets = 0
        self.missed_statuses = 0
        self.stale_statuses = 0


class Pipeline(ABC):
    """One robot's tick: ``read`` / ``update`` / ``write``, between ``activate`` and ``finish``."""

    nq: int
    outputs: TickOutputs
    #: ERROR ticks in a row that end the session at the least (the loop's error budget
    #: may allow more): a pipeline whose way back from an error takes a few erroring
    #: ticks raises it.
    min_error_ticks: int = 3

    @abstractmethod
    def activate(self) -> None:
        """Connect to the robot and make it ready (raises on failure; before the loop)."""

    @abstractmethod
    def read(self, t: float, period: float) -> Result:
        """Take in what the robot sent since the last tick."""

    @abstractmethod
    def update(self, t: float, period: float, inputs: TickInputs) -> Result:
        """Tracking and safety for this tick."""

    @abstractmethod
    def write(self, t: float, period: float) -> Result:
        """Send the robot its command, if one is due this tick."""

    @abstractmethod
    def reset(self) -> str | None:
        """Clear a latched e-stop or fault on the robot side: None if motion is possible,
        else why not (the operator reads it in the refused reset's event)."""

    @abstractmethod
    def finish(self) -> None:
        """End the session with the robot at rest (FANUC last-data + Stop, Kortex Stop).
        Safe to call more than once, and after a failed ``activate``."""
