"""The handover state machine: every path through a cycle, cancel and abort anywhere."""

from __future__ import annotations

import numpy as np
import pytest

from handover.task.handover_fsm import (
    Band, FollowHand, Gripper, HandoverConfig, HandoverStateMachine, MoveToJoints, Observation,
    Phase, StopRobot, band_of,
)

HOME = (0.0, 0.0, 0.0, 0.0, -1.0, 0.0)
DRILL = (0.5, 0.3, -0.2, 0.0, -1.2, 0.0)
PEN = (-0.5, 0.3, -0.2, 0.0, -1.2, 0.0)
HAND = np.array([0.6, -0.2, 0.3])
TOOL = HAND + 0.06          # where the robot presents the tool, 0.1 m from the open hand


def machine(**kw) -> HandoverStateMachine:
    return HandoverStateMachine(HandoverConfig(home=HOME, objects={"drill": DRILL, "pen": PEN},
                                               default_object="drill", **kw))


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def obs(self, dt: float = 0.1, **kw) -> Observation:
        self.t += dt
        kw.setdefault("hand", HAND)
        return Observation(t=self.t, **kw)


def run_until(m, clock, phase, max_steps=200, **kw):
    actions = []
    for _ in range(max_steps):
        actions += m.step(clock.obs(**kw))
        if m.phase is phase:
            return actions
    raise AssertionError(f"never reached {phase}, stuck in {m.phase}")


def test_palm_raised_and_held_starts_a_handover_but_a_glimpse_does_not():
    m, c = machine(), Clock()
    m.step(c.obs(palm_raised=True))
    m.step(c.obs(palm_raised=False))
    m.step(c.obs(palm_raised=True))
    assert m.phase is Phase.IDLE
    actions = run_until(m, c, Phase.REACH_OBJECT, palm_raised=True)
    assert MoveToJoints(DRILL, "reach 'drill'") in actions
    assert any(isinstance(a, Gripper) and not a.close for a in actions)


def test_full_cycle_grab_deliver_take_hand_back_return_home():
    m, c = machine(), Clock()
    m.request("pen")
    assert m.step(c.obs())[-1] == MoveToJoints(PEN, "reach 'pen'")
    run_until(m, c, Phase.GRASP, robot_settled=True)
    actions = run_until(m, c, Phase.DELIVER, robot_settled=True)
    assert any(isinstance(a, FollowHand) for a in actions) and m.holding
    run_until(m, c, Phase.WAIT_TAKE, robot_settled=True)
    m.step(c.obs(robot_settled=True, tool_point=TOOL))     # the tool is presented
    # the hand closes on the tool and stays: a take
    actions = run_until(m, c, Phase.RELEASE, robot_settled=True, tool_point=TOOL, hand=TOOL - 0.01)
    assert Gripper(False, "release to the hand") in actions
    actions = run_until(m, c, Phase.RETREAT, robot_settled=True)
    assert not m.holding and MoveToJoints(HOME, "retreat home", contact=True) in actions
    run_until(m, c, Phase.WAIT_RETURN, robot_settled=True)
    # the person brings the tool in, uses it, then offers it back
    m.step(c.obs(palm_raised=False, robot_settled=True))
    actions = run_until(m, c, Phase.RECEIVE, palm_raised=True, robot_settled=True)
    assert any(isinstance(a, FollowHand) for a in actions)
    run_until(m, c, Phase.GRASP_BACK, robot_settled=True)
    actions = run_until(m, c, Phase.RETURN_TOOL, robot_settled=True)
    assert MoveToJoints(PEN, "return 'pen' to its place", contact=True) in actions
    run_until(m, c, Phase.PLACE, robot_settled=True)
    run_until(m, c, Phase.HOME, robot_settled=True)
    run_until(m, c, Phase.IDLE, robot_settled=True)
    assert m.completed_cycles == 1 and not m.holding and m.object_name is None
    visited = [tr.target for tr in m.history]
    assert visited == [Phase.REACH_OBJECT, Phase.GRASP, Phase.DELIVER, Phase.WAIT_TAKE,
                       Phase.RELEASE, Phase.RETREAT, Phase.WAIT_RETURN, Phase.RECEIVE,
                       Phase.GRASP_BACK, Phase.RETURN_TOOL, Phase.PLACE, Phase.HOME, Phase.IDLE]
    assert {band_of(p) for p in visited} == set(Band)


