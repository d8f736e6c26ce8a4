"""Contact mode's distances: the robot's end may reach the receiving hand, every other pair counts.

A delivery goal names the human parts the tool is to come to (``contact_parts``). While
it is tracked, the safety filter leaves out the pairs of those capsules with the robot's
end (``RobotModel.end_capsules``: the tool, and the wrist and flange carrying it, which a
hand taking the object closes around; ``TickInput.tool_exempt``): JSSA / SSA keep the
forearm and the rest of the arm off the hand and the whole robot off the rest of the
body, as outside contact mode. This monitor reports what the state shows of it: the full
minimum over every pair, the tool's distance to the contact parts (``contact_distance``,
allowed to be negative) and the distance over every other pair (``body_distance``, the
one the margin applies to).

Why the wrist too: JSSA anticipates (k1 = 2 s): a hand closing on the tool at 0.6 m/s
also approaches the flange a few centimetres behind it, and guarding that pair made the
arm back away from every person reaching for the tool (a demo run: 0.34 rad off the
delivery pose while the hand took hold).

Why no protective stop here: the filter guards those pairs itself. A stop on a link
within the margin of the hand held the arm still while the person's hand kept coming
(a demo run spent 20 s stopped with the wrist inside the reaching hand); evading, as
outside contact mode, is what keeps the distance.

All pairs come from one call of ``capsule_distances`` (the K x M matrix, a few dozen
pairs): the monitor needs every pair's distance split by robot row and human column,
which the closest-pair query does not give without reading all pairs back.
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
        self.tool = model.tool_capsule_index     # None: no tool, nothing is exempt
        self.end = np.asarray(model.end_capsules, dtype=bool)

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
        if self.tool is None:
            out.contact_distance = float("inf")
            out.body_distance = out.min_distance
            return
        tool_row = d[self.tool]
        out.contact_distance = float(tool_row[contact].min()) if contact.any() else float("inf")
        guarded = d.copy()
        guarded[np.ix_(self.end, contact)] = np.inf
        out.body_distance = float(guarded.min())
