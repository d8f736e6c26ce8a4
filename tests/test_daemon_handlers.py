"""The daemon's handling of RPC requests, goals and human frames, over a real bridge.

The test plays the rt side of the shared memory (it writes the state slot and reads the
goal, human and command slots) exactly as the contract says the rt loop does.
"""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

from handover.daemon.handlers import Handlers
from handover.daemon.profile import load_profile
from handover.daemon.rt_link import RtLink
from handover.models.human import LAYOUTS
from handover.models.robot import load_robot
from handover.proto import codec
from handover.proto.messages import EventKind, HumanFrame, JointGoal, Lifecycle, Motion
from handover.proto.rpc import (CommandReply, ConfigReply, ErrorCode, ErrorReply, MoveReply,
                                MoveRequest, StatusReply)
from handover.rt_loop.bridge import Bridge, Verb
from handover.rt_loop.bridge import Lifecycle as RtLifecycle
from handover.rt_loop.bridge import Motion as RtMotion


@pytest.fixture(scope="module")
def model():
    return load_robot("fanuc_lrmate200id7l")


@pytest.fixture
def rig(model):
    profile = load_profile("fanuc_lrmate200id7l")
    bridge = Bridge.create(None, model.nq)
    link = RtLink(bridge, profile.rt.period)
    events = []
    alive = {"rt": True}
    handlers = Handlers(profile, model, link, events.append, lambda: (alive["rt"], 4242),
                        command_ack_timeout_s=0.3)
    yield handlers, bridge, events, alive
    bridge.close()
    bridge.unlink()


def _rt_state(bridge, lifecycle=RtLifecycle.ACTIVE, motion=RtMotion.IDLE, ack=0):
    bridge.state.write(t_mono=time.monotonic(), lifecycle=int(lifecycle), motion=int(motion),
                       command_ack=ack, min_distance=np.inf, human_age_s=np.inf)


def _request(handlers, verb, payload=b""):
    return asyncio.run(handlers.handle_request(verb, payload))


def _move(handlers, q, speed_scale=1.0):
    return _request(handlers, "move",
                    codec.encode_request(MoveRequest(q=tuple(q), speed_scale=speed_scale)))


def test_a_good_move_reaches_the_goal_slot_with_a_new_goal_id(rig):
    handlers, bridge, _, _ = rig
    _rt_state(bridge)
    q = [0.1, 0.2, 0.1, 0.0, -0.5, 0.3]
    first = _move(handlers, q, 0.5)
    second = _move(handlers, q, 0.5)
    assert isinstance(first, MoveReply) and second.goal_id == first.goal_id + 1
    bridge.goal.read()
    assert int(bridge.goal.value["goal_id"]) == second.goal_id
    assert bridge.goal.value["q"].tolist() == q
    assert float(bridge.goal.value["speed_scale"]) == 0.5


@pytest.mark.parametrize("q, scale, code, field", [
    ([0.0, float("nan"), 0.0, 0.0, 0.0, 0.0], 1.0, ErrorCode.NOT_FINITE, "q[1]"),
    ([0.0] * 5, 1.0, ErrorCode.WRONG_LENGTH, "q"),
    ([0.0, 3.0, 0.0, 0.0, 0.0, 0.0], 1.0, ErrorCode.OUT_OF_LIMITS, "q[1]"),
    ([0.0] * 6, 0.0, ErrorCode.OUT_OF_LIMITS, "speed_scale"),
])
def test_a_bad_move_is_refused_and_the_accepted_goal_stays(rig, q, scale, code, field):
    handlers, bridge, _, _ = rig
    _rt_state(bridge)
    good = _move(handlers, [0.1] * 6)
    reply = _move(handlers, q, scale)
    assert isinstance(reply, ErrorReply)
    assert reply.code is code and reply.field == field
    bridge.goal.read()
    assert int(bridge.goal.value["goal_id"]) == good.goal_id
    assert bridge.goal.value["q"].tolist() == [0.1] * 6
    status = _request(handlers, "status")
    assert any(field in e for e in status.recent_errors)
    assert status.rpc_refused == {"move": 1}        # counted per verb, the good one not


