"""Forward kinematics against the published figures; Jacobians and J-dot q-dot against
finite differences; continuous joints; orientation error."""

import numpy as np
import pinocchio as pin
import pytest

from handover.errors import KinematicsError, ValidationError
from handover.models import ROBOT_IDS, load_robot, orientation_error

FANUC, GEN3 = ROBOT_IDS


def _data(robot_id, q=None, **kw):
    robot = load_robot(robot_id, **kw)
    data = robot.make_data()
    data.update(np.zeros(robot.nq) if q is None else q)
    return robot, data


def test_fanuc_flange_at_zero_is_the_published_point():
    _, data = _data(FANUC)
    assert np.allclose(data.frame_position("flange"), [0.550, 0.0, 0.805], atol=1e-9)
    assert np.allclose(data.frame_position("base"), [0, 0, 0.330])
    R, _ = data.frame_pose("tool0")
    assert np.allclose(R[:, 2], [1, 0, 0], atol=1e-6)     # tool0 z = flange +x (approach)
    assert np.allclose(R[:, 0], [0, 0, 1], atol=1e-6)     # tool0 x = flange +z


def test_fanuc_default_tcp_is_230_mm_past_the_flange():
    _, data = _data(FANUC)
    assert np.allclose(data.frame_position("tcp"), [0.780, 0.0, 0.805], atol=1e-6)


def test_gen3_end_effector_at_zero_is_the_published_point():
    _, data = _data(GEN3)
    # published to 0.1 mm (4 decimals); the xacro's rpy literals 1.5708 add < 0.02 mm
    assert np.allclose(data.frame_position("end_effector_link"), [0.0, -0.0249, 1.1874], atol=6e-5)
    assert np.allclose(data.frame_position("tcp") - data.frame_position("end_effector_link"),
                       [0, 0, 0.12], atol=1e-4)


def test_fanuc_fk_matches_cmu_dh_table():
    """An independent chain: CMU's standard-DH table (algorithms/robots reference)."""
    rows = [(0, 0, 0.050, -np.pi / 2), (-np.pi / 2, 0, 0.440, np.pi), (0, 0, 0.035, -np.pi / 2),
            (0, -0.420, 0, np.pi / 2), (0, 0, 0, -np.pi / 2), (0, -0.080, 0, np.pi)]
    robot = load_robot(FANUC)
    data = robot.make_data()
    rng = np.random.default_rng(5)
    for _ in range(20):
        q = robot.random_q(rng)
        T = np.eye(4)
        T[2, 3] = 0.33
        for (th0, d, a, al), qi in zip(rows, q):
            th = th0 + qi
            T = T @ np.array([[np.cos(th), -np.sin(th) * np.cos(al), np.sin(th) * np.sin(al), a * np.cos(th)],
                              [np.sin(th), np.cos(th) * np.cos(al), -np.cos(th) * np.sin(al), a * np.sin(th)],
                              [0, np.sin(al), np.cos(al), d], [0, 0, 0, 1]])
        data.update(q)
        assert np.allclose(data.frame_position("flange"), T[:3, 3], atol=1e-9)


def test_gen3_continuous_joints_take_one_angle_and_wrap():
    robot, data = _data(GEN3)
    rng = np.random.default_rng(2)
    q = robot.random_q(rng)
    data.update(q)
    R1, p1 = data.frame_pose("tcp")
    q2 = q.copy()
    q2[robot.continuous] += 2 * np.pi
    data.update(q2)
    R2, p2 = data.frame_pose("tcp")
    assert np.allclose(p1, p2, atol=1e-12) and np.allclose(R1, R2, atol=1e-12)
    q3 = q.copy()
    q3[0] += 0.5          # joint_1 (origin rpy (3.1416, 0, 0)) turns the arm about base -z
    data.update(q3)
    assert np.allclose(data.frame_position("tcp"), pin.utils.rotate("z", -0.5) @ p1, atol=2e-5)


def _local(data, k):
    """Capsule k's midpoint expressed in its link frame, so it can be re-placed after q changes."""
    robot = data.robot
    return robot._capsule_local[k].mean(axis=0), int(robot._capsule_joint[k])


def _place(data, joint, local):
    M = data.pin_data.oMi[joint]
    return M.rotation @ local + M.translation


def _placed_at(data, joint, local, q):
    data.update(q)
    return _place(data, joint, local)


@pytest.mark.parametrize("robot_id", ROBOT_IDS)
def test_point_jacobian_matches_finite_differences(robot_id):
    robot = load_robot(robot_id)
    data = robot.make_data()
    rng = np.random.default_rng(7)
    h = 1e-6
    for _ in range(10):
        q = robot.random_q(rng)
        for k in range(len(robot.capsules)):
            data.update(q)
            local, joint = _local(data, k)
            p = _place(data, joint, local)
            J = data.point_jacobian(k, p)
            assert J.shape == (3, robot.nq)
            J_fd = np.zeros_like(J)
            for i, dq in enumerate(np.eye(robot.nq) * h):
                J_fd[:, i] = (_placed_at(data, joint, local, q + dq)
                              - _placed_at(data, joint, local, q - dq)) / (2 * h)
            assert np.allclose(J, J_fd, atol=1e-7), (robot_id, k)


