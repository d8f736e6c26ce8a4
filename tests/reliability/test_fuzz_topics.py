"""The daemon's subscriptions (goal, human) under hypothesis: every bad message refused.

Published messages get no reply, so each refusal is checked where the daemon reports it:
its counter (``goals_rejected`` / ``human_frames_rejected`` in the state) rises by exactly
one per message, the refusal text in its recent errors names the problem, the REJECTED
events (rate-limited) carry the expected code, and no goal is taken (the tracked goal id does not move). Meanwhile the person stand-in keeps
publishing valid frames, which must keep flowing: a refused frame never replaces good
data. After each batch a valid goal is still reached, with no alarm or fault.
"""

from __future__ import annotations

import pytest
import zenoh
from hypothesis import given

from conftest import zenoh_peer
from handover.bench.reliability import record
from handover.daemon.profile import load_profile
from handover.proto.keys import RobotKeys
from reliability.conftest import fuzz_settings
from reliability.payloads import Case, goal_cases, human_cases
from reliability.rig import POSES, ROBOT

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

_PREFIX = {"goal": "goal refused: ", "human": "human frame refused: "}
_COUNTER = {"goal": "goals_rejected", "human": "human_frames_rejected"}


@pytest.fixture(scope="module")
def publishers(fanuc_rig):
    """Publishers on goal and human that block rather than drop (every message counts)."""
    session = zenoh_peer(connect=[fanuc_rig.endpoint])
    keys = RobotKeys(ROBOT)
    pubs = {topic: session.declare_publisher(
                getattr(keys, topic), congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE)
            for topic in ("goal", "human")}
    yield pubs
    for pub in pubs.values():
        pub.undeclare()
    session.close()


def _cases(topic: str, rig):
    if topic == "goal":
        return goal_cases(POSES[0], rig.lower, rig.upper)
    return human_cases(load_profile(rig.profile).rt.human_max_age_s)


@pytest.mark.parametrize("topic", ["goal", "human"])
def test_every_bad_message_is_counted_and_named_and_changes_nothing(fanuc_rig, publishers,
                                                                    topic):
    rig = fanuc_rig
    counter = _COUNTER[topic]
    before = rig.client.status().state
    expected = getattr(before.counters, counter)
    by_defect: dict[str, int] = {}
    code_of: dict[str, str] = {}       # refusal text -> the code the case expects
    seen_events = len(rig.rejections)

    @fuzz_settings(ci_examples=150, full_examples=1500)
    @given(case=_cases(topic, rig))
    def one(case: Case) -> None:
        nonlocal expected
        publishers[topic].put(case.payload)
        expected += 1
        assert rig.wait_counter(counter, expected) == expected, case
        last = rig.recent_errors()[-1]
        assert last.startswith(_PREFIX[topic]), (case, last)
        assert case.mentions is None or case.mentions in last, (case, last)
        code_of[last[:200]] = case.code.value
        by_defect[case.what] = by_defect.get(case.what, 0) + 1

    one()
    after = rig.client.status().state
    assert after.goal_id == before.goal_id, "a refused goal was taken"
    assert getattr(after.counters, counter) == expected
    rig.check_still_controlling()
    # the REJECTED events (one per second at most) carry the code: each matches its case
    events = [e for e in rig.rejections[seen_events:] if _PREFIX[topic] in e.text]
    assert events
    for event in events:
        code, _, text = event.text.partition("] ")
        assert code_of[text[:200]] == code.lstrip("["), event
    tried = sum(by_defect.values())
    record("bad_input", topic, count=tried, outcome="refused", refused=tried,
           defects=by_defect)

