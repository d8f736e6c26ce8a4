"""The Kinova control path on the fake Gen3, in simulated time (ManualClock).

Tracking of a goal sequence with SSA active while a person approaches, limits kept by
construction, faults and failed calls turned into results, overruns counted.
"""

import numpy as np
import pytest

from handover.adapters.kortex.backend import (
    CONTINUOUS_JOINTS, GEN3_HARD_SPEED_LIMIT, KortexRobotInFault, KortexTimeout,
)
from handover.adapters.kortex.config import KortexConfig
from handover.adapters.kortex.control_path import (UNANSWERED_CYCLES_LOST, CycleResult,
                                                 KinovaControlPath, gen3_limits)
from handover.adapters.kortex.fake import FakeGen3, ManualClock
from handover.control.human_motion import HumanMotionEstimator
from handover.control.pipeline import HumanState, KinovaTick
from handover.control.safe_set import SafetyResult
from handover.control.sim import LinearApproach, reaching_human
from handover.control.ssa import SSAParams
from handover.errors import ConfigError
from handover.models import load_robot, robot_human_distance

HOME = np.radians([0, 15, 180, -130, 0, 55, 90])
PERIOD = 1 / 30


@pytest.fixture(scope="module")
def robot():
    return load_robot("kinova_gen3_7dof")


class SlowClock(ManualClock):
    """A manual clock on which every call to the arm also costs ``cost`` seconds."""

    def __init__(self, cost):
        super().__init__(0.0)
        self.cost = cost

    def __call__(self):
        self.t += self.cost
        return self.t


def make_path(robot, q0=HOME, *, clock=None, human=None, ssa=None, config=None):
    clock = clock or ManualClock()
    arm = FakeGen3(q0, clock=clock, sleep=clock.sleep)
    path = KinovaControlPath(robot, arm, clock=clock, human=human, ssa=ssa,
                             config=config or KortexConfig(backend="fake"))
    path.activate()
    return path, arm, clock


def run_cycles(path, clock, goal, n):
    """``n`` control periods toward ``goal``; the last report."""
    for _ in range(n):
        rep = path.cycle(goal)
        clock.advance(PERIOD)
    return rep


def joint_error(q, goal):
    """q - goal with continuous joints compared on the circle."""
    e = np.asarray(q) - goal
    e[CONTINUOUS_JOINTS] = (e[CONTINUOUS_JOINTS] + np.pi) % (2 * np.pi) - np.pi
    return e


class Truth:
    """The real human (not the estimate) for measuring the true distance."""

    def __init__(self, segments, radii):
        self.segments, self.radii = segments, radii

    def __len__(self):
        return len(self.radii)


