"""The wire contract: round trips, schema evolution, typed decode errors, RPC decoding."""

from __future__ import annotations

import math

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handover.proto import codec
from handover.proto.checks import ProtocolError
from handover.proto.messages import (SCHEMA_VERSION, Counters, Event, EventKind, HumanFrame,
                                     JointGoal, Lifecycle, LoopStats, Motion, RobotState)
from handover.proto.rpc import (REQUEST_TYPES, ErrorCode, ErrorReply, GripperRequest, MoveReply,
                                MoveRequest,
                                StatusReply, StopRequest)


def _state(**kw) -> RobotState:
    base = dict(seq=3, t=12.5, lifecycle=Lifecycle.ACTIVE, motion=Motion.MOVING,
                q=(0.1,) * 6, dq=(0.0,) * 6, ddq=(0.0,) * 6, min_distance=0.42,
                active_constraints=1, human_age_s=0.03, goal_id=7,
                stats=LoopStats(period_s=0.001, wake_p50_us=40, wake_p99_us=200, wake_max_us=900,
                                compute_p50_us=70, compute_p99_us=150, compute_max_us=300),
                counters=Counters(ticks=1000, overruns=2))
    base.update(kw)
    return RobotState(**base)


def _frame(**kw) -> HumanFrame:
    base = dict(seq=1, t_capture=10.0, t_sent=10.01, layout="kinect_v2",
                keypoints=((0.8, 0.1, 1.2),) * 25, confidence=(0.9,) * 25,
                std=((0.003, 0.004, 0.005),) * 25)
    base.update(kw)
    return HumanFrame(**base)


@pytest.mark.parametrize("codec_, message", [
    (codec.STATE, _state()),
    (codec.STATE, _state(min_distance=None, human_age_s=None, stats=None)),
    (codec.HUMAN, _frame()),
    (codec.GOAL, JointGoal(goal_id=4, t_sent=1.5, q=(0.0, 0.2, -0.1, 0.0, -1.2, 0.0),
                           speed_scale=0.3, source="planner")),
    (codec.EVENT, Event(seq=9, t=3.0, kind=EventKind.PROTECTIVE_STOP, code=2,
                        text="human data 0.31 s old")),
])
def test_every_stream_message_round_trips_exactly(codec_, message):
    assert codec_.decode(codec_.encode(message)) == message


def test_high_rate_streams_are_msgpack_arrays_led_by_their_tag():
    for codec_, message in ((codec.STATE, _state()), (codec.HUMAN, _frame()),
                            (codec.GOAL, JointGoal(goal_id=1, t_sent=0.0, q=(0.0,) * 6))):
        raw = msgspec.msgpack.decode(codec_.encode(message))
        assert isinstance(raw, list)
        assert raw[0] == type(message).__struct_config__.tag
        assert raw[1] == SCHEMA_VERSION


def test_a_field_appended_by_a_newer_sender_is_ignored_and_a_missing_one_defaulted():
    goal = JointGoal(goal_id=2, t_sent=1.0, q=(0.1,) * 6, speed_scale=0.5, source="x")
    newer = msgspec.msgpack.decode(codec.GOAL.encode(goal)) + ["a field from the future"]
    assert codec.GOAL.decode(msgspec.msgpack.encode(newer)) == goal
    older = msgspec.msgpack.decode(codec.GOAL.encode(goal))[:-3]  # no speed_scale, source, contact_parts
    decoded = codec.GOAL.decode(msgspec.msgpack.encode(older))
    assert decoded.speed_scale == 1.0 and decoded.source == ""


def test_a_state_from_a_daemon_before_goal_q_decodes_with_none_and_now_carries_it():
    state = _state(goal_q=(0.1, -0.2, 0.3, 0.0, -1.0, 0.5))
    wire = msgspec.msgpack.decode(codec.STATE.encode(state))
    assert wire[-4] == list(state.goal_q)       # appended before contact mode's three
    older = codec.STATE.decode(msgspec.msgpack.encode(wire[:-4]))
    assert older.goal_q is None and older == _state()
    assert codec.STATE.decode(codec.STATE.encode(state)) == state


def test_contact_fields_are_appended_last_and_default_for_an_older_sender():
    state = _state(contact=True, contact_distance=0.004, body_distance=0.071)
    wire = msgspec.msgpack.decode(codec.STATE.encode(state))
    assert wire[-3:] == [True, 0.004, 0.071]
    assert codec.STATE.decode(msgspec.msgpack.encode(wire[:-3])) == _state()
    goal = JointGoal(goal_id=3, t_sent=1.0, q=(0.1,) * 6, contact_parts=("hand_right",))
    raw = msgspec.msgpack.decode(codec.GOAL.encode(goal))
    assert raw[-1] == ["hand_right"]
    assert codec.GOAL.decode(msgspec.msgpack.encode(raw[:-1])).contact_parts == ()


def test_packet_counters_are_appended_to_counters_and_default_for_an_older_sender():
    state = _state(counters=Counters(ticks=1000, foreign_packets=4, malformed_packets=3,
                                     missed_statuses=2, stale_statuses=1))
    wire = msgspec.msgpack.decode(codec.STATE.encode(state))
    counters_at = RobotState.__struct_fields__.index("counters") + 1   # after the tag
    assert wire[counters_at][-4:] == [4, 3, 2, 1]
    wire[counters_at] = wire[counters_at][:-4]          # a daemon before the packet counters
    older = codec.STATE.decode(msgspec.msgpack.encode(wire))
    assert older.counters == Counters(ticks=1000)
    assert older.counters.foreign_packets == older.counters.malformed_packets == 0


