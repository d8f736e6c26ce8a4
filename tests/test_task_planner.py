"""The planner process logic over real Zenoh, against a stand-in daemon.

The stand-in is the smallest daemon that honours the contract the planner relies on: it
takes goals from the goal topic, reports the sender's goal id as reached after a short
motion, and answers the gripper and stop RPCs. The person is a stream of HumanFrames.
"""

from __future__ import annotations

import itertools
import threading
import time

import numpy as np
import pytest

from conftest import zenoh_client, zenoh_peer
from handover.clients import Connection, HandoverClient, HandoverFailed, RequestRejected
from handover.models import LAYOUTS
from handover.proto import codec, task
from handover.proto.messages import HumanFrame, Lifecycle, Motion, RobotState
from handover.proto.rpc import CommandReply, ErrorCode, ErrorReply
from handover.task.planner import Planner, hand_end, palm_raised
from handover.errors import ConfigError
from handover.task.planner_config import TaskConfig, load_task_config
from handover.task.skeleton import SkeletonFrame

ROBOT = "cell7"
ROBOT_ID = "fanuc_lrmate200id7l"

_BODY = {  # Kinect v2, a person 1.0 m in front of the robot facing it
    "SpineBase": (1.0, 0.0, 0.95), "SpineMid": (1.0, 0.0, 1.2), "Neck": (1.0, 0.0, 1.45),
    "Head": (1.0, 0.0, 1.65), "SpineShoulder": (1.0, 0.0, 1.42),
    "ShoulderLeft": (1.0, -0.2, 1.4), "ElbowLeft": (1.0, -0.25, 1.12), "WristLeft": (1.0, -0.25, 0.88),
    "HandLeft": (1.0, -0.25, 0.8), "HandTipLeft": (1.0, -0.25, 0.75), "ThumbLeft": (0.97, -0.25, 0.8),
    "ShoulderRight": (1.0, 0.2, 1.4), "HipLeft": (1.0, -0.1, 0.95), "KneeLeft": (1.0, -0.1, 0.5),
    "AnkleLeft": (1.0, -0.1, 0.08), "FootLeft": (0.9, -0.1, 0.02), "HipRight": (1.0, 0.1, 0.95),
    "KneeRight": (1.0, 0.1, 0.5), "AnkleRight": (1.0, 0.1, 0.08), "FootRight": (0.9, 0.1, 0.02),
}
_ARM_DOWN = {"ElbowRight": (1.0, 0.25, 1.12), "WristRight": (1.0, 0.25, 0.88),
             "HandRight": (1.0, 0.25, 0.8), "HandTipRight": (1.0, 0.25, 0.75), "ThumbRight": (0.97, 0.25, 0.8)}
_ARM_RAISED = {"ElbowRight": (0.9, 0.25, 1.35), "WristRight": (0.8, 0.25, 1.6),
               "HandRight": (0.78, 0.25, 1.68), "HandTipRight": (0.76, 0.25, 1.75), "ThumbRight": (0.78, 0.2, 1.68)}
_ARM_OUT = {"ElbowRight": (0.85, 0.25, 1.25), "WristRight": (0.62, 0.2, 1.15),
            "HandRight": (0.57, 0.2, 1.15), "HandTipRight": (0.52, 0.2, 1.15), "ThumbRight": (0.57, 0.15, 1.15)}


def _keypoints(arm: dict) -> dict:
    return {**_BODY, **arm}


def _message(seq: int, arm: dict) -> HumanFrame:
    kp = _keypoints(arm)
    names = LAYOUTS["kinect_v2"]
    now = time.monotonic()
    return HumanFrame(seq=seq, t_capture=now, t_sent=now, layout="kinect_v2",
                      keypoints=tuple(kp[n] for n in names), confidence=(1.0,) * 25,
                      std=((0.003, 0.007, 0.006),) * 25)


def test_gestures_on_a_kinect_frame():
    def frame(arm):
        return SkeletonFrame.from_keypoints("kinect_v2", _keypoints(arm), capture_time=0.0,
                                            frame_id=0, source="test")
    assert palm_raised(frame(_ARM_RAISED)) and not palm_raised(frame(_ARM_DOWN))
    np.testing.assert_allclose(hand_end(frame(_ARM_OUT)), _ARM_OUT["HandTipRight"])


