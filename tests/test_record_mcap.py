"""Recordings: messages written to MCAP come back intact and describe themselves."""

from __future__ import annotations

import json

import jsonschema
from mcap.reader import make_reader

from handover.proto.messages import (
    Event, EventKind, HumanFrame, JointGoal, Lifecycle, LoopStats, Motion, RobotState,
)
from handover.record.json_view import object_schema, to_named
from handover.record.mcap_file import McapRecorder, read_recording


def _state(seq: int, d: float | None) -> RobotState:
    return RobotState(seq=seq, t=0.008 * seq, lifecycle=Lifecycle.ACTIVE, motion=Motion.MOVING,
                      q=(0.1 * seq,) * 6, dq=(0.0,) * 6, ddq=(0.0,) * 6, min_distance=d,
                      stats=LoopStats(period_s=0.001, wake_p50_us=50, wake_p99_us=200,
                                      wake_max_us=900, compute_p50_us=80, compute_p99_us=150,
                                      compute_max_us=400))


def _human() -> HumanFrame:
    return HumanFrame(seq=3, t_capture=1.0, t_sent=1.01, layout="kinect_v2",
                      keypoints=((0.5, 0.1, 0.9),) * 25, confidence=(1.0,) * 25,
                      std=((0.003, 0.007, 0.005),) * 25)


def test_messages_round_trip_and_validate_against_their_own_schema(tmp_path):
    path = tmp_path / "run.mcap"
    messages = [("handover/r/state", _state(1, 0.4)), ("handover/r/state", _state(2, None)),
                ("handover/r/human", _human()),
                ("handover/r/goal", JointGoal(goal_id=7, t_sent=2.0, q=(0.0, 0.1, 0.2, 0.0, -1.0, 0.0))),
                ("handover/r/events", Event(seq=1, t=2.5, kind=EventKind.PROTECTIVE_STOP,
                                            text="human data 0.31 s old"))]
    with McapRecorder(path, metadata={"robot": "r"}) as rec:
        for i, (topic, msg) in enumerate(messages):
            rec.write(topic, msg, log_time_ns=1_000_000 * (i + 1))
    back = list(read_recording(path))
    assert [(m.topic, m.data) for m in back] == [(t, to_named(m)) for t, m in messages]
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.name: json.loads(s.data) for s in summary.schemas.values()}
        assert {c.message_encoding for c in summary.channels.values()} == {"json"}
        assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
        assert summary.statistics.message_count == len(messages)
    for m in back:
        jsonschema.validate(m.data, schemas[m.schema])
    assert back[1].data["min_distance"] is None
    assert back[2].data["std"][0] == [0.003, 0.007, 0.005]


def test_schema_rejects_what_the_message_type_rejects():
    schema = object_schema(RobotState)
    good = to_named(_state(1, 0.2))
    jsonschema.validate(good, schema)
    for field, bad in [("seq", -1), ("q", "not a list"), ("motion", "dancing")]:
        broken = dict(good, **{field: bad})
        try:
            jsonschema.validate(broken, schema)
        except jsonschema.ValidationError:
            continue
        raise AssertionError(f"schema accepted {field}={bad!r}")
    assert "$ref" not in json.dumps(schema), "viewers need a self-contained schema"