def test_a_wrong_type_names_the_field_not_its_position_and_is_malformed():
    raw = msgspec.msgpack.decode(codec.GOAL.encode(JointGoal(goal_id=1, t_sent=0.0,
                                                             q=(0.0,) * 6)))
    raw[4][2] = "zero"  # q[2]: element 4 of the wire array (after the tag, v, goal_id, t_sent)
    with pytest.raises(ProtocolError) as err:
        codec.GOAL.decode(msgspec.msgpack.encode(raw))
    assert err.value.code is ErrorCode.MALFORMED
    assert str(err.value) == "joint goal: Expected `float`, got `str` - at `$.q[2]`"
    assert err.value.field == "$.q[2]"


@pytest.mark.parametrize("name, value, field", [
    ("type", "goal", "$.type"),                                      # the tag
    ("goal_q", [0.0, "x"], "$.goal_q[1]"),                           # inside an optional
    ("counters", [0, 0, 0, 0, 0, -1], "$.counters.goals_rejected"),  # a nested array_like
    ("stats", [0.001, 1, 2, "3", 4, 5, 6], "$.stats.wake_max_us"),   # ... inside an optional
])
def test_paths_into_a_state_name_every_struct_field(name, value, field):
    raw = msgspec.msgpack.decode(codec.STATE.encode(_state()))
    raw[["type", *RobotState.__struct_fields__].index(name)] = value
    with pytest.raises(ProtocolError) as err:
        codec.STATE.decode(msgspec.msgpack.encode(raw))
    assert err.value.field == field and str(err.value).endswith(f"`{field}`")


def test_a_reply_path_names_the_fields_of_the_state_inside_it():
    reply = StatusReply(robot="fanuc", robot_id="fanuc_lrmate200id7l", state=_state(),
                        rt_alive=True, rt_pid=1)
    raw = msgspec.msgpack.decode(codec.encode_reply(reply))
    raw["state"][RobotState.__struct_fields__.index("q") + 1][3] = None
    with pytest.raises(ProtocolError) as err:
        codec.decode_reply(msgspec.msgpack.encode(raw))
    assert err.value.field == "$.state.q[3]"


def test_another_schema_version_is_refused_naming_both_versions():
    raw = msgspec.msgpack.decode(codec.EVENT.encode(Event(seq=1, t=0.0, kind=EventKind.RESET)))
    raw[1] = SCHEMA_VERSION + 1
    with pytest.raises(ProtocolError) as err:
        codec.EVENT.decode(msgspec.msgpack.encode(raw))
    assert err.value.code is ErrorCode.UNSUPPORTED_VERSION
    assert f"version {SCHEMA_VERSION + 1}" in str(err.value)
    assert f"speaks version {SCHEMA_VERSION}" in str(err.value)


def test_garbage_and_truncated_payloads_are_malformed_not_crashes():
    good = codec.STATE.encode(_state())
    for payload in (b"", b"\xc1", good[: len(good) // 2], b"not msgpack at all"):
        with pytest.raises(ProtocolError) as err:
            codec.STATE.decode(payload)
        assert err.value.code is ErrorCode.MALFORMED


def test_messages_are_frozen():
    with pytest.raises(AttributeError):
        _state().seq = 4  # type: ignore[misc]


@pytest.mark.parametrize("verb", sorted(REQUEST_TYPES))
def test_rpc_requests_round_trip_in_msgpack_and_json(verb):
    cls = REQUEST_TYPES[verb]
    required = {MoveRequest: {"q": (0.1, 0.2)}, GripperRequest: {"close": True}}
    request = cls(**required.get(cls, {}))
    for as_json in (False, True):
        payload = codec.encode_request(request, json=as_json)
        assert codec.is_json(payload) is as_json
        assert codec.decode_request(verb, payload) == request


def test_an_empty_payload_is_the_verbs_default_request_except_for_move():
    assert codec.decode_request("stop", b"") == StopRequest()
    with pytest.raises(ProtocolError) as err:
        codec.decode_request("move", b"")
    assert err.value.code is ErrorCode.MALFORMED and "['q']" in str(err.value)


def test_a_request_sent_to_the_wrong_verb_is_refused_as_such():
    with pytest.raises(ProtocolError) as err:
        codec.decode_request("move", codec.encode_request(StopRequest()))
    assert err.value.code is ErrorCode.WRONG_VERB
    assert "rpc/move" in str(err.value)


def test_a_json_request_with_a_bad_field_names_its_path():
    with pytest.raises(ProtocolError) as err:
        codec.decode_request("move", b'{"verb": "move", "q": [0.0, "x"]}')
    assert err.value.field == "$.q[1]"


def test_replies_decode_through_one_union_in_both_encodings():
    replies = [MoveReply(goal_id=3, q=(0.0,) * 6, speed_scale=1.0),
               ErrorReply(code=ErrorCode.OUT_OF_LIMITS, message="q[1] out", field="q[1]",
                          value="3.0", allowed="[-1.7, 2.5]"),
               StatusReply(robot="fanuc", robot_id="fanuc_lrmate200id7l", state=_state(),
                           rt_alive=True, rt_pid=1234)]
    for reply in replies:
        for as_json in (False, True):
            assert codec.decode_reply(codec.encode_reply(reply, json=as_json)) == reply


@settings(max_examples=200, deadline=None)
@given(q=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=9),
       scale=st.floats(allow_nan=True, allow_infinity=True))
def test_any_float_vector_survives_the_wire_bit_for_bit(q, scale):
    goal = JointGoal(goal_id=0, t_sent=0.0, q=tuple(q), speed_scale=scale)
    back = codec.GOAL.decode(codec.GOAL.encode(goal))
    assert len(back.q) == len(q)
    for a, b in zip(back.q, q):
        assert (math.isnan(a) and math.isnan(b)) or a == b