@pytest.mark.parametrize("section, expected", [
    ("[task]\nrate_hz = 30.0\n[task.lighting\n", ":5:15: not valid TOML: Expected ']' at the "
                                                  "end of a table declaration"),
    ("[task]\nrate_hz = 30.0\n[task.lighting]\nlam = [1.0, true, 1.0]\n",
     ":6: field 'task.lighting.lam[1]': Expected `float`, got `bool`"),
    ("[task]\nrate_hz = 30.0\n[task.objects.drill]\nposition = [0.4, 0.0, 0.1]\n"
     "q = [0.0, 0.0, 0.0, 0.0, -1.2, 0.0]\n",
     ":5: field 'task.objects': give exactly one of 'position' (m) or 'q' (rad)"),
    ("[task]\nrate_hz = 30.0\nrate = 10\n", ":5: field 'task.rate': Object contains unknown "
                                             "field `rate`"),
])
def test_a_broken_task_section_names_file_line_and_field(tmp_path, section, expected):
    path = tmp_path / "profile.toml"
    path.write_text('[robot]\nid = "fanuc_lrmate200id7l"\n' + section)
    with pytest.raises(ConfigError) as err:
        load_task_config(path)
    assert str(err.value) == f"{path}{expected}"


class StandInDaemon:
    """Goals in, the sender's goal id reported reached after ``motion_s``; gripper/stop RPC.

    The state reports the gripper as last commanded, before any command ``gripper``
    (None: unknown, as a daemon that never drove it), the arm at ``q``."""

    def __init__(self, session, motion_s: float = 0.3, q=(0.0, 0.0, 0.0, 0.0, -1.2, 0.0),
                 gripper: bool | None = None) -> None:
        self.session = session
        self.motion_s = motion_s
        self.initial_gripper = gripper
        self.q = np.array(q, dtype=float)
        self.goal_id, self.goal_q, self.goal_t = -1, self.q.copy(), 0.0
        self.goals: list[np.ndarray] = []
        self.contact_parts: list[tuple[str, ...]] = []    # of each goal
        self.min_distance = 0.3
        self.gripper: list[bool] = []
        self.stops = 0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        keys = f"handover/{ROBOT}"
        self._entities = [
            session.declare_subscriber(f"{keys}/goal", self._on_goal),
            session.declare_queryable(f"{keys}/rpc/gripper", self._on_gripper),
            session.declare_queryable(f"{keys}/rpc/stop", self._on_stop),
        ]
        self._pub = session.declare_publisher(f"{keys}/state")
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _on_goal(self, sample) -> None:
        goal = codec.GOAL.decode(sample.payload.to_bytes())
        with self._lock:
            self.goal_id, self.goal_q, self.goal_t = goal.goal_id, np.array(goal.q), time.monotonic()
            self.goals.append(self.goal_q)
            self.contact_parts.append(tuple(goal.contact_parts))

    def _on_gripper(self, query) -> None:
        from handover.proto.rpc import GripperRequest  # the daemon's gripper verb

        request = codec.decode_request("gripper", query.payload.to_bytes())
        assert isinstance(request, GripperRequest)
        self.gripper.append(request.close)
        query.reply(query.key_expr, codec.encode_reply(CommandReply(verb="gripper", counter=len(self.gripper))))

    def _on_stop(self, query) -> None:
        self.stops += 1
        query.reply(query.key_expr, codec.encode_reply(CommandReply(verb="stop", counter=self.stops)))

    def _run(self) -> None:
        seq = 0
        while not self._stop.is_set():
            with self._lock:
                moving = time.monotonic() - self.goal_t < self.motion_s
                if not moving:
                    self.q = self.goal_q.copy()
                gripper = self.gripper[-1] if self.gripper else self.initial_gripper
                state = RobotState(seq=seq, t=time.monotonic(), lifecycle=Lifecycle.ACTIVE,
                                   motion=Motion.MOVING if moving else Motion.IDLE,
                                   q=tuple(float(x) for x in self.q), dq=(0.0,) * 6, ddq=(0.0,) * 6,
                                   min_distance=self.min_distance, goal_id=self.goal_id,
                                   goal_reached=not moving,
                                   gripper=gripper)
            self._pub.put(codec.STATE.encode(state))
            seq += 1
            time.sleep(0.02)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        for entity in [*self._entities, self._pub]:
            entity.undeclare()


class Person:
    """Publishes frames at 30 Hz; the test moves its right arm."""

    def __init__(self, session) -> None:
        self.arm = _ARM_DOWN
        self._pub = session.declare_publisher(f"handover/{ROBOT}/human")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        seq = 0
        while not self._stop.is_set():
            self._pub.put(codec.HUMAN.encode(_message(seq, self.arm)))
            seq += 1
            time.sleep(1 / 30)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self._pub.undeclare()


