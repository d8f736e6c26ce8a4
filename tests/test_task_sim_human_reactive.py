"""The simulated person reacting to a robot: taking the tool where it stopped, holding a
hand-back out until the robot has it. Tool points are fed by functions of time, by a
kinematic robot driven by the planner's real state machine and gesture rules, and (last
test) by a real Zenoh publisher of ``RobotState``."""

from pathlib import Path

import numpy as np
import pytest

from handover.models import load_robot
from handover.task import scenario as sc
from handover.task.handover_fsm import (
    FollowHand, Gripper, HandoverConfig, HandoverStateMachine, MoveToJoints, Observation,
    Phase,
)
from handover.task.lighting import GoalUnavailable, LightingParams, adapt_goal
from handover.task.planner import hand_end, hand_offered, palm_raised
from handover.task.sim_human import HAND_SPEED_MPS, SimulatedPerson
from handover.task.skeleton import SkeletonFrame, StdTracker

SCENARIOS = Path(__file__).parent / "scenarios"
FAR = np.array([0.2, 0.0, 0.7])          # the tool well away from the person


def _scenario(*actions, sensor="kinect_v2", **kw):
    return sc.Scenario(robot="fanuc_lrmate200id7l", sensor=sensor, lighting="bright",
                       objects=(sc.SceneObject(name="drill", position=(0.45, -0.35, 0.08)),),
                       timeline=tuple(actions), person=sc.Person(position=(0.95, 0.0)), **kw)


def _truth_frame(person, t) -> SkeletonFrame:
    kp, _ = person.truth(t)
    n = len(kp)
    return SkeletonFrame(person.layout, kp, np.ones(n), np.ones(n, bool), t, 0, "truth")


def _play(person, end_s):
    """Ask the person for every frame time up to ``end_s`` (in order, as a sensor does)."""
    return [f.capture_time for f in person.frames(end_s=end_s)]


REACH = sc.Reach(target=(0.6, -0.15, 0.25), duration_s=1.5)


@pytest.mark.parametrize("sensor", ["kinect_v2", "realsense_openpose"])
def test_take_waits_for_the_tool_then_closes_the_hand_on_it(sensor):
    tool_at = np.array([0.55, -0.12, 0.30])
    arrives = 4.0
    person = SimulatedPerson(_scenario(REACH, sc.Take(object="drill", duration_s=1.0),
                                       sc.Stand(duration_s=1.0), sensor=sensor),
                             tool=lambda t: FAR if t < arrives else tool_at)
    _play(person, 9.0)
    assert person.duration is not None                      # the timeline went on
    (event,) = person.events
    assert event.action == "take" and "holding 'drill'" in event.outcome
    # the hand did not move while the tool was away, however long the wait
    wrists = [person.hand_position(t) for t in np.arange(1.6, arrives, 0.1)]
    np.testing.assert_allclose(wrists, [wrists[0]] * len(wrists), atol=1e-9)
    assert person.holding_at(arrives - 0.1) is None
    # it reacted once the tool had rested (0.8 s), and got there at hand speed
    assert arrives + 0.8 < event.t < arrives + 2.0
    grasp = hand_end(_truth_frame(person, event.t + 0.2))
    np.testing.assert_allclose(grasp, tool_at, atol=0.005)  # where the planner looks
    times = np.arange(arrives, event.t, 1 / 30)
    speeds = np.linalg.norm(np.diff([person.hand_position(t) for t in times], axis=0),
                            axis=1) * 30
    assert 0.1 < speeds.max() <= HAND_SPEED_MPS * 1.05
    # held for the action's duration, then carried away with the arm down
    assert person.holding_at(event.t + 0.9) == "drill"
    np.testing.assert_allclose(hand_end(_truth_frame(person, event.t + 0.9)), tool_at, atol=0.005)
    assert person.action_at(event.t + 1.9) == "stand" and person.holding_at(event.t + 1.9) == "drill"
    assert not hand_offered(_truth_frame(person, event.t + 1.9))      # brought in


