"""The planner's wire contract and the key -> type catalog."""

from __future__ import annotations

import pytest

from handover.errors import ValidationError
from handover.proto import catalog, codec, task
from handover.proto.checks import ProtocolError
from handover.proto.rpc import ErrorCode, ErrorReply


def test_keys_live_under_the_robot():
    keys = task.TaskKeys("cell1")
    assert keys.events == "handover/cell1/task/events"
    assert keys.rpc("handover") == "handover/cell1/task/rpc/handover"
    with pytest.raises(ValidationError, match="unknown planner verb 'dance'"):
        keys.rpc("dance")


def test_messages_round_trip_through_the_catalog():
    change = task.PhaseChange(seq=1, t=2.0, phase="deliver", band="deliver", previous="grasp",
                              reason="grasped", object="drill", cycle=0)
    adaptation = task.Adaptation(seq=1, t=2.0, hand=(0.6, -0.2, 0.3), sigma=(0.01, 0.06, 0.1),
                                 nominal_position=(0.5, 0.0, 0.5), goal_position=(0.5, 0.05, 0.6),
                                 q_nominal=(0.0,) * 6, q_adapted=(0.1,) * 6, d_nominal=0.02,
                                 d_adapted=0.12, position_error_m=1e-5, solve_ms=3.1)
    for key, message in [("handover/cell1/task/events", change),
                         ("handover/cell1/task/adaptation", adaptation)]:
        assert catalog.decoder_for_key(key)(task.encode(message)) == message
    status = task.TaskStatusReply(phase="idle", band="idle", object=None, holding=False,
                                  busy=False, completed_cycles=2, last_adaptation=adaptation)
    for json in (False, True):
        assert catalog.decoder_for_key("handover/cell1/task/rpc/status")(
            task.encode(status, json=json)) == status
    refusal = ErrorReply(code=ErrorCode.INVALID_OPERATION, message="busy")
    assert task.decode_task_reply(codec.encode_reply(refusal)) == refusal


def test_requests_decode_with_defaults_and_refuse_garbage():
    assert task.decode_task_request("handover", b"") == task.HandoverRequest()
    assert task.decode_task_request("cancel", b'{"verb": "cancel", "abort": true}').abort
    with pytest.raises(ProtocolError, match="handover request"):
        task.decode_task_request("handover", b"\xc1")
    with pytest.raises(ProtocolError) as err:
        task.decode_task_request("cancel", b'{"verb": "cancel", "abort": "yes"}')
    assert err.value.code is ErrorCode.MALFORMED and err.value.field == "$.abort"
    assert str(err.value) == "cancel request: Expected `bool`, got `str` - at `$.abort`"
    with pytest.raises(ProtocolError) as err:
        task.decode_task_request("handover", task.encode(task.CancelRequest()))
    assert err.value.code is ErrorCode.WRONG_VERB and "task/rpc/handover" in str(err.value)
    assert catalog.decoder_for_key("elsewhere/x") is None
    assert catalog.decoder_for_key("handover/cell1/unknown") is None
