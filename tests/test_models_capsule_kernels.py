"""The compiled pair kernel against Coal: capsule-capsule distance is the segment-segment
distance minus the radii, on thousands of random and degenerate capsule pairs; the k
closest pairs of a robot and a person equal the Coal-ranked path it replaced; the kernel
is the compiled form of the Python closest-point rule."""

import numpy as np
import pytest
from control_reference import old_closest_pairs
from hypothesis import given, settings
from hypothesis import strategies as st

from handover.control.sim import reaching_human
from handover.models import HumanCapsules, capsule_distances, load_robot
from handover.models import capsule_kernels as ck
from handover.models.distance import (ClosestPairs, PairQuery, _closest_parameters_scalar,
                                      capsule_distances_coal)

ROBOTS = ("fanuc_lrmate200id7l", "kinova_gen3_7dof")
_I3, _O3 = (np.eye(3),), (np.zeros(3),)


def _all_pairs(seg_a, r_a, seg_b, r_b):
    """Every pair of A x B through the kernel, sorted by distance (capsules of A placed
    by the identity): distances and (a, b) indices, closest first."""
    k = len(seg_a) * len(seg_b)
    out = ClosestPairs(k)
    count = ck.k_closest_pairs(_I3, _O3, np.zeros(len(seg_a), dtype=np.int64), seg_a, r_a, seg_b,
                               r_b, np.zeros_like(seg_a), out.robot_capsule, out.human_capsule,
                               out.distance, out.p_robot, out.p_human, out.normal, out.s_robot,
                               out.t_human, out.axis_robot, out.axis_human,
                               np.zeros(len(seg_b), dtype=np.bool_))
    assert count == k
    return out


def _random_capsules(rng, n, degenerate: bool):
    seg = rng.uniform(-0.5, 0.5, size=(n, 2, 3))
    if degenerate:
        kind = rng.integers(0, 4, size=n)
        seg[kind == 0, 1] = seg[kind == 0, 0]                              # points (a head)
        lengths = rng.uniform(0.1, 0.6, size=(n, 1))
        seg[kind == 1, 1] = seg[kind == 1, 0] + lengths[kind == 1] * [1.0, 0.0, 0.0]   # parallel
        seg[kind == 2, 1] = seg[kind == 2, 0] - lengths[kind == 2] * [1.0, 0.0, 0.0]   # anti
    return np.ascontiguousarray(seg), rng.uniform(0.0, 0.2, size=n)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), degenerate=st.booleans())
def test_kernel_distances_equal_coal(seed, degenerate):
    """8 x 11 pairs per example (3520 pairs over the run): separated, touching and
    penetrating, skew, parallel, anti-parallel and point capsules."""
    rng = np.random.default_rng(seed)
    seg_a, r_a = _random_capsules(rng, 8, degenerate)
    seg_b, r_b = _random_capsules(rng, 11, degenerate)
    coal_d, _, _ = capsule_distances_coal(seg_a, r_a, seg_b, r_b)
    out = _all_pairs(seg_a, r_a, seg_b, r_b)
    got = out.distance
    want = coal_d[out.robot_capsule, out.human_capsule]
    assert np.allclose(got, want, rtol=0, atol=1e-9), np.abs(got - want).max()
    assert np.all(np.diff(got) >= 0)                                    # closest first
    assert np.allclose(np.sort(coal_d.ravel()), got, rtol=0, atol=1e-9)  # and every pair once


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), degenerate=st.booleans())
def test_kernel_witnesses_follow_the_numpy_rule(seed, degenerate):
    """Witness parameters and points equal ``capsule_distances`` (the vectorised rule with
    the middle of an overlap for parallel axes), the normal is the unit p_r - p_h."""
    rng = np.random.default_rng(seed)
    seg_a, r_a = _random_capsules(rng, 5, degenerate)
    seg_b, r_b = _random_capsules(rng, 6, degenerate)
    d, s, t = capsule_distances(seg_a, r_a, seg_b, r_b)
    out = _all_pairs(seg_a, r_a, seg_b, r_b)
    i, j = out.robot_capsule, out.human_capsule
    assert np.allclose(out.s_robot, s[i, j], atol=1e-12) and np.allclose(out.t_human, t[i, j], atol=1e-12)
    assert np.allclose(out.distance, d[i, j], atol=1e-12)
    p_r = seg_a[i, 0] + out.s_robot[:, None] * (seg_a[i, 1] - seg_a[i, 0])
    p_h = seg_b[j, 0] + out.t_human[:, None] * (seg_b[j, 1] - seg_b[j, 0])
    assert np.allclose(out.p_robot, p_r, atol=1e-15) and np.allclose(out.p_human, p_h, atol=1e-15)
    assert np.allclose(np.linalg.norm(out.normal, axis=1), 1.0)