def test_the_reaction_to_the_tool_does_not_stall_the_camera(monkeypatch):
    """The person decides to take the tool inside the frame loop (``frame(t)`` resolves
    the timeline), so that decision must cost about one frame. Placing the whole body for
    every trial wrist (eleven leans, nine iterations each) cost 35-60 ms of CPU at the
    reacting frame: on the loaded 2-core VM the frames around every take went out
    100-300 ms late, the daemon's person went stale (a protective stop) and the safety
    filter pushed the arm about while the hand closed on the tool. The result is the
    same; only the arm is placed per trial now."""
    from handover.task import sim_human

    calls = []
    whole_body = sim_human.body_points
    monkeypatch.setattr(sim_human, "body_points", lambda pose: calls.append(1) or whole_body(pose))
    tool_at = np.array([0.61, 0.24, 0.245])
    person = SimulatedPerson(_scenario(sc.Reach(target=(0.7, 0.28, 0.25), duration_s=1.0),
                                       sc.Take(object="drill", duration_s=1.0),
                                       sc.Stand(duration_s=1.0)),
                             tool=lambda t: FAR if t < 2.0 else tool_at)
    per_frame = []
    for frame in person.frames(end_s=6.0):
        per_frame.append((frame.capture_time, len(calls)))
        calls.clear()
    (event,) = person.events
    assert "holding 'drill'" in event.outcome
    # every frame, the reacting one included, places the body only to draw it (truth())
    assert max(n for _, n in per_frame) <= 2, [f for f in per_frame if f[1] > 2]


def test_take_ignores_a_tool_that_was_there_before_the_person_asked():
    """The gripper idling next to the offered hand is not a tool being handed over."""
    tool_at = np.array([0.55, -0.12, 0.30])
    s = _scenario(sc.Request(duration_s=1.0), REACH, sc.Take(object="drill", timeout_s=3.0))
    idle = SimulatedPerson(s, tool=lambda t: tool_at)
    _play(idle, 8.0)
    assert "gave up" in idle.events[0].outcome
    brought = SimulatedPerson(s, tool=lambda t: FAR if t < 1.2 else tool_at)
    _play(brought, 8.0)
    assert "holding" in brought.events[0].outcome
    # brought to the hand, then (before the person got to it) taken away to rest nearby
    near_home = tool_at + np.array([-0.12, 0.0, 0.05])

    def withdrawn(t):
        return FAR if t < 1.2 else tool_at if t < 1.6 else near_home
    gone = SimulatedPerson(s, tool=withdrawn)
    _play(gone, 8.0)
    assert "gave up" in gone.events[0].outcome


def test_take_ignores_a_moving_or_distant_tool_and_gives_up_after_its_timeout():
    def tool(t):  # sweeps past the hand, rests there as long as a grasp takes, goes away
        if t < 3.0:
            return np.array([0.5, -0.6 + 0.2 * t, 0.25])
        if t < 3.6:
            return np.array([0.5, 0.0, 0.25])
        return np.array([0.25, -0.6, 0.1])
    person = SimulatedPerson(_scenario(REACH, sc.Take(object="drill", timeout_s=5.0),
                                       sc.Stand(duration_s=0.5)), tool=tool)
    _play(person, 8.0)
    (event,) = person.events
    assert "gave up" in event.outcome and event.t == pytest.approx(1.5 + 5.0, abs=0.05)
    assert person.holding_at(7.5) is None
    assert person.duration == pytest.approx(event.t + 0.5)


def test_take_out_of_reach_leans_in_and_keeps_the_arm_whole():
    tool_at = np.array([0.22, -0.1, 0.25])      # 0.73 m in front of the chest: beyond the arm
    person = SimulatedPerson(_scenario(REACH, sc.Take(object="drill", reach_m=0.5)),
                             tool=lambda t: FAR if t < 2.0 else tool_at)
    _play(person, 5.0)
    t = person.events[0].t + 0.6
    kp = dict(zip(person._names, person.truth(t)[0]))
    upper = np.linalg.norm(kp["ElbowRight"] - kp["ShoulderRight"])
    forearm = np.linalg.norm(kp["WristRight"] - kp["ElbowRight"])
    assert upper == pytest.approx(0.186 * 1.75, abs=1e-6)
    assert forearm == pytest.approx(0.146 * 1.75, abs=1e-6)
    assert kp["Neck"][0] < person.truth(1.0)[0][person._names.index("Neck")][0] - 0.05
    assert np.linalg.norm(hand_end(_truth_frame(person, t)) - tool_at) < 0.08


