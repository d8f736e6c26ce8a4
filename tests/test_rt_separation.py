"""Speed and separation: the speed scale lets the arm stop before the margin on every pair."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handover.control.jpc import RuckigJPC
from handover.control.joint_bounds import JointLimits
from handover.control.jssa import JSSAParams
from handover.control.pipeline import FanucTick
from handover.control.relative_kinematics import PairKinematics
from handover.control.sim import LinearApproach, simulate
from handover.models import load_robot
from handover.rt_loop.separation import STEP, SeparationSpeed

SEPARATION = SeparationSpeed(margin_m=0.05, slow_m=0.5, min_scale=0.1, reaction_s=0.2,
                             decel_mps2=2.0)
V_MAX = np.array([3.75, 1.79, 2.37, 5.59, 5.54, 10.16])      # the FANUC client's, rad/s
AT_REST = np.zeros(6)


def _pairs(*rows: tuple[float, list[float]]) -> PairKinematics:
    """Pairs of (distance, n^T J) rows."""
    pairs = PairKinematics(6, 6)
    pairs.count = len(rows)
    for i, (d, nJ) in enumerate(rows):
        pairs.distance[i] = d
        pairs.nJ[i] = nJ
    return pairs


FOREARM = [0.5, 0.3, 0.3, 0.05, 0.05, 0.0]      # a forearm pair: J1 at 0.5 m of lever


def _at_rest(pairs: PairKinematics) -> float:
    return SEPARATION.scale(pairs, V_MAX, AT_REST, AT_REST)


def test_the_stopping_model_stops_exactly_at_the_margin():
    for d in (0.06, 0.1, 0.3, 0.5, 1.0):
        v = SEPARATION.allowed_speed(d)
        assert v * 0.2 + v * v / (2 * 2.0) == pytest.approx(d - 0.05)
    assert SEPARATION.allowed_speed(0.05) == 0.0
    assert SEPARATION.allowed_speed(-0.1) == 0.0
    assert SEPARATION.allowed_speed(math.nan) == 0.0


@pytest.mark.parametrize("approach", [0.5, 1.6, 2.0])
def test_with_the_person_coming_on_the_arm_still_stops_exactly_at_the_margin(approach):
    for d in (0.06, 0.1, 0.3, 0.5, 1.0):
        v = SEPARATION.allowed_speed(d, approach)
        # the reaction, the arm's stop, and the person coming on while it brakes
        assert v * 0.2 + v * v / (2 * 2.0) + approach * v / 2.0 == pytest.approx(d - 0.05)
        assert v < SEPARATION.allowed_speed(d)


def _walking(d: float, nJ: list[float], person_velocity: list[float]) -> PairKinematics:
    """A pair at ``d`` whose person point (on the -x side of the arm's) moves at
    ``person_velocity``: the relative velocity is -v_h with the arm at rest."""
    pairs = _pairs((d, nJ))
    pairs.p[0] = [d + 0.2, 0.0, 0.0]                  # witness gap: d + the radii
    pairs.v[0] = -np.asarray(person_velocity, float)
    return pairs


def test_a_person_walking_in_slows_the_arm_as_if_nearer_and_still_coming():
    standing = _at_rest(_walking(0.45, FOREARM, [0.0, 0.0, 0.0]))
    walking_in = _at_rest(_walking(0.45, FOREARM, [1.6, 0.0, 0.0]))
    fastest = float(np.abs(FOREARM) @ V_MAX)
    expected = SEPARATION.allowed_speed(0.45 - 1.6 * 0.2, 1.6) / fastest
    assert walking_in == _quantised(expected) < standing
    # walking away or past earns nothing and costs nothing
    assert _at_rest(_walking(0.45, FOREARM, [-1.6, 0.0, 0.0])) == standing
    assert _at_rest(_walking(0.45, FOREARM, [0.0, 1.6, 0.0])) == standing
    # farther than the slow-down distance, but there within a reaction time: it counts
    assert _at_rest(_walking(0.6, FOREARM, [1.6, 0.0, 0.0])) < 1.0


def test_a_person_moving_at_an_unknown_speed_is_the_minimum():
    assert _at_rest(_walking(0.45, FOREARM, [math.nan, 0.0, 0.0])) == pytest.approx(0.1)


def _quantised(scale: float) -> float:
    return round(max(math.floor(scale / STEP + 1e-9) * STEP, 0.1), 2)


def test_full_speed_with_nobody_near_or_nobody_there():
    assert _at_rest(_pairs()) == 1.0
    assert _at_rest(_pairs((0.5, FOREARM), (2.0, FOREARM))) == 1.0
    assert _at_rest(_pairs((math.inf, FOREARM))) == 1.0


def test_a_pair_the_joints_cannot_close_does_not_slow_the_arm():
    assert _at_rest(_pairs((0.1, [0.0] * 6))) == 1.0


@settings(max_examples=300, deadline=None)
@given(d=st.floats(0.0, 0.6), nJ=st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6))
def test_closing_at_its_fastest_at_the_scale_the_arm_still_stops_before_the_margin(d, nJ):
    scale = _at_rest(_pairs((d, nJ)))
    fastest = float(np.abs(nJ) @ V_MAX)
    if d >= 0.5 or fastest == 0.0:
        assert scale == 1.0
        return
    allowed = SEPARATION.allowed_speed(d)
    if scale > 0.1 + 1e-9:                      # above the floor the bound holds...
        assert scale * fastest <= allowed + 1e-9
    if scale < 1.0:                             # ...and is not more than a step too slow
        assert (scale + STEP) * fastest > allowed - 1e-9 or scale == pytest.approx(0.1)


def test_an_arm_already_closing_in_is_judged_where_it_will_be_a_reaction_time_on():
    pairs = _pairs((0.4, FOREARM))
    closing = -np.array([1.0, 0, 0, 0, 0, 0])           # J1 at 1 rad/s: 0.5 m/s closing
    speeding_up = -np.array([4.0, 0, 0, 0, 0, 0])      # and accelerating at 4 rad/s^2
    now = SEPARATION.scale(pairs, V_MAX, closing, AT_REST)
    assert now == _at_rest(_pairs((0.4 - 0.5 * 0.2, FOREARM))) < _at_rest(pairs)
    ahead = 0.4 - 0.5 * 0.2 - 0.5 * 2.0 * 0.2 ** 2
    assert SEPARATION.scale(pairs, V_MAX, closing, speeding_up) == _at_rest(
        _pairs((ahead, FOREARM)))
    # opening the gap counts for nothing: the arm may turn back at any time
    assert SEPARATION.scale(pairs, V_MAX, -closing, -speeding_up) == _at_rest(pairs)


def test_the_nearest_or_fastest_closing_pair_decides():
    near_slow = (0.15, [0.05, 0.0, 0.0, 0.0, 0.0, 0.0])
    far_fast = (0.4, FOREARM)
    both = _at_rest(_pairs(near_slow, far_fast))
    assert both == min(_at_rest(_pairs(near_slow)),
                       _at_rest(_pairs(far_fast)))


@pytest.mark.parametrize("d", [0.0, -0.2, math.nan, -math.inf])
def test_inside_the_margin_or_unknown_is_the_minimum(d):
    assert _at_rest(_pairs((d, FOREARM))) == pytest.approx(0.1)


def test_every_scale_it_returns_is_one_of_its_levels():
    levels = set(SEPARATION.levels())
    wrist = [0.1, 0.05, 0.05, 0.0, 0.0, 0.0]      # slow to close: every level on the way
    got = {_at_rest(_pairs((i / 1000, wrist))) for i in range(-100, 700)}
    assert got == levels
    assert min(levels) == pytest.approx(0.1) and max(levels) == 1.0


def test_off_when_the_slow_down_distance_is_not_outside_the_margin():
    off = SeparationSpeed(margin_m=0.05, slow_m=0.0, min_scale=0.1)
    assert not off.enabled and off.levels() == [1.0]
    assert off.scale(_pairs((0.0, FOREARM)), V_MAX, AT_REST, AT_REST) == 1.0


# -- closed loop: a long sweep home past a person standing beside the way ---------------

# The arm swings home from far round on J1 (at 3 rad/s when it passes, unslowed) past a
# person standing 0.8 m from the base, 0.5 rad off the home direction, clear of home.
START_Q = [-1.5, 0.6, -0.2, 0.3, -1.0, 0.0]
HOME_Q = [0.0, 0.0, 0.0, 0.0, -1.2, 0.0]
PERSON_AT = 0.8 * np.array([math.cos(-0.5), math.sin(-0.5), 0.0])
PERSON = {   # capsule: (segment from the person's feet axis, radius); a standing adult
    "head": ([[0.0, 0.0, 0.679], [-0.035, 0.0, 0.819]], 0.12),
    "torso": ([[0.0, 0.0, 0.679], [0.0, 0.0, 0.127]], 0.22),
    "upper_arm_left": ([[0.0, -0.192, 0.632], [0.0, -0.202, 0.306]], 0.10),
    "upper_arm_right": ([[0.0, 0.192, 0.632], [0.0, 0.202, 0.306]], 0.10),
    "forearm_left": ([[0.0, -0.202, 0.306], [-0.03, -0.202, 0.05]], 0.07),
    "forearm_right": ([[0.0, 0.202, 0.306], [-0.03, 0.202, 0.05]], 0.07),
}
LAB_GAINS = JSSAParams(margin=0.05, k1=0.1, k2=0.001, eta=0.1, max_pairs=4)   # the profile's


def _slowed(limits: JointLimits, scale: float) -> RuckigJPC:
    """A planner at ``scale`` of the speed limits (what the FANUC pipeline builds per level)."""
    return RuckigJPC(JointLimits(q_lower=limits.q_lower, q_upper=limits.q_upper,
                                 v_max=limits.v_max * scale, a_max=limits.a_max,
                                 j_max=limits.j_max))


def _sweep_home(separation: SeparationSpeed | None):
    robot = load_robot("fanuc_lrmate200id7l")
    limits = JointLimits.from_robot(robot)
    planners = {}

    def planner(scale: float) -> RuckigJPC:
        if scale not in planners:
            planners[scale] = _slowed(limits, scale)
        return planners[scale]

    def slow_near_the_person(tick: FanucTick, state) -> None:
        tick.jpc = planner(separation.scale(tick.pairs, limits.v_max, state.dq, state.ddq))

    tick = FanucTick(robot, jpc=planner(1.0), params=LAB_GAINS)
    person = LinearApproach(np.array([s for s, _ in PERSON.values()]) + PERSON_AT,
                            np.array([r for _, r in PERSON.values()]),
                            direction=[0, 1, 0], speed=1.0, distance=0.0)     # standing
    log = simulate(tick, np.array(START_Q), np.array(HOME_Q), person, 6.0,
                   before_step=None if separation is None else slow_near_the_person)
    j1_speed = np.abs(np.diff(log.q[:, 0])).max() / tick.dt
    return log, j1_speed


def test_past_a_person_on_the_way_home_the_arm_slows_enough_to_keep_the_margin():
    slowed, slowed_j1 = _sweep_home(SEPARATION)
    assert slowed.worst_distance >= 0.05
    assert np.abs(slowed.final_q - HOME_Q).max() < 1e-3          # and it got home
    unslowed, unslowed_j1 = _sweep_home(None)
    assert unslowed.worst_distance < 0.0        # the lab's gains alone wake too late
    assert slowed_j1 < 0.5 * unslowed_j1


# -- closed loop: a person coming on at an arm that holds still in contact mode ----------

HOLD_Q = np.array([0.0, 0.3, -0.3, 0.0, -1.0, 0.0])


def _person_coming_on(speed: float, overlap: float) -> LinearApproach:
    """The standing adult walking in along -x at ``speed`` to a pose ``overlap`` m inside
    the arm's capsules at HOLD_Q (where it stops), from 0.6 m back."""
    from handover.models.distance import capsule_distances

    robot = load_robot("fanuc_lrmate200id7l")
    data = robot.make_data()
    data.update(HOLD_Q)
    segments = np.array([s for s, _ in PERSON.values()])
    radii = np.array([r for _, r in PERSON.values()])
    for x in np.arange(0.3, 1.5, 0.005):
        d, _, _ = capsule_distances(data.capsule_segments, data.capsule_radii,
                                    segments + [x, 0.0, 0.0], radii)
        if d.min() >= -overlap:
            break
    else:
        raise AssertionError(f"no placement 0.3-1.5 m out is {overlap} m inside the arm")
    return LinearApproach(segments + [x, 0.0, 0.0], radii, direction=[-1, 0, 0],
                          speed=speed, distance=0.6, start_time=0.5)


def _hold_against(person: LinearApproach, filter_scale: float | None) -> float:
    robot = load_robot("fanuc_lrmate200id7l")
    limits = JointLimits.from_robot(robot)
    tick = FanucTick(robot, jpc=_slowed(limits, 0.1), params=LAB_GAINS)   # the floor
    tick.filter_box = None if filter_scale is None else _slowed(limits, filter_scale).box
    return simulate(tick, HOLD_Q, HOLD_Q, person, 4.0).worst_distance


def test_a_retreat_from_a_person_coming_on_is_not_held_to_the_slowed_planner():
    """What the FANUC pipeline does in contact mode: the planner at the separation's floor
    (0.1), the filter's box at the delivery's cap (0.2). Held to the floor, the arm cannot
    get away from a person coming on at 0.8 m/s; at the cap it keeps the margin."""
    person = _person_coming_on(0.8, overlap=0.15)
    assert _hold_against(person, None) < 0.0
    assert _hold_against(person, 0.2) >= 0.05
