"""Contact mode's distance monitor: the tool may reach the receiving hand, nothing else may.

A delivery goal names the human parts the tool is to come to (``contact_parts``). While
it is tracked, the safety filter sees the human without those capsules (so JSSA / SSA
keep every robot link clear of the rest of the body and do not push the tool away from
the hand it must reach), and this monitor watches what the filter no longer does: every
robot capsule *except the tool* against the contact capsules. One within the margin is a
breach, and the supervisor makes it a protective stop.

A stop reacting to the margin itself would land inside it: at a contact goal's speed the
wrist covers several centimetres while braking (the rt-contact test measured a link
1.6 cm *into* the hand). So the breach is judged where the arm would come to rest if it
braked now, too: ruckig's time-optimal jerk-limited stop (velocity interface, target
velocity 0, per joint) from the current state under the tracking limits gives that rest
position in about a microsecond, and a link within the margin there is a breach already.

All pairs come from one call of ``capsule_distances`` (the K x M matrix, a few dozen
pairs): the monitor needs every pair's distance split by robot row and human column,
which Coal's closest-pair query does not give without reading all pairs back.
"""

from __future__ import annotations

import numpy as np
from ruckig import ControlInterface, InputParameter, Ruckig, Synchronization, Trajectory

from handover.control.joint_bounds import JointLimits
from handover.models.distance import capsule_distances
from handover.rt_loop.pipeline import TickOutputs

__all__ = ["ContactMonitor"]


class ContactMonitor:
    """``measure(q, dq, ddq, segments, radii, contact, out)`` in contact mode;
    ``outside(out)`` otherwise. Owns its own kinematics scratch (it runs at the commanded
    state); ``braking(limits)`` sets the limits the rest position is computed under."""

    def __init__(self, model, margin_m: float, limits: JointLimits | None = None) -> None:
        self.data = model.make_data()
        self._rest_data = model.make_data()
        n = model.nq
        self._otg = Ruckig(n)
        self._stop = InputParameter(n)
        self._stop.control_interface = ControlInterface.Velocity
        self._stop.synchronization = Synchronization.No
        self._stop.target_velocity = np.zeros(n)
        self._stop.target_acceleration = np.zeros(n)
        self._trajectory = Trajectory(n)
        self._a_max = np.full(n, np.inf)
        self.braking(limits or JointLimits.from_robot(model))
        self.margin_m = float(margin_m)
        self.tool = model.tool_capsule_index     # None: no capsule is exempt
        self.capsule_names = tuple(c.name for c in model.capsules)
        body = np.ones(len(model.capsules), dtype=bool)
        if self.tool is not None:
            body[self.tool] = False
        self._body = body

    def braking(self, limits: JointLimits) -> None:
        """The v/a/j limits the robot brakes under (the pipeline's command limits)."""
        self._stop.max_velocity = limits.v_max
        self._stop.max_acceleration = limits.a_max
        self._stop.max_jerk = limits.j_max
        self._a_max = np.asarray(limits.a_max, dtype=float)

    def rest_position(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """Where the arm comes to rest if it brakes now (time-optimal, jerk-limited)."""
        stop = self._stop
        stop.current_position = q
        stop.current_velocity = dq
        stop.current_acceleration = np.clip(ddq, -self._a_max, self._a_max)
        if self._otg.calculate(stop, self._trajectory).value < 0:
            # ruckig refused the state: the plain constant-deceleration stop, no jerk ramp
            return q + dq * np.abs(dq) / (2.0 * self._a_max)
        position, _, _ = self._trajectory.at_time(self._trajectory.duration)
        return np.asarray(position)

    @staticmethod
    def outside(out: TickOutputs) -> None:
        """Not in contact mode: no exemption, the body distance is the full distance."""
        out.contact = False
        out.contact_distance = float("inf")
        out.body_distance = out.min_distance
        out.contact_breach = False

    def measure(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, segments: np.ndarray,
                radii: np.ndarray, contact: np.ndarray, out: TickOutputs) -> None:
        """Distances at ``q`` to capsules ``segments``/``radii`` of which ``contact`` marks
        the contact parts: ``min_distance`` (every pair), ``contact_distance`` (tool to
        contact parts), ``body_distance`` (every other pair); and the breach verdict, at
        ``q`` and at the rest position of a brake from (``q``, ``dq``, ``ddq``)."""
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
        where = "now"       # the event text has 96 bytes: keep it short
        if not out.contact_breach:
            self._rest_data.update(self.rest_position(q, dq, ddq))
            d_rest, _, _ = capsule_distances(self._rest_data.capsule_segments,
                                             self._rest_data.capsule_radii, segments, radii)
            body_to_contact = d_rest[self._body][:, contact]
            nearest = float(body_to_contact.min())
            out.contact_breach = nearest < self.margin_m
            where = "at rest"
        if out.contact_breach:
            self._explain(body_to_contact, nearest, contact, where, out)

    def _explain(self, body_to_contact: np.ndarray, nearest: float, contact: np.ndarray,
                 where: str, out: TickOutputs) -> None:
        i, j = np.unravel_index(int(np.argmin(body_to_contact)), body_to_contact.shape)
        robot = np.flatnonzero(self._body)[i]
        human = np.flatnonzero(contact)[j]
        out.contact_breach_text = (
            f"'{self.capsule_names[robot]}' {nearest * 1e3:.0f} mm from contact capsule "
            f"{human} {where}; margin {self.margin_m * 1e3:.0f} mm, only the tool may be closer")
