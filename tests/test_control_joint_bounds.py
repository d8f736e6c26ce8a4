"""The viable boxes: any control inside them keeps every joint inside its position,
velocity and acceleration limits forever (checked by playing random controls from the box
for many cycles, including straight at a limit)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from handover.control.integrator import integrate_accel, integrate_jerk
from handover.control.joint_bounds import AccelBox, JerkBox, JointLimits, peak_displacement

SETTINGS = settings(max_examples=25, deadline=None)
LIM = JointLimits(q_lower=[-1.0, -2.0, -0.5], q_upper=[1.0, 0.5, 0.5], v_max=[2.0, 5.0, 1.0],
                  a_max=[10.0, 13.0, 30.0], j_max=[50.0, 60.0, 300.0])


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), push=st.floats(0.0, 1.0))
def test_jerk_box_keeps_every_limit(seed, push):
    rng = np.random.default_rng(seed)
    box = JerkBox(LIM, 0.008)
    q = rng.uniform(LIM.q_lower, LIM.q_upper) * 0.5
    dq = np.zeros(3)
    ddq = np.zeros(3)
    lo, hi = np.zeros(3), np.zeros(3)
    for _ in range(400):
        box.compute(q, dq, ddq, lo, hi)
        assert (lo <= hi + 1e-12).all()
        # mostly the most aggressive control toward a limit, sometimes random
        u = np.where(rng.uniform(size=3) < push, hi, rng.uniform(lo, hi))
        integrate_jerk(q, dq, ddq, u, 0.008, q, dq, ddq)
        assert LIM.contains(q, dq, ddq, tol=1e-6), (q, dq, ddq)


@SETTINGS
@given(v0=st.floats(0.3, 1.0), a0=st.floats(-10.0, 10.0), scale=st.floats(0.05, 0.9))
def test_a_speed_limit_lowered_under_a_moving_joint_is_met_inside_the_acceleration_bound(
        v0, a0, scale):
    """A lower speed scale (speed and separation) can leave a joint faster than its new
    limit: the box then brakes it, never past a_max, down to the new limit."""
    slow = JointLimits(q_lower=[-np.inf], q_upper=[np.inf], v_max=[1.0 * scale],
                       a_max=[10.0], j_max=[50.0])
    box = JerkBox(slow, 0.008)
    q, dq, ddq = np.zeros(1), np.array([v0]), np.array([a0])
    lo, hi = np.zeros(1), np.zeros(1)
    for _ in range(200):
        box.compute(q, dq, ddq, lo, hi)
        assert lo[0] <= hi[0] + 1e-12
        integrate_jerk(q, dq, ddq, hi, 0.008, q, dq, ddq)
        assert abs(ddq[0]) <= 10.0 + 1e-9
    assert dq[0] <= scale + 1e-6


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), push=st.floats(0.0, 1.0))
def test_accel_box_keeps_every_limit(seed, push):
    rng = np.random.default_rng(seed)
    box = AccelBox(LIM, 1 / 30)
    q = rng.uniform(LIM.q_lower, LIM.q_upper) * 0.5
    dq = np.zeros(3)
    lo, hi = np.zeros(3), np.zeros(3)
    for _ in range(200):
        box.compute(q, dq, lo, hi)
        u = np.where(rng.uniform(size=3) < push, lo, rng.uniform(lo, hi))
        integrate_accel(q, dq, u, 1 / 30, q, dq)
        assert LIM.contains(q, dq, tol=1e-6), (q, dq)


def test_continuous_joints_have_no_position_side():
    lim = JointLimits(q_lower=[-np.inf], q_upper=[np.inf], v_max=[1.0], a_max=[1.0], j_max=[10.0])
    lo, hi = np.zeros(1), np.zeros(1)
    AccelBox(lim, 0.033).compute(np.array([100.0]), np.array([0.5]), lo, hi)
    assert hi[0] == 1.0 and lo[0] == -1.0


@settings(max_examples=60, deadline=None)
@given(v=st.floats(-3, 3), a=st.floats(-10, 10))
def test_peak_displacement_matches_a_fine_simulation(v, a):
    A, J, dt = 10.0, 50.0, 1e-4
    x, vel, acc, peak = 0.0, v, a, 0.0
    for _ in range(200000):
        if vel <= 0 and acc <= 0:
            break
        acc = max(-A, acc - J * dt)
        vel += acc * dt
        x += vel * dt
        peak = max(peak, x)
    assert abs(peak_displacement(v, a, A, J) - peak) < 2e-3
