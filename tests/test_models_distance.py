"""Capsule distance: analytic cases, the non-smooth cases of algorithms.md section 6,
brute-force sampling of the capsule surfaces, Coal vs numpy, gradient vs finite differences."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from handover.models import (PART_NAMES, ROBOT_IDS, HumanCapsules, capsule_distances, load_human_file,
                             load_robot, robot_human_distance, segment_closest_points)
from handover.models.distance import (_closest_parameters, _closest_parameters_scalar,
                                      capsule_distances_coal, robot_human_distance_numpy)
from handover.models.robot import DATA_DIR

SAMPLE = DATA_DIR / "sample_human_kinect_v2.json"


def _seg(p0, p1):
    return np.array([p0, p1], dtype=float)


def _dist(a, ra, b, rb):
    d, s, t = capsule_distances(a[None], np.array([ra]), b[None], np.array([rb]))
    return float(d[0, 0]), float(s[0, 0]), float(t[0, 0])


# ------------------------------------------------------------------ analytic cases
def test_crossing_segments():
    d, s, t = _dist(_seg([-1, 0, 0], [1, 0, 0]), 0.1, _seg([0, -1, 0.5], [0, 1, 0.5]), 0.2)
    assert d == pytest.approx(0.2) and s == pytest.approx(0.5) and t == pytest.approx(0.5)


def test_endpoint_to_interior():
    d, s, t = _dist(_seg([0, 0, 0], [1, 0, 0]), 0.0, _seg([2, -1, 0], [2, 1, 0]), 0.0)
    assert d == pytest.approx(1.0) and s == 1.0 and t == pytest.approx(0.5)


def test_parallel_overlapping_takes_the_middle_of_the_overlap():
    d, s, t = _dist(_seg([0, 0, 0], [1, 0, 0]), 0.05, _seg([0.5, 0.3, 0], [2.0, 0.3, 0]), 0.05)
    assert d == pytest.approx(0.2)
    assert s == pytest.approx(0.75)            # overlap x in [0.5, 1]: middle 0.75
    assert 0.5 + 1.5 * t == pytest.approx(0.75)


def test_parallel_disjoint_and_antiparallel():
    d, s, t = _dist(_seg([0, 0, 0], [1, 0, 0]), 0, _seg([3, 0.4, 0], [2, 0.4, 0]), 0)
    assert d == pytest.approx(np.hypot(1.0, 0.4)) and s == 1.0 and t == 1.0
    d, _, _ = _dist(_seg([0, 0, 0], [1, 0, 0]), 0, _seg([1, 0.2, 0], [0, 0.2, 0]), 0)
    assert d == pytest.approx(0.2)


def test_point_capsules():
    d, s, t = _dist(_seg([0, 0, 1], [0, 0, 1]), 0.1, _seg([-1, 0, 0], [1, 0, 0]), 0.1)
    assert d == pytest.approx(0.8) and s == 0.0 and t == pytest.approx(0.5)
    d, _, _ = _dist(_seg([0, 0, 1], [0, 0, 1]), 0.1, _seg([0, 3, 1], [0, 3, 1]), 0.2)
    assert d == pytest.approx(2.7)
    d, s, t = _dist(_seg([-1, 0, 0], [1, 0, 0]), 0.0, _seg([5, 0, 0], [5, 0, 0]), 0.0)
    assert d == pytest.approx(4.0) and s == 1.0 and t == 0.0


def test_penetration_is_negative():
    d, _, _ = _dist(_seg([0, 0, 0], [1, 0, 0]), 0.2, _seg([0.5, 0.1, -1], [0.5, 0.1, 1]), 0.2)
    assert d == pytest.approx(-0.3)


def test_scalar_and_vectorised_parameters_agree_including_degenerate_cases():
    rng = np.random.default_rng(4)
    segs = rng.normal(size=(400, 4, 3))
    segs[::7, 1] = segs[::7, 0]                                   # point capsules on p
    segs[::11, 3] = segs[::11, 2]                                 # ... and on q
    segs[::5, 3] = segs[::5, 2] + 0.7 * (segs[::5, 1] - segs[::5, 0])   # parallel
    p0, p1, q0, q1 = segs[:, 0], segs[:, 1], segs[:, 2], segs[:, 3]
    s_vec, t_vec = segment_closest_points(p0, p1, q0, q1)
    u, v, w = p1 - p0, q1 - q0, p0 - q0
    for n in range(len(segs)):
        s, t = _closest_parameters_scalar(u[n] @ u[n], u[n] @ v[n], v[n] @ v[n], u[n] @ w[n], v[n] @ w[n])
        assert s == pytest.approx(s_vec[n], abs=1e-12) and t == pytest.approx(t_vec[n], abs=1e-12)
    s_direct, t_direct = _closest_parameters(*(np.sum(x * y, -1) for x, y in
                                               ((u, u), (u, v), (v, v), (u, w), (v, w))))
    assert np.allclose(s_direct, s_vec) and np.allclose(t_direct, t_vec)


# ------------------------------------------------------------------ brute force
def _surface_points(seg, r, spacing=0.004, n_dir=1500):
    """Points exactly on the capsule surface: a cylinder (rings around axis samples) and
    two hemispherical caps (Fibonacci directions facing away from the axis)."""
    axis = seg[1] - seg[0]
    length = np.linalg.norm(axis)
    z = axis / length
    x = np.cross(z, [1.0, 0, 0] if abs(z[0]) < 0.9 else [0, 1.0, 0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    n_ring = int(2 * np.pi * r / spacing) + 1
    ang = np.linspace(0, 2 * np.pi, n_ring, endpoint=False)
    ring = r * (np.cos(ang)[:, None] * x + np.sin(ang)[:, None] * y)
    along = seg[0] + np.linspace(0, 1, int(length / spacing) + 2)[:, None] * axis
    cylinder = (along[:, None, :] + ring[None]).reshape(-1, 3)
    i = np.arange(n_dir) + 0.5
    phi = np.arccos(1 - 2 * i / n_dir)
    theta = np.pi * (1 + 5 ** 0.5) * i
    dirs = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)
    cap0 = seg[0] + r * dirs[dirs @ z <= 0]
    cap1 = seg[1] + r * dirs[dirs @ z >= 0]
    return np.concatenate([cylinder, cap0, cap1])


def test_distance_matches_brute_force_sampling_of_the_surfaces():
    rng = np.random.default_rng(8)
    for _ in range(12):
        a = _seg(rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.2, 0.2, 3))
        b = _seg(rng.uniform(-0.2, 0.2, 3) + [0.5, 0, 0], rng.uniform(-0.2, 0.2, 3) + [0.5, 0, 0])
        if rng.random() < 0.3:
            b[1] = b[0] + 0.8 * (a[1] - a[0])                     # parallel pairs too
        ra, rb = rng.uniform(0.02, 0.15, 2)
        d, _, _ = _dist(a, ra, b, rb)
        if d <= 0.01:
            continue
        pa, pb = _surface_points(a, ra), _surface_points(b, rb)
        brute = cKDTree(pa).query(pb)[0].min()
        assert brute >= d - 1e-9                  # no sampled surface pair is closer
        assert brute - d < 0.002                  # and the sampling gets within 2 mm


# ------------------------------------------------------------------ robot x human
@pytest.fixture(scope="module")
def human():
    return load_human_file(SAMPLE)


@pytest.mark.parametrize("robot_id", ROBOT_IDS)
def test_coal_query_equals_numpy_and_per_pair_coal(robot_id, human):
    robot = load_robot(robot_id)
    data = robot.make_data()
    rng = np.random.default_rng(9)
    for n in range(60):
        data.update(robot.random_q(rng))
        person = human.translated(rng.uniform(-0.4, 0.2, 3))      # re-synced every query
        res = robot_human_distance(data, person, k=4, all_pairs=True)
        ref = robot_human_distance_numpy(data, person, k=4)
        assert res.distances.shape == (len(robot.capsules), len(person))
        assert np.allclose(res.distances, ref.distances, atol=1e-9)
        assert [(p.robot_capsule, p.human_capsule) for p in res.pairs] == \
            [(p.robot_capsule, p.human_capsule) for p in ref.pairs]
        assert res.min_distance == pytest.approx(ref.min_distance, abs=1e-12)
        if n % 10 == 0:
            d_coal, pa, pb = capsule_distances_coal(data.capsule_segments, data.capsule_radii,
                                                    person.segments, person.radii)
            assert np.allclose(d_coal, ref.distances, atol=1e-7)


def test_k_closest_pairs_are_sorted_and_consistent(human):
    robot = load_robot(ROBOT_IDS[0])
    data = robot.make_data()
    data.update(np.zeros(6))
    res = robot_human_distance(data, human, k=5, all_pairs=True)
    dists = [p.distance for p in res.pairs]
    assert dists == sorted(dists) and len(dists) == 5
    assert res.min_distance == dists[0] == pytest.approx(res.distances.min())
    assert np.sort(res.distances.ravel())[:5] == pytest.approx(dists)
    one = robot_human_distance(data, human)
    assert one.distances is None and one.closest.distance == pytest.approx(dists[0])
    # the passes that found pairs 2..k leave every pair active for the next query
    again = robot_human_distance(data, human, k=5)
    assert [p.distance for p in again.pairs] == pytest.approx(dists)
    many = robot_human_distance(data, human, k=10_000)
    assert len(many.pairs) == len(robot.capsules) * len(human)
    for p in res.pairs:
        assert np.linalg.norm(p.normal) == pytest.approx(1.0)
        assert p.axis_distance - data.capsule_radii[p.robot_capsule] - human.radii[p.human_capsule] == \
            pytest.approx(p.distance)
        assert np.allclose(p.normal, (p.p_robot - p.p_human) / p.axis_distance)


@pytest.mark.parametrize("robot_id", ROBOT_IDS)
def test_gradient_matches_finite_differences_of_the_pair_distance(robot_id, human):
    """d/dq of the closest pair's distance = n^T J(p_robot) (Danskin), checked by central
    differences of the same pair's distance, away from pair switches."""
    robot = load_robot(robot_id)
    data = robot.make_data()
    rng = np.random.default_rng(12)
    h = 1e-6
    checked = 0
    while checked < 15:
        q = robot.random_q(rng)
        data.update(q)
        res = robot_human_distance(data, human, k=2)
        if res.pairs[1].distance - res.pairs[0].distance < 1e-3:
            continue                                       # near a switch: not differentiable
        i, j = res.closest.robot_capsule, res.closest.human_capsule
        fd = np.zeros(robot.nq)
        for n in range(robot.nq):
            dq = np.zeros(robot.nq)
            dq[n] = h
            vals = []
            for sign in (1, -1):
                data.update(q + sign * dq)
                d, _, _ = capsule_distances(data.capsule_segments[i:i + 1], data.capsule_radii[i:i + 1],
                                            human.segments[j:j + 1], human.radii[j:j + 1])
                vals.append(d[0, 0])
            fd[n] = (vals[0] - vals[1]) / (2 * h)
        assert np.allclose(res.closest.gradient, fd, atol=1e-6), (q, res.closest.gradient, fd)
        checked += 1


