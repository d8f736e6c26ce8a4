"""The published messages: human frames, joint goals, robot state, events.

Schema-evolution rules (msgspec's, written down because the wire depends on them):

1. Every message carries ``v`` (the schema major version, ``SCHEMA_VERSION``) and
   timestamps in seconds of the *sender's* ``CLOCK_MONOTONIC`` (``time.monotonic()``).
   Two hosts' monotonic clocks have unrelated origins, so a receiver never compares a
   sender's timestamp with its own clock, only with the sender's other timestamps:
   a message's age is its age when sent (``t_sent - t_capture`` for a human frame, nil
   for a goal) plus the time since it was received, on the receiver's clock
   (``handover.proto.checks.check_fresh``). Anything the receiver stores or forwards is
   restamped on its own clock (the daemon hands the rt loop ``received - (t_sent -
   t_capture)``). Time on the wire is invisible to this and not counted.
2. New fields are appended *last* and have a default. An old decoder ignores trailing
   elements it does not know; a new decoder fills the default when they are missing.
   Both directions keep working without a version bump.
3. Renaming, re-typing, re-ordering or removing a field, or changing a unit, is a breaking
   change: bump ``SCHEMA_VERSION``. Decoders reject a ``v`` they do not speak with an error
   naming both versions.
4. High-rate streams (human frames, goals, state) are ``array_like``: a msgpack array led
   by the tag, fields in definition order. That is why rule 2 says "last".

Units are SI: metres, radians, seconds; joint vectors in URDF order and convention.
All Structs are frozen and keyword-only; tuples, not lists, so a message never changes
after it was checked.
"""

from __future__ import annotations

import enum
from typing import Annotated, Final

import msgspec

__all__ = [
    "SCHEMA_VERSION", "KEYPOINT_LAYOUTS", "Motion", "Lifecycle", "EventKind",
    "HumanFrame", "JointGoal", "LoopStats", "Counters", "RobotState", "Event",
]

SCHEMA_VERSION: Final = 1

# Keypoint layouts a human frame may use, with their keypoint count. The orders are the
# sensors' own (robots.md §3.3; names as in handover.models.human.LAYOUTS): Kinect v2
# JointType 0-24, OpenPose BODY_25 and COCO-18, COCO-17 (torchvision, YOLO), MediaPipe.
KEYPOINT_LAYOUTS: Final = {"kinect_v2": 25, "body_25": 25, "coco_18": 18, "coco_17": 17,
                           "mediapipe_33": 33}

NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]
NonNegativeInt = Annotated[int, msgspec.Meta(ge=0)]
Point = tuple[float, float, float]


class Motion(str, enum.Enum):
    """What the robot is doing (the ``phase`` of the state stream)."""

    IDLE = "idle"
    MOVING = "moving"
    PROTECTIVE_STOP = "protective_stop"
    ESTOPPED = "estopped"
    FAULT = "fault"


class Lifecycle(str, enum.Enum):
    """Where the rt loop is in its life (ros2_control's lifecycle, plus start-up)."""

    STARTING = "starting"
    INACTIVE = "inactive"
    ACTIVE = "active"
    STOPPING = "stopping"
    FINALIZED = "finalized"
    ERROR = "error"


class EventKind(str, enum.Enum):
    """Kinds of events; the first nine come from the rt loop, the rest from the daemon."""

    ALARM = "alarm"
    FAULT = "fault"
    PROTECTIVE_STOP = "protective_stop"
    RESUMED = "resumed"
    GOAL_REACHED = "goal_reached"
    ESTOP = "estop"
    RESET = "reset"
    STARTED = "started"
    STOPPED = "stopped"
    REJECTED = "rejected"          # a published goal or human frame failed its checks
    RT_LOOP_LOST = "rt_loop_lost"  # the rt-loop process died or stopped ticking


class _Message(msgspec.Struct, frozen=True, kw_only=True, array_like=True):
    v: int = SCHEMA_VERSION


class HumanFrame(_Message, tag="human", kw_only=True):
    """One skeleton frame from perception, in the robot's base frame.

    ``keypoints[i]`` is keypoint i of ``layout`` in metres; ``confidence[i]`` in [0, 1]
    (0 = not detected: its position may be NaN); ``std[i]`` the per-axis standard
    deviation of keypoint i over the last ``std_window`` frames (metres; the sigma of the
    paper's perception adaptation). ``t_capture`` is when the camera took the image.
    """

    seq: NonNegativeInt
    t_capture: float
    t_sent: float
    layout: str
    frame: str = "base_link"
    keypoints: tuple[Point, ...]
    confidence: tuple[float, ...]
    std: tuple[Point, ...]
    std_window: Annotated[int, msgspec.Meta(ge=1)] = 10
    source: str = ""


