"""Semantic checks: finite, inside limits, fresh, consistent; each failure names the problem."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from handover.errors import ValidationError
from handover.models.human import LAYOUTS
from handover.proto.checks import (ProtocolError, check_fresh, check_human_frame,
                                   check_joint_vector, check_speed_scale)
from handover.proto.keys import RPC_VERBS, RobotKeys, check_segment
from handover.proto.messages import KEYPOINT_LAYOUTS, HumanFrame
from handover.proto.rpc import ErrorCode

NAMES = ("joint_1", "joint_2", "joint_3")
LOWER = (-1.0, -2.0, -math.inf)
UPPER = (1.0, 2.0, math.inf)


def _check(q):
    check_joint_vector(q, names=NAMES, lower=LOWER, upper=UPPER)


def test_a_joint_vector_inside_its_limits_passes_including_continuous_joints():
    _check((0.0, -2.0, 123.0))


@pytest.mark.parametrize("q, code, field, words", [
    ((0.0, 0.0), ErrorCode.WRONG_LENGTH, "q", "has 2 joints, this robot has 3"),
    ((0.0, float("nan"), 0.0), ErrorCode.NOT_FINITE, "q[1]", "(joint_2) is nan"),
    ((0.0, 0.0, float("inf")), ErrorCode.NOT_FINITE, "q[2]", "must be finite"),
    ((1.5, 0.0, 0.0), ErrorCode.OUT_OF_LIMITS, "q[0]", "-1 <= q <= 1"),
])
def test_a_bad_joint_vector_names_joint_value_and_limit(q, code, field, words):
    with pytest.raises(ProtocolError) as err:
        _check(q)
    assert err.value.code is code
    assert err.value.field == field
    assert words in str(err.value)
    reply = err.value.to_reply()
    assert reply.code is code and reply.field == field and reply.message == str(err.value)


@pytest.mark.parametrize("scale, code", [(0.0, ErrorCode.OUT_OF_LIMITS),
                                         (1.01, ErrorCode.OUT_OF_LIMITS),
                                         (float("nan"), ErrorCode.NOT_FINITE)])
def test_speed_scale_must_be_in_zero_one(scale, code):
    with pytest.raises(ProtocolError) as err:
        check_speed_scale(scale)
    assert err.value.code is code and err.value.allowed == "(0, 1]"


def test_age_is_the_age_at_sending_plus_the_time_since_receipt():
    # sender's clock reads ~10 s, the receiver's ~5000 s: never compared with each other
    assert check_fresh(9.90, 9.95, received=5000.0, now=5000.02, max_age_s=0.2,
                       field="t_capture") == pytest.approx(0.07)
    assert check_fresh(9.95, 9.95, received=5000.0, now=5000.0, max_age_s=0.2,
                       field="t_sent") == 0.0


@given(offset=st.floats(-1e6, 1e6), age_at_sending=st.floats(0.0, 0.19),
       waited=st.floats(0.0, 0.005))
def test_a_sender_clock_offset_by_any_amount_changes_nothing(offset, age_at_sending, waited):
    t_sent = 20_000.0 + offset          # e.g. perception booted hours before the daemon
    age = check_fresh(t_sent - age_at_sending, t_sent, received=7.0, now=7.0 + waited,
                      max_age_s=0.2, field="t_capture")
    assert age == pytest.approx(age_at_sending + waited, abs=1e-6)


@pytest.mark.parametrize("t_origin, t_sent, received, words", [
    (9.70, 10.0, 3.0, "300.0 ms old (300.0 ms when sent, 0.0 ms since received)"),
    (9.95, 10.0, 2.75, "300.0 ms old (50.0 ms when sent, 250.0 ms since received)"),
    (10.5, 10.0, 3.0, "lies 500.0 ms after t_sent"),
])
def test_stale_or_future_messages_are_refused_as_stale(t_origin, t_sent, received, words):
    with pytest.raises(ProtocolError) as err:
        check_fresh(t_origin, t_sent, received=received, now=3.0, max_age_s=0.2,
                    field="t_capture")
    assert err.value.code is ErrorCode.STALE and err.value.field == "t_capture"
    assert words in str(err.value)


@pytest.mark.parametrize("t_origin, t_sent, field", [(math.nan, 1.0, "t_capture"),
                                                     (1.0, math.inf, "t_sent")])
def test_non_finite_stamps_are_refused_with_their_field(t_origin, t_sent, field):
    with pytest.raises(ProtocolError) as err:
        check_fresh(t_origin, t_sent, received=3.0, now=3.0, max_age_s=0.2, field="t_capture")
    assert err.value.code is ErrorCode.NOT_FINITE and err.value.field == field


def _frame(**kw) -> HumanFrame:
    base = dict(seq=1, t_capture=9.95, t_sent=9.96, layout="body_25",
                keypoints=((0.8, 0.1, 1.2),) * 25, confidence=(0.9,) * 25,
                std=((0.003, 0.004, 0.005),) * 25)
    base.update(kw)
    return HumanFrame(**base)


def test_a_good_frame_passes_and_an_undetected_keypoint_may_be_nan():
    kp = list(_frame().keypoints)
    kp[3] = (float("nan"),) * 3
    conf = [0.9] * 25
    conf[3] = 0.0
    assert check_human_frame(_frame(keypoints=tuple(kp), confidence=tuple(conf)),
                             now=10.0, max_age_s=0.2) == pytest.approx(0.01)


@pytest.mark.parametrize("change, code, field", [
    (dict(layout="openpose_999"), ErrorCode.OUT_OF_LIMITS, "layout"),
    (dict(confidence=(0.9,) * 24), ErrorCode.WRONG_LENGTH, "confidence"),
    (dict(std=((0.0, 0.0, 0.0),) * 18), ErrorCode.WRONG_LENGTH, "std"),
    (dict(confidence=(1.5,) * 25), ErrorCode.OUT_OF_LIMITS, "confidence[0]"),
    (dict(keypoints=((float("nan"), 0.0, 0.0),) * 25), ErrorCode.NOT_FINITE, "keypoints[0]"),
    (dict(std=((-0.1, 0.0, 0.0),) * 25), ErrorCode.OUT_OF_LIMITS, "std[0]"),
    (dict(t_capture=9.0), ErrorCode.STALE, "t_capture"),
    (dict(t_capture=10.5), ErrorCode.STALE, "t_capture"),
    (dict(t_sent=math.nan), ErrorCode.NOT_FINITE, "t_sent"),
    (dict(frame="camera_color_optical_frame"), ErrorCode.OUT_OF_LIMITS, "frame"),
])
def test_a_bad_frame_is_refused_with_its_field(change, code, field):
    with pytest.raises(ProtocolError) as err:
        check_human_frame(_frame(**change), now=10.0, max_age_s=0.2)
    assert err.value.code is code
    assert err.value.field == field


def test_proto_layouts_are_the_models_layouts():
    assert KEYPOINT_LAYOUTS == {name: len(keys) for name, keys in LAYOUTS.items()}


def test_key_layout_of_one_robot():
    keys = RobotKeys("fanuc")
    assert (keys.human, keys.goal, keys.state, keys.events) == (
        "handover/fanuc/human", "handover/fanuc/goal", "handover/fanuc/state",
        "handover/fanuc/events")
    assert [keys.rpc(v) for v in RPC_VERBS] == [f"handover/fanuc/rpc/{v}" for v in RPC_VERBS]
    assert keys.alive("daemon") == "handover/fanuc/alive/daemon"
    assert keys.everything == "handover/fanuc/**"


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "a b", "x?y", "r#1", "$*"])
def test_a_name_that_could_widen_a_key_expression_is_refused(bad):
    with pytest.raises(ValidationError, match="not a valid key segment"):
        check_segment(bad, "robot name")


def test_an_unknown_rpc_verb_is_refused():
    with pytest.raises(ValidationError, match="unknown RPC verb .fly."):
        RobotKeys("fanuc").rpc("fly")
