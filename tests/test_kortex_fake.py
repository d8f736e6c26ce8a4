"""FakeGen3: every behaviour of the model in kortex.md §3, driven by a manual clock."""

import numpy as np
import pytest

from handover.adapters.kortex.backend import (
    ArmState, KortexDisconnected, KortexEmergencyStopped, KortexInvalidParameter,
    KortexTimeout, SubErrorCode,
)
from handover.adapters.kortex.fake import FakeGen3, Gen3Params, ManualClock


@pytest.fixture
def clock():
    return ManualClock(100.0)


@pytest.fixture
def arm(clock):
    fake = FakeGen3(clock=clock, sleep=clock.sleep)
    fake.connect()
    return fake


def run(clock, arm, seconds, dt=0.005):
    for _ in range(int(round(seconds / dt))):
        clock.advance(dt)
        arm.advance()
    return arm.refresh_feedback()


def test_acceleration_is_capped_per_joint(clock, arm):
    arm.send_joint_speeds([1.0, 0, 0, 0, 1.0, 0, 0])
    fb = run(clock, arm, 0.125)      # command taken at the 25 ms tick, then 10 steps
    # big joint: 1 rad/s^2 -> 0.01 rad/s per 10 ms step; small joint: 10 rad/s^2
    assert fb.dq[0] == pytest.approx(0.10, abs=1e-9)
    assert fb.dq[4] == pytest.approx(1.0, abs=1e-9)
    # speed changes only in whole 10 ms steps of at most a_max * 10 ms
    before = arm.dq.copy()
    clock.advance(0.010)
    arm.advance()
    assert arm.dq[0] - before[0] == pytest.approx(0.01)


def test_velocity_is_capped_at_the_hard_limit(clock):
    params = Gen3Params(a_max=np.full(7, 100.0), v_max=np.full(7, 0.5))
    arm = FakeGen3(clock=clock, sleep=clock.sleep, params=params)
    arm.connect()
    arm.send_joint_speeds([0.5] * 7)
    fb = run(clock, arm, 0.2)
    assert np.allclose(fb.dq, 0.5)


def test_speed_over_the_hard_limit_is_an_invalid_parameter(arm):
    with pytest.raises(KortexInvalidParameter) as info:
        arm.send_joint_speeds([0, 0, 0, 0, 0, 0, 1.3])     # joint_7 limit 70 deg/s = 1.2217
    assert info.value.field == "joint_7"
    assert info.value.sub_code == SubErrorCode.INVALID_PARAM


def test_tiny_speeds_are_zeroed(clock, arm):
    arm.send_joint_speeds([0.0005] * 7)
    fb = run(clock, arm, 0.2)
    assert np.all(fb.dq == 0.0) and np.all(fb.q == 0.0)


def test_commands_are_taken_at_most_every_25_ms(clock, arm):
    # three commands inside one 25 ms handling period: only the last is applied
    for v in (0.2, 0.4, 0.6):
        arm.send_joint_speeds([0, 0, 0, 0, v, 0, 0])
        clock.advance(0.005)
    assert arm.superseded == 2
    run(clock, arm, 0.2)
    assert arm.commands_applied == 1
    assert arm.dq[4] == pytest.approx(0.6)


def test_a_command_waits_for_the_next_handling_tick(clock, arm):
    clock.advance(0.001)                 # just after a tick at t0: next one is at t0 + 25 ms
    arm.send_joint_speeds([0, 0, 0, 0, 1.0, 0, 0])
    run(clock, arm, 0.020, dt=0.001)     # t0 + 21 ms: not yet applied
    assert arm.dq[4] == 0.0 and arm.commands_applied == 0
    run(clock, arm, 0.020, dt=0.001)
    assert arm.commands_applied == 1 and arm.dq[4] > 0.0


