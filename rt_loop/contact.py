"""Contact mode's distance monitor: the tool may reach the receiving hand, nothing else may.

A delivery goal names the human parts the tool is to come to (``contact_parts``). While
it is tracked, the safety filter sees the human without those capsules (so JSSA / SSA
keep every robot link clear of the rest of the body and do not push the tool away from
the hand it must reach), and this monitor watches what the filter no longer does: every
robot capsule *except the tool* against the contact capsules. One within the margin is a
breach, and the supervisor makes it a protective stop.

All pairs come from one call of ``capsule_distances`` (the K x M matrix, a few dozen
pairs): the monitor needs every pair's distance split by robot row and human column,
which Coal's closest-pair query does not give without reading all pairs back.
"""

from __future__ import annotations

import numpy as np

from handover.models.distance import capsule_distances
from handover.rt_loop.pipeline import TickOutputs

__all__ = ["ContactMonitor"]


class ContactMonitor:
    """``measure(q, segments, radii, contact, out)`` in contact mode; ``outside(out)``
    otherwise. Owns its own kinematics scratch (it runs at the commanded state)."""

    def __init__(self, model, margin_m: float) -> None:
        self.data = model.make_data()
        self.margin_m = float(margin_m)
        self.tool = model.tool_capsule_index     # None: no capsule is exempt
        self.capsule_names = tuple(c.name for c in model.capsules)
        body = np.ones(len(model.capsules), dtype=bool)
        if self.tool is not None:
            body[self.tool] = False
        self._body = body

    @staticmethod
    def outside(out: TickOutputs) -> None:
        """Not in contact mode: no exemption, the body distance is the full distance."""
        out.contact = False
        out.contact_distance = float("inf")
        out.body_distance = out.min_distance
        out.contact_breach = False

    def measure(self, q: np.ndarray, segments: np.ndarray, radii: np.ndarray,
                contact: np.ndarray, out: TickOutputs) -> None:
        """Distances at ``q`` to capsules ``segments``/``radii`` of which ``contact`` marks
        the contact parts: ``min_distance`` (every pair), ``contact_distance`` (tool to
        contact parts), ``body_distance`` (every other pair) and the breach verdict."""
        self.data.update(q)
        d, _, _ = capsule_distances(self.data.capsule_segments, self.data.capsule_radii,
                                    segments, radii)
        out.contact = True
        out.min_distance = float(d.min())
        body_to_contact = d[self._body][:, contact]
        others = d[:, ~contact]
        if self.tool is None:
            out.contact_distance = float("inf")
            tool_to_rest = np.inf
        else:
            out.contact_distance = float(d[self.tool, contact].min())
            tool_to_rest = others[self.tool].min() if others.size else np.inf
        nearest = float(body_to_contact.min())
        out.body_distance = float(min(nearest, others[self._body].min() if others.size
                                      else np.inf, tool_to_rest))
        out.contact_breach = nearest < self.margin_m
        if out.contact_breach:
            i, j = np.unravel_index(int(np.argmin(body_to_contact)), body_to_contact.shape)
            robot = np.flatnonzero(self._body)[i]
            human = np.flatnonzero(contact)[j]
            out.contact_breach_text = (
                f"robot capsule '{self.capsule_names[robot]}' {nearest * 1e3:.0f} mm from "
                f"contact capsule {human} (margin {self.margin_m * 1e3:.0f} mm; only the "
                f"tool may approach it)")