def test_robot_moving_keeps_each_phase():
    m, c = machine(), Clock()
    m.request()
    for _ in range(50):
        m.step(c.obs(robot_settled=False))
    assert m.phase is Phase.REACH_OBJECT


def test_a_take_while_the_arm_still_follows_the_hand_counts():
    m, c = machine(), Clock()
    m.request()
    run_until(m, c, Phase.DELIVER, robot_settled=True)
    m.step(c.obs(robot_settled=False, tool_point=TOOL))
    run_until(m, c, Phase.RELEASE, robot_settled=False, tool_point=TOOL, hand=TOOL)


def test_hand_moving_away_during_wait_take_resumes_delivery():
    m, c = machine(), Clock()
    m.request()
    run_until(m, c, Phase.WAIT_TAKE, robot_settled=True)
    m.step(c.obs(robot_settled=False))
    assert m.phase is Phase.DELIVER


def test_nobody_takes_the_tool_it_goes_back_to_its_place():
    m, c = machine(take_timeout_s=2.0), Clock()
    m.request()
    run_until(m, c, Phase.WAIT_TAKE, robot_settled=True)
    actions = run_until(m, c, Phase.RETURN_TOOL, robot_settled=True, tool_point=HAND + 0.5)
    assert MoveToJoints(DRILL, "return 'drill' to its place", contact=True) in actions
    run_until(m, c, Phase.IDLE, robot_settled=True)
    assert m.completed_cycles == 0 and m.history[-1].reason == "home: nobody took the tool"


def test_cancel_while_holding_returns_the_tool_first():
    m, c = machine(), Clock()
    m.request()
    run_until(m, c, Phase.DELIVER, robot_settled=True)
    m.cancel()
    actions = m.step(c.obs())
    assert m.phase is Phase.RETURN_TOOL
    assert actions == [MoveToJoints(DRILL, "return 'drill' to its place")]
    run_until(m, c, Phase.IDLE, robot_settled=True)
    assert m.completed_cycles == 0 and m.history[-1].reason == "home: cancelled"


def test_a_machine_started_with_the_tool_in_the_gripper_puts_it_back_first():
    m, c = machine(), Clock()
    actions = m.recover(c.t, holding=True)
    assert m.phase is Phase.RETURN_TOOL and m.holding and m.busy
    assert actions == [MoveToJoints(DRILL, "return 'drill' to its place", contact=True)]
    with pytest.raises(RuntimeError, match="already running"):
        m.request()
    actions = run_until(m, c, Phase.PLACE, robot_settled=True)
    assert Gripper(False, "put the tool down") in actions      # opened only at its place
    run_until(m, c, Phase.IDLE, robot_settled=True)
    assert m.completed_cycles == 0 and not m.holding
    assert m.history[-1].reason == "home: recovered after a planner restart"
    m.request()                                   # and the next cycle runs as ever
    assert m.step(c.obs())[-1] == MoveToJoints(DRILL, "reach 'drill'")


def test_a_machine_started_with_an_open_gripper_stays_idle_where_the_arm_is():
    m, c = machine(), Clock()
    assert m.recover(c.t, holding=False) == [] and m.phase is Phase.IDLE
    assert not m.history and not m.holding


def test_cancel_before_grasping_goes_home():
    m, c = machine(), Clock()
    m.request()
    m.step(c.obs())
    m.cancel()
    actions = m.step(c.obs())
    assert m.phase is Phase.HOME and MoveToJoints(HOME, "home") in actions
    run_until(m, c, Phase.IDLE, robot_settled=True)
    assert m.completed_cycles == 0


def test_abort_stops_in_place_until_reset():
    m, c = machine(), Clock()
    m.request()
    run_until(m, c, Phase.DELIVER, robot_settled=True)
    m.abort()
    assert m.step(c.obs()) == [StopRobot("abort requested")]
    for _ in range(20):
        assert m.step(c.obs(robot_settled=True, palm_raised=True)) == []
    assert m.phase is Phase.ABORTED
    m.reset()
    actions = m.step(c.obs())
    assert m.phase is Phase.RETURN_TOOL and isinstance(actions[0], MoveToJoints)


def test_bad_requests_are_refused_with_reasons():
    m, c = machine(), Clock()
    with pytest.raises(ValueError, match="unknown object 'hammer'; known: drill, pen"):
        m.request("hammer")
    m.request()
    m.step(c.obs())
    with pytest.raises(RuntimeError, match="already running"):
        m.request()
    with pytest.raises(ValueError, match="default_object 'saw'"):
        HandoverConfig(home=HOME, objects={"drill": DRILL}, default_object="saw")


