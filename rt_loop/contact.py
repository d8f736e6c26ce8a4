"""Contact mode's distances: the receiving arm may touch the robot, nothing else may.

A delivery goal names the human parts the tool is to come to (``contact_parts``: the
receiving arm, hand to shoulder). While it is tracked, the safety filter leaves out every
robot pair with those capsules (``TickInput.contact``) and keeps the whole robot off the
rest of the body, with the full margin, as outside contact mode; the daemon caps the
goal's speed at ``[safety] contact_speed_scale``. This monitor reports what the state
shows of it: the full minimum over every pair, the tool's distance to the contact parts
(``contact_distance``, allowed to be negative) and the distance over every other pair
(``body_distance``, the one the margin applies to).

Why every robot capsule, not only the tool: a hand taking an object from the gripper
closes around the tool, next to the flange and wrist, and approaches the robot's
forearm on the way. JSSA anticipates (k1 = 2 s), so any guarded pair with the receiving
hand made the arm back away from every take: with only the tool exempt, 0.34 rad off the
delivery pose; with the wrist and flange exempt too, the forearm still pushed the tool
5 cm away from the closing hand (demo runs). Transient contact of hand and forearm at a
capped speed is the collaborative mode the standards allow for exactly these body
regions (power and force limiting, ISO/TS 15066). The planner names the upper arm
too: it swings forward with the reach and made SSA back the Gen3 away.

Why no protective stop here: a stop on a link near the hand held the arm still while
the person's hand kept coming (a demo run spent 20 s stopped with the wrist inside the
reaching hand).
"""

from __future__ import annotations

import numpy as np

from handover.models.distance import capsule_distances
from handover.rt_loop.pipeline import TickOutputs

__all__ = ["ContactMonitor"]


class ContactMonitor:
    """``measure(q, segments, radii, contact, out)`` in contact mode; ``outside(out)``
    otherwise. Owns its own kinematics scratch (it runs at the commanded state)."""

    def __init__(self, model) -> None:
        self.data = model.make_data()
        self.tool = model.tool_capsule_index     # None: no tool, no contact distance

    @staticmethod
    def outside(out: TickOutputs) -> None:
        """Not in contact mode: no exemption, the body distance is the full distance."""
        out.contact = False
        out.contact_distance = float("inf")
        out.body_distance = out.min_distance

    def measure(self, q: np.ndarray, segments: np.ndarray, radii: np.ndarray,
                contact: np.ndarray, out: TickOutputs) -> None:
        """Distances at ``q`` to capsules ``segments``/``radii`` of which ``contact`` marks
        the contact parts: ``min_distance`` (every pair), ``contact_distance`` (tool to
        contact parts), ``body_distance`` (every other pair)."""
        self.data.update(q)
        d, _, _ = capsule_distances(self.data.capsule_segments, self.data.capsule_radii,
                                    segments, radii)
        out.contact = True
        out.min_distance = float(d.min())
        touching = contact.any()
        out.contact_distance = (float(d[self.tool, contact].min())
                                if self.tool is not None and touching else float("inf"))
        others = d[:, ~contact]
        out.body_distance = float(others.min()) if others.size else float("inf")