def test_speeds_persist_until_replaced_or_stopped(clock, arm):
    arm.send_joint_speeds([0, 0, 0, 0, 0.5, 0, 0])
    fb1 = run(clock, arm, 1.0)
    fb2 = run(clock, arm, 5.0)           # nobody sends anything for 5 s
    assert fb2.dq[4] == pytest.approx(0.5)
    assert arm.q[4] == pytest.approx(fb1.q[4] + 0.5 * 5.0, abs=1e-9)
    arm.send_joint_speeds([0, 0, 0, 0, -0.5, 0, 0])
    assert run(clock, arm, 0.5).dq[4] == pytest.approx(-0.5)
    arm.stop()
    assert np.all(run(clock, arm, 0.5).dq == 0.0)


def test_stop_decelerates_within_the_acceleration_limit(clock, arm):
    arm.send_joint_speeds([0.5, 0, 0, 0, 0, 0, 0])
    run(clock, arm, 1.0)
    arm.stop()
    fb = run(clock, arm, 0.1)
    assert 0.35 < fb.dq[0] < 0.5          # 1 rad/s^2 on joint_1: 0.1 rad/s less per 0.1 s
    assert run(clock, arm, 1.0).dq[0] == 0.0


def test_long_idle_gap_matches_step_by_step_integration(clock):
    a = FakeGen3(clock=clock, sleep=clock.sleep)
    other_clock = ManualClock(100.0)
    b = FakeGen3(clock=other_clock, sleep=other_clock.sleep)
    for fake, clk in ((a, clock), (b, other_clock)):
        fake.connect()
        fake.send_joint_speeds([0.3, 0.2, -0.1, 0.4, 1.0, -0.5, 0.2])
        run(clk, fake, 2.0)
    clock.advance(30.0)                   # one jump
    a.advance()
    run(other_clock, b, 30.0, dt=0.01)    # many small steps
    assert np.allclose(a.q, b.q, atol=1e-9)
    assert np.allclose(a.dq, b.dq)


def test_bounded_joints_stop_at_their_limits(clock, arm):
    arm.send_joint_speeds([0, 1.0, 0, -1.0, 0, 1.0, 0])
    fb = run(clock, arm, 6.0)
    assert fb.q[1] == pytest.approx(2.24)
    assert fb.q[3] == pytest.approx(-2.57)
    assert fb.q[5] == pytest.approx(2.09)
    assert fb.dq[1] == 0.0 and fb.dq[3] == 0.0
    assert arm.limit_hits > 0
    # moving away from the limit is allowed
    arm.send_joint_speeds([0, -0.5, 0, 0, 0, 0, 0])
    assert run(clock, arm, 1.0).q[1] < 2.24


def test_continuous_joints_turn_without_limit_and_report_wrapped(clock, arm):
    arm.send_joint_speeds([1.0, 0, 1.0, 0, 1.0, 0, 1.0])
    fb = run(clock, arm, 10.0)
    assert arm.q[0] > 2 * np.pi            # internal angle kept unwrapped
    assert np.all(fb.q >= -np.pi) and np.all(fb.q < np.pi)
    assert fb.q[0] == pytest.approx((arm.q[0] + np.pi) % (2 * np.pi) - np.pi)
    assert arm.limit_hits == 0


def test_emergency_stop_faults_and_rejects_until_cleared(clock, arm):
    arm.send_joint_speeds([0, 0, 0, 0, 1.0, 0, 0])
    run(clock, arm, 0.5)
    arm.emergency_stop()
    fb = run(clock, arm, 0.05)
    assert fb.arm_state == ArmState.IN_FAULT and fb.in_fault
    assert np.all(fb.dq == 0.0)
    with pytest.raises(KortexEmergencyStopped) as info:
        arm.send_joint_speeds([0, 0, 0, 0, 0.1, 0, 0])
    assert info.value.sub_code == SubErrorCode.ROBOT_IN_EMERGENCY_STOP
    with pytest.raises(KortexEmergencyStopped):
        arm.send_gripper_opening(0.01)
    q_frozen = fb.q.copy()
    assert np.array_equal(run(clock, arm, 1.0).q, q_frozen)
    arm.clear_faults()
    fb = arm.refresh_feedback()
    assert fb.arm_state == ArmState.SERVOING_READY and not fb.in_fault
    arm.send_joint_speeds([0, 0, 0, 0, 0.1, 0, 0])
    assert run(clock, arm, 0.5).dq[4] == pytest.approx(0.1)