def test_touching_axes_still_give_a_unit_normal():
    robot = load_robot(ROBOT_IDS[0])
    data = robot.make_data()
    data.update(np.zeros(6))
    tool = data.capsule_segments[robot.tool_capsule_index]
    mid = tool.mean(axis=0)
    # A human segment crossing the tool axis at its middle: rho = 0.
    person = HumanCapsules(("hand_right",), np.array([[mid + [0, -0.1, 0], mid + [0, 0.1, 0]]]), np.array([0.04]))
    res = robot_human_distance(data, person)
    p = res.closest
    assert p.axis_distance == pytest.approx(0.0, abs=1e-12)
    assert p.distance == pytest.approx(-0.04 - data.capsule_radii[p.robot_capsule])
    assert np.linalg.norm(p.normal) == pytest.approx(1.0) and np.isfinite(p.gradient).all()
    # Identical point capsules: still a finite unit normal.
    same = HumanCapsules(("head",), np.array([[mid, mid]]), np.array([0.1]))
    tool_only = robot_human_distance(data, same)
    assert np.linalg.norm(tool_only.closest.normal) == pytest.approx(1.0)


def test_changing_human_size_resyncs_the_scene(human):
    robot = load_robot(ROBOT_IDS[1])
    data = robot.make_data()
    data.update(np.zeros(7))
    for n in (12, 3, 11, 1):
        person = human.subset(list(PART_NAMES[:n]))
        assert robot_human_distance(data, person).min_distance == \
            pytest.approx(robot_human_distance_numpy(data, person).min_distance, abs=1e-12)
    empty = human.subset([])
    assert robot_human_distance(data, empty).min_distance == float("inf")