def test_the_robots_own_approach_is_not_a_take():
    m, c = machine(take_timeout_s=4.0), Clock()
    m.request()
    run_until(m, c, Phase.WAIT_TAKE, robot_settled=True)
    # the tool arrives right at the open hand, and the hand does not move: no take
    for k in range(25):    # the tool comes to rest 5 cm from the hand, inside the take radius
        m.step(c.obs(robot_settled=True, tool_point=HAND + max(0.03, 0.08 - 0.005 * k)))
    assert m.phase is Phase.WAIT_TAKE
    # the hand closes in on it: now it is taken
    run_until(m, c, Phase.RELEASE, robot_settled=True, tool_point=HAND + 0.03, hand=HAND + 0.025)


def test_a_hand_reaching_out_to_a_tool_still_on_its_way_is_not_a_take():
    """The arm brings the tool while the person holds a hand out toward it: they meet,
    but the hand did not close in on the tool after it came to rest. Releasing then
    would drop the tool."""
    m, c = machine(take_timeout_s=3.0), Clock()
    m.request()
    run_until(m, c, Phase.DELIVER, robot_settled=True)
    rest = HAND + [0.0, 0.03, 0.0]
    for k in range(20):       # the hand comes 0.2 m toward it by k=10, the tool rests at k=12
        hand = HAND - [0.0, 0.02 * (10 - min(k, 10)), 0.0]
        tool = rest + [0.0, 0.02 * (12 - min(k, 12)), 0.0]
        m.step(c.obs(robot_settled=k >= 14, tool_point=tool, hand=hand))
    assert m.phase in (Phase.DELIVER, Phase.WAIT_TAKE)
    # now the hand closes on the resting tool: that is the take
    run_until(m, c, Phase.RELEASE, robot_settled=True, tool_point=rest, hand=rest - 0.003)


def test_a_tool_that_moves_during_the_hold_is_not_taken_yet():
    m, c = machine(), Clock()
    m.request()
    run_until(m, c, Phase.WAIT_TAKE, robot_settled=True)
    m.step(c.obs(robot_settled=True, tool_point=TOOL))
    m.step(c.obs(robot_settled=True, tool_point=TOOL, hand=TOOL - 0.01))
    for k in range(10):        # the hand is at the tool, but the tool keeps moving off
        m.step(c.obs(robot_settled=True, tool_point=TOOL + 0.02 * (k + 1), hand=TOOL - 0.01))
    assert m.phase is Phase.WAIT_TAKE


def _presented_then_nudged(m, nudge_mm):
    """WAIT_TAKE at 30 Hz, as measured in a soak run that ended 'nobody took the tool':
    the tool rests, the hand closes on it from 0.10 m, and while the hand holds it the
    safety filter nudges the resting arm (a constraint active for a few ticks, then the
    tracking pulls it back): the tool swings ``nudge_mm`` off and back to 2 mm from where
    it rested. The hand stays 1.0 s at the tool, as the simulated person's does."""
    c = Clock()
    run_until(m, c, Phase.WAIT_TAKE, robot_settled=True)
    direction = np.array([0.0, 0.6, 0.8])
    off = np.array([1.0, 0.0, 0.0])
    dt = 1.0 / 30
    for _ in range(30):                                   # presented, the hand 0.10 m off
        m.step(c.obs(dt, robot_settled=True, tool_point=TOOL, hand=TOOL + 0.10 * direction))
    for k in range(1, 7):                                 # the hand closes on the tool
        m.step(c.obs(dt, robot_settled=True, tool_point=TOOL,
                     hand=TOOL + (0.10 - 0.015 * k) * direction))
    swing = [0.003, 0.006, 0.009, 0.0105, 0.012, 0.011, 0.008, 0.005, 0.003, 0.002]
    held = []
    for k in range(30):                                   # held 1.0 s, the arm nudged
        x = swing[k] * nudge_mm / 12.0 if k < len(swing) else 0.002
        held += m.step(c.obs(dt, robot_settled=True, tool_point=TOOL + x * off,
                             hand=TOOL + 0.01 * direction))
        if m.phase is not Phase.WAIT_TAKE:
            break
    return held


