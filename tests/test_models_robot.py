"""RobotModel: loading, limits, capsule sets, tools, validation of joint vectors."""

import numpy as np
import pytest

from handover.errors import HandoverError, ModelError, UnknownRobotError, ValidationError
from handover.models import ROBOT_IDS, CapsuleSpec, ToolSpec, load_robot

FANUC, GEN3 = ROBOT_IDS


def test_robot_ids_and_joint_counts():
    assert ROBOT_IDS == ("fanuc_lrmate200id7l", "kinova_gen3_7dof")
    fanuc, gen3 = load_robot(FANUC), load_robot(GEN3)
    assert fanuc.nq == 6 and gen3.nq == 7
    assert fanuc.joint_names == tuple(f"joint_{i}" for i in range(1, 7))
    assert gen3.continuous.tolist() == [True, False, True, False, True, False, True]
    assert np.isinf(gen3.q_lower[gen3.continuous]).all() and np.isinf(gen3.q_upper[gen3.continuous]).all()
    assert not fanuc.continuous.any()


def test_models_are_cached_and_read_only():
    robot = load_robot(FANUC)
    assert load_robot(FANUC) is robot
    with pytest.raises(ValueError):
        robot.q_lower[0] = 0.0
    with pytest.raises(AttributeError):
        robot.id = "other"


def test_dynamic_limits_come_from_the_published_figures():
    fanuc, gen3 = load_robot(FANUC), load_robot(GEN3)
    assert np.allclose(np.rad2deg(fanuc.v_max), [370, 310, 410, 550, 545, 1000], atol=1e-3)
    assert np.allclose(gen3.v_max, [1.3963] * 4 + [1.2218] * 3)
    assert np.allclose(gen3.a_max, [1, 1, 1, 1, 10, 10, 10])
    assert np.allclose(gen3.j_max, 400)
    assert (fanuc.a_max > 0).all() and (fanuc.j_max > fanuc.a_max).all()


def test_capsule_sets_and_tool_capsule_last():
    full = load_robot(FANUC)
    assert [c.link for c in full.capsules] == ["base_link", *(f"link_{i}" for i in range(1, 7)), "tool0"]
    assert full.tool_capsule_index == 7
    cmu = load_robot(FANUC, capsule_set="cmu", tool="none")
    assert [c.link for c in cmu.capsules] == ["link_2", "link_4", "link_5"]
    assert cmu.tool is None and cmu.tool_capsule_index is None
    for name in ("full", "full_vision", "sara", "mesh"):
        assert load_robot(GEN3, capsule_set=name).capsules[-1].name == "tool"
    with pytest.raises(ModelError, match="unknown capsule set 'nope'"):
        load_robot(FANUC, capsule_set="nope")


def test_unknown_robot_is_a_user_error_naming_the_known_ids():
    with pytest.raises(UnknownRobotError, match="known: fanuc_lrmate200id7l, kinova_gen3_7dof"):
        load_robot("ur5")
    assert issubclass(UnknownRobotError, HandoverError)


def test_custom_tool_moves_the_tcp_and_adds_its_capsule():
    tool = ToolSpec(name="probe", parent_frame="flange", tcp_xyz=(0.1, 0, 0),
                    capsule=CapsuleSpec("probe", "flange", (0, 0, 0), (0.1, 0, 0), 0.01))
    robot = load_robot(FANUC, tool=tool)
    data = robot.make_data()
    data.update(np.zeros(6))
    assert np.allclose(data.frame_position("tcp"), [0.65, 0, 0.805])
    assert robot.capsules[-1].name == "probe"
    with pytest.raises(ModelError):
        load_robot(FANUC, tool=ToolSpec(name="x", parent_frame="no_such_frame"))
    with pytest.raises(ModelError, match="radius"):
        CapsuleSpec("bad", "flange", (0, 0, 0), (1, 0, 0), -0.1)


@pytest.mark.parametrize("q, message", [
    ([0.0] * 5, "q has 5 joint values, fanuc_lrmate200id7l has 6 joints"),
    ([0, 0, float("nan"), 0, 0, 0], r"q\[2\] \(joint_3\) is nan"),
    ([0, 0, 0, 0, 0, float("inf")], r"q\[5\] \(joint_6\) is inf"),
    ([0, 3.0, 0, 0, 0, 0], r"q\[1\] \(joint_2\) = 3 rad is outside -1.74533 <= joint_2 <= 2.53073 rad"),
    (["a"] * 6, "must be 6 numbers"),
])
def test_check_q_names_the_joint_the_value_and_the_limit(q, message):
    with pytest.raises(ValidationError, match=message):
        load_robot(FANUC).check_q(q)


def test_check_q_accepts_any_angle_on_a_continuous_joint():
    gen3 = load_robot(GEN3)
    q = gen3.check_q([10.0, 0, -25.0, 0, 7.0, 0, 100.0])
    assert q.shape == (7,)
    with pytest.raises(ValidationError, match="joint_4"):
        gen3.check_q([0, 0, 0, 2.6, 0, 0, 0])


def test_random_q_is_inside_the_limits():
    rng = np.random.default_rng(3)
    for robot_id in ROBOT_IDS:
        robot = load_robot(robot_id)
        for _ in range(50):
            robot.check_q(robot.random_q(rng))


def test_info_is_json_ready():
    import json
    info = load_robot(GEN3).info()
    json.dumps(info)
    assert info["joints"][0]["type"] == "continuous" and info["joints"][0]["lower"] is None
    assert "tcp" in info["frames"] and "end_effector_link" in info["frames"]
