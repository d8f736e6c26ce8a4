"""What the daemon does with each input: RPC requests, published goals, human frames.

Pure of Zenoh: every handler takes bytes and returns a reply (or nothing) and runs on the
daemon's asyncio thread, the only writer of the bridge's daemon->rt slots. The service
module wires these to queryables and subscribers.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

from handover.daemon.goals import GoalChecker, check_contact_parts, contact_speed_scale
from handover.daemon.human_hold import KeypointHold
from handover.daemon.profile import RobotProfile
from handover.daemon.rt_link import RtLink
from handover.daemon.track_gate import TrackGate
from handover.errors import ValidationError
from handover.proto import codec
from handover.proto.checks import ProtocolError, check_human_frame
from handover.proto.messages import Event, EventKind, HumanFrame, Lifecycle, Motion
from handover.proto.rpc import (CommandReply, ConfigReply, ErrorCode, ErrorReply, GripperRequest,
                                MoveReply, MoveRequest, Reply, StatusReply)
from handover.rt_loop.bridge import Verb

__all__ = ["Handlers"]

_COMMAND_VERBS = {"stop": Verb.STOP, "estop": Verb.ESTOP, "reset": Verb.RESET,
                  "gripper": Verb.GRIPPER}
_REJECTION_EVENT_EVERY_S = 1.0   # at most one REJECTED event per input kind per second
_RECENT_ERRORS = 20


def _finite_or_none(x: float) -> float | None:
    return x if abs(x) != float("inf") else None


def _or(value: float | None, default: float) -> float:
    return default if value is None else value


class Handlers:
    """Request and message handling for one robot."""

    def __init__(self, profile: RobotProfile, model, link: RtLink,
                 publish_event: Callable[[Event], None],
                 rt_info: Callable[[], tuple[bool, int | None]],
                 command_ack_timeout_s: float = 1.0) -> None:
        self.profile = profile
        self.model = model
        self.link = link
        self.goals = GoalChecker.for_robot(model, profile)
        self._publish_event = publish_event
        self._rt_info = rt_info
        self._ack_timeout_s = command_ack_timeout_s
        self._command_lock = asyncio.Lock()
        self._next_goal_id = 1
        self._contact_parts: frozenset[str] = frozenset()   # of the latest accepted goal
        self._last_rejection_event: dict[str, float] = {}
        safety = profile.safety
        self.keypoint_hold = KeypointHold(safety.keypoint_hold_s, safety.human_speed_mps,
                                          safety.human_min_confidence)
        self.track_gate = TrackGate(safety.track_max_speed_mps, safety.track_jump_tolerance_m,
                                    safety.track_settle_s, safety.human_min_confidence)
        self.recent_errors: list[str] = []
        self.rpc_refused: dict[str, int] = {}

    # ---------------------------------------------------------------- RPC
    async def handle_request(self, verb: str, payload: bytes) -> Reply:
        """Decode, check and serve one request; every failure is an ``ErrorReply``, counted
        per verb (``StatusReply.rpc_refused``)."""
        reply = await self._serve(verb, payload)
        if isinstance(reply, ErrorReply):
            self.rpc_refused[verb] = self.rpc_refused.get(verb, 0) + 1
        return reply

    async def _serve(self, verb: str, payload: bytes) -> Reply:
        try:
            request = codec.decode_request(verb, payload)
            if verb == "status":
                return self._status()
            if verb == "config":
                return self._config()
            if verb == "move":
                return self._move(request)
            if verb == "gripper":
                return await self._gripper(request)
            return await self._command(verb)
        except ProtocolError as exc:
            self._remember(f"rpc/{verb}: {exc}")
            return exc.to_reply()

    def _status(self) -> StatusReply:
        alive, pid = self._rt_info()
        return StatusReply(robot=self.profile.name, robot_id=self.profile.robot.id,
                           state=self.link.read_state(), rt_alive=alive, rt_pid=pid,
                           realtime=self.link.realtime_report(),
                           recent_errors=tuple(self.recent_errors),
                           rpc_refused=dict(self.rpc_refused))

    def _config(self) -> ConfigReply:
        return ConfigReply(profile=self.profile.to_builtins(),
                           joint_names=self.goals.joint_names,
                           lower=tuple(_finite_or_none(x) for x in self.goals.lower),
                           upper=tuple(_finite_or_none(x) for x in self.goals.upper))

    def _require_active(self, verb: str) -> None:
        alive, _ = self._rt_info()
        lifecycle = self.link.lifecycle()
        if not alive or lifecycle is not Lifecycle.ACTIVE:
            state = "not running" if not alive else f"in lifecycle {lifecycle and lifecycle.value}"
            raise ProtocolError(ErrorCode.UNAVAILABLE,
                                f"{verb}: the rt loop is {state}; the robot is not up",
                                field="lifecycle", value=lifecycle and lifecycle.value,
                                allowed="active")

    def _require_unlatched(self, verb: str) -> None:
        state = self.link.read_state()
        if state is not None and state.motion in (Motion.ESTOPPED, Motion.FAULT):
            raise ProtocolError(ErrorCode.INVALID_OPERATION,
                                f"{verb} refused: the robot is {state.motion.value}; send reset "
                                f"once the cause is cleared",
                                field="motion", value=state.motion.value,
                                allowed="idle, moving, protective_stop")

    def _move(self, request: MoveRequest) -> MoveReply:
        self._require_active("move")
        self._require_unlatched("move")
        q = self.goals.check(request.q, request.speed_scale, v=request.v, what="move request")
        parts = check_contact_parts(request.contact_parts)
        speed_scale = contact_speed_scale(request.speed_scale, parts,
                                          self.profile.safety.contact_speed_scale)
        goal_id = self._accept_goal(q, speed_scale, parts)
        return MoveReply(goal_id=goal_id, q=tuple(q.tolist()), speed_scale=speed_scale,
                         contact_parts=request.contact_parts)

    def _accept_goal(self, q, speed_scale: float, contact_parts: frozenset[str],
                     goal_id: int | None = None) -> int:
        """Hand a checked goal to the rt loop. RPC moves are numbered by the daemon; a goal
        from the goal topic keeps its sender's ``goal_id``, so the sender (the planner)
        can follow its own goal in the state stream without a round trip. Its contact
        parts mark the human capsules of the following frames (``handle_human``)."""
        if goal_id is None:
            goal_id = self._next_goal_id
            self._next_goal_id += 1
        self._contact_parts = contact_parts
        self.link.write_goal(goal_id, q, speed_scale, time.monotonic(),
                             contact=bool(contact_parts))
        return goal_id

    async def _gripper(self, request: GripperRequest) -> CommandReply:
        """Close or open the gripper through the robot adapter (a refusal of a latched
        robot is answered here; the rt loop checks again)."""
        self._require_active("gripper")
        self._require_unlatched("gripper")
        return await self._command("gripper", 1.0 if request.close else 0.0)

    async def _command(self, verb: str, arg: float = 0.0) -> CommandReply:
        """Hand stop/estop/reset/gripper to the rt loop and wait for its acknowledgement."""
        alive, _ = self._rt_info()
        if not alive:
            raise ProtocolError(ErrorCode.UNAVAILABLE, f"{verb}: the rt loop is not running",
                                field="rt_alive", value=False, allowed="true")
        async with self._command_lock:  # one command in flight: none overtakes another
            counter = self.link.send_command(_COMMAND_VERBS[verb], arg)
            deadline = time.monotonic() + self._ack_timeout_s
            while not self.link.command_acked(counter):
                if time.monotonic() > deadline:
                    raise ProtocolError(ErrorCode.UNAVAILABLE,
                                        f"{verb}: the rt loop did not acknowledge within "
                                        f"{self._ack_timeout_s:g} s",
                                        field="command_ack", value=counter)
                await asyncio.sleep(self.link.period_s / 2)
        return CommandReply(verb=verb, counter=counter)

    # ---------------------------------------------------------------- topics
    def handle_goal(self, payload: bytes, received: float | None = None) -> None:
        """A goal published on ``goal``: checked like ``move``, refused ones reported.

        ``received`` is when the Zenoh callback got it (daemon's clock; default now):
        its freshness counts from there, never from the sender's clock."""
        try:
            goal = codec.GOAL.decode(payload)
            self._require_active("goal")
            now = time.monotonic()
            q = self.goals.check(goal.q, goal.speed_scale, v=goal.v, what="joint goal",
                                 t_sent=goal.t_sent, received=_or(received, now), now=now,
                                 max_age_s=self.profile.tracking.goal_max_age_s)
            parts = check_contact_parts(goal.contact_parts)
        except ProtocolError as exc:
            self.link.counters.goals_rejected += 1
            self._reject("goal", f"goal refused: {exc}", exc.code)
            return
        speed_scale = contact_speed_scale(goal.speed_scale, parts,
                                          self.profile.safety.contact_speed_scale)
        self._accept_goal(q, speed_scale, parts, goal_id=goal.goal_id)

    def handle_human(self, payload: bytes, received: float | None = None) -> None:
        """A skeleton frame: checked, turned into capsules, written for the rt loop.

        Perception may run on another host, so its clock is never compared with ours:
        the frame's age is its age when sent (``t_sent - t_capture``, sender's clock)
        plus the time since ``received`` (daemon's clock; default now), and the bridge
        gets the capture time on the daemon's clock, ``now - age``, which the rt loop
        (same host, same clock) ages further. A refused frame is simply not forwarded:
        the rt loop's human data then ages and a protective stop follows, which is the
        safe outcome of bad perception.

        A skeleton that jumped as a whole (``TrackGate``: faster than a person moves) is
        refused with the frames that follow until the track has been continuous for a
        while: the robot stops rather than follow a tracker that switched people.
        Keypoints missed for a moment are held (``KeypointHold``: last detection, radius
        grown by the distance a body point can have moved since), so a single dropout no
        longer covers a whole limb with a sphere of its full length.
        """
        try:
            frame = codec.HUMAN.decode(payload)
            now = time.monotonic()
            age = check_human_frame(frame, now=now, received=_or(received, now),
                                    max_age_s=self.profile.rt.human_max_age_s)
            self.track_gate.check(frame.layout, frame.keypoints, frame.confidence,
                                  frame.t_capture, frame.source, frame.seq)
            held = self.keypoint_hold.fill(frame.layout, frame.keypoints, frame.confidence,
                                           frame.t_capture, now - age, frame.source)
            try:
                capsules = self.keypoint_hold.capsules(held)
            except ValidationError as exc:
                raise ProtocolError(ErrorCode.OUT_OF_LIMITS, str(exc), field=exc.field,
                                    value=exc.value, allowed=exc.allowed) from None
            if capsules.absent:
                raise ProtocolError(ErrorCode.OUT_OF_LIMITS,
                                    self._absent_reason(frame, capsules.absent,
                                                        held.anything_known),
                                    field="confidence", allowed="every part detected")
            if len(capsules) > self.link.bridge.max_human_capsules:
                raise ProtocolError(ErrorCode.OUT_OF_LIMITS,
                                    f"{len(capsules)} human capsules, at most "
                                    f"{self.link.bridge.max_human_capsules}")
        except ProtocolError as exc:
            self.link.counters.human_frames_rejected += 1
            self._reject("human", f"human frame refused: {exc}", exc.code)
            return
        self.link.write_human(now - age, capsules.segments, capsules.radii,
                              contact=[name in self._contact_parts for name in capsules.names])

    # ---------------------------------------------------------------- helpers
    def _absent_reason(self, frame: HumanFrame, absent: tuple[str, ...],
                       anything_known: bool) -> str:
        """Why a frame lacks parts. A stream's first frames carry confidence 0 for every
        keypoint (perception sends a keypoint only once its std over ``std_window`` frames
        is known) and there is nothing to hold yet: said so, as it is expected at start."""
        hold_s = self.keypoint_hold.hold_s
        if not anything_known and frame.seq < frame.std_window \
                and not any(c > 0.0 for c in frame.confidence):
            return (f"human frame {frame.seq}: no keypoint yet, as at the start of every "
                    f"perception stream (a keypoint is sent with confidence 0 until its "
                    f"{frame.std_window}-frame std is known) and none seen in the last "
                    f"{hold_s:g} s to hold")
        return (f"human frame {frame.seq}: parts {', '.join(absent)} not detected, nor in "
                f"the last {hold_s:g} s; the robot cannot be kept clear of them")

    def _reject(self, source: str, text: str, code: ErrorCode) -> None:
        self._remember(text)
        now = time.monotonic()
        if now - self._last_rejection_event.get(source, -1e9) >= _REJECTION_EVENT_EVERY_S:
            self._last_rejection_event[source] = now
            self._publish_event(self.link.make_event(EventKind.REJECTED,
                                                     f"[{code.value}] {text}"[:300]))

    def _remember(self, text: str) -> None:
        self.recent_errors.append(text)
        del self.recent_errors[:-_RECENT_ERRORS]