def test_a_take_survives_the_filter_nudging_the_tool_while_the_hand_holds_it():
    """The nudge used to restart the tool's rest and with it the hand's record, with the
    hand already at the tool: no approach was left to see, the take never fired, and the
    robot took the tool back 20 s later from a person holding it."""
    m = machine()
    m.request()
    held = _presented_then_nudged(m, 12)
    assert Gripper(False, "release to the hand") in held and m.phase is Phase.RELEASE
    m2 = machine()                                       # no nudge: the same take
    m2.request()
    assert Gripper(False, "release to the hand") in _presented_then_nudged(m2, 0)


def test_a_tool_moved_off_a_still_hand_is_not_taken_until_the_hand_closes_in_again():
    m, c = machine(take_timeout_s=5.0), Clock()
    m.request()
    run_until(m, c, Phase.WAIT_TAKE, robot_settled=True)
    dt = 1.0 / 30
    for k in range(10):                                   # presented, the hand comes close
        m.step(c.obs(dt, robot_settled=True, tool_point=TOOL, hand=TOOL + 0.1 - 0.009 * k))
    for _ in range(30):                                   # the tool moves 3 cm off and rests
        m.step(c.obs(dt, robot_settled=True, tool_point=TOOL + [0.0, 0.0, 0.03], hand=TOOL + 0.019))
        assert m.phase is Phase.WAIT_TAKE
    run_until(m, c, Phase.RELEASE, robot_settled=True, tool_point=TOOL + [0.0, 0.0, 0.03],
              hand=TOOL + [0.0, 0.0, 0.025])


def test_a_request_survives_short_dropouts_but_not_a_lowered_hand():
    m, c = machine(intention_hold_s=0.5), Clock()
    for raised in (True, None, True, None, True, True):   # None: keypoints not detected
        m.step(c.obs(palm_raised=raised))
    assert m.phase is Phase.REACH_OBJECT
    m2, c2 = machine(intention_hold_s=0.5), Clock()
    for raised in (True, True, False, True, True):
        m2.step(c2.obs(palm_raised=raised))
    assert m2.phase is Phase.IDLE


def test_a_hand_still_out_after_the_take_is_not_a_hand_back():
    m, c = machine(), Clock()
    m.request()
    run_until(m, c, Phase.WAIT_TAKE, robot_settled=True)
    m.step(c.obs(robot_settled=True, tool_point=TOOL))
    run_until(m, c, Phase.WAIT_RETURN, robot_settled=True, tool_point=TOOL, hand=TOOL,
              palm_raised=True)
    for _ in range(30):                       # the arm stays out with the tool in it
        m.step(c.obs(palm_raised=True, robot_settled=True))
    assert m.phase is Phase.WAIT_RETURN
    m.step(c.obs(palm_raised=False, robot_settled=True))
    run_until(m, c, Phase.RECEIVE, palm_raised=True, robot_settled=True)


def test_a_hand_back_offered_while_the_arm_retreats_is_received():
    m, c = machine(), Clock()
    m.request()
    run_until(m, c, Phase.WAIT_TAKE, robot_settled=True)
    m.step(c.obs(robot_settled=True, tool_point=TOOL))
    run_until(m, c, Phase.RETREAT, robot_settled=True, tool_point=TOOL, hand=TOOL)
    m.step(c.obs(palm_raised=False))                 # the tool brought in ...
    run_until(m, c, Phase.RECEIVE, palm_raised=True)  # ... and offered back before the arm is home


def test_a_hand_back_offered_just_before_the_arm_settles_home_is_received():
    """The tool brought in and offered during the retreat, the arm home before the offer
    was held long enough: the wait for the return goes on counting the same gesture (it
    used to forget the hand had been down and wait for a second gesture forever)."""
    m, c = machine(), Clock()
    m.request()
    run_until(m, c, Phase.WAIT_TAKE, robot_settled=True)
    m.step(c.obs(robot_settled=True, tool_point=TOOL))
    run_until(m, c, Phase.RETREAT, robot_settled=True, tool_point=TOOL, hand=TOOL)
    m.step(c.obs(palm_raised=False))                 # the tool brought in ...
    m.step(c.obs(palm_raised=True))                  # ... offered, and the arm is home
    m.step(c.obs(palm_raised=True, robot_settled=True))
    assert m.phase is Phase.WAIT_RETURN
    run_until(m, c, Phase.RECEIVE, max_steps=20, palm_raised=True, robot_settled=True)