def test_every_refused_request_is_counted_by_verb(rig):
    handlers, bridge, _, _ = rig
    _rt_state(bridge, motion=RtMotion.ESTOPPED)
    for _ in range(3):
        _move(handlers, [0.0] * 6)                  # refused: estopped
    _request(handlers, "move", b"\xff\x00garbage")   # refused: undecodable
    _request(handlers, "gripper", b"")              # refused: no payload
    assert _request(handlers, "status").rpc_refused == {"move": 4, "gripper": 1}


def test_the_fanuc_j2_j3_interaction_limit_is_checked(rig, model):
    handlers, bridge, _, _ = rig
    _rt_state(bridge)
    q = [0.0, -1.7, 2.1, 0.0, 0.0, 0.0]  # both inside their URDF ranges, q3 - q2 = 3.8 rad
    model.check_q(q)
    reply = _move(handlers, q)
    assert isinstance(reply, ErrorReply) and reply.code is ErrorCode.OUT_OF_LIMITS


def test_moves_are_refused_while_estopped_and_before_the_robot_is_up(rig):
    handlers, bridge, _, _ = rig
    _rt_state(bridge, motion=RtMotion.ESTOPPED)
    reply = _move(handlers, [0.0] * 6)
    assert reply.code is ErrorCode.INVALID_OPERATION and "send reset" in reply.message
    _rt_state(bridge, lifecycle=RtLifecycle.STARTING)
    reply = _move(handlers, [0.0] * 6)
    assert reply.code is ErrorCode.UNAVAILABLE and "not up" in reply.message


def test_a_command_waits_for_the_rt_acknowledgement(rig):
    handlers, bridge, _, _ = rig
    _rt_state(bridge)

    async def rt_side():
        while True:  # ack whatever command appears, as the rt loop does on its next tick
            bridge.command.read()
            counter = int(bridge.command.value["counter"])
            if counter:
                assert int(bridge.command.value["verb"]) == Verb.ESTOP
                _rt_state(bridge, motion=RtMotion.ESTOPPED, ack=counter)
                return
            await asyncio.sleep(0.001)

    async def both():
        return (await asyncio.gather(handlers.handle_request("estop", b""), rt_side()))[0]

    reply = asyncio.run(both())
    assert isinstance(reply, CommandReply) and reply.verb == "estop" and reply.counter == 1


def test_an_unacknowledged_command_is_an_unavailable_error(rig):
    handlers, bridge, _, alive = rig
    _rt_state(bridge)
    reply = _request(handlers, "stop")
    assert reply.code is ErrorCode.UNAVAILABLE and "did not acknowledge" in reply.message
    alive["rt"] = False
    assert _request(handlers, "reset").code is ErrorCode.UNAVAILABLE


def test_status_and_config_describe_the_robot(rig, model):
    handlers, bridge, _, _ = rig
    _rt_state(bridge, motion=RtMotion.PROTECTIVE_STOP)
    status = _request(handlers, "status")
    assert isinstance(status, StatusReply) and status.rt_pid == 4242 and status.rt_alive
    assert status.state.lifecycle is Lifecycle.ACTIVE
    assert status.state.motion is Motion.PROTECTIVE_STOP
    assert status.state.min_distance is None  # no human yet: inf on the bridge
    config = _request(handlers, "config", b'{"verb": "config"}')
    assert isinstance(config, ConfigReply)
    assert config.joint_names == model.joint_names
    assert config.profile["robot"]["id"] == "fanuc_lrmate200id7l"


def _frame(layout="kinect_v2", **kw) -> HumanFrame:
    rng = np.random.default_rng(1)
    n = len(LAYOUTS[layout])
    points = tuple(tuple(float(x) for x in p) for p in rng.uniform([0.8, -0.3, 0.2],
                                                                   [1.2, 0.3, 1.7], (n, 3)))
    base = dict(seq=1, t_capture=time.monotonic(), t_sent=time.monotonic(), layout=layout,
                keypoints=points, confidence=(0.9,) * n, std=((0.004, 0.004, 0.004),) * n)
    base.update(kw)
    return HumanFrame(**base)


