"""The shipped Zenoh configurations, opened for real on loopback.

The secured configuration is tested end to end with real sessions: a viewer can watch
and ask for status but its commands are dropped, an operator's go through, and a wrong
password gets nothing at all.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from importlib import resources
from pathlib import Path

import pytest
import zenoh

ROBOT = "fanuc_lrmate200id7l"


def _config_path(name: str) -> Path:
    return Path(str(resources.files("handover.deploy") / "zenoh" / name))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("name", ["secured.json5", "multi-host.json5", "client-template.json5"])
def test_shipped_configs_parse(name):
    zenoh.Config.from_file(str(_config_path(name)))


def _daemon_side(port: int, users_file: Path):
    config = zenoh.Config.from_file(str(_config_path("secured.json5")))
    config.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    config.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(users_file)))
    return zenoh.open(config)


def _client(port: int, user: str, password: str):
    config = zenoh.Config.from_file(str(_config_path("client-template.json5")))
    config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    config.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    return zenoh.open(config)


def _replies(session, key: str) -> list[bytes]:
    return [r.ok.payload.to_bytes() for r in session.get(key, timeout=1.0) if r.ok is not None]


def _wait_for(predicate, timeout_s: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


@pytest.fixture
def secured_daemon(tmp_path):
    users = tmp_path / "zenoh-users.txt"
    users.write_text("operator:op-secret\nviewer:view-secret\n")
    port = _free_port()
    session = _daemon_side(port, users)
    moves: list[bytes] = []
    goals: list[bytes] = []
    rpc_move = session.declare_queryable(
        f"handover/{ROBOT}/rpc/move",
        lambda q: (moves.append(q.payload.to_bytes() if q.payload else b""),
                   q.reply(q.key_expr, b"accepted")))
    rpc_status = session.declare_queryable(
        f"handover/{ROBOT}/rpc/status", lambda q: q.reply(q.key_expr, b"idle"))
    goal_sub = session.declare_subscriber(
        f"handover/{ROBOT}/goal", lambda s: goals.append(s.payload.to_bytes()))
    token = session.liveliness().declare_token(f"handover/{ROBOT}/alive/daemon")
    state_pub = session.declare_publisher(f"handover/{ROBOT}/state")
    stop = threading.Event()

    def publish_state():
        while not stop.is_set():
            state_pub.put(b"state")
            time.sleep(0.02)

    publisher = threading.Thread(target=publish_state, daemon=True)
    publisher.start()
    yield port, moves, goals
    stop.set()
    publisher.join()
    for entity in (state_pub, token, goal_sub, rpc_status, rpc_move):
        entity.undeclare()
    session.close()


def test_viewer_watches_but_cannot_command(secured_daemon):
    port, moves, goals = secured_daemon
    viewer = _client(port, "viewer", "view-secret")
    try:
        seen: list[bytes] = []
        sub = viewer.declare_subscriber("handover/**", lambda s: seen.append(s.payload.to_bytes()))
        assert _wait_for(lambda: b"state" in seen), "viewer receives no state"
        assert _wait_for(lambda: _replies(viewer, f"handover/{ROBOT}/rpc/status") == [b"idle"])
        alive = [r.ok.key_expr for r in viewer.liveliness().get("handover/**", timeout=1.0)
                 if r.ok is not None]
        assert [str(k) for k in alive] == [f"handover/{ROBOT}/alive/daemon"]
        assert _replies(viewer, f"handover/{ROBOT}/rpc/move") == []
        viewer.put(f"handover/{ROBOT}/goal", b"goal-from-viewer")
        time.sleep(0.3)
        assert moves == [] and goals == []
        sub.undeclare()
    finally:
        viewer.close()


def test_operator_commands_go_through(secured_daemon):
    port, moves, goals = secured_daemon
    operator = _client(port, "operator", "op-secret")
    try:
        assert _wait_for(lambda: _replies(operator, f"handover/{ROBOT}/rpc/move") == [b"accepted"])
        operator.put(f"handover/{ROBOT}/goal", b"goal-from-operator")
        assert _wait_for(lambda: b"goal-from-operator" in goals)
    finally:
        operator.close()


def test_wrong_password_gets_nothing(secured_daemon):
    port, moves, goals = secured_daemon
    intruder = _client(port, "operator", "guessed")
    try:
        seen: list[bytes] = []
        sub = intruder.declare_subscriber("handover/**", lambda s: seen.append(s.payload.to_bytes()))
        assert _replies(intruder, f"handover/{ROBOT}/rpc/status") == []
        assert _replies(intruder, f"handover/{ROBOT}/rpc/move") == []
        intruder.put(f"handover/{ROBOT}/goal", b"goal-from-intruder")
        time.sleep(0.3)
        assert b"state" not in seen and moves == [] and goals == []
        sub.undeclare()
    finally:
        intruder.close()
