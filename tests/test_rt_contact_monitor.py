"""ContactMonitor and HumanFeed.without on both robot models, without a robot process.

The monitor splits the pairs: the tool may be at a contact capsule, any other robot
capsule within the margin of one is a breach, also when it is still outside but the
arm would brake to rest inside. The feed hands the safety filter the person without the
contact capsules.
"""

from __future__ import annotations

import numpy as np
import pytest

from handover.control.joint_bounds import JointLimits
from handover.models import load_robot
from handover.rt_loop.contact import ContactMonitor
from handover.rt_loop.human_feed import HumanFeed
from handover.rt_loop.pipeline import TickInputs, TickOutputs

MARGIN = 0.05
Q = {"fanuc_lrmate200id7l": np.array([0.3, 0.2, -0.2, 0.0, -0.4, 0.3]),
     "kinova_gen3_7dof": np.array([0.0, 0.4, 0.0, 1.6, 0.0, 0.8, 0.0])}


def _beside(model, q, capsule: int, gap: float, radius: float = 0.04) -> np.ndarray:
    """A short human capsule ``gap`` from robot capsule ``capsule``'s surface at ``q``,
    across its middle."""
    data = model.make_data()
    data.update(q)
    seg = data.capsule_segments[capsule]
    axis = (seg[1] - seg[0]) / np.linalg.norm(seg[1] - seg[0])
    normal = np.cross(axis, [0.0, 0.0, 1.0])
    normal /= np.linalg.norm(normal)
    centre = seg.mean(axis=0) + normal * (data.capsule_radii[capsule] + radius + gap)
    return np.array([centre - 0.02 * axis, centre + 0.02 * axis])


def _beyond_tool(model, q, gap: float, radius: float = 0.04) -> np.ndarray:
    """A short human capsule ``gap`` beyond the tool capsule's tip at ``q``."""
    data = model.make_data()
    data.update(q)
    tool = model.tool_capsule_index
    seg = data.capsule_segments[tool]
    axis = (seg[1] - seg[0]) / np.linalg.norm(seg[1] - seg[0])
    normal = np.cross(axis, [0.0, 0.0, 1.0])
    normal /= np.linalg.norm(normal)
    centre = seg[1] + axis * (data.capsule_radii[tool] + radius + gap)
    return np.array([centre - 0.02 * normal, centre + 0.02 * normal])


def _scene(hand: np.ndarray):
    """Torso far away (index 0) and the contact hand (index 1)."""
    segments = np.array([[[1.5, 1.5, 0.0], [1.5, 1.5, 1.6]], hand])
    return segments, np.array([0.15, 0.04]), np.array([False, True])


def _names_a_link_other_than_the_tool(model, text: str) -> bool:
    tool = model.tool_capsule_index
    return any(f"'{c.name}'" in text for i, c in enumerate(model.capsules) if i != tool)


@pytest.mark.parametrize("robot_id", list(Q))
def test_the_tool_at_a_contact_part_is_reported_not_a_breach(robot_id):
    model = load_robot(robot_id)
    q, zero = Q[robot_id], np.zeros(model.nq)
    monitor, out = ContactMonitor(model, MARGIN), TickOutputs(model.nq)
    segments, radii, contact = _scene(_beyond_tool(model, q, 0.005))
    monitor.measure(q, zero, zero, segments, radii, contact, out)
    assert out.contact and not out.contact_breach
    assert out.contact_distance == pytest.approx(0.005, abs=1e-6)
    assert out.min_distance == out.contact_distance < MARGIN <= out.body_distance


@pytest.mark.parametrize("robot_id", list(Q))
def test_another_link_at_a_contact_part_is_a_breach_naming_it(robot_id):
    model = load_robot(robot_id)
    q, zero = Q[robot_id], np.zeros(model.nq)
    monitor, out = ContactMonitor(model, MARGIN), TickOutputs(model.nq)
    link = model.tool_capsule_index - 2
    segments, radii, contact = _scene(_beside(model, q, link, 0.02))
    monitor.measure(q, zero, zero, segments, radii, contact, out)
    assert out.contact_breach and out.body_distance <= 0.02 + 1e-6
    assert _names_a_link_other_than_the_tool(model, out.contact_breach_text)
    assert "now" in out.contact_breach_text
    # the same part not marked as contact: no exemption, no breach verdict of the monitor
    ContactMonitor.outside(out)
    assert not out.contact and not out.contact_breach and out.body_distance == out.min_distance


def test_a_link_still_outside_the_margin_but_braking_into_it_is_a_breach_already():
    model = load_robot("fanuc_lrmate200id7l")
    q = Q["fanuc_lrmate200id7l"]
    limits = JointLimits.from_robot(model)
    monitor, out = ContactMonitor(model, MARGIN, limits), TickOutputs(model.nq)
    link = model.tool_capsule_index - 3                       # the forearm (link_4)
    zero = np.zeros(model.nq)
    dq = 0.8 * limits.v_max * np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    rest = monitor.rest_position(q, dq, zero)
    assert np.abs(rest - q).max() > 0.05                      # a brake from there is long
    # the hand where the forearm would come to rest: 20 mm from it there, far from it now
    segments, radii, contact = _scene(_beside(model, rest, link, 0.02))
    monitor.measure(q, zero, zero, segments, radii, contact, out)
    assert not out.contact_breach and out.body_distance > MARGIN
    monitor.measure(q, dq, zero, segments, radii, contact, out)
    assert out.contact_breach and "at rest" in out.contact_breach_text
    assert out.body_distance > MARGIN                          # not inside yet


def test_the_filter_gets_the_person_without_the_contact_capsules():
    inputs = TickInputs(6, 8)
    inputs.human_n = 3
    inputs.human_segments[:3] = [[[0, 0, 0], [0, 0, 1]], [[1, 0, 0], [1, 0, 1]],
                                 [[2, 0, 0], [2, 0, 1]]]
    inputs.human_radii[:3] = [0.15, 0.05, 0.06]
    feed = HumanFeed(max_age_s=0.2)
    feed.take(inputs, 1.0)
    assert feed.state_at(1.0)
    assert feed.without(None) is feed.state
    assert feed.without(np.array([False, False, False])) is feed.state
    view = feed.without(np.array([False, True, False]))
    assert len(view) == 2 and view.radii.tolist() == [0.15, 0.06]
    np.testing.assert_allclose(view.segments[1], inputs.human_segments[2])
    assert feed.without(np.array([False, True, False])) is view   # allocated once
