"""The client library against real Zenoh queryables on loopback.

The server side here is a plain queryable speaking the wire contract, so each client
outcome (success, rejection, no server, refusal, timeout) is produced on purpose; the
client against the real daemon is tested with the daemon's integration tests.
"""

from __future__ import annotations

import threading
import time

import pytest

from conftest import zenoh_peer
from handover.clients import (
    Connection, HandoverClient, NoServerError, RequestRefused, RequestRejected, RequestTimeout,
)
from handover.proto import codec
from handover.proto.messages import Lifecycle, Motion, RobotState
from handover.proto.rpc import ErrorCode, ErrorReply, MoveReply

ROBOT = "cell1"


@pytest.fixture
def server(zenoh_endpoint):
    session = zenoh_peer(listen=[zenoh_endpoint])
    yield session, zenoh_endpoint
    session.close()


@pytest.fixture
def client(server):
    _, endpoint = server
    c = HandoverClient(ROBOT, Connection(connect=(endpoint,)), timeout_s=1.0)
    time.sleep(0.2)
    yield c
    c.close()


def _move_server(query):
    request = codec.decode_request("move", query.payload.to_bytes())
    if any(abs(x) > 3.0 for x in request.q):
        bad = next(i for i, x in enumerate(request.q) if abs(x) > 3.0)
        reply = ErrorReply(code=ErrorCode.OUT_OF_LIMITS, message="joint_2 outside its limits",
                           field=f"q[{bad}]", value=str(request.q[bad]), allowed="[-3, 3]")
        query.reply_err(codec.encode_reply(reply))
    else:
        query.reply(query.key_expr, codec.encode_reply(
            MoveReply(goal_id=4, q=request.q, speed_scale=request.speed_scale)))


def test_move_success_and_rejection_with_reason(server, client):
    session, _ = server
    q = session.declare_queryable(f"handover/{ROBOT}/rpc/move", _move_server)
    time.sleep(0.2)
    reply = client.move([0.0, 0.1, 0.2, 0.0, -1.0, 0.0], speed_scale=0.5)
    assert reply.goal_id == 4 and reply.speed_scale == 0.5
    with pytest.raises(RequestRejected) as exc:
        client.move([0.0, 5.0, 0.0, 0.0, 0.0, 0.0])
    assert exc.value.code is ErrorCode.OUT_OF_LIMITS and exc.value.field == "q[1]"
    assert "out_of_limits: joint_2 outside its limits [field q[1] = 5.0, allowed [-3, 3]]" == str(exc.value)
    q.undeclare()


def test_nobody_serving_is_an_error_not_an_empty_success(client):
    with pytest.raises(NoServerError, match="no daemon answers handover/cell1/rpc/status"):
        client.status()


def test_alive_server_that_does_not_answer_is_a_refusal(server, client):
    session, _ = server
    token = session.liveliness().declare_token(f"handover/{ROBOT}/alive/daemon")
    time.sleep(0.2)
    with pytest.raises(RequestRefused, match="access control"):
        client.stop()
    token.undeclare()


def test_slow_server_times_out(server, client):
    session, _ = server
    q = session.declare_queryable(f"handover/{ROBOT}/rpc/estop", lambda query: time.sleep(2.0))
    time.sleep(0.2)
    with pytest.raises(RequestTimeout, match="no reply within 1.0 s"):
        client.estop()
    q.undeclare()


def test_state_iterator_and_wait_for_goal(server, client):
    session, _ = server
    pub = session.declare_publisher(f"handover/{ROBOT}/state")
    stop = threading.Event()

    def publish():
        seq = 0
        while not stop.is_set():
            seq += 1
            pub.put(codec.STATE.encode(RobotState(
                seq=seq, t=time.monotonic(), lifecycle=Lifecycle.ACTIVE, motion=Motion.MOVING,
                q=(0.0,) * 6, dq=(0.0,) * 6, ddq=(0.0,) * 6, goal_id=9, goal_reached=seq > 5)))
            time.sleep(0.01)

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        state = client.wait_for_goal(9, timeout_s=5.0)
        assert state.goal_reached and state.seq > 5
        with pytest.raises(RequestTimeout):
            client.wait_for_goal(10, timeout_s=0.3)
    finally:
        stop.set()
        thread.join()
        pub.undeclare()


def test_the_environment_fills_what_the_arguments_leave_out(monkeypatch, tmp_path):
    """A Zenoh config file (``HANDOVER_ZENOH_CONFIG``) reaches every client process as
    the credentials do; an argument wins over the environment."""
    config = tmp_path / "lease.json5"
    config.write_text('{"transport": {"link": {"tx": {"lease": 1000}}}}')
    monkeypatch.setenv("HANDOVER_ZENOH_CONFIG", str(config))
    monkeypatch.setenv("HANDOVER_ZENOH_USER", "viewer")
    conn = Connection.from_env(("tcp/127.0.0.1:1",))
    assert (conn.config_file, conn.user) == (str(config), "viewer")
    conn = Connection.from_env(None, user="operator", config_file="other.json5")
    assert (conn.config_file, conn.user) == ("other.json5", "operator")
    monkeypatch.setenv("HANDOVER_ZENOH_CONFIG", "")
    assert Connection.from_env(None).config_file is None
    monkeypatch.setenv("HANDOVER_ZENOH_PASSWORD", "from-env")
    secret = tmp_path / "password"
    secret.write_text("from-file\n")
    assert Connection.from_env(None, password_file=str(secret)).resolved_password() == "from-file"
    assert Connection.from_env(None).resolved_password() == "from-env"
