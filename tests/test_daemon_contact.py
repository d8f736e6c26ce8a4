"""Contact goals in the daemon: parts checked by name, speed capped, capsules marked.

Over a real bridge, as in test_daemon_handlers (whose rig this reuses): the test reads
the goal and human slots the rt loop would read.
"""

from __future__ import annotations

import time

import numpy as np

from handover.models.human import PART_NAMES
from handover.proto import codec
from handover.proto.messages import EventKind, JointGoal
from handover.proto.rpc import ErrorCode, ErrorReply, MoveReply, MoveRequest

from test_daemon_handlers import _frame, _request, _rt_state, model, rig  # noqa: F401

Q = (0.1, 0.2, 0.1, 0.0, -0.5, 0.3)
RECEIVING = ("hand_right", "forearm_right")


def _contact_move(handlers, parts, speed_scale=1.0):
    return _request(handlers, "move", codec.encode_request(
        MoveRequest(q=Q, speed_scale=speed_scale, contact_parts=parts)))


def _human_slot(bridge):
    bridge.human.read()
    v = bridge.human.value
    n = int(v["n"])
    return v["contact"][:n].copy()


def test_an_unknown_contact_part_is_refused_naming_it(rig):
    handlers, bridge, _, _ = rig
    _rt_state(bridge)
    reply = _contact_move(handlers, ("hand_right", "tentacle"))
    assert isinstance(reply, ErrorReply) and reply.code is ErrorCode.OUT_OF_LIMITS
    assert reply.field == "contact_parts[1]" and "'tentacle'" in reply.value
    assert "hand_right" in reply.allowed and "tentacle" in reply.message
    twice = _contact_move(handlers, ("hand_right", "hand_right"))
    assert isinstance(twice, ErrorReply) and twice.field == "contact_parts[1]"
    assert bridge.goal.version == 0                     # nothing reached the rt loop


def test_a_contact_move_is_capped_at_the_contact_speed_and_flagged(rig):
    handlers, bridge, _, _ = rig
    _rt_state(bridge)
    cap = handlers.profile.safety.contact_speed_scale
    reply = _contact_move(handlers, RECEIVING, speed_scale=1.0)
    assert isinstance(reply, MoveReply) and reply.speed_scale == cap < 1.0
    assert reply.contact_parts == RECEIVING
    bridge.goal.read()
    assert bool(bridge.goal.value["contact"]) and float(bridge.goal.value["speed_scale"]) == cap
    slow = _contact_move(handlers, RECEIVING, speed_scale=cap / 2)     # slower stays slower
    assert slow.speed_scale == cap / 2
    plain = _request(handlers, "move", codec.encode_request(MoveRequest(q=Q, speed_scale=1.0)))
    assert plain.speed_scale == 1.0 and plain.contact_parts == ()
    bridge.goal.read()
    assert not bool(bridge.goal.value["contact"])


def test_human_capsules_are_marked_with_the_contact_parts_of_the_latest_goal(rig):
    handlers, bridge, _, _ = rig
    _rt_state(bridge)
    handlers.handle_human(codec.HUMAN.encode(_frame()))
    assert not _human_slot(bridge).any()                # no goal yet: nothing exempt
    _contact_move(handlers, RECEIVING)
    handlers.handle_human(codec.HUMAN.encode(_frame()))
    marks = _human_slot(bridge)
    # the capsules are built in PART_NAMES order from a full skeleton
    assert [p for p, m in zip(PART_NAMES, marks) if m] == sorted(RECEIVING, key=PART_NAMES.index)
    # a published goal without contact parts clears the marks on the next frame
    handlers.handle_goal(codec.GOAL.encode(JointGoal(goal_id=77, t_sent=time.monotonic(), q=Q)))
    handlers.handle_human(codec.HUMAN.encode(_frame()))
    assert not _human_slot(bridge).any()


def test_a_published_goal_with_an_unknown_part_is_rejected_and_reported(rig):
    handlers, bridge, events, _ = rig
    _rt_state(bridge)
    handlers.handle_goal(codec.GOAL.encode(JointGoal(goal_id=9, t_sent=time.monotonic(), q=Q,
                                                     contact_parts=("hand_middle",))))
    assert bridge.goal.version == 0 and handlers.link.counters.goals_rejected == 1
    assert events[0].kind is EventKind.REJECTED and "contact_parts[0]" in events[0].text
    handlers.handle_goal(codec.GOAL.encode(JointGoal(goal_id=10, t_sent=time.monotonic(), q=Q,
                                                     contact_parts=RECEIVING)))
    bridge.goal.read()
    assert int(bridge.goal.value["goal_id"]) == 10 and bool(bridge.goal.value["contact"])
    assert np.isclose(float(bridge.goal.value["speed_scale"]),
                      handlers.profile.safety.contact_speed_scale)


def test_the_state_reports_contact_mode_from_the_rt_loop(rig):
    handlers, bridge, _, _ = rig
    bridge.state.write(t_mono=time.monotonic(), lifecycle=1, min_distance=0.004,
                       body_distance=0.071, contact=1, contact_distance=0.004,
                       human_age_s=0.01)
    state = handlers.link.read_state()
    assert state.contact and state.contact_distance == 0.004
    assert state.min_distance == 0.004 and state.body_distance == 0.071
    bridge.state.write(t_mono=time.monotonic(), lifecycle=1, min_distance=0.3,
                       body_distance=0.3, contact=0, contact_distance=np.inf, human_age_s=0.01)
    state = handlers.link.read_state()
    assert not state.contact and state.contact_distance is None and state.body_distance == 0.3