@pytest.mark.parametrize("count", [6, 8, 0])
def test_wrong_joint_count_is_an_invalid_parameter(arm, count):
    with pytest.raises(KortexInvalidParameter) as info:
        arm.send_joint_speeds([0.1] * count)
    assert info.value.sub_code == SubErrorCode.INVALID_PARAM
    assert arm.commands_received == 0


def test_non_finite_speed_is_an_invalid_parameter(arm):
    with pytest.raises(KortexInvalidParameter, match="joint_3"):
        arm.send_joint_speeds([0, 0, float("nan"), 0, 0, 0, 0])


def test_injected_latency_delays_every_call(clock, arm):
    arm.inject_latency(0.040)
    t0 = clock()
    arm.refresh_feedback()
    arm.send_joint_speeds([0.0] * 7)
    assert clock() - t0 == pytest.approx(0.080)
    arm.inject_latency(0.0)
    t1 = clock()
    arm.refresh_feedback()
    assert clock() == t1


def test_injected_timeout_waits_then_raises_without_effect(clock, arm):
    arm.inject_timeouts(1, calls=("send_joint_speeds",))
    arm.refresh_feedback()                         # other calls unaffected
    t0 = clock()
    with pytest.raises(KortexTimeout):
        arm.send_joint_speeds([0, 0, 0, 0, 0.5, 0, 0])
    assert clock() - t0 == pytest.approx(arm.call_timeout_s)
    run(clock, arm, 0.2)
    assert arm.dq[4] == 0.0 and arm.commands_received == 0
    arm.send_joint_speeds([0, 0, 0, 0, 0.5, 0, 0])    # the next one goes through
    assert run(clock, arm, 0.2).dq[4] == pytest.approx(0.5)


def test_disconnect_fails_calls_while_the_arm_keeps_moving(clock, arm):
    arm.send_joint_speeds([0, 0, 0, 0, 0.5, 0, 0])
    run(clock, arm, 0.5)
    arm.inject_disconnect()
    with pytest.raises(KortexDisconnected):
        arm.refresh_feedback()
    with pytest.raises(KortexDisconnected):
        arm.stop()
    clock.advance(1.0)
    arm.connect()
    fb = arm.refresh_feedback()
    assert fb.dq[4] == pytest.approx(0.5)          # the safety gap: speeds persisted


def test_gripper_moves_toward_its_target_at_finite_speed(clock, arm):
    assert arm.refresh_feedback().gripper_opening == pytest.approx(0.085)
    arm.send_gripper_opening(0.0)
    half = run(clock, arm, 0.5).gripper_opening
    assert half == pytest.approx(0.085 - 0.05 * 0.5, abs=0.0006)   # within one 10 ms step
    assert run(clock, arm, 2.0).gripper_opening == pytest.approx(0.0)
    with pytest.raises(KortexInvalidParameter):
        arm.send_gripper_opening(0.1)


def test_close_stops_the_arm(clock, arm):
    arm.send_joint_speeds([0, 0, 0, 0, 0.5, 0, 0])
    run(clock, arm, 0.5)
    arm.close()
    assert arm.stops == 1 and not arm.connected
    arm.connect()
    assert run(clock, arm, 0.5).dq[4] == 0.0


def test_q0_outside_the_limits_is_refused():
    with pytest.raises(ValueError, match="outside the joint limits"):
        FakeGen3([0, 3.0, 0, 0, 0, 0, 0])
