"""Contact mode in the control tick: only the robot's end's pairs with the hand leave d.

A delivery lets the tool, and the wrist and flange carrying it, reach the hand; the
forearm must still be kept off it. With the hand marked in ``TickInput.tool_exempt`` the
pair query drops exactly the (end capsule, hand) pairs, and JSSA acts on the forearm
approaching the hand.
"""

from __future__ import annotations

import numpy as np

from handover.control.pipeline import FanucTick, HumanState, TickInput, TickOutput
from handover.models import load_robot
from handover.models.distance import ClosestPairs, PairQuery

Q = np.array([0.3, 0.2, -0.2, 0.0, -0.4, 0.3])
HAND_RADIUS = 0.05


def _unit(v):
    return v / np.linalg.norm(v)


def _hand_touching_tool_and_near(robot, link: str, gap: float) -> np.ndarray:
    """Two human capsules: 0 across the tool tip (touching it), 1 beside ``link``,
    ``gap`` from its surface."""
    data = robot.make_data()
    data.update(Q)
    names = [c.name for c in robot.capsules]
    tool = robot.tool_capsule_index
    tseg = data.capsule_segments[tool]
    taxis = _unit(tseg[1] - tseg[0])
    tnormal = _unit(np.cross(taxis, [0.0, 0.0, 1.0]))
    at_tool = tseg[1] + taxis * 0.01
    i = names.index(link)
    seg = data.capsule_segments[i]
    axis = _unit(seg[1] - seg[0])
    normal = _unit(np.cross(axis, [0.0, 0.0, 1.0]))
    beside = seg.mean(axis=0) + normal * (robot.capsules[i].radius + HAND_RADIUS + gap)
    return np.array([[at_tool - 0.03 * tnormal, at_tool + 0.03 * tnormal],
                     [beside - 0.03 * axis, beside + 0.03 * axis]])


def test_the_exempt_pairs_are_only_the_robot_ends():
    robot = load_robot("fanuc_lrmate200id7l")
    data = robot.make_data()
    data.update(Q)
    query = PairQuery(robot, data.pin_data)
    segments = _hand_touching_tool_and_near(robot, "link_5", 0.02)
    radii = np.full(2, HAND_RADIUS)
    everything, contact = ClosestPairs(40), ClosestPairs(40)
    n_all = query.run(segments, radii, everything)
    n_contact = query.run(segments, radii, contact, np.array([True, False]))
    end = set(np.flatnonzero(robot.end_capsules))
    assert end == {names_index(robot, n) for n in ("link_5", "link_6", "tool")}
    pairs_all = set(zip(everything.robot_capsule[:n_all], everything.human_capsule[:n_all]))
    pairs_contact = set(zip(contact.robot_capsule[:n_contact], contact.human_capsule[:n_contact]))
    assert pairs_all - pairs_contact == {(i, 0) for i in end}
    assert everything.min_distance < 0.0 < contact.min_distance      # the touch is exempt
    assert any(r not in end and h == 0 for r, h in pairs_contact)   # the forearm still sees it


def names_index(robot, name: str) -> int:
    return [c.name for c in robot.capsules].index(name)


def test_jssa_keeps_the_forearm_off_the_receiving_hand_in_contact_mode():
    """The receiving hand (a contact part) beside the robot's forearm, the forearm moving
    toward it: JSSA acts on that pair. Leaving the hand out of d altogether, as for the
    robot's end, would let the forearm run into it."""
    robot = load_robot("fanuc_lrmate200id7l")
    names = [c.name for c in robot.capsules]
    hand = _hand_touching_tool_and_near(robot, "link_4", 0.055)[1:]
    joint = 0
    sign = 1.0 if _toward(robot, Q, names.index("link_4"), hand[0], joint) else -1.0

    def tick_with(human_segments, exempt):
        human = HumanState(len(human_segments), [HAND_RADIUS] * len(human_segments))
        human.segments[:] = human_segments
        human.velocity[:] = 0.0
        inp, out = TickInput(robot.nq, human), TickOutput(robot.nq)
        inp.q[:] = Q
        inp.dq[joint] = sign * 0.8                      # the wrist swings toward the hand
        inp.goal[:] = Q
        inp.goal[joint] += sign * 0.6                   # and the goal is past it
        inp.tool_exempt = exempt
        FanucTick(robot).step(inp, out)
        return out

    contact = tick_with(hand, np.array([True]))
    assert contact.active >= 1 and not np.allclose(contact.u, contact.u_ref)
    assert 0.0 < contact.min_distance < 0.06          # the wrist/hand pairs are measured
    removed = tick_with(hand + [0.0, 0.0, 5.0], None)   # the hand out of the picture
    assert removed.active == 0 and np.allclose(removed.u, removed.u_ref)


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


def test_an_exemption_does_not_compile_a_second_kernel():
    """One machine-code version serves both kinds of tick: a second one would be compiled
    on the first contact tick, inside the real-time loop (a 1.2 s stall was measured)."""
    robot = load_robot("fanuc_lrmate200id7l")
    data = robot.make_data()
    data.update(Q)
    query = PairQuery(robot, data.pin_data)
    before = len(query._kernel.signatures)
    segments = _hand_touching_tool_and_near(robot, "link_4", 0.05)
    contact = np.zeros(32, dtype=bool)
    contact.setflags(write=False)                 # e.g. a view of shared memory
    query.run(segments, np.full(2, HAND_RADIUS), ClosestPairs(6), contact[:2])
    query.run(segments, np.full(2, HAND_RADIUS), ClosestPairs(6))
    assert len(query._kernel.signatures) == before
