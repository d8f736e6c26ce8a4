"""ContactMonitor on both robot models, without a robot process.

The monitor splits the pairs: the tool's distance to the contact capsules is reported on
its own; the contact capsules' pairs are out of the body distance the margin applies to,
every other part's pairs are in it.
"""

from __future__ import annotations

import numpy as np
import pytest

from handover.models import load_robot
from handover.rt_loop.contact import ContactMonitor
from handover.rt_loop.pipeline import TickOutputs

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


@pytest.mark.parametrize("robot_id", list(Q))
def test_the_tool_at_a_contact_part_is_reported_and_left_out_of_the_body_distance(robot_id):
    model = load_robot(robot_id)
    q = Q[robot_id]
    monitor, out = ContactMonitor(model), TickOutputs(model.nq)
    segments, radii, contact = _scene(_beyond_tool(model, q, 0.005))
    monitor.measure(q, segments, radii, contact, out)
    assert out.contact
    assert out.contact_distance == pytest.approx(0.005, abs=1e-6)
    assert out.min_distance == out.contact_distance < MARGIN <= out.body_distance


@pytest.mark.parametrize("robot_id", list(Q))
def test_a_contact_part_beside_a_link_is_left_out_and_another_part_is_not(robot_id):
    model = load_robot(robot_id)
    q = Q[robot_id]
    monitor, out = ContactMonitor(model), TickOutputs(model.nq)
    link = model.tool_capsule_index - 3
    segments, radii, contact = _scene(_beside(model, q, link, 0.02))
    monitor.measure(q, segments, radii, contact, out)
    assert out.min_distance <= 0.02 + 1e-6 and out.body_distance > 0.5   # only the far torso
    # the same capsule not a contact part: it is in the body distance
    monitor.measure(q, segments, radii, np.array([False, False]), out)
    assert out.body_distance == out.min_distance <= 0.02 + 1e-6
    ContactMonitor.outside(out)
    assert not out.contact and out.body_distance == out.min_distance
