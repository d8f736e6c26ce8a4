"""The handover itself, as a pure state machine.

The paper's task (section 3 and 4.3): idle -> the person asks (palm raised and held, or
an RPC) -> the robot reaches the object and grasps it -> delivers it to the person's
hand, the goal following the hand while it moves -> waits for the take -> when the person
hands the tool back, receives it and returns it to its place -> home.

This module decides *what* happens next and nothing else: it reads one ``Observation``
per planner tick and returns the ``Action``s to carry out (a joint goal, a goal that
follows the hand, a gripper command). Goals are computed by the planner with g() and f();
I/O, Zenoh and timing live in the planner process. Being pure, every transition is
testable without a robot, and the same machine drives both robots.

Cancel and abort work in every phase: cancel brings a held tool back to its place and
goes home; abort asks for a stop where the robot is and waits for ``reset()``.

A planner that starts (or restarts after a crash) calls ``recover()`` once with what the
robot reports, before the first ``step``: a tool still in the gripper goes back to its
place, as after a cancel.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "Phase", "Band", "Observation", "MoveToJoints", "FollowHand", "Gripper", "StopRobot",
    "Action", "Transition", "HandoverConfig", "HandoverStateMachine",
]


class Phase(enum.Enum):
    IDLE = "idle"
    REACH_OBJECT = "reach_object"
    GRASP = "grasp"
    DELIVER = "deliver"
    WAIT_TAKE = "wait_take"
    RELEASE = "release"
    RETREAT = "retreat"
    WAIT_RETURN = "wait_return"
    RECEIVE = "receive"
    GRASP_BACK = "grasp_back"
    RETURN_TOOL = "return_tool"
    PLACE = "place"
    HOME = "home"
    ABORTED = "aborted"


class Band(enum.Enum):
    """The four shaded bands of the paper's handover profile (Figs. 8 and 9)."""

    IDLE = "idle"
    GRAB = "grab"
    DELIVER = "deliver"
    RETURN = "return"


_BAND = {
    Phase.IDLE: Band.IDLE, Phase.WAIT_RETURN: Band.IDLE, Phase.ABORTED: Band.IDLE,
    Phase.REACH_OBJECT: Band.GRAB, Phase.GRASP: Band.GRAB,
    Phase.DELIVER: Band.DELIVER, Phase.WAIT_TAKE: Band.DELIVER, Phase.RELEASE: Band.DELIVER,
    Phase.RETREAT: Band.DELIVER,
    Phase.RECEIVE: Band.RETURN, Phase.GRASP_BACK: Band.RETURN, Phase.RETURN_TOOL: Band.RETURN,
    Phase.PLACE: Band.RETURN, Phase.HOME: Band.RETURN,
}


def band_of(phase: Phase) -> Band:
    return _BAND[phase]


@dataclass(frozen=True)
class Observation:
    """What the planner knows at one tick, from perception and from the daemon's state."""

    t: float                                # monotonic seconds
    hand: np.ndarray | None = None          # the person's delivery hand, base frame (m)
    palm_raised: bool | None = False        # the request gesture is visible in this frame;
                                            # None: not known (keypoints missing, no frame)
    robot_settled: bool = False             # the daemon reports the planner's *newest* goal
                                            # reached and the arm at rest
    tool_point: np.ndarray | None = None    # where the held object is (gripper TCP), base frame
    protective_stop: bool = False


@dataclass(frozen=True)
class MoveToJoints:
    """Go to ``q``. ``contact``: the tool is leaving the person's hand (the first move after
    a handoff), so the tool may still touch the receiving hand on the way out."""

    q: tuple[float, ...]
    reason: str
    contact: bool = False


@dataclass(frozen=True)
class FollowHand:
    """Deliver to (or receive from) the hand: the planner computes x_G = g(E), q_g = f(x_G, E)
    from the newest skeleton and refreshes the goal while the hand moves."""

    reason: str


@dataclass(frozen=True)
class Gripper:
    close: bool
    reason: str


@dataclass(frozen=True)
class StopRobot:
    reason: str


