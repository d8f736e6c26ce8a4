"""The perception process end to end: a real ``handover perception`` process publishing
skeleton frames over Zenoh (loopback, multicast off) and writing JSON lines."""

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import free_port, zenoh_peer
from handover.proto.checks import check_human_frame
from handover.proto.codec import HUMAN
from handover.proto.keys import RobotKeys
from handover.task.perception import from_message, to_message
from handover.task.skeleton import SkeletonFrame, StdTracker, keypoint_names

SCENARIO = Path(__file__).parent / "scenarios" / "e1_kinova_dark.toml"
CLI = [sys.executable, "-m", "handover.clients.cli.main"]


def test_unknown_std_is_published_as_not_detected():
    names = keypoint_names("body_25")
    pos = np.tile([1.0, 0.0, 0.5], (len(names), 1))
    frame = SkeletonFrame("body_25", pos, np.full(len(names), 0.8), np.ones(len(names), bool),
                          1.0, 0, "t")
    tracker = StdTracker("body_25")
    first = to_message(tracker.update(frame), seq=0, t_capture=1.0, t_sent=1.0)
    assert all(c == 0.0 for c in first.confidence)       # std unknown after one frame
    for _ in range(3):
        tracked = tracker.update(frame)
    msg = to_message(tracked, seq=3, t_capture=1.0, t_sent=1.0)
    assert all(c == pytest.approx(0.8) for c in msg.confidence)
    assert msg.std[4] == (0.0, 0.0, 0.0)
    check_human_frame(HUMAN.decode(HUMAN.encode(msg)), now=1.0, max_age_s=0.1)


def test_received_message_gives_back_the_tracked_frame():
    scenario = SCENARIO.read_text()
    from handover.task.scenario import parse_scenario
    from handover.task.sim_human import SimulatedPerson
    person = SimulatedPerson(parse_scenario(scenario))
    tracker = StdTracker(person.layout)
    for frame in person.frames(end_s=1.0):
        tracked = tracker.update(frame)
    msg = HUMAN.decode(HUMAN.encode(to_message(tracked, seq=30, t_capture=5.0, t_sent=5.0)))
    back = from_message(msg)
    usable = tracked.valid & np.isfinite(tracked.std).all(axis=1)
    np.testing.assert_array_equal(back.valid, usable)
    np.testing.assert_allclose(back.positions[usable], tracked.positions[usable])
    np.testing.assert_allclose(back.std[usable], tracked.std[usable])
    assert back.capture_time == 5.0 and back.frame_id == 30
    human = back.to_human()
    assert "hand_right" in human.names and "torso" in human.names


@pytest.mark.integration
def test_perception_process_publishes_30_hz_frames(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = RobotKeys("lab_gen3")
    received, alive = [], []
    session = zenoh_peer(listen=[endpoint])
    try:
        sub = session.declare_subscriber(keys.human, lambda s: received.append(
            (time.monotonic(), bytes(s.payload.to_bytes()))))
        token_sub = session.liveliness().declare_subscriber(
            keys.alive("perception"), lambda s: alive.append(str(s.kind)))
        out = tmp_path / "frames.jsonl"
        proc = subprocess.run(
            CLI + ["perception", "--source", "sim", "--scenario", str(SCENARIO),
                   "--robot", "lab_gen3", "--connect", endpoint, "--frames", "45",
                   "--output", str(out)],
            capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        deadline = time.monotonic() + 5
        while len(received) < 45 and time.monotonic() < deadline:
            time.sleep(0.05)
        sub.undeclare()
        token_sub.undeclare()
    finally:
        session.close()
    # every frame arrived (one run may lose the first ones while the link comes up)
    assert 30 <= len(received) <= 45
    messages = [HUMAN.decode(payload) for _, payload in received]
    seqs = [m.seq for m in messages]
    assert seqs == sorted(seqs) and seqs[-1] == 44
    for (t_rx, _), m in zip(received, messages):
        check_human_frame(m, now=t_rx, max_age_s=0.5)   # fresh on this host's clock
        assert m.layout == "body_25" and m.source == "sim" and m.std_window == 10
    gaps = np.diff([m.t_capture for m in messages])
    np.testing.assert_allclose(gaps[gaps < 0.05], 1 / 30, atol=1e-6)   # the scenario's rate
    wall = received[-1][0] - received[0][0]
    assert wall > 0.6 * (len(received) - 1) / 30                        # paced, not a burst
    wrist = keypoint_names("body_25").index("RWrist")
    last = messages[-1]
    assert last.confidence[wrist] > 0 and max(last.std[wrist]) > 0.02   # dark: cm-level std
    assert any("PUT" in k for k in alive)
    lines = out.read_text().splitlines()
    assert len(lines) == 45
    assert json.loads(lines[-1])["frame_id"] == 44
    stats = json.loads(proc.stderr.strip().splitlines()[-1])
    assert stats["frames"] == 45


def test_cli_errors_are_one_line(tmp_path):
    proc = subprocess.run(CLI + ["perception", "--source", "sim", "--no-publish",
                                 "--output", str(tmp_path / "x.jsonl")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--scenario" in proc.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text('robot = "fanuc_lrmate200id7l"\n\n[[timeline]]\naction = "fly"\n')
    proc = subprocess.run(CLI + ["perception", "--source", "sim", "--scenario", str(bad),
                                 "--no-publish", "--output", str(tmp_path / "x.jsonl")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert f"{bad}:4" in proc.stderr and "timeline[0].action" in proc.stderr
    assert "Traceback" not in proc.stderr