def test_without_a_tool_source_the_timeline_is_fixed():
    s = _scenario(REACH, sc.Take(object="drill", duration_s=1.0),
                  sc.HandBack(object="drill", duration_s=2.0))
    person = SimulatedPerson(s)
    assert person.duration == pytest.approx(1.5 + 1.0 + 2.0 + 0.8)
    assert person.holding_at(2.0) == "drill" and person.holding_at(person.duration) is None
    assert person.events == []
    # and it is pure: asking out of order gives the same answers
    late, early = person.hand_position(4.0), person.hand_position(1.0)
    np.testing.assert_allclose(person.hand_position(4.0), late)
    np.testing.assert_allclose(person.hand_position(1.0), early)


def _hand_back_person(tool, gripper=None, **kw):
    s = _scenario(sc.Take(object="drill", wait_for_tool=False, duration_s=0.5),
                  sc.HandBack(object="drill", target=(0.62, -0.05, 0.15), **kw),
                  sc.Stand(duration_s=1.0))
    return SimulatedPerson(s, tool=tool, gripper=gripper)


def test_hand_back_is_held_out_until_the_robot_has_taken_the_object():
    at_hand = np.array([0.55, -0.05, 0.16])      # the gripper stopped at the palm

    def tool(t):
        if t < 3.0:
            return FAR
        if t < 5.0:  # passes through the hand without stopping: not a take-back
            return np.array([0.55, -0.05 + 0.1 * np.sin(6 * t), 0.16])
        return at_hand
    person = _hand_back_person(tool)
    _play(person, 10.0)
    (event,) = person.events
    assert event.action == "hand_back" and "taken back" in event.outcome
    # slow (0.1 s to tell), then 0.4 s within 0.15 m: the gripper has closed
    assert event.t == pytest.approx(5.0 + 0.1 + 0.4, abs=0.07)
    for t in np.arange(1.4, event.t, 0.1):
        assert hand_offered(_truth_frame(person, t))          # the planner sees it offered
        assert person.holding_at(t) == "drill"
    assert person.holding_at(event.t + 0.01) is None
    lowered = person.hand_position(event.t + 1.0)
    assert lowered[2] < 0.15 - 0.08 and not hand_offered(_truth_frame(person, event.t + 1.0))


def test_hand_back_gives_up_after_its_timeout_still_holding_the_object():
    person = _hand_back_person(lambda t: FAR, timeout_s=4.0)
    _play(person, 8.0)
    (event,) = person.events
    assert "gave up" in event.outcome and event.t == pytest.approx(0.5 + 0.8 + 4.0, abs=0.05)
    assert person.holding_at(event.t + 0.5) == "drill"


def _nudged_at_hand(t):
    """The gripper at the palm from 3 s, nudged 1 cm and back by the safety filter every
    0.5 s: never still for long, so only the gripper can say when it took hold."""
    return np.array([0.55, -0.05 + (0.01 if int(t / 0.25) % 2 else 0.0), 0.16]) \
        if t >= 3.0 else FAR


def test_hand_back_is_let_go_when_the_gripper_closes_on_it_at_the_hand():
    person = _hand_back_person(_nudged_at_hand,
                               gripper=lambda t: None if t < 1.0 else t >= 5.0)
    _play(person, 8.0)
    (event,) = person.events
    assert "taken back" in event.outcome
    assert event.t == pytest.approx(5.0 + 0.4, abs=0.05)   # felt closing for release_hold_s
    assert person.holding_at(event.t - 0.05) == "drill"
    assert person.holding_at(event.t + 0.01) is None


def test_the_still_rule_alone_misses_the_nudged_take_back():
    """What the gripper rule fixes: the same nudged arm without a gripper source."""
    person = _hand_back_person(_nudged_at_hand, timeout_s=5.0)
    _play(person, 8.0)
    assert "gave up" in person.events[0].outcome


@pytest.mark.parametrize("case, tool, gripper", [
    ("open at the hand", _nudged_at_hand, lambda t: False),
    ("closing away from the hand", lambda t: FAR, lambda t: t >= 2.0),
    ("closed all along, never opened", _nudged_at_hand, lambda t: True),
    ("state unknown all along", _nudged_at_hand, lambda t: None),
])
def test_hand_back_is_held_until_an_open_gripper_closes_at_the_hand(case, tool, gripper):
    person = _hand_back_person(tool, gripper=gripper, timeout_s=5.0)
    _play(person, 8.0)
    (event,) = person.events
    assert "gave up" in event.outcome, case
    assert person.holding_at(event.t + 0.5) == "drill"