Action = MoveToJoints | FollowHand | Gripper | StopRobot


@dataclass(frozen=True)
class Transition:
    t: float
    source: Phase
    target: Phase
    reason: str


@dataclass(frozen=True)
class HandoverConfig:
    """Timings and thresholds of the task; all seconds and metres.

    ``objects`` maps an object name to the joint configuration that picks it from (and
    returns it to) its place on the table; ``home`` is the rest configuration.
    """

    home: tuple[float, ...]
    objects: dict[str, tuple[float, ...]]
    default_object: str
    intention_hold_s: float = 0.5      # palm raised this long = a request
    grasp_s: float = 0.6               # gripper closing time
    release_s: float = 0.6             # gripper opening time
    take_radius_m: float = 0.08        # the hand this close to the tool = taking it
    take_hold_s: float = 0.3           # ... for this long
    take_approach_m: float = 0.02      # ... the hand having moved this far toward it ...
    take_window_s: float = 1.5         # ... within this window ...
    take_still_m: float = 0.01         # ... while the tool rests (moves less than this)
    gesture_gap_s: float = 0.4         # a gesture survives this long without a detection
    take_timeout_s: float = 20.0       # nobody takes it: bring the tool back
    return_timeout_s: float | None = None   # wait for the hand-back for ever by default

    def __post_init__(self) -> None:
        if self.default_object not in self.objects:
            raise ValueError(f"default_object '{self.default_object}' is not in objects "
                             f"({', '.join(sorted(self.objects)) or 'none'})")


@dataclass
class _Timers:
    entered: float = 0.0
    palm_since: float | None = None
    palm_seen: float = 0.0             # last time the gesture was positively seen
    palm_down_seen: bool = False       # the gesture was seen *not* held since entering
    near_since: float | None = None
    tool_rest: tuple[float, np.ndarray] | None = None   # since when and where the tool rests
    hands: list = field(default_factory=list)   # (t, hand, tool) over the take window


