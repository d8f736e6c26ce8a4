"""``handover model info|fk|distance`` and ``handover bench distance``: output and user errors."""

import json
import subprocess
import sys

import numpy as np
import pytest

from handover.clients.cli.main import EXIT_USAGE, main
from handover.models.robot import DATA_DIR

SAMPLE = str(DATA_DIR / "sample_human_kinect_v2.json")


def _json(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_info_lists_joints_limits_frames_and_capsules(capsys):
    info = _json(capsys, ["model", "info", "kinova_gen3_7dof", "--json"])
    assert [j["type"] for j in info["joints"]][:3] == ["continuous", "revolute", "continuous"]
    assert info["joints"][1]["upper"] == 2.24
    assert "end_effector_link" in info["frames"] and info["ee_frame"] == "tcp"
    assert info["capsules"][-1]["name"] == "tool" and info["tool"]["name"] == "robotiq_2f_85"
    assert main(["model", "info", "fanuc_lrmate200id7l", "--capsules", "cmu", "--tool", "none"]) == 0
    text = capsys.readouterr().out
    assert "joint_3" in text and "upper_arm" in text and "tool: none" in text


def test_fk_prints_the_published_flange_position(capsys):
    out = _json(capsys, ["model", "fk", "fanuc_lrmate200id7l", "--q", "0,0,0,0,0,0", "--frame", "flange", "--json"])
    assert np.allclose(out["position"], [0.55, 0, 0.805])
    out = _json(capsys, ["model", "fk", "kinova_gen3_7dof", "--q", "0,0,0,0,0,0,0", "--frame",
                         "end_effector_link", "--json"])
    assert np.allclose(out["position"], [0, -0.0249, 1.1874], atol=6e-5)
    assert main(["model", "fk", "fanuc_lrmate200id7l", "--q", "0, 0.1, 0, 0, 0, 0"]) == 0
    assert "tcp at q" in capsys.readouterr().out


def test_distance_reports_the_closest_pairs_with_gradients(capsys):
    out = _json(capsys, ["model", "distance", "fanuc_lrmate200id7l", "--q", "0,0,0,0,0,0",
                         "--human", SAMPLE, "--k", "3", "--json"])
    assert len(out["pairs"]) == 3 and out["min_distance"] == out["pairs"][0]["distance"]
    assert out["pairs"][0]["robot_capsule"] == "tool"
    assert len(out["pairs"][0]["gradient"]) == 6 and len(out["human_capsules"]) == 12
    assert main(["model", "distance", "kinova_gen3_7dof", "--q", "0,0.5,0,1,0,0.5,0", "--human", SAMPLE]) == 0
    assert "min distance" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["model", "fk", "fanuc_lrmate200id7l", "--q", "0,0,0"], "q has 3 joint values, fanuc_lrmate200id7l has 6"),
    (["model", "fk", "fanuc_lrmate200id7l", "--q", "0,0,nan,0,0,0"], "q[2] (joint_3) is nan"),
    (["model", "fk", "fanuc_lrmate200id7l", "--q", "0,0,x,0,0,0"], "--q must be comma-separated numbers"),
    (["model", "fk", "fanuc_lrmate200id7l", "--q", "0,0,5,0,0,0"], "outside -1.22173 <= joint_3 <= 3.71755"),
    (["model", "info", "ur5"], "unknown robot id 'ur5'"),
    (["model", "fk", "kinova_gen3_7dof", "--q", "0,0,0,0,0,0,0", "--frame", "hand"], "no frame 'hand'"),
    (["model", "info", "kinova_gen3_7dof", "--capsules", "big"], "unknown capsule set 'big'"),
    (["model", "distance", "fanuc_lrmate200id7l", "--q", "0,0,0,0,0,0", "--human", SAMPLE, "--k", "0"], "--k must be >= 1"),
])
def test_bad_input_is_one_line_exit_2(capsys, argv, message):
    assert main(argv) == EXIT_USAGE
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and err.count("\n") == 1


@pytest.mark.parametrize("content, message", [
    ('{"layout": "kinect_v2"', "not valid JSON"),
    ('{"layout": "kinect_v2", "keypoints": {"Elbow": [0, 0, 1]}}', "unknown kinect_v2 keypoint 'Elbow'"),
    ('{"layout": "kinect_v2", "keypoints": {"Head": [0, 0, 0]}}', "no human capsule could be built"),
])
def test_malformed_human_file_is_a_user_error(capsys, tmp_path, content, message):
    f = tmp_path / "human.json"
    f.write_text(content)
    assert main(["model", "distance", "fanuc_lrmate200id7l", "--q", "0,0,0,0,0,0", "--human", str(f)]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_the_installed_command_prints_no_traceback():
    proc = subprocess.run([sys.executable, "-m", "handover", "model", "fk", "fanuc_lrmate200id7l", "--q", "1,2"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == EXIT_USAGE
    assert "q has 2 joint values" in proc.stderr and "Traceback" not in proc.stderr


def test_bench_distance_runs_short_and_reports_the_period_fraction(capsys):
    out = _json(capsys, ["bench", "distance", "--json", "--", "--iterations", "200"])
    assert out["robot_capsules"] == 8 and out["human_capsules"] == 11 and out["pairs"] == 88
    assert 0 < out["median_us"] <= out["p99_us"]
    assert out["p99_fraction_of_1ms"] == pytest.approx(out["p99_us"] / 1000.0)
    assert out["backends_max_abs_difference_m"] < 1e-9
    assert set(out["paths"]) == {"coal", "numpy", "coal_new_human_each_query", "coal_python_per_pair"}
