"""Every RPC verb of a running daemon under hypothesis: bad, mutated and random payloads.

The daemon drives the FANUC emulator over real UDP and serves Zenoh on loopback. For
each payload the reply must be the verb's success reply or an ``ErrorReply`` naming the
problem (the constructed defect's code and field, or, for random bytes, what the typed
decoder says), and the refusal must be in the daemon's recent errors. After each verb's
batch a valid goal is still reached, and nothing alarmed (the emulator's log is checked
once more when the module's rig closes).
"""

from __future__ import annotations

import pytest
from hypothesis import given

from handover.bench.reliability import record
from handover.proto.codec import encode_request
from handover.proto.keys import RPC_VERBS
from handover.proto.rpc import (REQUEST_TYPES, CommandReply, ConfigReply, ErrorCode, ErrorReply,
                                MoveReply, StatusReply)
from reliability.conftest import fuzz_settings
from reliability.payloads import Case, local_request_error, request_cases, valid_request
from reliability.rig import POSES

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

_SUCCESS = {"status": StatusReply, "config": ConfigReply, "move": MoveReply,
            "stop": CommandReply, "estop": CommandReply, "reset": CommandReply,
            "gripper": CommandReply}

# Refusals a move or gripper request that decodes may still get: its content, or the
# robot's state
# (an estop latched by an earlier valid payload refuses moves until reset).
_SEMANTIC = {ErrorCode.WRONG_LENGTH, ErrorCode.NOT_FINITE, ErrorCode.OUT_OF_LIMITS,
             ErrorCode.INVALID_OPERATION}


def _check_reply(rig, verb: str, case: Case, reply) -> bool:
    """Assert the reply fits the case; True if the payload was refused."""
    expected = case.code
    if expected is None:
        local = local_request_error(verb, case.payload)
        expected = local.code if local is not None else None
    if expected is None:        # decodes: success, or refused for what it asks
        if isinstance(reply, ErrorReply):
            assert verb in ("move", "gripper") and reply.code in _SEMANTIC, (case, reply)
            return True
        assert isinstance(reply, _SUCCESS[verb]), (case, reply)
        return False
    assert isinstance(reply, ErrorReply), (case, reply)
    assert reply.code is expected, (case, reply)
    if case.field is not None:
        assert reply.field == case.field, (case, reply)
    if case.mentions is not None:
        assert case.mentions in reply.message, (case, reply)
    assert reply.message and len(reply.message) < 2000, reply
    assert f"rpc/{verb}: {reply.message}" in rig.recent_errors()
    return True


@pytest.mark.parametrize("verb", RPC_VERBS)
def test_every_payload_gets_a_reply_naming_its_problem(fanuc_rig, verb):
    rig = fanuc_rig
    if verb != "move":    # the plain valid request is served (move: checked at the end)
        valid = rig.rpc(verb, encode_request(REQUEST_TYPES[verb](**{
            k: v for k, v in valid_request(verb).items() if k not in ("verb", "v")})))
        assert isinstance(valid, _SUCCESS[verb]), valid
    tried = refused = 0
    by_defect: dict[str, int] = {}

    @fuzz_settings(ci_examples=150, full_examples=1500)
    @given(case=request_cases(verb, POSES[0], rig.lower, rig.upper))
    def one(case: Case) -> None:
        nonlocal tried, refused
        reply = rig.rpc(verb, case.payload)
        tried += 1
        refused += _check_reply(rig, verb, case, reply)
        by_defect[case.what] = by_defect.get(case.what, 0) + 1

    one()
    rig.check_still_controlling()
    assert refused > tried / 2     # most cases carry a defect: the oracle is not vacuous
    record("bad_input", f"rpc/{verb}", count=tried, outcome="refused_or_served",
           refused=refused, served=tried - refused, defects=by_defect)
