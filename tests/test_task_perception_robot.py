"""The perception process watching the robot: ``RobotToolPoint`` on a real Zenoh session,
and a ``handover perception --source sim`` process whose person takes the tool from, and
hands it back to, a robot whose state a test publisher streams (loopback, multicast off)."""

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from conftest import free_port, zenoh_peer
from handover.models import load_robot, solve_ik
from handover.proto.codec import STATE
from handover.proto.keys import RobotKeys
from handover.proto.messages import Lifecycle, Motion, RobotState
from handover.task.perception import RobotToolPoint

CLI = [sys.executable, "-m", "handover.clients.cli.main"]
ROBOT_ID = "fanuc_lrmate200id7l"
HOME = (0.0, 0.0, 0.0, 0.0, -1.2, 0.0)


def _state(seq: int, q, gripper: bool | None = None) -> bytes:
    q = tuple(float(x) for x in q)
    zeros = (0.0,) * len(q)
    return STATE.encode(RobotState(seq=seq, t=time.monotonic(), lifecycle=Lifecycle.ACTIVE,
                                   motion=Motion.IDLE, q=q, dq=zeros, ddq=zeros,
                                   gripper=gripper))


def _wait_for(predicate, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.02)
    return predicate()


def _tool_at(q) -> np.ndarray:
    model = load_robot(ROBOT_ID)
    data = model.make_data()
    data.update(np.asarray(q, float))
    return data.frame_position(model.ee_frame)


def test_tool_point_follows_the_published_state_and_refuses_bad_joints():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = RobotKeys("cell")
    a, b = zenoh_peer(listen=[endpoint]), zenoh_peer(connect=[endpoint])
    tool = None
    try:
        tool = RobotToolPoint(b, "cell", ROBOT_ID, max_age_s=0.3)
        assert tool() is None and tool.gripper() is None     # nothing heard yet
        pub = a.declare_publisher(keys.state)
        q = (0.3, 0.2, -0.1, 0.0, -1.0, 0.4)
        assert _wait_for(lambda: (pub.put(_state(0, q, gripper=False)), tool.states > 0)[1])
        np.testing.assert_allclose(tool(), _tool_at(q), atol=1e-9)
        assert tool.gripper() is False
        pub.put(_state(1, q, gripper=True))
        assert _wait_for(lambda: tool.gripper() is True)
        pub.put(_state(2, q[:5]))                            # five joints for a six-axis arm
        pub.put(_state(3, (9.0,) + q[1:]))                   # J1 far outside its limits
        assert _wait_for(lambda: tool.refused == 2)
        np.testing.assert_allclose(tool(), _tool_at(q), atol=1e-9)   # the good one stays
        time.sleep(0.4)
        assert tool() is None and tool.gripper() is None     # stale: the robot is unknown
    finally:
        if tool is not None:
            tool.close()
        b.close()
        a.close()


SCENARIO = """\
robot = "fanuc_lrmate200id7l"
sensor = "kinect_v2"
seed = 5

[person]
position = [0.95, 0.0]

[[objects]]
name = "drill"
position = [0.45, -0.35, 0.08]

[[timeline]]
action = "request"
duration_s = 1.0

[[timeline]]
action = "reach"
target = [0.6, -0.15, 0.25]
duration_s = 1.0

[[timeline]]
action = "take"
object = "drill"
duration_s = 0.5
timeout_s = 10.0

[[timeline]]
action = "hand_back"
object = "drill"
target = [0.62, -0.05, 0.15]
timeout_s = 10.0

[[timeline]]
action = "stand"
duration_s = 0.5
"""


@pytest.mark.integration
def test_the_sim_person_takes_the_tool_from_a_published_robot_and_hands_it_back(tmp_path):
    scenario = tmp_path / "cycle.toml"
    scenario.write_text(SCENARIO)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = RobotKeys("cell")
    model = load_robot(ROBOT_ID)
    q_deliver = solve_ik(model, (0.52, -0.12, 0.27), q0=np.asarray(HOME)).q
    q_receive = solve_ik(model, (0.56, -0.05, 0.17), q0=np.asarray(HOME)).q
    first_frame: list[float] = []
    session = zenoh_peer(listen=[endpoint])
    stop = threading.Event()
    try:
        sub = session.declare_subscriber(
            keys.human, lambda s: first_frame or first_frame.append(time.monotonic()))
        pub = session.declare_publisher(keys.state)

        def robot() -> None:
            """At home until the person asked, at the hand to deliver, then to take back:
            the gripper open until it closes at the hand at 5.5 s."""
            seq = 0
            while not stop.wait(1 / 30):
                t = time.monotonic() - first_frame[0] if first_frame else -1.0
                q = HOME if t < 0.6 else q_deliver if t < 4.5 else q_receive
                pub.put(_state(seq, q, gripper=t >= 5.5))
                seq += 1
        thread = threading.Thread(target=robot, daemon=True)
        thread.start()
        proc = subprocess.run(CLI + ["perception", "--source", "sim", "--scenario", str(scenario),
                                     "--robot", "cell", "--connect", endpoint],
                              capture_output=True, text=True, timeout=60)
        stop.set()
        thread.join()
        sub.undeclare()
    finally:
        stop.set()
        session.close()
    assert proc.returncode == 0, proc.stderr
    lines = [json.loads(line) for line in proc.stderr.splitlines() if line.startswith("{")]
    events = [line for line in lines if "person" in line]
    assert [e["person"] for e in events] == ["take", "hand_back"], proc.stderr
    assert "holding 'drill'" in events[0]["outcome"]
    assert "'drill' taken back" in events[1]["outcome"]
    # it took the tool once it had rested 0.8 s, and let go once the gripper at the hand
    # had closed on it for release_hold_s (0.4 s)
    assert 2.0 <= events[0]["t"] < 3.0
    assert 5.8 < events[1]["t"] < 6.5
    stats = lines[-1]
    assert stats["robot_states"] > 100 and stats["robot_states_refused"] == 0