@dataclass
class HandoverStateMachine:
    """One handover cycle after another; ``step`` once per planner tick."""

    config: HandoverConfig
    phase: Phase = Phase.IDLE
    object_name: str | None = None
    holding: bool = False
    completed_cycles: int = 0
    history: list[Transition] = field(default_factory=list)
    _timers: _Timers = field(default_factory=_Timers)
    _requested: str | None = None
    _cancel: bool = False
    _abort: bool = False
    _reset: bool = False
    _cycle_failed: str | None = None   # why the running cycle will not count as completed

    # -- commands (RPC) -------------------------------------------------------------
    def request(self, object_name: str | None = None) -> None:
        """Ask for a handover (the RPC twin of a raised palm). Ignored unless idle."""
        name = object_name or self.config.default_object
        if name not in self.config.objects:
            raise ValueError(f"unknown object '{name}'; known: {', '.join(sorted(self.config.objects))}")
        if self.phase not in (Phase.IDLE, Phase.WAIT_RETURN) or self._requested is not None:
            raise RuntimeError(f"a handover is already running (phase {self.phase.value})")
        self._requested = name

    def cancel(self) -> None:
        """Stop the handover gracefully: a held tool goes back to its place, then home."""
        self._cancel = True

    def abort(self) -> None:
        """Stop where the robot is; nothing moves until ``reset()``."""
        self._abort = True

    def reset(self) -> None:
        """Leave ABORTED: the robot goes home, holding nothing the planner knows of."""
        if self.phase is Phase.ABORTED:
            self._reset = True

    def recover(self, t: float, holding: bool) -> list[Action]:
        """Take over the robot as a freshly started planner finds it (once, while IDLE).

        ``holding``: the robot reports the gripper closed on the tool, e.g. when the
        previous planner died mid-delivery. A request would open the gripper where the
        arm stands (dropping the tool next to a hand that was not ready), so the tool
        goes back to its place and the arm home, as after a cancel; the cycle does not
        count as completed. Which object it was is not kept across restarts: it goes to
        the default object's place. Where the person's hand is is not known either (it
        may be at the tool), so the move leaves in contact mode, as after a take that
        did not happen. Not holding, the machine stays IDLE wherever the arm is: the
        next cycle's first move starts from anywhere.
        """
        if self.phase is not Phase.IDLE or not holding:
            return []
        self.holding = True
        self.object_name = self.config.default_object
        self._cycle_failed = "recovered after a planner restart"
        return self._return_tool(t, "restarted holding the tool", contact=True)

    @property
    def busy(self) -> bool:
        return self.phase not in (Phase.IDLE, Phase.ABORTED)

    # -- the tick --------------------------------------------------------------------
    def step(self, obs: Observation) -> list[Action]:
        """Advance by one observation; return the actions to carry out now."""
        if self._abort and self.phase is not Phase.ABORTED:
            self._abort = False
            return self._go(obs.t, Phase.ABORTED, "abort requested", [StopRobot("abort requested")])
        if self.phase is Phase.ABORTED:
            return self._leave_aborted(obs.t) if self._reset else []
        if self._cancel:
            self._cancel = False
            if self.busy:
                return self._cancel_now(obs.t)
        self._update_timers(obs)
        handler = getattr(self, f"_in_{self.phase.value}")
        return handler(obs)

    # -- phases ------------------------------------------------------------------------
    def _in_idle(self, obs: Observation) -> list[Action]:
        name = self._take_request(obs)
        if name is None:
            return []
        self.object_name = name
        self._cycle_failed = None
        return self._go(obs.t, Phase.REACH_OBJECT, f"request for '{name}'",
                        [Gripper(False, "open before grasping"),
                         MoveToJoints(self.config.objects[name], f"reach '{name}'")])

    def _in_reach_object(self, obs: Observation) -> list[Action]:
        if not obs.robot_settled:
            return []
        return self._go(obs.t, Phase.GRASP, "at the object", [Gripper(True, "grasp")])

    def _in_grasp(self, obs: Observation) -> list[Action]:
        if self._elapsed(obs) < self.config.grasp_s:
            return []
        self.holding = True
        return self._go(obs.t, Phase.DELIVER, "grasped", [FollowHand("deliver to the hand")])

    def _in_deliver(self, obs: Observation) -> list[Action]:
        if self._took(obs):   # the person may take it before the arm has settled
            return self._go(obs.t, Phase.RELEASE, "hand at the tool", [Gripper(False, "release to the hand")])
        if obs.robot_settled:
            return self._go(obs.t, Phase.WAIT_TAKE, "at the delivery pose", [])
        return []

    def _in_wait_take(self, obs: Observation) -> list[Action]:
        if self._took(obs):
            return self._go(obs.t, Phase.RELEASE, "hand at the tool", [Gripper(False, "release to the hand")])
        if self._elapsed(obs) > self.config.take_timeout_s:
            self._cycle_failed = "nobody took the tool"
            # the hand may still be at the tool (reaching, not closing): leave it as after
            # a handoff, in contact mode
            return self._return_tool(obs.t, "nobody took the tool", contact=True)
        if not obs.robot_settled:
            return self._go(obs.t, Phase.DELIVER, "the hand moved", [])
        return []

    def _in_release(self, obs: Observation) -> list[Action]:
        if self._elapsed(obs) < self.config.release_s:
            return []
        self.holding = False
        return self._go(obs.t, Phase.RETREAT, "released",
                        [MoveToJoints(self.config.home, "retreat home", contact=True)])

    def _in_retreat(self, obs: Observation) -> list[Action]:
        # the person may offer the tool back before the arm is home: go and take it
        if self._timers.palm_down_seen and self._take_request(obs, allow_rpc=False) is not None:
            return self._go(obs.t, Phase.RECEIVE, "hand-back offered",
                            [Gripper(False, "open to receive"), FollowHand("receive from the hand")])
        if not obs.robot_settled:
            return []
        # the same wait as the retreat's, arm now home: a gesture under way carries over
        return self._go(obs.t, Phase.WAIT_RETURN, "waiting for the tool to come back", [],
                        keep_gesture=True)

    def _in_wait_return(self, obs: Observation) -> list[Action]:
        # A hand still out after the take is not a hand-back: the person must first bring
        # the tool in (the gesture seen down once), then offer it.
        offered = self._timers.palm_down_seen and self._take_request(obs) is not None
        if offered or self._take_rpc():
            return self._go(obs.t, Phase.RECEIVE, "hand-back offered",
                            [Gripper(False, "open to receive"), FollowHand("receive from the hand")])
        timeout = self.config.return_timeout_s
        if timeout is not None and self._elapsed(obs) > timeout:
            return self._go(obs.t, Phase.IDLE, "the tool was not handed back", [])
        return []

    def _in_receive(self, obs: Observation) -> list[Action]:
        if obs.robot_settled:
            return self._go(obs.t, Phase.GRASP_BACK, "at the hand", [Gripper(True, "take the tool back")])
        return []

    def _in_grasp_back(self, obs: Observation) -> list[Action]:
        if self._elapsed(obs) < self.config.grasp_s:
            return []
        self.holding = True
        return self._return_tool(obs.t, "tool received", contact=True)

    def _in_return_tool(self, obs: Observation) -> list[Action]:
        if not obs.robot_settled:
            return []
        return self._go(obs.t, Phase.PLACE, "at the tool's place", [Gripper(False, "put the tool down")])

    def _in_place(self, obs: Observation) -> list[Action]:
        if self._elapsed(obs) < self.config.release_s:
            return []
        self.holding = False
        return self._go(obs.t, Phase.HOME, "tool in its place", [MoveToJoints(self.config.home, "home")])

    def _in_home(self, obs: Observation) -> list[Action]:
        if not obs.robot_settled:
            return []
        reason = "home: handover complete"
        if self.object_name is not None and self._cycle_failed is None:
            self.completed_cycles += 1
        elif self._cycle_failed is not None:
            reason = f"home: {self._cycle_failed}"
        self.object_name = None
        self._cycle_failed = None
        return self._go(obs.t, Phase.IDLE, reason, [])

    # -- helpers -------------------------------------------------------------------------
    def _leave_aborted(self, t: float) -> list[Action]:
        self._reset = self._cancel = False
        self._requested = None
        self._cycle_failed = "aborted"
        if self.holding:
            return self._return_tool(t, "reset while holding the tool")
        self.object_name = None
        return self._go(t, Phase.HOME, "reset", [MoveToJoints(self.config.home, "home")])

    def _cancel_now(self, t: float) -> list[Action]:
        self._cycle_failed = "cancelled"
        if self.holding or self.phase is Phase.GRASP:
            self.holding = True
            return self._return_tool(t, "cancelled")
        self.object_name = None
        return self._go(t, Phase.HOME, "cancelled",
                        [Gripper(False, "cancelled"), MoveToJoints(self.config.home, "home")])

    def _return_tool(self, t: float, reason: str, contact: bool = False) -> list[Action]:
        name = self.object_name or self.config.default_object
        return self._go(t, Phase.RETURN_TOOL, reason,
                        [MoveToJoints(self.config.objects[name], f"return '{name}' to its place",
                                      contact=contact)])

    def _take_rpc(self) -> bool:
        if self._requested is None:
            return False
        self._requested = None
        return True

    def _take_request(self, obs: Observation, allow_rpc: bool = True) -> str | None:
        if allow_rpc and self._requested is not None:
            name, self._requested = self._requested, None
            return name
        t0 = self._timers.palm_since
        if t0 is not None and obs.t - t0 >= self.config.intention_hold_s:
            self._timers.palm_since = None
            return self.object_name or self.config.default_object
        return None

    def _took(self, obs: Observation) -> bool:
        """The person took the tool: the hand at the tool for ``take_hold_s`` after closing
        in on it by ``take_approach_m`` while the tool rested (a person grasps a presented
        tool; neither the robot's own approach to a still hand nor a hand reaching out
        toward a tool still on its way is a take, and releasing then would drop it)."""
        t0 = self._timers.near_since
        return t0 is not None and obs.t - t0 >= self.config.take_hold_s

    def _tool_resting(self, obs: Observation) -> bool:
        """Whether the tool has stayed within ``take_still_m`` of where it came to rest
        (False on the tick it moved, which restarts the rest and the hold)."""
        timers = self._timers
        if obs.tool_point is None:
            timers.tool_rest = None
            timers.hands.clear()
            return False
        tool = np.asarray(obs.tool_point, float)
        rest = timers.tool_rest
        if rest is not None and np.linalg.norm(tool - rest[1]) <= self.config.take_still_m:
            return True
        timers.tool_rest = (obs.t, tool)
        return False

    def _hand_came_to(self, obs: Observation) -> bool:
        """Whether the hand came ``take_approach_m`` closer to the tool where the tool is
        now, within the window. Every recorded hand position is measured to the tool's
        *current* point, and only the frames in which the tool already was within
        ``take_still_m`` of that point count: the robot's own approach to a still hand
        makes no approach (the hand did not move), nor does a hand reaching out toward a
        tool still on its way (the tool was elsewhere then). A tool that the safety
        filter nudges by a centimetre and back while the hand closes on it keeps the
        approach: clearing the record whenever the tool's rest restarted lost it with
        the hand already at the tool, and the take was then never seen (docs/task.md,
        "The take"). Distances are averaged over three frames so that keypoint noise
        alone does not make an approach."""
        hands = self._timers.hands
        if obs.hand is not None and obs.tool_point is not None:
            hands.append((obs.t, np.asarray(obs.hand, float), np.asarray(obs.tool_point, float)))
        while hands and obs.t - hands[0][0] > self.config.take_window_s:
            hands.pop(0)
        if obs.hand is None or obs.tool_point is None or not hands:
            return False
        tool = np.asarray(obs.tool_point, float)
        here = [float(np.linalg.norm(hand - tool)) for _, hand, seen in hands
                if np.linalg.norm(seen - tool) <= self.config.take_still_m]
        k = min(3, len(here))
        smooth = np.convolve(here, np.full(k, 1.0 / k), mode="valid")
        return float(smooth.max() - smooth[-1]) >= self.config.take_approach_m

    def _hand_tool_distance(self, obs: Observation) -> float | None:
        if obs.hand is None or obs.tool_point is None:
            return None
        return float(np.linalg.norm(np.asarray(obs.hand) - np.asarray(obs.tool_point)))

    def _update_timers(self, obs: Observation) -> None:
        timers = self._timers
        cfg = self.config
        if obs.palm_raised is None:
            # unknown (a dropout): the gesture survives a short gap
            if timers.palm_since is not None and obs.t - timers.palm_seen > cfg.gesture_gap_s:
                timers.palm_since = None
        elif obs.palm_raised:
            timers.palm_seen = obs.t
            if timers.palm_since is None:
                timers.palm_since = obs.t
        else:
            timers.palm_since = None
            timers.palm_down_seen = True
        d = self._hand_tool_distance(obs)
        resting = self._tool_resting(obs)
        came = self._hand_came_to(obs) or timers.near_since is not None   # (records the hand)
        near = resting and d is not None and d <= cfg.take_radius_m and came
        if near:
            if timers.near_since is None:
                timers.near_since = obs.t
        else:
            timers.near_since = None

    def _elapsed(self, obs: Observation) -> float:
        return obs.t - self._timers.entered

    def _go(self, t: float, target: Phase, reason: str, actions: list[Action], *,
            keep_gesture: bool = False) -> list[Action]:
        """Enter ``target``. A new phase watches for a new gesture (the hand seen down
        first), unless ``keep_gesture``: the phase goes on waiting for the same one."""
        self.history.append(Transition(t, self.phase, target, reason))
        self.phase = target
        self._timers.entered = t
        self._timers.near_since = None
        if not keep_gesture:
            self._timers.palm_down_seen = False
        return actions