def test_a_human_frame_becomes_capsules_in_the_human_slot(rig):
    handlers, bridge, _, _ = rig
    frame = _frame()
    handlers.handle_human(codec.HUMAN.encode(frame))
    bridge.human.read()
    n = int(bridge.human.value["n"])
    assert n >= 10
    # same host: the capture time restamped on the daemon's clock is the capture time,
    # later only by the time between sending and handling
    assert frame.t_capture <= float(bridge.human.value["t_capture_mono"]) <= time.monotonic()
    assert (bridge.human.value["radii"][:n] > 0).all()


HOURS_AHEAD = 3 * 3600.0   # a perception PC booted three hours before this one


def test_a_frame_from_a_host_with_another_clock_is_fresh_and_restamped_on_ours(rig):
    handlers, bridge, events, _ = rig
    for sender_now in (time.monotonic() + HOURS_AHEAD, 2.0):   # far ahead; just booted
        before = time.monotonic()
        handlers.handle_human(codec.HUMAN.encode(_frame(t_capture=sender_now - 0.03,
                                                        t_sent=sender_now)))
        after = time.monotonic()
        bridge.human.read()
        t_capture = float(bridge.human.value["t_capture_mono"])
        assert before - 0.03 <= t_capture <= after - 0.03   # captured 30 ms before receipt
    assert handlers.link.counters.human_frames_rejected == 0 and not events


def test_time_spent_in_the_daemon_after_receipt_counts_toward_a_frames_age(rig):
    handlers, bridge, events, _ = rig
    sender_now = time.monotonic() + HOURS_AHEAD
    payload = codec.HUMAN.encode(_frame(t_capture=sender_now - 0.05, t_sent=sender_now))
    handlers.handle_human(payload, time.monotonic() - 0.16)   # 160 ms in the queue
    bridge.human.read()
    assert bridge.human.version == 0
    assert "[stale]" in events[0].text and "50.0 ms when sent" in events[0].text
    handlers.handle_human(payload)             # the same frame handled on receipt passes
    bridge.human.read()
    assert bridge.human.version > 0 and handlers.link.counters.human_frames_rejected == 1


def test_stale_incomplete_or_garbled_human_frames_are_not_forwarded(rig):
    handlers, bridge, events, _ = rig
    sender_now = time.monotonic() + HOURS_AHEAD
    handlers.handle_human(codec.HUMAN.encode(_frame(t_capture=sender_now - 1.0,
                                                    t_sent=sender_now)))
    handlers.handle_human(codec.HUMAN.encode(_frame(t_capture=sender_now + 1.0,
                                                    t_sent=sender_now)))
    conf = [0.9] * 25
    conf[2] = conf[3] = 0.0  # Neck and Head not detected: no head capsule
    handlers.handle_human(codec.HUMAN.encode(_frame(confidence=tuple(conf))))
    handlers.handle_human(b"\x93garbage")
    bridge.human.read()
    assert bridge.human.version == 0
    assert handlers.link.counters.human_frames_rejected == 4
    assert len(events) == 1  # one REJECTED event per second per input kind
    assert events[0].kind is EventKind.REJECTED and "[stale]" in events[0].text
    assert "1000.0 ms when sent" in handlers.recent_errors[0]
    assert "after t_sent" in handlers.recent_errors[1]
    assert "head" in handlers.recent_errors[2]


def test_published_goals_are_checked_like_moves_including_their_age(rig):
    handlers, bridge, events, _ = rig
    _rt_state(bridge)
    ahead = time.monotonic() + HOURS_AHEAD   # the planner's clock: never compared with ours
    handlers.handle_goal(codec.GOAL.encode(JointGoal(goal_id=50, t_sent=ahead, q=(0.2,) * 6)))
    handlers.handle_goal(codec.GOAL.encode(JointGoal(goal_id=51, t_sent=ahead, q=(0.3,) * 6)),
                         time.monotonic() - 5.0)   # waited 5 s after receipt
    handlers.handle_goal(codec.GOAL.encode(JointGoal(goal_id=52, t_sent=ahead,
                                                     q=(float("inf"),) * 6)))
    handlers.handle_goal(codec.GOAL.encode(JointGoal(goal_id=53, t_sent=math.nan,
                                                     q=(0.4,) * 6)))
    bridge.goal.read()
    assert bridge.goal.value["q"].tolist() == [0.2] * 6
    assert int(bridge.goal.value["goal_id"]) == 50
    assert handlers.link.counters.goals_rejected == 3
    assert events[0].kind is EventKind.REJECTED and "t_sent" in events[0].text
    assert "[stale]" in events[0].text and "since received" in events[0].text
    assert "t_sent is nan" in handlers.recent_errors[-1]


