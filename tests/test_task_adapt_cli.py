"""``handover adapt`` and ``handover bench adapt``: f() from the command line."""

import json

import numpy as np
import pytest

from handover.clients.cli.main import EXIT_USAGE, main
from handover.models import load_robot

PERSON = {
    "layout": "kinect_v2",
    "keypoints": {
        "SpineBase": [1.0, 0.0, -0.3], "SpineMid": [0.95, 0.0, -0.02], "Neck": [0.9, 0.0, 0.24],
        "Head": [0.88, 0.0, 0.4], "SpineShoulder": [0.9, 0.0, 0.2],
        "ShoulderLeft": [0.9, 0.19, 0.2], "ElbowLeft": [0.75, 0.25, 0.0],
        "WristLeft": [0.6, 0.2, 0.04], "HandLeft": [0.52, 0.2, 0.04],
        "ShoulderRight": [0.9, -0.19, 0.2], "ElbowRight": [0.75, -0.25, 0.05],
        "WristRight": [0.55, -0.2, 0.2], "HandRight": [0.48, -0.2, 0.22],
        "HipLeft": [1.0, 0.1, -0.3], "KneeLeft": [1.0, 0.1, -0.55],
        "AnkleLeft": [1.0, 0.1, -0.75], "HipRight": [1.0, -0.1, -0.3],
        "KneeRight": [1.0, -0.1, -0.55], "AnkleRight": [1.0, -0.1, -0.75]},
}


def _scene(tmp_path, **extra):
    path = tmp_path / "scene.json"
    path.write_text(json.dumps({**PERSON, "goal": [0.45, -0.2, 0.22], **extra}))
    return path


def test_adapt_json_answer(tmp_path, capsys):
    assert main(["adapt", "fanuc_lrmate200id7l", "--scene", str(_scene(tmp_path)), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("q_nominal", "q_adapted", "d_nominal", "d_adapted", "position_error_m",
                "solve_ms"):
        assert key in out
    assert out["d_adapted"] >= out["d_nominal"] and out["position_error_m"] < 1e-3
    robot = load_robot("fanuc_lrmate200id7l")
    data = robot.make_data()
    data.update(np.array(out["q_adapted"]))
    np.testing.assert_allclose(data.frame_position(robot.ee_frame), [0.45, -0.2, 0.22], atol=1e-3)


def test_adapt_both_methods_with_seed_and_text_output(tmp_path, capsys):
    scene = _scene(tmp_path, q0=[0.0, 0.2, 0.0, 0.0, -0.5, 0.0, 0.0])
    assert main(["adapt", "kinova_gen3_7dof", "--scene", str(scene), "--method", "both",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["fast"]["method"] == "fast" and out["lab"]["method"] == "lab"
    assert out["fast"]["q_nominal"] == out["lab"]["q_nominal"]
    assert main(["adapt", "kinova_gen3_7dof", "--scene", str(scene)]) == 0
    assert "fast: d" in capsys.readouterr().out


@pytest.mark.parametrize("extra, message", [
    ({"goal": [0.4, 0.1]}, "$.goal"),
    ({"shoes": 2}, "unknown field `shoes`"),
    ({"q0": [0.0, 0.0, 9.0, 0.0, 0.0, 0.0]}, "q0[2]"),
    ({"goal": [2.5, 0.0, 0.0]}, "no IK solution"),
])
def test_adapt_user_errors(tmp_path, capsys, extra, message):
    code = main(["adapt", "fanuc_lrmate200id7l", "--scene", str(_scene(tmp_path, **extra))])
    err = capsys.readouterr().err
    assert code == EXIT_USAGE and message in err and "Traceback" not in err


def test_bench_adapt_reports_times_and_distance_against_the_lab(capsys):
    assert main(["bench", "adapt", "--json", "--cases", "3", "--robots",
                 "fanuc_lrmate200id7l"]) == 0
    out = json.loads(capsys.readouterr().out)
    fanuc = out["robots"]["fanuc_lrmate200id7l"]
    assert fanuc["cases"] == 3
    for key in ("p50", "p95", "max"):
        assert 0 < fanuc["fast_solve_ms"][key] <= fanuc["fast_solve_ms"]["max"]
    assert 0.0 <= fanuc["fast_not_worse_than_lab_fraction"] <= 1.0
    assert fanuc["fast_distance_gain_m"]["min"] >= 0.0
