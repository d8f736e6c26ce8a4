"""Replay: TRC and JSON-lines recordings, camera-to-robot transform, keypoint names."""

import json
import math

import numpy as np
import pytest

from handover.errors import ConfigError
from handover.task import replay
from handover.task.perception import JsonlSink, run_perception
from handover.task.scenario import parse_scenario
from handover.task.sim_human import SimulatedPerson

TRC = (
    "PathFileType\t4\t(X/Y/Z)\tdemo.trc\n"
    "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n"
    "60\t60\t50\t2\tmm\t60\t1\t50\n"               # says 50 frames, holds 3 rows
    "Frame#\tTime\tRWrist\t\t\tNeck\t\t\n"
    "\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n"
    "\n"
    "1\t0.000\t100.0\t200.0\t300.0\t0.0\t0.0\t1500.0\n"
    "2\t0.0167\t110.0\t200.0\t300.0\t\t\t\n"
    "3\t0.0333\t120.0\t200.0\t300.0\t0.0\t0.0\t1500.0\n"
)


@pytest.fixture
def trc(tmp_path):
    path = tmp_path / "demo.trc"
    path.write_text(TRC)
    return path


def test_trc_rows_in_metres_and_missing_markers(trc):
    rows = list(replay.read_trc(trc))
    assert len(rows) == 3                       # the rows, not the header's 50
    np.testing.assert_allclose(rows[0].points["RWrist"], [0.1, 0.2, 0.3])
    assert rows[1].points["Neck"] is None
    assert rows[2].time == pytest.approx(0.0333)


def test_transform_and_keypoint_map_give_base_frame_frames(trc, tmp_path):
    cam = tmp_path / "cam.toml"
    # camera 2 m in front of the robot looking back at it: rotation of pi about z
    cam.write_text("rotation = [[-1, 0, 0], [0, -1, 0], [0, 0, 1]]\ntranslation = [2.0, 0.0, 0.1]\n")
    names = tmp_path / "names.json"
    names.write_text(json.dumps({"RWrist": "WristRight", "Neck": "SpineShoulder"}))
    frames = list(replay.replay_frames(replay.read_trc(trc), "kinect_v2",
                                       transform=replay.load_transform(cam),
                                       keypoint_map=replay.load_keypoint_map(names)))
    f0, f1 = frames[0], frames[1]
    np.testing.assert_allclose(f0.position("WristRight"), [1.9, -0.2, 0.4])
    np.testing.assert_allclose(f0.position("SpineShoulder"), [2.0, 0.0, 1.6])
    assert f1.position("SpineShoulder") is None and f1.confidence[f1.index("SpineShoulder")] == 0
    assert f0.position("Head") is None          # no marker mapped onto it
    assert f0.clock == "recording" and f1.frame_id == 1


def test_quaternion_transform_equals_the_matrix(tmp_path):
    q = tmp_path / "q.json"
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    q.write_text(json.dumps({"quaternion": [c, 0, 0, s], "translation": [0, 0, 0]}))
    np.testing.assert_allclose(replay.load_transform(q).R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]],
                               atol=1e-12)


def test_bad_files_are_config_errors_with_lines(tmp_path):
    bad = tmp_path / "bad.trc"
    bad.write_text(TRC.replace("3\t0.0333\t120.0", "3\tnope\t120.0"))
    with pytest.raises(ConfigError, match=r"bad.trc:9"):
        list(replay.read_trc(bad))
    not_trc = tmp_path / "x.trc"
    not_trc.write_text("hello\n")
    with pytest.raises(ConfigError, match="not a TRC"):
        list(replay.read_trc(not_trc))
    rot = tmp_path / "rot.toml"
    rot.write_text("translation = [0.0, 0.0, 0.0]\nrotation = [[2, 0, 0], [0, 1, 0], [0, 0, 1]]\n")
    with pytest.raises(ConfigError) as err:
        replay.load_transform(rot)
    assert str(err.value).startswith(f"{rot}:2: field 'rotation': rotation is not a proper")
    lines = tmp_path / "k.jsonl"
    lines.write_text('{"t": 0.0, "keypoints": {}}\n{"keypoints": {}}\n')
    with pytest.raises(ConfigError, match=r"k.jsonl:2"):
        list(replay.read_jsonl(lines))


@pytest.mark.parametrize("name, text, load, expected", [
    ("cam.toml", "translation = [2.0, 0.0, 0.1]\nrotation = ]\n", replay.load_transform,
     ":2:12: not valid TOML: Invalid value"),
    ("names.toml", 'RWrist = "WristRight\n', replay.load_keypoint_map,
     ":1:21: not valid TOML: Illegal character '\\n'"),
    ("names.json", '{"RWrist": "WristRight",\n "Neck": }', replay.load_keypoint_map,
     ":2:10: not valid JSON: Expecting value"),
    ("cam.json", "[1, 2]", replay.load_transform,
     ": must be a table (a JSON object) at the top level"),
])
def test_unparsable_side_files_say_where(tmp_path, name, text, load, expected):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load(path)
    assert str(err.value) == f"{path}{expected}"


def test_perception_output_replays_to_the_same_frames(tmp_path):
    scenario = parse_scenario('robot = "kinova_gen3_7dof"\nlighting = "dark"\n'
                              '[[timeline]]\naction = "stand"\nduration_s = 1.0\n')
    person = SimulatedPerson(scenario)
    out = tmp_path / "run.jsonl"
    sink = JsonlSink(out)
    stats = run_perception(person.frames(), [sink], layout=person.layout, paced=False)
    sink.close()
    assert stats.frames == 31
    original = list(SimulatedPerson(scenario).frames())
    again = list(replay.replay_frames(replay.read_jsonl(out), "body_25"))
    assert len(again) == len(original)
    for a, b in zip(original, again):
        np.testing.assert_allclose(np.nan_to_num(a.positions), np.nan_to_num(b.positions))
        np.testing.assert_allclose(a.confidence, b.confidence)
        assert a.capture_time == b.capture_time
    record = json.loads(out.read_text().splitlines()[-1])
    assert record["std"]["RWrist"] is not None and record["layout"] == "body_25"
