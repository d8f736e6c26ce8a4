"""The planner process: the handover state machine driving g(), f() and the daemon.

Inputs (Zenoh): skeleton frames on ``handover/<robot>/human``, the robot state on
``.../state``, and the planner's RPC (``.../task/rpc/handover|cancel|status``).
Outputs: joint goals on ``.../goal``, gripper commands through the daemon's ``gripper``
RPC, phase changes on ``.../task/events`` and one adaptation report per delivery goal on
``.../task/adaptation``.

Each tick (``[task] rate_hz``, 30 Hz) it builds an ``Observation`` (the hand, the
intention gesture, whether the newest goal is reached, where the tool is), steps the
state machine and carries out its actions. While delivering, the goal follows the hand:
when the smoothed hand has moved more than ``goal_refresh_m``, g() and f() run again on
the newest frame and a new goal is published. The planner never commands motion except
through the daemon, whose rt loop keeps every command inside the robot's limits and the
safety filter; a planner that dies leaves the robot at its last goal.

Contact mode (a goal with ``contact_parts``: the receiving arm may touch the robot, at the
daemon's contact speed cap) is for the tool at the hand. Carrying the tool back (after a
hand-back, a take that did not come, or a restart) starts in it, since a hand may still
be at the tool; once every robot capsule is ``contact_clear_m`` from the person in
``CONTACT_CLEAR_TICKS`` new states in a row (read on planner ticks), the same goal is
sent again without contact parts: the full margin guards the receiving arm again and
the cap is lifted. The retreat after a release stays in contact mode: the arm waits
there for the tool to come back, the hand bringing it to the gripper (ended early, the
filter met the returning hand at the resting wrist, 0.034 m, in a demo run).

A planner decides nothing before it has seen the robot: until the first state arrives
the state machine is not stepped and a handover request is refused as unavailable.
With that state it recovers (``HandoverStateMachine.recover``): a gripper closed on the
tool (a planner that died mid-handover) sends the tool back to its place and the arm
home before any new cycle.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from handover.errors import HandoverError, NoSolutionFound
from handover.models import RobotModel, human_from_keypoints, load_robot, solve_ik
from handover.proto import codec, task
from handover.proto.checks import ProtocolError
from handover.proto.keys import RobotKeys
from handover.proto.messages import SCHEMA_VERSION, HumanFrame, JointGoal, RobotState
from handover.proto.qos import publisher_qos
from handover.proto.rpc import ErrorCode, ErrorReply
from handover.task.handover_fsm import (
    FollowHand, Gripper, HandoverConfig, HandoverStateMachine, MoveToJoints, Observation, Phase,
    StopRobot, band_of,
)
from handover.task.lighting import GoalUnavailable, LightingParams, adapt_goal
from handover.task.planner_config import DEFAULT_OBJECTS, TaskConfig
from handover.task.skeleton import SkeletonFrame, keypoint_names, wrist_name
from handover.task.user_adaptation import AdaptParams, adapt

__all__ = ["Planner", "palm_raised", "hand_offered", "hand_end", "default_home"]

PRESENTED_S, PRESENTED_M = 0.5, 0.01   # the tool at rest this long, within this: presented
SETTLED_RAD = 0.04                      # ... and this close to the goal: settled there
CONTACT_CLEAR_TICKS = 3                 # the person clear of the arm in this many new states
_LEAVING_THE_HAND = (Phase.RETURN_TOOL,)   # not RETREAT: see the module docstring


# ----------------------------------------------------------------------------- gestures
_SHOULDER = {"kinect_v2": "Shoulder{S}", "body_25": "{s}Shoulder", "coco_18": "{s}Shoulder",
             "coco_17": "{side}_shoulder", "mediapipe_33": "{side}_shoulder"}
_ELBOW = {"kinect_v2": "Elbow{S}", "body_25": "{s}Elbow", "coco_18": "{s}Elbow",
          "coco_17": "{side}_elbow", "mediapipe_33": "{side}_elbow"}
_HAND_TIP = {"kinect_v2": "HandTip{S}"}


def _name(table: dict, layout: str, side: str) -> str | None:
    pattern = table.get(layout)
    if pattern is None:
        return None
    return pattern.format(S=side.capitalize(), s=side[0].upper(), side=side)


def hand_end(frame: SkeletonFrame, side: str = "right") -> np.ndarray | None:
    """Where the hand closes on an object: the hand tip where the sensor has one, else
    0.10 m past the wrist along the forearm (as the human model extrapolates it)."""
    tip_name = _name(_HAND_TIP, frame.layout, side)
    if tip_name is not None and (tip := frame.position(tip_name)) is not None:
        return tip
    wrist = frame.position(wrist_name(frame.layout, side))
    elbow = frame.position(_name(_ELBOW, frame.layout, side))
    if wrist is None:
        return None
    if elbow is None:
        return wrist
    forearm = wrist - elbow
    n = float(np.linalg.norm(forearm))
    return wrist + forearm / n * 0.10 if n > 1e-6 else wrist


def palm_raised(frame: SkeletonFrame, side: str = "right", above_m: float = 0.05) -> bool:
    """The handover request: the wrist held above the shoulder."""
    wrist = frame.position(wrist_name(frame.layout, side))
    shoulder = frame.position(_name(_SHOULDER, frame.layout, side))
    return wrist is not None and shoulder is not None and wrist[2] > shoulder[2] + above_m


def _gesture(frame: SkeletonFrame, side: str, phase: Phase) -> bool | None:
    """The request gesture in this frame: True, False, or None when the wrist or shoulder
    is not detected (a dropout must not restart the hold time). After the take (retreating
    or waiting for the tool to come back), a hand held out counts as the offer."""
    wrist = frame.position(wrist_name(frame.layout, side))
    shoulder = frame.position(_name(_SHOULDER, frame.layout, side))
    if wrist is None or shoulder is None:
        return None
    waiting = phase in (Phase.RETREAT, Phase.WAIT_RETURN)
    return palm_raised(frame, side) or (waiting and hand_offered(frame, side))


def hand_offered(frame: SkeletonFrame, side: str = "right", reach_m: float = 0.35) -> bool:
    """A hand held out (handing something back): the wrist far in front of the shoulder."""
    wrist = frame.position(wrist_name(frame.layout, side))
    shoulder = frame.position(_name(_SHOULDER, frame.layout, side))
    if wrist is None or shoulder is None:
        return False
    return float(np.linalg.norm((wrist - shoulder)[:2])) > reach_m


# ----------------------------------------------------------------------------- planner
def default_home(robot_id: str) -> np.ndarray:
    """The rest pose when neither ``[task] home`` nor ``[robot] home`` gives one: the arm
    folded up and clear of the table, elbow up, wrist pointing down."""
    if robot_id == "fanuc_lrmate200id7l":
        return np.array([0.0, 0.0, 0.0, 0.0, -1.2, 0.0])
    return np.array([0.0, 0.35, 0.0, 2.0, 0.0, 0.8, 1.57])


@dataclass
class _Inputs:
    frame: SkeletonFrame | None = None
    frame_received: float = -math.inf
    state: RobotState | None = None


class Planner:
    """One robot's task level. ``start()`` declares everything; ``close()`` undoes it."""

    def __init__(self, session, robot_name: str, robot_id: str, config: TaskConfig, *,
                 capsule_set: str = "full", tool: str = "default",
                 home: tuple[float, ...] | None = None, margin_m: float = 0.05,
                 goal_check=None) -> None:
        self.session = session
        self.keys = RobotKeys(robot_name)
        self.task_keys = task.TaskKeys(robot_name)
        self.config = config
        self.margin_m = margin_m
        # the daemon's own goal check (handover.daemon.goals.GoalChecker): a delivery goal
        # it would refuse (software joint limits, the FANUC J2/J3 interaction limit) is
        # never sent; f() searches inside the same joint limits
        self.goal_check = goal_check
        self.robot: RobotModel = load_robot(robot_id, capsule_set=capsule_set, tool=tool)
        self._data = self.robot.make_data()
        self.lighting = LightingParams(**{f: getattr(config.lighting, f)
                                          for f in config.lighting.__struct_fields__})
        limits = {} if goal_check is None else {
            "q_lower": tuple(float(x) for x in goal_check.lower),
            "q_upper": tuple(float(x) for x in goal_check.upper)}
        self.adapt_params = AdaptParams(lambda_w=config.adaptation.lambda_w, **limits)
        self.fsm = HandoverStateMachine(self._fsm_config(robot_id, home))
        self._inputs = _Inputs()
        self._lock = threading.Lock()
        self._hands: deque[np.ndarray] = deque(maxlen=config.hand_window)
        self._goal_id = int(time.time() * 1000) % 1_000_000_000
        self._following = False
        self._awaiting_goal = False
        self._goal_hand: np.ndarray | None = None
        self._contact_q: tuple[float, ...] | None = None   # the goal, while it has contact parts
        self._clear_ticks = 0              # states in a row with the arm clear of the person
        self._clear_seq: int | None = None
        self._tool_point: np.ndarray | None = None
        self._tool_track: deque = deque()          # (t, tool point) over PRESENTED_S
        self._seq = {"phase": 0, "adaptation": 0}
        self._history_seen = 0
        self._recovered = False            # the robot's first state seen and taken over
        self.last_adaptation: task.Adaptation | None = None
        self.errors: deque[str] = deque(maxlen=20)
        self._declared: list = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- set-up ----------------------------------------------------------------------
    def _fsm_config(self, robot_id: str, home) -> HandoverConfig:
        cfg = self.config
        home_q = tuple(float(x) for x in (cfg.home or home or default_home(self.robot.id)))
        self.robot.check_q(home_q, what="task.home")
        places = cfg.objects or DEFAULT_OBJECTS.get(robot_id, {})
        if not places:
            raise HandoverError(f"no objects configured for {robot_id}: add [task.objects.NAME]")
        objects = {name: self._pick_q(name, place, home_q) for name, place in places.items()}
        default = cfg.default_object or next(iter(objects))
        return HandoverConfig(home=home_q, objects=objects, default_object=default,
                              intention_hold_s=cfg.intention_hold_s, grasp_s=cfg.grasp_s,
                              release_s=cfg.release_s, take_radius_m=cfg.take_radius_m,
                              take_hold_s=cfg.take_hold_s, take_timeout_s=cfg.take_timeout_s,
                              return_timeout_s=cfg.return_timeout_s)

    def _pick_q(self, name: str, place, home_q) -> tuple[float, ...]:
        if place.q is not None:
            return tuple(self.robot.check_q(place.q, what=f"task.objects.{name}.q"))
        try:
            result = solve_ik(self.robot, place.position, q0=np.asarray(home_q))
        except NoSolutionFound as exc:
            raise HandoverError(f"object '{name}' at {place.position} is out of reach: {exc}") from None
        return tuple(float(x) for x in result.q)

    def start(self) -> None:
        s = self.session
        self._declared += [
            s.declare_subscriber(self.keys.human, self._on_human),
            s.declare_subscriber(self.keys.state, self._on_state),
            s.declare_queryable(self.task_keys.rpc("handover"), self._on_handover),
            s.declare_queryable(self.task_keys.rpc("cancel"), self._on_cancel),
            s.declare_queryable(self.task_keys.rpc("status"), self._on_status),
            s.liveliness().declare_token(self.keys.alive("planner")),
        ]
        self._goal_pub = s.declare_publisher(self.keys.goal, **publisher_qos("goal"))
        self._events_pub = s.declare_publisher(self.task_keys.events,
                                               **publisher_qos("task_events"))
        self._adapt_pub = s.declare_publisher(self.task_keys.adaptation,
                                              **publisher_qos("adaptation"))
        self._declared += [self._goal_pub, self._events_pub, self._adapt_pub]
        self._thread = threading.Thread(target=self._run, name="planner", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except Exception:  # the session may be closing already: nothing left to undo
                pass
        self._declared.clear()

    # -- inputs (Zenoh threads) -----------------------------------------------------
    def _on_human(self, sample) -> None:
        try:
            message = codec.HUMAN.decode(sample.payload.to_bytes())
            frame = _frame_of(message)
        except HandoverError as exc:
            self.errors.append(f"human frame refused: {exc}")
            return
        with self._lock:
            self._inputs.frame = frame
            self._inputs.frame_received = time.monotonic()

    def _on_state(self, sample) -> None:
        try:
            state = codec.STATE.decode(sample.payload.to_bytes())
        except HandoverError:
            return
        with self._lock:
            self._inputs.state = state

    def _on_handover(self, query) -> None:
        try:
            request = task.decode_task_request("handover", _payload(query))
            if not self._recovered:       # it only ever turns True: no lock to refuse
                query.reply_err(codec.encode_reply(ErrorReply(
                    code=ErrorCode.UNAVAILABLE,
                    message="the planner has not seen the robot's state yet (is the daemon up?)")))
                return
            with self._lock:
                self.fsm.request(request.object)
                accepted = task.HandoverAccepted(
                    object=request.object or self.fsm.config.default_object,
                    cycle=self.fsm.completed_cycles)
            query.reply(query.key_expr, task.encode(accepted))
        except ProtocolError as exc:
            query.reply_err(codec.encode_reply(exc.to_reply()))
        except ValueError as exc:
            query.reply_err(codec.encode_reply(ErrorReply(
                code=ErrorCode.OUT_OF_LIMITS, message=str(exc), field="object",
                allowed=", ".join(sorted(self.fsm.config.objects)))))
        except RuntimeError as exc:
            query.reply_err(codec.encode_reply(ErrorReply(code=ErrorCode.INVALID_OPERATION,
                                                          message=str(exc))))

    def _on_cancel(self, query) -> None:
        try:
            request = task.decode_task_request("cancel", _payload(query))
        except ProtocolError as exc:
            query.reply_err(codec.encode_reply(exc.to_reply()))
            return
        with self._lock:
            if request.abort:
                self.fsm.abort()
            elif self.fsm.phase is Phase.ABORTED:
                self.fsm.reset()
            else:
                self.fsm.cancel()
            phase = self.fsm.phase.value
        query.reply(query.key_expr, task.encode(task.CancelReply(phase=phase, abort=request.abort)))

    def _on_status(self, query) -> None:
        with self._lock:
            fsm = self.fsm
            reply = task.TaskStatusReply(
                phase=fsm.phase.value, band=band_of(fsm.phase).value, object=fsm.object_name,
                holding=fsm.holding, busy=fsm.busy, completed_cycles=fsm.completed_cycles,
                last_adaptation=self.last_adaptation)
        query.reply(query.key_expr, task.encode(reply, json=_payload(query)[:1] == b"{"))

    # -- the tick --------------------------------------------------------------------
    def _run(self) -> None:
        period = 1.0 / self.config.rate_hz
        next_tick = time.monotonic()
        while not self._stop.is_set():
            try:
                self.tick(time.monotonic())
            except HandoverError as exc:
                self.errors.append(str(exc))
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay < 0:
                next_tick = time.monotonic()
            elif self._stop.wait(delay):
                break

    def tick(self, now: float) -> None:
        """One planner step: observe, step the state machine, act, publish transitions."""
        with self._lock:
            frame = self._fresh_frame(now)
            state = self._inputs.state
            if state is None and not self._recovered:
                return                     # nothing to decide on before the robot is seen
            actions = self._decide(now, frame, state)
            transitions = self.fsm.history[self._history_seen:]
            self._history_seen = len(self.fsm.history)
            phase = self.fsm.phase
            cycle = self.fsm.completed_cycles
            object_name = self.fsm.object_name
        for tr in transitions:
            self._publish_phase(tr, cycle, object_name)
        for action in actions:
            self._act(action, frame, state)
        if self._following and phase in (Phase.DELIVER, Phase.RECEIVE) and frame is not None:
            self._refresh_delivery(frame, state)
        if phase in _LEAVING_THE_HAND:
            self._end_contact_when_clear(state)

    def _end_contact_when_clear(self, state: RobotState | None) -> None:
        """The contact goal again without contact parts, once the arm is clear of the
        person (``min_distance``: every pair, the receiving arm's included)."""
        if self._contact_q is None or state is None or state.goal_id != self._goal_id:
            self._clear_ticks = 0
            return
        if state.seq == self._clear_seq:
            return                         # no new state since the last tick: nothing new seen
        self._clear_seq = state.seq
        clear = state.min_distance is not None and state.min_distance >= self.config.contact_clear_m
        self._clear_ticks = self._clear_ticks + 1 if clear else 0
        if self._clear_ticks >= CONTACT_CLEAR_TICKS:
            self._publish_goal(self._contact_q)

    def _decide(self, now: float, frame, state: RobotState) -> list:
        """The state machine's actions for this tick; on the first tick with a robot
        state, those of taking the robot over as it is (see the module docstring)."""
        if not self._recovered:
            self._recovered = True
            return self.fsm.recover(now, self._holds_tool(state))
        return self.fsm.step(self._observe(now, frame, state))

    def _holds_tool(self, state: RobotState) -> bool:
        """The robot reports the gripper at the grasp level (None, unknown after a daemon
        restart, is not taken as holding)."""
        return state.gripper is not None and state.gripper == self.config.gripper_closed_output

    def _fresh_frame(self, now: float) -> SkeletonFrame | None:
        if now - self._inputs.frame_received > self.config.human_max_age_s:
            return None
        return self._inputs.frame

    def _observe(self, now: float, frame, state) -> Observation:
        side = self.config.lighting.hand
        hand = hand_end(frame, side) if frame is not None else None
        if hand is not None:
            self._hands.append(hand)
        tool = None
        if state is not None:
            self._data.update(np.asarray(state.q))
            tool = self._data.frame_position(self.robot.ee_frame).copy()
        self._tool_point = tool
        self._track_tool(now, tool)
        settled = self._settled(state)
        raised = None if frame is None else _gesture(frame, side, self.fsm.phase)
        return Observation(t=now, hand=hand, palm_raised=raised, robot_settled=settled,
                           tool_point=tool,
                           protective_stop=state is not None and state.motion.value == "protective_stop")

    # -- actions -----------------------------------------------------------------------
    def _act(self, action, frame, state) -> None:
        match action:
            case MoveToJoints(q=q, contact=contact):
                self._following = False
                self._publish_goal(q, contact_parts=self._contact_parts() if contact else ())
            case FollowHand():
                self._following = True
                self._goal_hand = None
                self._awaiting_goal = True
            case Gripper(close=close):
                self._gripper(close)
            case StopRobot():
                self._following = False
                self._daemon_rpc("stop", codec.encode_request(_stop_request()))

    def _refresh_delivery(self, frame: SkeletonFrame, state) -> None:
        smoothed = np.mean(self._hands, axis=0) if self._hands else None
        if smoothed is None:
            return
        if self._goal_hand is not None and (
                np.linalg.norm(smoothed - self._goal_hand) < self.config.goal_refresh_m
                or self._closing_in(smoothed)):
            return
        try:
            goal = adapt_goal(frame, self.lighting)
        except GoalUnavailable:
            return
        human = human_from_keypoints(frame.layout, frame.keypoint_dict(
            self.lighting.min_confidence), missing="inflate")
        q0 = None if state is None else np.asarray(state.q)
        found = self._clear_delivery(goal, human, q0)
        if found is None:
            return
        position, result = found
        self._goal_hand = smoothed
        self._publish_goal(tuple(float(x) for x in result.q_adapted),
                           contact_parts=self._contact_parts())
        self._publish_adaptation(goal, position, result)

    def _closing_in(self, hand: np.ndarray) -> bool:
        """The tool is presented (at rest: moved less than ``PRESENTED_M`` over the last
        ``PRESENTED_S``; a PD-tracked arm creeps its last millimetres long after) and the
        hand, within ``take_reach_m`` of it, is nearer to it than when the goal was set:
        the person is reaching for the tool, so the goal holds still (a tool that backs off
        as the hand comes cannot be taken). While the arm is still on its way the goal
        follows the hand; a hand moving away or aside gets a new goal."""
        tool = self._tool_point
        if self.fsm.phase not in (Phase.DELIVER, Phase.WAIT_TAKE) or tool is None \
                or not self._tool_presented():
            return False
        near = float(np.linalg.norm(hand - tool))
        return near <= self.config.take_reach_m and \
            near < float(np.linalg.norm(self._goal_hand - tool))

    def _settled(self, state) -> bool:
        """The arm is at the planner's newest goal: the daemon says so, or the tool has
        been at rest for ``PRESENTED_S`` within ``SETTLED_RAD`` of the goal (a PD-tracked
        Gen3 creeps its last millirad for seconds under SSA). Only the newest goal counts:
        after a FollowHand, the arm resting at the object is not at the delivery pose."""
        if self._awaiting_goal or state is None or state.goal_id != self._goal_id:
            return False
        if state.goal_reached:
            return True
        if state.goal_q is None or state.motion.value != "moving":
            return False
        error = np.asarray(state.q) - np.asarray(state.goal_q)
        wrap = np.asarray(self.robot.continuous, bool)      # Gen3's endless joints
        error[wrap] = (error[wrap] + np.pi) % (2 * np.pi) - np.pi
        return bool(np.abs(error).max() < SETTLED_RAD and self._tool_presented())

    def _track_tool(self, now: float, tool: np.ndarray | None) -> None:
        track = self._tool_track
        if tool is None:
            track.clear()
            return
        track.append((now, tool))
        while track and now - track[0][0] > PRESENTED_S:
            track.popleft()

    def _tool_presented(self) -> bool:
        track = self._tool_track
        if len(track) < 2 or track[-1][0] - track[0][0] < 0.8 * PRESENTED_S:
            return False
        newest = track[-1][1]
        return all(float(np.linalg.norm(p - newest)) < PRESENTED_M for _, p in track)

    def _clear_delivery(self, goal, human, q0):
        """f() at g()'s point, and farther out along u_safe until the arm keeps the margin.

        g() places the tool next to the hand; f() then moves the links away from the
        person while the tool stays there. When even the adapted arm would come closer
        than the margin (a person leaning over the table, a hand held against the body),
        the delivery point itself moves away from the person in ``clearance_step_m``
        steps, up to ``clearance_max_m``: the person reaches a little farther, the arm
        stays clear. The first clear point wins; if none is clear, the clearest.
        """
        cfg = self.config
        best = None
        steps = int(round(cfg.clearance_max_m / cfg.clearance_step_m))
        for k in range(steps + 1):
            position = goal.position + k * cfg.clearance_step_m * goal.u_safe
            try:
                result = adapt(self.robot, human, position, q0=q0,
                               method=cfg.adaptation.method, params=self.adapt_params)
            except NoSolutionFound as exc:
                self.errors.append(f"delivery point {position.round(3).tolist()} unreachable: {exc}")
                continue
            if not self._acceptable(result.q_adapted):
                continue
            if best is None or result.d_adapted > best[1].d_adapted:
                best = (position, result)
            if result.d_adapted >= self.margin_m:
                break
        if best is not None and best[1].d_adapted < self.margin_m:
            self.errors.append(f"no delivery point keeps the margin: best {best[1].d_adapted:.3f} m "
                               f"at {best[0].round(3).tolist()}")
        return best

    def _acceptable(self, q) -> bool:
        """Whether the daemon would take ``q`` as a goal."""
        if self.goal_check is None:
            return True
        try:
            self.goal_check.check(tuple(float(x) for x in q), 1.0, v=SCHEMA_VERSION,
                                  what="delivery goal")
        except ProtocolError as exc:
            self.errors.append(f"delivery candidate refused: {exc}")
            return False
        return True

    def _contact_parts(self) -> tuple[str, str, str]:
        """The parts that may touch the robot at a delivery or a receive: the receiving
        arm, hand to shoulder (the same parts f() leaves out for the tool). A person
        reaching for the tool swings the upper arm forward too; guarded, it made the
        filter back the Gen3 away from every take (demo run: the upper arm 0.18 m from the
        tool and closing)."""
        side = self.config.lighting.hand
        return (f"hand_{side}", f"forearm_{side}", f"upper_arm_{side}")

    def _publish_goal(self, q, contact_parts: tuple[str, ...] = ()) -> None:
        self._goal_id += 1
        self._awaiting_goal = False
        q = tuple(float(x) for x in q)
        self._contact_q = q if contact_parts else None
        self._clear_ticks = 0
        goal = JointGoal(goal_id=self._goal_id, t_sent=time.monotonic(), q=q,
                         speed_scale=self.config.speed_scale, source="planner",
                         contact_parts=contact_parts)
        self._goal_pub.put(codec.GOAL.encode(goal))

    def _publish_adaptation(self, goal, position, result) -> None:
        self._seq["adaptation"] += 1
        report = task.Adaptation(
            seq=self._seq["adaptation"], t=time.monotonic(), hand=tuple(goal.wrist.tolist()),
            sigma=tuple(np.nan_to_num(goal.sigma).tolist()), nominal_position=tuple(goal.nominal.tolist()),
            goal_position=tuple(float(x) for x in position), q_nominal=tuple(result.q_nominal.tolist()),
            q_adapted=tuple(result.q_adapted.tolist()), d_nominal=float(result.d_nominal),
            d_adapted=float(result.d_adapted), position_error_m=float(result.position_error_m),
            solve_ms=float(result.solve_s * 1e3), iterations=int(result.iterations))
        self.last_adaptation = report
        self._adapt_pub.put(task.encode(report))

    def _publish_phase(self, tr, cycle: int, object_name) -> None:
        self._seq["phase"] += 1
        change = task.PhaseChange(seq=self._seq["phase"], t=tr.t, phase=tr.target.value,
                                  band=band_of(tr.target).value, previous=tr.source.value,
                                  reason=tr.reason, object=object_name, cycle=cycle)
        self._events_pub.put(task.encode(change))

    def _gripper(self, close: bool) -> None:
        from handover.proto.rpc import GripperRequest

        closed = close if self.config.gripper_closed_output else not close
        self._daemon_rpc("gripper", codec.encode_request(GripperRequest(close=closed)))

    def _daemon_rpc(self, verb: str, payload: bytes) -> None:
        replies = list(self.session.get(self.keys.rpc(verb), payload=payload, timeout=1.0))
        if not replies:
            self.errors.append(f"daemon did not answer rpc/{verb}")
        elif replies[0].err is not None:
            self.errors.append(f"daemon refused rpc/{verb}: {replies[0].err.payload.to_bytes()!r}")


def _payload(query) -> bytes:
    return query.payload.to_bytes() if query.payload is not None else b""


def _stop_request():
    from handover.proto.rpc import StopRequest

    return StopRequest()


def _frame_of(message: HumanFrame) -> SkeletonFrame:
    """The planner's view of a wire frame: keypoints with confidence > 0 are detections."""
    names = keypoint_names(message.layout)
    if len(message.keypoints) != len(names):
        raise ProtocolError(ErrorCode.WRONG_LENGTH,
                            f"human frame has {len(message.keypoints)} keypoints, layout "
                            f"'{message.layout}' has {len(names)}", field="keypoints")
    pos = np.asarray(message.keypoints, float)
    conf = np.asarray(message.confidence, float)
    valid = (conf > 0) & np.isfinite(pos).all(axis=1)
    return SkeletonFrame(message.layout, pos, conf, valid, message.t_capture, message.seq,
                         message.source, "monotonic", np.asarray(message.std, float))
