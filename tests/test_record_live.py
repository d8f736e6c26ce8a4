"""Live recording from Zenoh into MCAP, then the figures rendered from that file."""

from __future__ import annotations

import time

import numpy as np

from conftest import zenoh_peer
from handover.clients.cli.main import main as cli
from handover.models import LAYOUTS, load_robot
from handover.proto import codec, task
from handover.proto.messages import HumanFrame, JointGoal, Lifecycle, Motion, RobotState
from handover.record.live import LiveRecorder
from handover.record.profile import load_run, profile_of

ROBOT = "cell1"
ROBOT_ID = "fanuc_lrmate200id7l"

_STANDING = {  # a person 1.1 m in front of the robot, facing it (Kinect v2 names)
    "SpineBase": (1.1, 0.0, 0.95), "SpineMid": (1.1, 0.0, 1.2), "Neck": (1.1, 0.0, 1.45),
    "Head": (1.1, 0.0, 1.65), "SpineShoulder": (1.1, 0.0, 1.42),
    "ShoulderLeft": (1.1, -0.2, 1.4), "ElbowLeft": (1.1, -0.25, 1.12), "WristLeft": (1.1, -0.25, 0.88),
    "HandLeft": (1.1, -0.25, 0.8), "HandTipLeft": (1.1, -0.25, 0.75), "ThumbLeft": (1.05, -0.25, 0.8),
    "ShoulderRight": (1.1, 0.2, 1.4), "ElbowRight": (0.95, 0.25, 1.2), "WristRight": (0.75, 0.25, 1.15),
    "HandRight": (0.7, 0.25, 1.15), "HandTipRight": (0.65, 0.25, 1.15), "ThumbRight": (0.7, 0.2, 1.15),
    "HipLeft": (1.1, -0.1, 0.95), "KneeLeft": (1.1, -0.1, 0.5), "AnkleLeft": (1.1, -0.1, 0.08),
    "FootLeft": (1.0, -0.1, 0.02), "HipRight": (1.1, 0.1, 0.95), "KneeRight": (1.1, 0.1, 0.5),
    "AnkleRight": (1.1, 0.1, 0.08), "FootRight": (1.0, 0.1, 0.02),
}


def _human(seq: int, t: float) -> HumanFrame:
    names = LAYOUTS["kinect_v2"]
    return HumanFrame(seq=seq, t_capture=t, t_sent=t, layout="kinect_v2",
                      keypoints=tuple(_STANDING[n] for n in names), confidence=(1.0,) * 25,
                      std=((0.003, 0.007, 0.006),) * 25)


def _publish_run(session, t0: float) -> None:
    goal = (0.3, 0.2, -0.1, 0.0, -1.0, 0.0)
    session.put(f"handover/{ROBOT}/goal", codec.GOAL.encode(JointGoal(goal_id=1, t_sent=t0, q=goal)))
    session.put(f"handover/{ROBOT}/human", codec.HUMAN.encode(_human(1, t0)))
    for i, (phase, band) in enumerate([("reach_object", "grab"), ("deliver", "deliver"), ("home", "return")]):
        session.put(f"handover/{ROBOT}/task/events", task.encode(task.PhaseChange(
            seq=i, t=t0 + 0.05 + 0.05 * i, phase=phase, band=band, previous="", reason="test")))
    session.put(f"handover/{ROBOT}/task/adaptation", task.encode(task.Adaptation(
        seq=1, t=t0 + 0.1, hand=_STANDING["HandRight"], sigma=(0.003, 0.007, 0.006),
        nominal_position=(0.6, 0.1, 0.9), goal_position=(0.6, 0.1, 0.9), q_nominal=goal,
        q_adapted=(0.35, 0.25, -0.1, 0.1, -1.0, 0.0), d_nominal=0.03, d_adapted=0.09,
        position_error_m=1e-5, solve_ms=2.0)))
    for k in range(40):
        s = k / 39
        q = tuple(s * g for g in goal)
        session.put(f"handover/{ROBOT}/state", codec.STATE.encode(RobotState(
            seq=k, t=t0 + 0.005 * k, lifecycle=Lifecycle.ACTIVE, motion=Motion.MOVING, q=q,
            dq=(0.0,) * 6, ddq=(0.0,) * 6, min_distance=0.4 - 0.1 * s, goal_id=1)))
    session.put(f"handover/{ROBOT}/state", b"not a state")


def test_live_recording_then_figures(tmp_path, zenoh_endpoint):
    publisher = zenoh_peer(listen=[zenoh_endpoint])
    recorder_session = zenoh_peer(connect=[zenoh_endpoint])
    path = tmp_path / "run.mcap"
    try:
        time.sleep(0.3)
        with LiveRecorder(recorder_session, ROBOT, path, {"robot_id": ROBOT_ID, "margin_m": "0.05"}) as rec:
            time.sleep(0.2)
            _publish_run(publisher, time.monotonic())
            deadline = time.monotonic() + 5
            while rec.count < 46 and time.monotonic() < deadline:
                time.sleep(0.05)
        assert rec.count == 46 and rec.undecodable == 1
    finally:
        recorder_session.close()
        publisher.close()

    run = load_run(path)
    assert (len(run.states), len(run.goals), len(run.phases), len(run.adaptations)) == (40, 1, 3, 1)
    profile = profile_of(run, ROBOT_ID, 0.05)
    robot = load_robot(ROBOT_ID)
    data = robot.make_data()
    data.update(np.array(run.states[-1]["q"]))
    np.testing.assert_allclose(profile.ee[-1], data.frame_position(robot.ee_frame), atol=1e-12)
    np.testing.assert_allclose(profile.ee_goal[-1], profile.ee[-1], atol=1e-9)  # last state = goal
    assert [b.band for b in profile.bands] == ["idle", "grab", "deliver", "return"]

    assert cli(["plot", str(path), "--out", str(tmp_path / "fig")]) == 0
    assert (tmp_path / "fig" / "profile.png").stat().st_size > 10_000
    assert (tmp_path / "fig" / "capsules.png").stat().st_size > 10_000


def test_plot_of_a_missing_file_is_a_user_error(tmp_path, capsys):
    assert cli(["plot", str(tmp_path / "nothing.mcap")]) == 2
    assert "no such recording" in capsys.readouterr().err
