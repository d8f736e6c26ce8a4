"""The robot data files: written by make_data from the published figures, nothing else."""

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from handover.models import make_data
from handover.models.robot import DATA_DIR


def test_committed_data_files_are_exactly_what_the_generator_writes():
    for name, text in make_data.expected_files().items():
        assert (DATA_DIR / name).read_text(encoding="utf-8") == text, f"{name} is stale: run make_data"


def test_check_mode_reports_a_stale_file(tmp_path, monkeypatch):
    monkeypatch.setattr(make_data, "DATA_DIR", tmp_path)
    assert make_data.main(["--check"]) == 1
    assert make_data.main([]) == 0
    assert make_data.main(["--check"]) == 0


def _joints(robot_id):
    root = ET.parse(DATA_DIR / f"{robot_id}.urdf").getroot()
    return {j.get("name"): j for j in root.findall("joint")}


def test_fanuc_urdf_has_the_7l_lengths_speeds_and_frames():
    joints = _joints("fanuc_lrmate200id7l")
    assert [n for n in joints if n.startswith("joint_")] == [f"joint_{i}" for i in range(1, 7)]
    assert all(joints[f"joint_{i}"].get("type") == "revolute" for i in range(1, 7))
    # /7L, not the base 200iD: joint_3 z 0.440, joint_5 x 0.420, J1-J3 370/310/410 deg/s
    assert joints["joint_3"].find("origin").get("xyz") == "0.0 0.0 0.44"
    assert joints["joint_5"].find("origin").get("xyz") == "0.42 0.0 0.0"
    speeds = [float(joints[f"joint_{i}"].find("limit").get("velocity")) for i in range(1, 4)]
    assert np.allclose(np.rad2deg(speeds), [370, 310, 410], atol=1e-3)
    upper3 = float(joints["joint_3"].find("limit").get("upper"))
    assert np.rad2deg(upper3) == pytest.approx(213.0, abs=1e-3)
    children = {j.find("child").get("link") for j in joints.values()}
    assert {"base", "flange", "tool0"} <= children


def test_gen3_urdf_has_continuous_joints_1_3_5_7():
    joints = _joints("kinova_gen3_7dof")
    types = [joints[f"joint_{i}"].get("type") for i in range(1, 8)]
    assert types == ["continuous", "revolute"] * 3 + ["continuous"]
    assert joints["end_effector"].find("child").get("link") == "end_effector_link"
    limits = [float(joints[f"joint_{i}"].find("limit").get("upper")) for i in (2, 4, 6)]
    assert limits == [2.24, 2.57, 2.09]


@pytest.mark.parametrize("robot_id", ["fanuc_lrmate200id7l", "kinova_gen3_7dof"])
def test_every_capsule_set_and_tool_names_its_source(robot_id):
    data = json.loads((DATA_DIR / f"{robot_id}.json").read_text())
    assert data["capsule_sets"]
    for name, cs in data["capsule_sets"].items():
        assert len(cs["source"]) > 20, name
        assert cs["capsules"], name
    for key in ("v_max_source", "a_max_source", "j_max_source"):
        assert data["limits"][key]
    assert "ASSUMPTION" in data["tools"]["default"]["source"]


def test_fanuc_dynamic_limits_are_cmus_figures_in_radians():
    data = json.loads((DATA_DIR / "fanuc_lrmate200id7l.json").read_text())
    assert np.allclose(np.rad2deg(data["limits"]["a_max"]), [770, 645, 1025, 2022, 2128, 1785], atol=1e-3)
    assert np.allclose(np.rad2deg(data["limits"]["j_max"]), [3211, 2690, 5125, 14868, 16632, 6377], atol=1e-2)