class _View:
    """Only segments and radii, as the control pipeline passes its predicted human."""

    def __init__(self, segments, radii):
        self.segments, self.radii = segments, radii


def test_any_view_with_segments_and_radii_works_and_in_place_changes_are_seen(human):
    robot = load_robot(ROBOT_IDS[0])
    data = robot.make_data()
    data.update(np.zeros(6))
    segments, radii = human.segments.copy(), human.radii.copy()
    rng = np.random.default_rng(13)
    for _ in range(20):
        segments += rng.uniform(-0.05, 0.05, 3)                  # the same arrays, moved in place
        radii[:] = human.radii + rng.uniform(0, 0.05)
        res = robot_human_distance(data, _View(segments, radii), k=3)
        ref = robot_human_distance_numpy(data, HumanCapsules(human.names, segments, radii), k=3)
        assert res.distances is None
        assert [p.distance for p in res.pairs] == pytest.approx([p.distance for p in ref.pairs], abs=1e-12)


def test_coal_placements_are_rotations_with_z_along_the_axis():
    from handover.models.distance import _axis_frames
    rng = np.random.default_rng(14)
    segs = rng.normal(size=(60, 2, 3))
    segs[3, 1] = segs[3, 0]                                   # a point
    segs[5, 1] = segs[5, 0] + [0, 0, -1]                      # straight down
    lengths, rot, centres = _axis_frames(segs)
    assert lengths[3] == 0.0 and np.allclose(centres, segs.mean(axis=1))
    for m in range(len(segs)):
        assert np.allclose(rot[m].T @ rot[m], np.eye(3)) and np.linalg.det(rot[m]) == pytest.approx(1.0)
        if lengths[m] > 0:
            axis = (segs[m, 1] - segs[m, 0]) / lengths[m]
            assert abs(rot[m][:, 2] @ axis) == pytest.approx(1.0)


def test_the_plain_float_witness_equals_the_array_formulas(human):
    robot = load_robot(ROBOT_IDS[1])
    data = robot.make_data()
    rng = np.random.default_rng(15)
    for _ in range(20):
        data.update(robot.random_q(rng))
        for p in robot_human_distance(data, human, k=3).pairs:
            seg, hs = data.capsule_segments[p.robot_capsule], human.segments[p.human_capsule]
            s, t = segment_closest_points(seg[0], seg[1], hs[0], hs[1])
            assert np.allclose(p.p_robot, seg[0] + s * (seg[1] - seg[0]), atol=1e-12)
            assert np.allclose(p.p_human, hs[0] + t * (hs[1] - hs[0]), atol=1e-12)
            assert np.allclose(p.gradient, data.point_gradient(p.robot_capsule, p.p_robot, p.normal), atol=1e-12)