class JointGoal(_Message, tag="goal", kw_only=True):
    """A joint-space goal: go to ``q`` (rad, URDF order) and stop there.

    ``speed_scale`` in (0, 1] scales the profile's velocity limits for this motion.
    ``goal_id`` is the sender's number for it; state reports the goal being tracked.
    ``contact_parts`` names the human parts (``handover.models.PART_NAMES``, e.g.
    ``"hand_right"``) the robot's *tool capsule* may approach while this goal is tracked
    (a delivery to the hand): the safety filter keeps every link clear of the rest of the
    body, and any other robot capsule coming within the margin of a contact part is a
    protective stop. Empty: an ordinary goal, every part kept clear.
    """

    goal_id: NonNegativeInt
    t_sent: float
    q: tuple[float, ...]
    speed_scale: float = 1.0
    source: str = ""
    contact_parts: tuple[str, ...] = ()


class LoopStats(msgspec.Struct, frozen=True, kw_only=True, array_like=True):
    """Timing of the rt loop since it started (microseconds)."""

    period_s: float
    wake_p50_us: float
    wake_p99_us: float
    wake_max_us: float
    compute_p50_us: float
    compute_p99_us: float
    compute_max_us: float


class Counters(msgspec.Struct, frozen=True, kw_only=True, array_like=True):
    """Monotonic counters of the rt loop and of the daemon.

    The last four are the robot link's own (FANUC Stream Motion, counted by the rt loop's
    client since it started): ``foreign_packets`` arrived at the Stream Motion socket
    from an address that is not the robot's (dropped; a spoofing attempt or a
    misconfigured peer), ``malformed_packets`` came from the robot's address but were
    short, long, of a wrong type or not finite (dropped), ``missed_statuses`` are status
    seqs that never arrived, ``stale_statuses`` duplicates and old ones. A user watching
    the state can see that bad robot traffic arrived while the loop carried on. The
    Kinova Gen3 (Kortex over TCP) has no such packets: they stay 0.
    """

    ticks: NonNegativeInt = 0
    overruns: NonNegativeInt = 0
    missed_replies: NonNegativeInt = 0
    torn_reads: NonNegativeInt = 0
    rejected_commands: NonNegativeInt = 0
    goals_rejected: NonNegativeInt = 0
    human_frames_rejected: NonNegativeInt = 0
    events_dropped: NonNegativeInt = 0
    foreign_packets: NonNegativeInt = 0
    malformed_packets: NonNegativeInt = 0
    missed_statuses: NonNegativeInt = 0
    stale_statuses: NonNegativeInt = 0


class RobotState(_Message, tag="state", kw_only=True):
    """The robot as the rt loop last saw it, published at the profile's state rate.

    ``min_distance`` is the smallest robot-human surface distance (m), None without a
    fresh human; ``active_constraints`` how many safety constraints shaped the last
    command; ``human_age_s`` the age of the human data used (None if there is none);
    ``gripper`` True closed, False open, as the robot last confirmed it (None: not yet);
    ``goal_q`` the joint goal ``goal_id`` stands for (rad, as the daemon accepted it from
    ``rpc/move`` or the goal topic), None when the daemon has no record of it (no goal
    yet, or one accepted by an earlier daemon run).

    Contact mode (a goal with ``contact_parts``): ``contact`` is True while the rt loop
    exempts those parts from the tool's margin; ``contact_distance`` is then the
    tool-to-contact-parts surface distance (m, None outside contact mode), never a reason
    to stop. ``min_distance`` stays the distance over every pair, contact or not;
    ``body_distance`` is the distance over every pair except tool-to-contact-part, the
    one that must keep the margin at all times (equal to ``min_distance`` outside contact
    mode).
    """

    seq: NonNegativeInt
    t: float
    lifecycle: Lifecycle
    motion: Motion
    q: tuple[float, ...]
    dq: tuple[float, ...]
    ddq: tuple[float, ...]
    min_distance: float | None = None
    active_constraints: NonNegativeInt = 0
    human_age_s: NonNegative | None = None
    goal_id: int = -1
    goal_reached: bool = False
    stats: LoopStats | None = None
    counters: Counters = Counters()
    gripper: bool | None = None
    goal_q: tuple[float, ...] | None = None
    contact: bool = False
    contact_distance: float | None = None
    body_distance: float | None = None


class Event(_Message, tag="event", kw_only=True):
    """Something happened: an alarm, a fault, a stop, a resume, a rejected input."""

    seq: NonNegativeInt
    t: float
    kind: EventKind
    code: int = 0
    text: str = ""
    source: str = "rt"
