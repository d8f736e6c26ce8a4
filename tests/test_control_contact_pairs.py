"""Contact mode in the control tick: the receiving hand's pairs leave d, the body's stay.

A delivery lets the receiving hand and forearm touch the robot (at the contact speed
cap); every other part of the body keeps the full margin. With the hand marked in
``TickInput.contact`` the pair query drops exactly the hand's pairs, and JSSA still acts
on the torso.
"""

from __future__ import annotations

import numpy as np

from handover.control.pipeline import FanucTick, HumanState, TickInput, TickOutput
from handover.models import load_robot
from handover.models.distance import ClosestPairs, PairQuery

Q = np.array([0.3, 0.2, -0.2, 0.0, -0.4, 0.3])
RADIUS = 0.05


def _unit(v):
    return v / np.linalg.norm(v)


def _beside(robot, link: str, gap: float) -> np.ndarray:
    """A short capsule ``gap`` from the surface of ``link``'s capsule at Q, across it."""
    data = robot.make_data()
    data.update(Q)
    i = [c.name for c in robot.capsules].index(link)
    seg = data.capsule_segments[i]
    axis = _unit(seg[1] - seg[0])
    normal = _unit(np.cross(axis, [0.0, 0.0, 1.0]))
    centre = seg.mean(axis=0) + normal * (robot.capsules[i].radius + RADIUS + gap)
    return np.array([centre - 0.03 * axis, centre + 0.03 * axis])


def _at_tool_tip(robot) -> np.ndarray:
    data = robot.make_data()
    data.update(Q)
    seg = data.capsule_segments[robot.tool_capsule_index]
    axis = _unit(seg[1] - seg[0])
    normal = _unit(np.cross(axis, [0.0, 0.0, 1.0]))
    tip = seg[1] + axis * 0.01
    return np.array([tip - 0.03 * normal, tip + 0.03 * normal])


def test_the_contact_parts_pairs_leave_the_query_and_only_they():
    robot = load_robot("fanuc_lrmate200id7l")
    data = robot.make_data()
    data.update(Q)
    query = PairQuery(robot, data.pin_data)
    segments = np.array([_at_tool_tip(robot), _beside(robot, "link_4", 0.03)])
    radii = np.full(2, RADIUS)
    everything, contact = ClosestPairs(40), ClosestPairs(40)
    n_all = query.run(segments, radii, everything)
    n_contact = query.run(segments, radii, contact, np.array([True, False]))
    pairs_all = set(zip(everything.robot_capsule[:n_all], everything.human_capsule[:n_all]))
    pairs_contact = set(zip(contact.robot_capsule[:n_contact], contact.human_capsule[:n_contact]))
    assert pairs_contact == {p for p in pairs_all if p[1] == 1}
    assert everything.min_distance < 0.0 < contact.min_distance      # the touch is exempt
    assert contact.min_distance == min(everything.distance[i] for i in range(n_all)
                                       if everything.human_capsule[i] == 1)


def test_jssa_keeps_the_robot_off_the_rest_of_the_body_in_contact_mode():
    """The hand at the tool is a contact part; the torso beside the forearm is not: the
    forearm swinging toward the torso is filtered, the hand's touch is not counted."""
    robot = load_robot("fanuc_lrmate200id7l")
    names = [c.name for c in robot.capsules]
    torso = _beside(robot, "link_4", 0.055)
    joint = 0
    sign = 1.0 if _toward(robot, Q, names.index("link_4"), torso, joint) else -1.0

    def tick_with(contact):
        human = HumanState(2, [RADIUS, RADIUS])
        human.segments[:] = [_at_tool_tip(robot), torso]
        inp, out = TickInput(robot.nq, human), TickOutput(robot.nq)
        inp.q[:] = Q
        inp.dq[joint] = sign * 0.8                  # the forearm swings toward the torso
        inp.goal[:] = Q
        inp.goal[joint] += sign * 0.6               # and the goal is past it
        inp.contact = contact
        FanucTick(robot).step(inp, out)
        return out

    out = tick_with(np.array([True, False]))
    assert out.active >= 1 and not np.allclose(out.u, out.u_ref)
    assert 0.0 < out.min_distance < 0.06            # the torso pair, not the touching hand
    both = tick_with(np.array([True, True]))         # the torso marked too: nothing guarded
    assert both.active == 0 and np.allclose(both.u, both.u_ref)


def test_an_exemption_does_not_compile_a_second_kernel():
    """One machine-code version serves both kinds of tick: a second one would be compiled
    on the first contact tick, inside the real-time loop (a 1.2 s stall was measured)."""
    robot = load_robot("fanuc_lrmate200id7l")
    data = robot.make_data()
    data.update(Q)
    query = PairQuery(robot, data.pin_data)
    before = len(query._kernel.signatures)
    segments = np.array([_at_tool_tip(robot), _beside(robot, "link_4", 0.05)])
    contact = np.zeros(32, dtype=bool)
    contact.setflags(write=False)                 # e.g. a view of shared memory
    query.run(segments, np.full(2, RADIUS), ClosestPairs(6), contact[:2])
    query.run(segments, np.full(2, RADIUS), ClosestPairs(6))
    assert len(query._kernel.signatures) == before


def _toward(robot, q, capsule: int, target: np.ndarray, joint: int) -> bool:
    """Whether a positive move of ``joint`` brings ``capsule``'s middle toward ``target``."""
    data = robot.make_data()
    data.update(q)
    before = np.linalg.norm(data.capsule_segments[capsule].mean(axis=0) - target.mean(axis=0))
    q2 = q.copy()
    q2[joint] += 0.01
    data.update(q2)
    after = np.linalg.norm(data.capsule_segments[capsule].mean(axis=0) - target.mean(axis=0))
    return after < before