@pytest.mark.parametrize("robot_id", ROBOT_IDS)
def test_jdot_qdot_is_the_point_acceleration_at_zero_joint_acceleration(robot_id):
    robot = load_robot(robot_id)
    data = robot.make_data()
    rng = np.random.default_rng(11)
    h = 1e-4
    for _ in range(10):
        q, dq = robot.random_q(rng), rng.uniform(-1, 1, robot.nq)
        k = int(rng.integers(len(robot.capsules)))
        data.update(q)
        local, joint = _local(data, k)
        p0 = _place(data, joint, local)
        data.update(q, dq)
        a = data.point_jdot_qdot(k, p0)
        assert np.allclose(data.point_velocity(k, p0), data.point_jacobian(k, p0) @ dq)
        # p(q + t dq): its second derivative at t = 0
        pts = [_placed_at(data, joint, local, q + step * dq) for step in (-h, 0.0, h)]
        a_fd = (pts[0] - 2 * pts[1] + pts[2]) / h ** 2
        assert np.allclose(a, a_fd, atol=1e-5), (robot_id, k, a, a_fd)


def test_points_can_be_named_by_link_or_frame():
    robot, data = _data(FANUC)
    q = robot.random_q(np.random.default_rng(4))
    data.update(q, np.full(6, 0.3))
    p = data.capsule_segments[4].mean(axis=0)                   # capsule 4 is on link_4
    assert np.allclose(data.point_jacobian("link_4", p), data.point_jacobian(4, p))
    assert np.allclose(data.point_jdot_qdot("link_4", p), data.point_jdot_qdot(4, p))
    tcp = data.frame_position("tcp")
    assert np.allclose(data.point_jacobian("tcp", tcp), data.frame_jacobian("tcp")[:3])
    with pytest.raises(KinematicsError):
        data.point_jacobian("link_9", p)


def test_point_gradient_is_direction_times_the_point_jacobian():
    robot, data = _data(GEN3)
    rng = np.random.default_rng(6)
    for _ in range(10):
        data.update(robot.random_q(rng))
        k = int(rng.integers(len(robot.capsules)))
        p, n = data.capsule_segments[k].mean(axis=0) + rng.normal(size=3) * 0.05, rng.normal(size=3)
        assert np.allclose(data.point_gradient(k, p, n), n @ data.point_jacobian(k, p))


def test_jdot_qdot_needs_the_velocity():
    _, data = _data(FANUC)
    with pytest.raises(ValidationError, match="update\\(q, dq\\)"):
        data.point_jdot_qdot(0, np.zeros(3))


def test_frame_jacobian_matches_finite_differences():
    robot, data = _data(GEN3)
    q = robot.random_q(np.random.default_rng(1))
    data.update(q)
    J = data.frame_jacobian("tcp")
    p = data.frame_position("tcp")
    for i in range(robot.nq):
        dq = np.zeros(robot.nq)
        dq[i] = 1e-6
        data.update(q + dq)
        assert np.allclose((data.frame_position("tcp") - p) / 1e-6, J[:3, i], atol=1e-5)


def test_update_rejects_bad_vectors_and_unknown_frames():
    _, data = _data(FANUC)
    with pytest.raises(ValidationError):
        data.update(np.zeros(7))
    with pytest.raises(ValidationError):
        data.update([0, 0, np.nan, 0, 0, 0])
    with pytest.raises(ValidationError):
        data.update(np.zeros(6), dq=np.zeros(5))
    with pytest.raises(KinematicsError, match="frames: .*tool0"):
        data.frame_pose("wrist")


def test_capsule_segments_follow_their_links():
    robot, data = _data(FANUC)
    tool = robot.tool_capsule_index
    seg = data.capsule_segments[tool]
    assert np.allclose(seg, [[0.55, 0, 0.805], [0.78, 0, 0.805]], atol=1e-9)
    assert np.allclose(data.capsule_segment(tool), seg)
    data.update([0, 0, 0, 0, -np.pi / 2, 0])           # wrist pitched: tool points down
    seg = data.capsule_segments[tool]
    assert np.allclose(seg[1] - seg[0], [0, 0, -0.23], atol=1e-9)
    with pytest.raises(ValueError):
        data.capsule_segments[0, 0, 0] = 1.0


def test_orientation_error_is_the_axis_angle_from_current_to_desired():
    R = pin.utils.rotate("x", 0.3)
    e = orientation_error(np.eye(3), R)
    assert np.allclose(e, [0.3, 0, 0])
    rng = np.random.default_rng(0)
    for _ in range(10):
        Ra = pin.exp3(rng.normal(size=3))
        w = rng.normal(size=3) * 0.5
        Rb = pin.exp3(w) @ Ra
        assert np.allclose(pin.exp3(orientation_error(Ra, Rb)) @ Ra, Rb)
        assert np.linalg.norm(orientation_error(Ra, Ra)) < 1e-12