# ----------------------------------------------------------------------- closed loop
class KinematicRobot:
    """The tool point moving straight to its goal at a bounded speed; goals come from the
    state machine as joint configurations (through the model's forward kinematics) or,
    while it follows the hand, from g() on the newest frame as the planner computes them."""

    def __init__(self, robot_id: str, home, speed_mps: float) -> None:
        self.model = load_robot(robot_id)
        self.data = self.model.make_data()
        self.speed = speed_mps
        self.point = self.fk(home)
        self.goal = self.point.copy()
        self.following = False
        self.goal_hand = None
        self.gripper_closed: bool | None = None   # as the robot would report it

    def fk(self, q) -> np.ndarray:
        self.data.update(np.asarray(q, float))
        return self.data.frame_position(self.model.ee_frame).copy()

    @property
    def settled(self) -> bool:
        return bool(np.linalg.norm(self.goal - self.point) < 1e-6)

    def act(self, action, frame) -> None:
        if isinstance(action, MoveToJoints):
            self.following, self.goal = False, self.fk(action.q)
        elif isinstance(action, FollowHand):
            self.following, self.goal_hand = True, None
        elif isinstance(action, Gripper):
            self.gripper_closed = action.close

    def follow(self, frame, hand) -> None:
        """The planner's refresh rule: a new goal when the hand moved 5 cm."""
        if not self.following or hand is None or (
                self.goal_hand is not None and np.linalg.norm(hand - self.goal_hand) < 0.05):
            return
        try:
            self.goal = adapt_goal(frame, LightingParams()).position
        except GoalUnavailable:
            return
        self.goal_hand = hand

    def step(self, dt: float) -> None:
        gap = self.goal - self.point
        n = float(np.linalg.norm(gap))
        self.point = self.goal.copy() if n <= self.speed * dt else self.point + gap / n * self.speed * dt


@pytest.mark.parametrize("name, home, pick", [
    ("fanuc_tool_handover", (0.0, 0.0, 0.0, 0.0, -1.2, 0.0), (-0.6, 0.5, -0.5, 0.0, -1.0, 0.0)),
    ("kinova_workpiece_handover", (0.0, 0.35, 0.0, 2.0, 0.0, 0.8, 1.57),
     (0.6, 0.6, 0.0, 2.2, 0.0, 0.5, 1.57)),
])
def test_the_shipped_cycles_complete_with_the_planners_rules(name, home, pick):
    """The default scenarios against the state machine and a robot that needs seconds per
    move: request seen, tool taken from the gripper, handed back, robot home."""
    scenario = sc.load_scenario(SCENARIOS / f"{name}.toml")
    robot = KinematicRobot(scenario.robot, home, speed_mps=0.25)
    fsm = HandoverStateMachine(HandoverConfig(home=home, objects={"tool": pick},
                                              default_object="tool"))
    person = SimulatedPerson(scenario, tool=lambda t: robot.point,
                             gripper=lambda t: robot.gripper_closed)
    tracker = StdTracker(person.layout)
    dt = 1.0 / scenario.rate_hz
    enter = {}
    for frame in person.frames():
        frame = tracker.update(frame)
        hand = hand_end(frame)
        raised = palm_raised(frame) or (fsm.phase is Phase.WAIT_RETURN and hand_offered(frame))
        obs = Observation(t=frame.capture_time, hand=hand, palm_raised=raised and hand is not None,
                          robot_settled=robot.settled, tool_point=robot.point)
        for action in fsm.step(obs):
            robot.act(action, frame)
        if fsm.phase in (Phase.DELIVER, Phase.RECEIVE):
            robot.follow(frame, hand)
        enter.setdefault(fsm.phase, frame.capture_time)
        robot.step(dt)
    assert fsm.completed_cycles == 1 and fsm.phase is Phase.IDLE, \
        ([(round(tr.t, 2), tr.target.value, tr.reason) for tr in fsm.history], person.events)
    outcomes = [e.outcome for e in person.events]
    assert any("holding" in o for o in outcomes) and any("taken back" in o for o in outcomes)
    reasons = [tr.reason for tr in fsm.history]
    assert "hand at the tool" in reasons and "hand-back offered" in reasons
    # the robot took seconds to grab and deliver; the person waited for it, then took it
    assert enter[Phase.WAIT_TAKE] - enter[Phase.REACH_OBJECT] > 2.0
    assert person.events[0].t > enter[Phase.WAIT_TAKE] + 0.8