def test_tracking_20_s_of_goals_with_ssa_and_an_approaching_person(robot):
    margin = 0.05
    final_segments, radii = reaching_human(hand_tip=[0.62, 0.0, 0.45], facing=[-1, 0, 0])
    person = LinearApproach(final_segments, radii, direction=[-1, 0, 0], speed=0.4,
                            distance=0.7, start_time=2.0)
    human = HumanState(len(radii), radii)
    estimator = HumanMotionEstimator(len(radii), **KinovaTick.HUMAN_ESTIMATE)
    # eta = 0.5 (spark's real-robot value): with eta = 0.1 the index is enforced only every
    # 33 ms and the arm creeps to 0.034 m in this scene (measured), see docs/kortex.md.
    path, arm, clock = make_path(robot, human=human, ssa=SSAParams(margin=margin, eta=0.5))
    goals = [np.radians(g) for g in ([0, 40, 180, -90, 0, 50, 90],      # into the person
                                     [30, 35, 180, -100, 0, 60, 90],     # across the person
                                     [-25, 45, 170, -80, 10, 40, 80],    # clear of the person
                                     [0, 15, 180, -130, 0, 55, 90])]     # home, near the hand
    truth_data = robot.make_data()
    worst = np.inf
    reached, projected = [], 0
    n_cycles = int(20.0 / PERIOD)
    for k in range(n_cycles):
        t = clock()
        goal = goals[min(k * len(goals) // n_cycles, len(goals) - 1)]
        estimator.update(t, person.segments_at(t))
        estimator.state_at(t, human.segments, human.velocity, human.acceleration)
        rep = path.cycle(goal)
        assert rep.result == CycleResult.OK, rep.error_text
        assert np.all(np.abs(rep.dq_command) <= path.limits.v_max + 1e-12)
        projected += rep.safety in (SafetyResult.PROJECTED, SafetyResult.SLACK)
        clock.advance(PERIOD)
        arm.advance()
        truth_data.update(arm.q)
        d = robot_human_distance(truth_data, Truth(person.segments_at(clock()), radii)).min_distance
        worst = min(worst, d)
        if k % (n_cycles // len(goals)) == n_cycles // len(goals) - 1:
            reached.append(bool(np.abs(joint_error(path.report.q, goal)).max() < 0.01))
    assert projected > 0, "the person never came close enough to matter"
    assert worst >= margin, f"minimum true distance {worst:.4f} m below the margin"
    assert reached[2], "the goal clear of the person was not reached"
    assert not reached[0], "the goal inside the person's reach cannot be reached safely"
    assert path.overruns == 0 and path.errors == 0


def test_limits_are_the_model_lowered_to_the_hard_and_profile_limits(robot):
    lim = gen3_limits(robot)
    assert np.all(lim.v_max <= GEN3_HARD_SPEED_LIMIT)
    assert np.all(lim.v_max <= robot.v_max)
    cfg = KortexConfig(joint_speed_limit_rad_s=[0.5] * 7, joint_accel_limit_rad_s2=[0.8] * 7)
    lim = gen3_limits(robot, cfg)
    assert np.allclose(lim.v_max, 0.5) and np.allclose(lim.a_max, 0.8)


def test_commands_stay_within_the_profile_speed_limit(robot):
    cfg = KortexConfig(backend="fake", joint_speed_limit_rad_s=[0.3] * 7)
    path, arm, clock = make_path(robot, config=cfg)
    far = HOME + np.radians([90, 40, 90, 60, 90, 40, 90])
    peak = 0.0
    for _ in range(200):
        rep = path.cycle(far)
        assert rep.result == CycleResult.OK
        peak = max(peak, np.abs(rep.dq_command).max())
        clock.advance(PERIOD)
    assert 0.29 < peak <= 0.3 + 1e-12


def test_continuous_joints_are_unwrapped_across_the_180_degree_seam(robot):
    path, arm, clock = make_path(robot)        # joint_3 starts at 180 deg, reported -180
    goal = HOME + np.radians([0, 0, 30, 0, 0, 0, 0])
    run_cycles(path, clock, goal, 150)
    q3 = path.report.q[2]
    assert np.degrees(q3) == pytest.approx(-150.0, abs=1.0)     # 210 deg on the same branch
    assert np.abs(path.report.dq_command).max() < 0.05


def test_a_faulted_arm_gets_no_commands_and_tracking_resumes_after_clearing(robot):
    path, arm, clock = make_path(robot)
    goal = HOME + np.radians([20, 0, 0, 0, 0, 0, 0])
    run_cycles(path, clock, goal, 10)
    arm.emergency_stop()
    sent = arm.commands_received
    rep = path.cycle(goal)
    assert rep.result == CycleResult.FAULT and "IN_FAULT" in rep.error_text
    assert arm.commands_received == sent
    arm.clear_faults()
    rep = run_cycles(path, clock, goal, 120)
    assert rep.result == CycleResult.OK
    assert path.report.q[0] == pytest.approx(goal[0], abs=0.02)


def test_activation_refuses_an_arm_in_fault(robot):
    clock = ManualClock()
    arm = FakeGen3(HOME, clock=clock, sleep=clock.sleep)
    arm.connect()
    arm.emergency_stop()
    path = KinovaControlPath(robot, arm, clock=clock)
    with pytest.raises(KortexRobotInFault, match="clear the faults"):
        path.activate()


def test_a_failed_command_stops_the_arm_and_is_reported(robot):
    path, arm, clock = make_path(robot)
    goal = HOME + np.radians([30, 0, 0, 0, 0, 0, 0])
    run_cycles(path, clock, goal, 30)
    stops = arm.stops
    arm.inject_timeouts(1, calls=("send_joint_speeds",))
    rep = path.cycle(goal)
    assert rep.result == CycleResult.ERROR and "KortexTimeout" in rep.error_text
    assert arm.stops == stops + 1 and path.errors == 1
    clock.advance(PERIOD)
    assert path.cycle(goal).result == CycleResult.OK


def test_an_arm_that_answers_nothing_for_two_cycles_is_a_lost_link(robot):
    path, arm, clock = make_path(robot)
    goal = HOME + np.radians([30, 0, 0, 0, 0, 0, 0])
    run_cycles(path, clock, goal, 15)
    arm.inject_timeouts(10_000)                  # a pulled cable: nothing is answered
    rep = path.cycle(goal)
    assert rep.result == CycleResult.ERROR and "stop failed too" in rep.error_text
    clock.advance(PERIOD)
    rep = path.cycle(goal)
    assert rep.result == CycleResult.LINK_LOST and not path.link_up
    assert rep.error_text.startswith(
        f"no answer from the arm in {UNANSWERED_CYCLES_LOST} cycles in a row"), rep.error_text
    calls = len(arm.calls)
    assert path.cycle(goal).result == CycleResult.LINK_LOST and len(arm.calls) == calls


def test_a_timeout_whose_stop_gets_through_is_an_error_not_a_lost_link(robot):
    path, arm, clock = make_path(robot)
    run_cycles(path, clock, HOME, 5)
    for _ in range(3):                           # the feedback times out, the Stop answers
        arm.inject_timeouts(1, calls=("refresh_feedback",))
        assert path.cycle(HOME).result == CycleResult.ERROR
        clock.advance(PERIOD)
    assert path.link_up and path.cycle(HOME).result == CycleResult.OK


def test_a_timeout_whose_stop_finds_the_connection_closed_is_a_lost_link(robot):
    path, arm, clock = make_path(robot)
    run_cycles(path, clock, HOME, 5)
    arm.inject_timeouts(1, calls=("refresh_feedback",))
    arm.inject_disconnect()
    rep = path.cycle(HOME)
    assert rep.result == CycleResult.LINK_LOST and not path.link_up, rep.error_text
    assert "KortexTimeout" in rep.error_text and "stop failed too" in rep.error_text


def test_a_lost_link_calls_nothing_more_until_a_new_link_which_stops_the_arm(robot):
    path, arm, clock = make_path(robot)
    goal = HOME + np.radians([30, 0, 0, 0, 0, 0, 0])
    run_cycles(path, clock, goal, 15)
    arm.inject_disconnect()
    rep = path.cycle(goal)
    assert rep.result == CycleResult.LINK_LOST and "KortexDisconnected" in rep.error_text
    calls = len(arm.calls)
    for _ in range(30):
        assert path.cycle(goal).result == CycleResult.LINK_LOST
        clock.advance(PERIOD)
    assert len(arm.calls) == calls               # not one call through the dead link
    arm.advance()
    assert abs(arm.dq[0]) > 0.05                 # meanwhile the arm ran its last speeds
    stops = arm.stops
    feedback = path.open_new_link()
    assert arm.stops == stops + 1 and not path.link_up    # the cycle's until adopted
    path.adopt_link(feedback)
    assert path.link_up
    rep = run_cycles(path, clock, goal, 150)
    assert rep.result == CycleResult.OK
    assert np.abs(joint_error(rep.q, goal)).max() < 0.02


def test_a_reconnect_that_cannot_reach_the_arm_leaves_the_link_lost(robot):
    path, arm, clock = make_path(robot)
    arm.inject_disconnect()
    assert path.cycle(HOME).result == CycleResult.LINK_LOST
    arm.inject_timeouts(1, calls=("connect",))
    with pytest.raises(KortexTimeout):
        path.open_new_link()
    assert not path.link_up and path.cycle(HOME).result == CycleResult.LINK_LOST
    path.deactivate()                            # only closes: no Stop can get through
    assert not arm.connected and arm.calls[-1] == "connect"


def test_a_slow_round_trip_is_an_overrun(robot):
    clock = SlowClock(cost=0.0)
    path, arm, _ = make_path(robot, clock=clock)
    goal = HOME
    assert path.cycle(goal).result == CycleResult.OK
    arm.inject_latency(0.020)                 # two RPCs of 20 ms each: 40 ms > 33 ms
    rep = path.cycle(goal)
    assert rep.result == CycleResult.OVERRUN and rep.overrun
    assert rep.feedback_s == pytest.approx(0.020) and rep.command_s == pytest.approx(0.020)
    assert rep.cycle_s == pytest.approx(0.040)
    assert path.overruns == 1


def test_deactivate_stops_and_closes(robot):
    path, arm, clock = make_path(robot)
    path.cycle(HOME + 0.3)
    path.deactivate()
    assert not arm.connected and arm.stops >= 1


def test_a_goal_speed_scale_caps_the_nominal_speed(robot):
    path, arm, clock = make_path(robot)
    far = HOME + np.radians([60, 0, 0, 0, 0, 0, 0])
    v_max = path.limits.v_max[0]
    peak = 0.0
    for _ in range(200):
        rep = path.cycle(far, speed_scale=0.25)
        peak = max(peak, abs(rep.dq_command[0]))
        clock.advance(PERIOD)
    assert 0.2 * v_max < peak <= 0.25 * v_max + 1e-12
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ConfigError):
            path.tick.pd.speed_scale = bad


def test_update_without_a_goal_brings_the_arm_to_rest_where_it_is(robot):
    path, arm, clock = make_path(robot)
    goal = HOME + np.radians([40, 0, 0, 0, 40, 0, 0])
    run_cycles(path, clock, goal, 30)
    assert np.abs(path.report.dq_command).max() > 0.1
    for _ in range(60):
        assert path.read() == CycleResult.OK
        path.update(None)
        assert path.write() == CycleResult.OK
        clock.advance(PERIOD)
    assert np.abs(path.report.dq_command).max() < 1e-3
    assert np.abs(joint_error(path.report.q, goal)).max() > 0.1   # stopped short of it


def test_after_a_failed_read_nothing_is_computed_or_sent(robot):
    path, arm, clock = make_path(robot)
    arm.inject_timeouts(1, calls=("refresh_feedback",))
    sent = arm.commands_received
    assert path.read() == CycleResult.ERROR
    path.update(HOME + 0.2)
    assert path.write() == CycleResult.ERROR
    assert arm.commands_received == sent


def test_the_human_can_be_replaced_when_its_capsule_count_changes(robot):
    path, arm, clock = make_path(robot)
    assert path.cycle(HOME).min_distance == np.inf            # nobody there
    segments, radii = reaching_human(hand_tip=[1.0, 0.0, 0.45], facing=[-1, 0, 0])
    person = HumanState(len(radii), radii)
    person.segments[:] = segments
    path.human = person
    d = path.cycle(HOME).min_distance
    assert 0.0 < d < 0.5
