"""The ``handover`` codec, used through zenoh-cli's own ``zenoh`` command on loopback."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from conftest import zenoh_peer
from handover.proto import codec
from handover.proto.messages import Lifecycle, Motion, RobotState
from handover.proto.rpc import StatusReply
from handover.proto.zenoh_cli_codec import decode, encode

# zenoh-cli is in the test extra; its command sits beside this interpreter
ZENOH = shutil.which("zenoh", path=str(Path(sys.executable).parent)) or "zenoh"


def _state(seq: int) -> RobotState:
    return RobotState(seq=seq, t=1.5, lifecycle=Lifecycle.ACTIVE, motion=Motion.IDLE,
                      q=(0.0, 0.1, 0.2, 0.3, 0.4, 0.5), dq=(0.0,) * 6, ddq=(0.0,) * 6,
                      min_distance=0.42)


def _zenoh(endpoint: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen([ZENOH, "--connect", endpoint, "--cfg", "scouting/multicast/enabled:false",
                             *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})


def test_subscribe_prints_state_as_named_json(zenoh_endpoint):
    session = zenoh_peer(listen=[zenoh_endpoint])
    proc = _zenoh(zenoh_endpoint, "subscribe", "-k", "handover/**", "--decoder", "handover")
    stop = threading.Event()
    pub = session.declare_publisher("handover/cell1/state")

    def publish():
        seq = 0
        while not stop.is_set():
            seq += 1
            pub.put(codec.STATE.encode(_state(seq)))
            time.sleep(0.05)

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        line = proc.stdout.readline()
        message = json.loads(line)
        assert message["type"] == "state" and message["min_distance"] == 0.42
        assert message["q"] == [0.0, 0.1, 0.2, 0.3, 0.4, 0.5] and message["motion"] == "idle"
    finally:
        stop.set()
        thread.join()
        proc.kill()
        proc.wait()
        pub.undeclare()
        session.close()


def test_get_prints_an_rpc_reply(zenoh_endpoint):
    session = zenoh_peer(listen=[zenoh_endpoint])
    reply = StatusReply(robot="cell1", robot_id="fanuc_lrmate200id7l", state=_state(3),
                        rt_alive=True, rt_pid=1234)
    q = session.declare_queryable("handover/cell1/rpc/status",
                                  lambda query: query.reply(query.key_expr, codec.encode_reply(reply)))
    try:
        proc = _zenoh(zenoh_endpoint, "get", "-s", "handover/cell1/rpc/status", "--decoder", "handover")
        out, _ = proc.communicate(timeout=30)
        message = json.loads(out.splitlines()[0])
        assert message["reply"] == "status" and message["rt_pid"] == 1234
        assert message["state"]["seq"] == 3
    finally:
        q.undeclare()
        session.close()


def test_encoder_builds_a_valid_goal_and_refuses_a_bad_one():
    payload = encode("handover/cell1/goal", '{"goal_id": 2, "t_sent": 0, "q": [0, 0, 0, 0, -1.5, 0]}')
    goal = codec.GOAL.decode(payload)
    assert goal.goal_id == 2 and goal.q == (0.0, 0.0, 0.0, 0.0, -1.5, 0.0)
    with pytest.raises(Exception, match="goal_id"):
        encode("handover/cell1/goal", '{"goal_id": -1, "t_sent": 0, "q": [0]}')
    with pytest.raises(ValueError) as err:
        encode("handover/cell1/human", '{"seq": 1, "t_capture": 0, "t_sent": 0, '
               '"layout": "coco_17", "keypoints": [[0, 0, "up"]], "confidence": [1], '
               '"std": [[0, 0, 0]]}')
    assert str(err.value) == ("handover/cell1/human: human frame: Expected `float`, got "
                              "`str` - at `$.keypoints[0][2]`")


def test_undecodable_payloads_are_shown_not_dropped():
    assert "error" in json.loads(decode("handover/cell1/state", b"\x01\x02"))
    assert "undecoded" in json.loads(decode("other/topic", b"abc"))
