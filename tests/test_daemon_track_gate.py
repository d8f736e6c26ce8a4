"""The daemon's plausibility gate: a skeleton that jumps as a whole is not followed, while a
fast limb, a thrown keypoint, a person back after a dropout and every simulated sensor pass."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from handover.daemon.track_gate import TrackGate
from handover.proto.checks import ProtocolError
from handover.task.perception import to_message
from handover.task.scenario import load_scenario
from handover.task.sim_human import SimulatedPerson
from handover.task.skeleton import StdTracker, keypoint_names

ROOT = Path(__file__).resolve().parents[1]
HANDOVER = ROOT / "deploy/scenarios/fanuc_tool_handover.toml"      # Kinect, bright
DT = 1.0 / 30.0
SETTLE_S = 0.3
LAYOUT = "kinect_v2"
JUMP = np.array([0.3, 0.0, 0.0])        # the full fault run's teleport: 9 m/s at 30 Hz


def _body() -> np.ndarray:
    points, visible = SimulatedPerson(load_scenario(HANDOVER), seed=1).truth(3.0)
    assert visible
    return points


def _gate() -> TrackGate:
    return TrackGate(max_speed_mps=3.0, tolerance_m=0.15, settle_s=SETTLE_S,
                     min_confidence=0.3)


def _passes(gate: TrackGate, points, t: float, source: str = "", conf=None) -> bool:
    conf = np.full(len(points), 0.9) if conf is None else conf
    try:
        gate.check(LAYOUT, points, conf, t, source, seq=int(round(t / DT)))
    except ProtocolError:
        return False
    return True


def test_a_skeleton_that_jumps_as_a_whole_is_refused_until_it_has_tracked_for_settle_s():
    gate, body = _gate(), _body()
    assert all(_passes(gate, body, k * DT) for k in range(10))
    t_jump = 10 * DT
    with pytest.raises(ProtocolError) as refused:
        gate.check(LAYOUT, body + JUMP, np.full(len(body), 0.9), t_jump, seq=10)
    text = str(refused.value)
    assert "human frame 10: the skeleton jumped as a whole in this frame, 0.300 m in 33 ms" \
        in text and "9.0 m/s" in text and "continuous for 0.3 s" in text
    assert refused.value.field == "keypoints"
    after = [(k * DT, _passes(gate, body + JUMP, k * DT)) for k in range(11, 25)]
    assert [t for t, ok in after if not ok] == [t for t, _ in after if t - t_jump < SETTLE_S]
    assert after[-1][1] and gate.jumps == 1


def test_a_track_jumping_back_and_forth_is_refused_for_as_long_as_it_jumps():
    """The fault run's teleport: 0.3 m every 100 ms; no frame of it is followed."""
    gate, body = _gate(), _body()
    passed = [_passes(gate, body + JUMP * ((k // 3) % 2), k * DT) for k in range(60)]
    assert all(passed[:3]) and not any(passed[3:])
    assert gate.jumps == 19


def test_a_fast_limb_and_a_thrown_keypoint_are_not_a_jump():
    names = keypoint_names(LAYOUT)
    arm = [names.index(n) for n in ("ShoulderRight", "ElbowRight", "WristRight",
                                    "HandRight", "HandTipRight", "ThumbRight")]
    gate, body = _gate(), _body()
    assert _passes(gate, body, 0.0)
    swung = body.copy()
    swung[arm] += [0.0, 0.2, 0.0]                 # 6 m/s for one arm
    assert _passes(gate, swung, DT)
    thrown = swung.copy()
    thrown[names.index("ElbowLeft")] += [0.0, 0.0, 0.4]   # a false detection
    assert _passes(gate, thrown, 2 * DT)
    walked = thrown + [0.053, 0.0, 0.0]           # 1.6 m/s between two frames
    assert _passes(gate, walked, 3 * DT) and gate.jumps == 0


def test_a_person_back_after_a_dropout_or_in_a_new_stream_is_followed_at_once():
    gate, body = _gate(), _body()
    assert _passes(gate, body, 0.0)
    unseen = np.zeros(len(body))
    assert _passes(gate, body, DT, conf=unseen)        # nothing in common: not judged
    assert _passes(gate, body + [1.0, 0.0, 0.0], 1.0)  # 1 m in 1 s: walked there
    assert _passes(gate, body + [1.6, 0.0, 0.0], 1.0 + DT, source="other host")
    assert _passes(gate, body, 0.5, source="other host")   # captured earlier: restarted
    assert gate.jumps == 0


def test_settle_s_zero_turns_the_gate_off():
    gate, body = TrackGate(settle_s=0.0), _body()
    assert _passes(gate, body, 0.0) and _passes(gate, body + JUMP, DT)
    assert gate.jumps == 1


@pytest.mark.parametrize("scenario,seconds", [
    ("tests/scenarios/e1_kinova_dark.toml", 20.0),   # RealSense dark: 0.11 m depth std,
                                                     # dropouts, false detections
    ("tests/scenarios/approach_grab_front_v16_fanuc.toml", 20.0),   # walking in at 1.6 m/s
    ("tests/scenarios/leave_and_return_fanuc.toml", 40.0),          # out of view and back
])
def test_every_frame_of_a_simulated_person_passes(scenario, seconds):
    """The paper's sensors, noise, dropouts and false detections included: no jump."""
    sc = load_scenario(ROOT / scenario)
    person, tracker, gate = SimulatedPerson(sc, seed=2), StdTracker(sc.layout), _gate()
    frames = 0
    for i, frame in enumerate(person.frames(end_s=seconds)):
        m = to_message(tracker.update(frame), seq=i, t_capture=frame.capture_time,
                       t_sent=frame.capture_time)
        gate.check(m.layout, m.keypoints, m.confidence, m.t_capture, m.source, m.seq)
        frames += 1
    assert frames >= 30 * seconds and gate.jumps == 0