def test_a_malformed_goal_or_frame_is_refused_naming_the_field_not_its_position(rig):
    """Goals and frames are array_like on the wire: msgspec alone would say ``$[4][2]``."""
    handlers, bridge, events, _ = rig
    _rt_state(bridge)
    handlers.handle_goal(codec.GOAL.encode(JointGoal(goal_id=60, t_sent=time.monotonic(),
                                                     q=(0.1, 0.1, "zero", 0.1, 0.1, 0.1))))
    points = list(_frame().keypoints)
    points[4] = (1.0, 0.0, "high")
    handlers.handle_human(codec.HUMAN.encode(_frame(keypoints=tuple(points))))
    assert handlers.recent_errors[-2:] == [
        "goal refused: joint goal: Expected `float`, got `str` - at `$.q[2]`",
        "human frame refused: human frame: Expected `float`, got `str` - at `$.keypoints[4][2]`"]
    assert [e.text for e in events] == [f"[malformed] {handlers.recent_errors[-2]}",
                                        f"[malformed] {handlers.recent_errors[-1]}"]
    status = _request(handlers, "status")
    assert status.recent_errors[-2:] == tuple(handlers.recent_errors[-2:])


@pytest.mark.parametrize("verb, payload, field", [
    ("move", b'{"verb": "move", "q": [0.0, 0.1, "x", 0.0, 0.0, 0.0]}', "$.q[2]"),
    ("move", codec.encode_request(MoveRequest(q=(0.0,) * 6, contact_parts=(3,))),
     "$.contact_parts[0]"),
    ("gripper", b'{"verb": "gripper", "close": "yes"}', "$.close"),
])
def test_a_malformed_request_gets_a_reply_naming_the_field(rig, verb, payload, field):
    handlers, bridge, _, _ = rig
    _rt_state(bridge)
    reply = _request(handlers, verb, payload)
    assert isinstance(reply, ErrorReply) and reply.code is ErrorCode.MALFORMED
    assert reply.field == field and reply.message.endswith(f" - at `{field}`")
    assert handlers.recent_errors[-1] == f"rpc/{verb}: {reply.message}"


def test_state_reports_the_q_of_the_goal_the_rt_loop_tracks_from_either_source(rig):
    handlers, bridge, _, _ = rig
    _rt_state(bridge)
    assert handlers.link.read_state().goal_q is None          # no goal yet
    moved = _move(handlers, [0.1, 0.2, 0.1, 0.0, -0.5, 0.3])
    handlers.handle_goal(codec.GOAL.encode(JointGoal(goal_id=900, t_sent=1.0,
                                                     q=(0.2, 0.1, 0.0, 0.1, -0.4, 0.0))))
    for goal_id, q in ((moved.goal_id, moved.q), (900, (0.2, 0.1, 0.0, 0.1, -0.4, 0.0))):
        bridge.state.write(goal_id=goal_id)   # the rt side reports the goal it tracks
        assert handlers.link.read_state().goal_q == pytest.approx(q)
    bridge.state.write(goal_id=12345)         # an id this daemon never accepted
    assert handlers.link.read_state().goal_q is None


def test_state_carries_the_rt_loops_robot_packet_counters(rig):
    handlers, bridge, _, _ = rig
    _rt_state(bridge)
    assert handlers.link.read_state().counters.foreign_packets == 0
    bridge.state.write(foreign_packets=7, malformed_packets=5, missed_statuses=3,
                       stale_statuses=2)
    counters = handlers.link.read_state().counters
    assert (counters.foreign_packets, counters.malformed_packets, counters.missed_statuses,
            counters.stale_statuses) == (7, 5, 3, 2)


def _human_slot(bridge):
    bridge.human.read()
    n = int(bridge.human.value["n"])
    return n, bridge.human.value["radii"][:n].copy()