@pytest.fixture
def bus(zenoh_endpoint):
    hub = zenoh_peer(listen=[zenoh_endpoint])
    planner_session = zenoh_client([zenoh_endpoint])
    daemon = StandInDaemon(hub, motion_s=0.5)   # leaves a contact goal 3 states to end it
    person = Person(hub)
    config = TaskConfig(take_timeout_s=30.0, grasp_s=0.2, release_s=0.2, intention_hold_s=0.3)
    planner = Planner(planner_session, ROBOT, ROBOT_ID, config)
    planner.start()
    client = HandoverClient(ROBOT, Connection(connect=(zenoh_endpoint,)), timeout_s=2.0)
    time.sleep(0.3)
    yield planner, daemon, person, client
    client.close()
    planner.close()
    person.close()
    daemon.close()
    planner_session.close()
    hub.close()


def _wait_phase(planner, phase: str, timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while planner.fsm.phase.value != phase:
        assert time.monotonic() < deadline, f"stuck in {planner.fsm.phase.value}, errors {list(planner.errors)}"
        time.sleep(0.02)


def test_a_full_cycle_driven_by_the_person(bus):
    planner, daemon, person, client = bus
    person.arm = _ARM_RAISED                      # the request
    _wait_phase(planner, "reach_object")
    person.arm = _ARM_OUT                         # offers the hand for the delivery
    _wait_phase(planner, "wait_take")
    assert planner.last_adaptation is not None
    adaptation = planner.last_adaptation
    assert adaptation.position_error_m < 1e-3 and adaptation.d_adapted >= adaptation.d_nominal - 1e-9
    # the robot's tool is at the delivery point; a moment later the hand closes on it
    time.sleep(0.3)
    daemon_q = daemon.q.copy()
    planner._data.update(daemon_q)
    tool = planner._data.frame_position(planner.robot.ee_frame)
    person.arm = {**_ARM_OUT, "HandTipRight": tuple(float(x) for x in tool)}
    _wait_phase(planner, "wait_return")
    assert daemon.gripper[:3] == [False, True, False]     # open, grasp, release to the hand
    status = client.task_status()
    assert status.phase == "wait_return" and not status.holding
    person.arm = _ARM_DOWN                         # brings the tool in and uses it ...
    time.sleep(0.5)
    person.arm = _ARM_OUT                          # ... then hands it back
    _wait_phase(planner, "idle", timeout_s=20.0)
    assert planner.fsm.completed_cycles == 1
    assert daemon.gripper == [False, True, False, False, True, False]
    # the tool's way back starts in contact mode and leaves it once the person is clear
    # (the stand-in reports 0.3 m): the same goal again, without parts; the retreat
    # (home, waiting for the hand-back) stays in it
    left = [i for i in range(1, len(daemon.goals)) if daemon.contact_parts[i - 1]
            and not daemon.contact_parts[i] and np.allclose(daemon.goals[i], daemon.goals[i - 1])]
    drill = planner.fsm.config.objects["drill"]
    assert len(left) == 1 and np.allclose(daemon.goals[left[0]], drill), \
        list(zip(daemon.contact_parts, daemon.goals))


_SEQ = itertools.count(1)


def _state(goal_id: int, min_distance: float | None) -> RobotState:
    """A new state (its own seq) of ``goal_id``."""
    return RobotState(seq=next(_SEQ), t=time.monotonic(), lifecycle=Lifecycle.ACTIVE, motion=Motion.MOVING,
                      q=(0.0,) * 6, dq=(0.0,) * 6, ddq=(0.0,) * 6, min_distance=min_distance,
                      goal_id=goal_id, goal_reached=False)


def test_contact_mode_ends_only_once_the_arm_is_clear_in_three_new_states(bus):
    planner, daemon, _person, _client = bus
    goal = (0.1, 0.2, -0.1, 0.0, -1.0, 0.0)
    planner._publish_goal(goal, contact_parts=planner._contact_parts())
    first = planner._goal_id
    clear = planner.config.contact_clear_m
    for d in (clear - 0.01, None, clear, clear, clear - 0.01, clear, clear):
        planner._end_contact_when_clear(_state(first, d))
    assert planner._goal_id == first                     # never three clear states in a row
    planner._end_contact_when_clear(_state(first + 7, clear))      # another goal's state
    planner._end_contact_when_clear(_state(first, clear))
    assert planner._goal_id == first, "a state of another goal counted"
    repeated = _state(first, clear)
    planner._end_contact_when_clear(repeated)
    planner._end_contact_when_clear(repeated)             # the same state read again
    assert planner._goal_id == first, "a state read twice counted twice"
    planner._end_contact_when_clear(_state(first, clear))
    assert planner._goal_id == first + 1
    _wait_until(lambda: len(daemon.goals) >= 2 and daemon.contact_parts[-1] == ())
    assert np.allclose(daemon.goals[-1], goal) and daemon.contact_parts[-2]
    for _ in range(5):                                   # once only: no contact goal left
        planner._end_contact_when_clear(_state(first + 1, 1.0))
    assert planner._goal_id == first + 1


def test_handover_rpc_and_cancel_from_the_client(bus):
    planner, daemon, person, client = bus
    handle = client.handover("drill")
    assert handle.object == "drill"
    _wait_phase(planner, "deliver")
    client.cancel()
    with pytest.raises(HandoverFailed) as exc:
        handle.wait(timeout_s=20.0)
    assert exc.value.phase == "cancelled"
    assert planner.fsm.completed_cycles == 0 and not planner.fsm.holding


def test_bad_requests_are_refused_with_reasons(bus):
    planner, daemon, person, client = bus

    with pytest.raises(RequestRejected, match="unknown object 'hammer'"):
        client.handover("hammer")
    client.handover()
    with pytest.raises(RequestRejected, match="already running"):
        client.handover()
    client.cancel(abort=True)
    _wait_phase(planner, "aborted")
    deadline = time.monotonic() + 5.0
    while daemon.stops == 0 and time.monotonic() < deadline:  # the stop RPC follows the transition
        time.sleep(0.02)
    assert daemon.stops == 1
    client.cancel()                                 # from ABORTED: reset
    _wait_phase(planner, "idle", timeout_s=20.0)


def test_malformed_requests_are_refused_naming_the_field(bus):
    planner, _, _, client = bus
    keys = task.TaskKeys(ROBOT)
    for verb, payload, code, field in [
        ("cancel", b'{"verb": "cancel", "abort": "yes"}', ErrorCode.MALFORMED, "$.abort"),
        ("handover", task.encode(task.HandoverRequest(object=3)), ErrorCode.MALFORMED,
         "$.object"),
        ("handover", task.encode(task.CancelRequest()), ErrorCode.WRONG_VERB, "verb"),
        ("handover", b'{"verb": "handover", "v": 2}', ErrorCode.UNSUPPORTED_VERSION, "v"),
    ]:
        reply = task.decode_task_reply(client.request(keys.rpc(verb), payload, server="planner"))
        assert isinstance(reply, ErrorReply), (verb, payload, reply)
        assert (reply.code, reply.field) == (code, field), reply
    assert planner.fsm.phase.value == "idle"


DELIVERY_Q = (0.3, 0.6, -0.2, 0.3, -1.0, 0.0)   # where a dead planner left the arm


def test_a_planner_waits_for_the_robot_then_puts_back_a_tool_left_in_the_gripper(zenoh_endpoint):
    hub = zenoh_peer(listen=[zenoh_endpoint])
    planner_session = zenoh_client([zenoh_endpoint])
    planner = Planner(planner_session, ROBOT, ROBOT_ID, TaskConfig(grasp_s=0.2, release_s=0.2))
    planner.start()
    client = HandoverClient(ROBOT, Connection(connect=(zenoh_endpoint,)), timeout_s=2.0)
    daemon = None
    try:
        with pytest.raises(RequestRejected, match="not seen the robot") as refused:
            client.handover()                     # no robot state yet: nothing decided
        assert refused.value.code.value == "unavailable"
        assert planner.fsm.phase.value == "idle" and not planner.fsm.history
        daemon = StandInDaemon(hub, q=DELIVERY_Q, gripper=True, motion_s=0.6)   # closed on the tool
        _wait_until(lambda: planner.fsm.history and planner.fsm.phase.value == "idle")
        phases = [tr.target.value for tr in planner.fsm.history]
        assert phases == ["return_tool", "place", "home", "idle"]
        drill = planner.fsm.config.objects["drill"]
        np.testing.assert_allclose(daemon.goals[0], drill)          # first move: its place,
        assert daemon.contact_parts[0]                # in contact mode (a hand may be there)
        np.testing.assert_allclose(daemon.goals[1], drill)          # left once clear
        assert daemon.contact_parts[1] == ()
        np.testing.assert_allclose(daemon.goals[2], planner.fsm.config.home)
        assert daemon.gripper == [False]          # opened once, at the place, not before
        assert planner.fsm.completed_cycles == 0 and not planner.fsm.holding
        handle = client.handover()                # a new cycle starts as ever
        _wait_phase(planner, "deliver")
        client.cancel()
        with pytest.raises(HandoverFailed):
            handle.wait(timeout_s=20.0)
    finally:
        client.close()
        planner.close()
        if daemon is not None:
            daemon.close()
        planner_session.close()
        hub.close()


def _wait_until(predicate, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)