def test_touching_axes_get_the_centre_normal():
    a = np.array([[[-0.5, 0.0, 0.0], [0.5, 0.0, 0.0]]])
    b = np.array([[[0.2, -0.5, 0.0], [0.2, 0.5, 0.0]]])                 # crossing axes: rho = 0
    out = _all_pairs(a, np.array([0.1]), b, np.array([0.1]))
    assert out.distance[0] == pytest.approx(-0.2)
    assert np.allclose(out.normal[0], [-1.0, 0.0, 0.0])                 # centre of b -> centre of a


def test_closest_parameters_kernel_is_the_python_rule():
    rng = np.random.default_rng(3)
    for _ in range(2000):
        args = rng.normal(size=5)
        if rng.random() < 0.3:
            args[0] = 0.0                                               # point capsules
        if rng.random() < 0.3:
            args[1] = np.sqrt(abs(args[0] * args[2]))                   # parallel
        assert ck._closest_parameters(*args) == _closest_parameters_scalar(*args)


@pytest.mark.parametrize("robot_id", ROBOTS)
@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_pair_query_equals_the_coal_ranked_pairs(robot_id, seed):
    """The k = 6 closest pairs of a random arm configuration and person: the pairs Coal
    ranked (the previous per-tick path), their distances, witnesses and normals."""
    robot = load_robot(robot_id)
    rng = np.random.default_rng(seed)
    data = robot.make_data()
    data.update(robot.random_q(rng))
    segs, radii = reaching_human(rng.uniform([-0.2, -0.6, 0.0], [0.8, 0.6, 0.8]),
                                 rng.normal(size=2).tolist() + [0.0])
    human = HumanCapsules(tuple("abcde"), segs, radii)
    new, old = ClosestPairs(6), ClosestPairs(6)
    assert PairQuery(robot, data.pin_data).run(segs, radii, new) == old_closest_pairs(data, human, old) == 6
    gaps = np.diff(old.distance)
    for i in range(6):
        # two pairs within 1e-9 of each other may rank either way (no closer pair exists)
        tie = (i > 0 and gaps[i - 1] < 1e-9) or (i < 5 and gaps[i] < 1e-9)
        assert abs(new.distance[i] - old.distance[i]) < 1e-12
        if not tie:
            assert (new.robot_capsule[i], new.human_capsule[i]) == (old.robot_capsule[i], old.human_capsule[i])
            assert np.allclose(new.p_robot[i], old.p_robot[i], atol=1e-12)
            assert np.allclose(new.p_human[i], old.p_human[i], atol=1e-12)
            assert np.allclose(new.normal[i], old.normal[i], atol=1e-12)


def test_a_pair_with_a_nan_capsule_ranks_first():
    """Bad perception cannot hide behind the ranking: its NaN pairs come first, and the
    safety filter's input check stops the robot on them."""
    robot = load_robot(ROBOTS[0])
    data = robot.make_data()
    segs, radii = reaching_human([3.0, 0.0, 0.5], (-1.0, 0.0, 0.0))
    segs[2, 0, 1] = np.nan
    out = ClosestPairs(6)
    PairQuery(robot, data.pin_data).run(segs, radii, out)
    assert out.human_capsule[0] == 2 and np.isnan(out.distance[0]) and np.isnan(out.p_human[0]).any()