def test_the_first_frames_of_a_stream_are_refused_as_warm_up_once_a_second_in_events(rig):
    handlers, bridge, events, _ = rig
    n = len(LAYOUTS["kinect_v2"])
    nan3 = (math.nan,) * 3
    sender = time.monotonic() + HOURS_AHEAD
    for seq in range(3):     # as perception sends them: confidence 0 until the std is known
        handlers.handle_human(codec.HUMAN.encode(_frame(
            seq=seq, t_capture=sender + seq / 30, t_sent=sender + seq / 30 + 0.01,
            keypoints=(nan3,) * n, confidence=(0.0,) * n, std=(nan3,) * n)))
    assert bridge.human.version == 0
    assert handlers.link.counters.human_frames_rejected == 3
    assert len(events) == 1 and events[0].kind is EventKind.REJECTED
    assert all("10-frame std is known" in e for e in handlers.recent_errors[-3:])
    handlers.handle_human(codec.HUMAN.encode(_frame(seq=3, t_capture=sender + 0.1,
                                                    t_sent=sender + 0.11)))
    assert _human_slot(bridge)[0] == 12


def test_a_part_missed_for_a_frame_is_held_grown_and_refused_after_hold_s(rig):
    handlers, bridge, _, _ = rig
    hold_s = handlers.profile.safety.keypoint_hold_s
    speed = handlers.profile.safety.human_speed_mps
    sender = time.monotonic() + HOURS_AHEAD
    handlers.handle_human(codec.HUMAN.encode(_frame(t_capture=sender, t_sent=sender + 0.01)))
    n_full, radii_full = _human_slot(bridge)
    conf = [0.9] * 25
    conf[LAYOUTS["kinect_v2"].index("Head")] = 0.0
    for age, accepted in ((1 / 30, True), (hold_s + 0.05, False)):
        version = bridge.human.version
        handlers.handle_human(codec.HUMAN.encode(_frame(
            seq=2, t_capture=sender + age, t_sent=sender + age + 0.01,
            confidence=tuple(conf))))
        bridge.human.read()
        assert (bridge.human.version > version) is accepted
    # held: the same capsules, the head grown by speed x age
    handlers.handle_human(codec.HUMAN.encode(_frame(t_capture=sender + 1.0,
                                                    t_sent=sender + 1.01)))
    handlers.handle_human(codec.HUMAN.encode(_frame(
        seq=3, t_capture=sender + 1.0 + 1 / 30, t_sent=sender + 1.01 + 1 / 30,
        confidence=tuple(conf))))
    n, radii = _human_slot(bridge)
    assert n == n_full
    grown = radii - radii_full
    assert grown[0] == pytest.approx(speed / 30, rel=0.05)   # capsule 0 is the head
    assert np.all(grown[1:] == 0.0)
    assert handlers.link.counters.human_frames_rejected == 1
    assert "head not detected, nor in the last 0.3 s" in handlers.recent_errors[-1]


def test_a_skeleton_that_jumped_as_a_whole_is_refused_until_its_track_settles(rig):
    """A tracker that switched people (every keypoint 0.3 m off between two frames at
    30 Hz) is not followed: refused, counted, said why; followed again once continuous."""
    handlers, bridge, _, _ = rig
    settle_s = handlers.profile.safety.track_settle_s
    sender = time.monotonic() + HOURS_AHEAD
    still = _frame().keypoints
    jumped = tuple((x + 0.3, y, z) for x, y, z in still)
    accepted = []
    for seq in range(20):
        t = sender + seq / 30
        version = bridge.human.version
        handlers.handle_human(codec.HUMAN.encode(_frame(
            seq=seq, t_capture=t, t_sent=t + 0.005, keypoints=still if seq < 5 else jumped)))
        bridge.human.read()
        accepted.append(bridge.human.version > version)
    refused = [seq for seq, ok in enumerate(accepted) if not ok]
    # settle_s of frames at 30 Hz from the jump on (the last one lands on the boundary)
    assert refused == list(range(5, 5 + len(refused)))
    assert len(refused) in (round(settle_s * 30), round(settle_s * 30) + 1)
    assert handlers.link.counters.human_frames_rejected == len(refused)
    assert "human frame 5: the skeleton jumped as a whole in this frame, 0.300 m in 33 ms" \
        in handlers.recent_errors[len(handlers.recent_errors) - len(refused)]
