"""Relative kinematics of the closest robot/human capsule pairs, for SSA and JSSA.

For each pair (witness points on the capsule axes, normal; ``models.closest_pairs``)
this fills the relative position p = p_r - p_h, velocity, acceleration, the zero-jerk
part of the relative jerk and the distance gradient n^T J:

    v = J q' - v_h,   a = J q'' + J' q' - a_h,   j_drift = 2 J' q'' + J'' q' - j_h  (j_h = 0)

The robot point is held fixed on its link (as the lab codes and the gradient do).
All pairs at once, from one Pinocchio pass: ``computeJointJacobiansTimeVariation``
gives the whole-chain Jacobian J and its rate J' (WORLD frame: spatial twists at the
world origin). The link of pair i is reached by masking the columns outside its
joint's support, so its spatial velocity and acceleration at the origin are
V = J_i q', A = J_i q'' + J_i' q', and the point moves as
    v_p = v_o + w x p,   a_p = a_o + alpha x p + w x v_p,
    j_p = v_o'' + alpha' x p + 2 alpha x v_p + w x a_p.
Pinocchio has no third-order kinematics, so only the spatial (v_o'', alpha') = A' is a
forward difference of A along the zero-jerk motion over ``eps`` = 1e-4 s (truncation
~ eps/2 * snap, far below the jerk bounds; checked against a central difference in the
tests); the point terms are exact. The per-pair arithmetic is one compiled kernel
(``kernels.pair_motion``, ``kernels.jerk_drift``: ~1 us for six pairs instead of ~40 us
of numpy calls on 3-vectors); Pinocchio's J and J' are read through its own numpy views.

The jerk drift needs a second Pinocchio pass; JSSA asks for it (``ensure_jerk``) only
when some pair has phi >= 0, so ticks with nobody near skip it.
The human point's velocity/acceleration interpolate its capsule's endpoint estimates
at the witness parameter.

Sliding witnesses (``PairKinematics.slide``): the distance is a minimum over the witness
parameters, and a witness inside its segment slides along it as the capsules move, so
the true d'' is the fixed-witness one minus a non-negative term (``kernels._slide``, the
derivation in docs/control.md, "Sliding witnesses"). The filters subtract it; without it
an arm sliding along a body read as curving away from it.

Approach only (``approach_only``, on in the product): of the human point's velocity and
acceleration, the part along the normal that *opens* the gap is dropped; the part that
closes it and the tangential part stay. The estimates come from noisy skeletons: a tracker
that jitters or jumps produces a velocity away from the arm as often as one toward it, and
a phantom retreat reads as d' > 0, so phi < 0 and the filter let the arm run on toward
the person (a 6 cm jitter at 10 Hz then left the arm up to 5 cm inside the margin of the
next frame, and once in contact, measured on the FANUC stand-in). A person who really
steps back gains no clearance credit; the arm is merely no faster than for one standing.
The paper's filters use the estimate as it is; this is where we are deliberately more
conservative.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from handover.models.distance import ClosestPairs

__all__ = ["PairKinematics", "RelativeKinematics"]


def _parameter(point: np.ndarray, start: np.ndarray, axis: np.ndarray) -> float:
    """The segment parameter of ``point`` (a witness on the segment), in [0, 1]."""
    length2 = float(axis @ axis)
    t = float((point - start) @ axis) / length2 if length2 > 1e-12 else 0.0
    return min(max(t, 0.0), 1.0)


class PairKinematics:
    """Preallocated per-pair buffers for up to ``k`` pairs; ``count`` are valid.

    ``j_drift`` is valid after ``ensure_jerk()`` (filled lazily by the
    ``RelativeKinematics`` that wrote the rest; a hand-filled instance is complete).
    """

    def __init__(self, k: int, n: int) -> None:
        self.k = k
        self.count = 0
        self.p = np.zeros((k, 3))
        self.v = np.zeros((k, 3))
        self.a = np.zeros((k, 3))
        self.j_drift = np.zeros((k, 3))
        self.radius_sum = np.zeros(k)
        self.nJ = np.zeros((k, n))            # distance gradient n^T J per pair
        self.robot_capsule = np.zeros(k, dtype=np.int64)
        self.human_capsule = np.zeros(k, dtype=np.int64)
        self.distance = np.zeros(k)
        self.slide = np.zeros(k)              # the witnesses' sliding off d'' (kernels._slide)
        self._pending = None                  # the RelativeKinematics owing j_drift
        self._motion = np.zeros((k, 21))      # kernels.pair_motion's terms the jerk reuses
        self._snap = np.zeros((k, 6))

    def ensure_jerk(self) -> None:
        """Fill ``j_drift`` if it is still owed (one extra kinematics pass)."""
        source = self._pending
        if source is not None:
            self._pending = None
            source.fill_jerk(self)


class RelativeKinematics:
    """Fills ``PairKinematics`` from the closest pairs; one instance per control thread.

    ``update(q, dq)`` is the one Pinocchio pass of a tick (placements, J, J'); the pair
    query can place the robot capsules from ``pin_data`` after it, and
    ``fill_updated`` then reads the same pass. ``fill_pairs`` does both.
    """

    def __init__(self, robot, *, with_jerk: bool, eps: float = 1e-4,
                 approach_only: bool = True) -> None:
        from handover.control import kernels    # numba: loaded by the first instance built
        model = robot.pin_model
        if model.nv != robot.nq or model.njoints - 1 != robot.nq:
            raise ValueError("RelativeKinematics expects one 1-DoF joint per robot joint")
        self.robot = robot
        self.model = model
        self.with_jerk = with_jerk
        self.eps = float(eps)
        self.approach_only = bool(approach_only)
        self._motion_kernel = kernels.pair_motion
        self._ahead_kernel = kernels.ahead_state
        self._jerk_kernel = kernels.jerk_drift
        self._to_pin_kernel = kernels.joints_to_pin
        self._now = model.createData()
        self._ahead = model.createData()
        # Pinocchio's own views of J and J': they follow every pass on their Data
        self._J, self._dJ = self._now.J, self._now.dJ
        self._J_ahead, self._dJ_ahead = self._ahead.J, self._ahead.dJ
        self._radii = np.array([c.radius for c in robot.capsules])
        # column mask per capsule: the joints that move the capsule's link
        self._mask = np.zeros((len(robot.capsules), model.nv))
        for c, jid in enumerate(robot._capsule_joint):
            for j in model.supports[int(jid)]:
                if j > 0:
                    self._mask[c, model.joints[j].idx_v] = 1.0
        self._pin_idx = np.array(robot._pin_idx_q, dtype=np.int64)
        self._cont = np.array(robot.continuous, dtype=np.bool_)
        self._has_cont = bool(self._cont.any())
        self._qpin = pin.neutral(model)
        self._qpin_ahead = pin.neutral(model)
        self._pairs = ClosestPairs(1)
        # state of the last fill that fill_jerk continues from
        self._ddq = np.zeros(robot.nq)
        self._q_ahead = np.zeros(robot.nq)
        self._dq_ahead = np.zeros(robot.nq)
        self.warm_up()

    @property
    def pin_data(self):
        """The Pinocchio Data of the last ``update`` (joint placements for the pair query)."""
        return self._now

    def warm_up(self) -> None:
        """Run every kernel once on a dummy pair (compile or load them now, not in a tick)."""
        n = self.robot.nq
        zero = np.zeros(n)
        cp = ClosestPairs(1)
        cp.count = 1
        cp.normal[0] = (0.0, 0.0, 1.0)
        human = np.zeros((1, 2, 3))
        pk = PairKinematics(1, n)
        self.fill_pairs(cp, np.zeros(1), human, human, zero, zero, zero, pk)
        self._ahead_kernel(zero, zero, zero, self.eps, self._q_ahead, self._dq_ahead)
        self.fill_jerk(pk)

    def _to_pin(self, q: np.ndarray, out: np.ndarray) -> np.ndarray:
        if not self._has_cont:
            return q                              # the same layout: nothing to convert
        self._to_pin_kernel(q, self._pin_idx, self._cont, out)
        return out

    def update(self, q: np.ndarray, dq: np.ndarray) -> None:
        """The tick's kinematics pass at (q, dq): placements, J and J' (WORLD)."""
        pin.computeJointJacobiansTimeVariation(self.model, self._now, self._to_pin(q, self._qpin), dq)

    def fill(self, dist, human_segments: np.ndarray,
             human_radii: np.ndarray, human_vel: np.ndarray, human_acc: np.ndarray,
             q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, out: PairKinematics) -> None:
        """From a ``robot_human_distance`` result (all of it, ``j_drift`` included)."""
        count = min(len(dist.pairs), out.k)
        if self._pairs.k < count:
            self._pairs = ClosestPairs(count)
        cp = self._pairs
        cp.count = count
        self.update(q, dq)
        for i, w in enumerate(dist.pairs[:count]):
            cp.robot_capsule[i] = w.robot_capsule
            cp.human_capsule[i] = w.human_capsule
            cp.distance[i] = w.distance
            cp.p_robot[i] = w.p_robot
            cp.p_human[i] = w.p_human
            cp.normal[i] = w.normal
            start, cp.axis_robot[i] = self._robot_axis(w.robot_capsule)
            cp.s_robot[i] = _parameter(w.p_robot, start, cp.axis_robot[i])
            seg = human_segments[w.human_capsule]
            cp.axis_human[i] = seg[1] - seg[0]
            cp.t_human[i] = _parameter(w.p_human, seg[0], cp.axis_human[i])
        self.fill_updated(cp, human_radii, human_vel, human_acc, q, dq, ddq, out)
        out.ensure_jerk()

    def _robot_axis(self, capsule: int) -> tuple[np.ndarray, np.ndarray]:
        """World start point and axis of robot capsule ``capsule`` after ``update``."""
        placement = self._now.oMi[int(self.robot._capsule_joint[capsule])]
        local = self.robot._capsule_local[capsule]
        start, end = placement.act(local[0]), placement.act(local[1])
        return start, end - start

    def fill_pairs(self, pairs: ClosestPairs, human_radii: np.ndarray, human_vel: np.ndarray,
                   human_acc: np.ndarray, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
                   out: PairKinematics) -> None:
        """p, v, a and n^T J of ``pairs`` (``models.closest_pairs`` at q) into ``out``;
        with ``with_jerk`` the jerk drift is owed until ``out.ensure_jerk()``."""
        self.update(q, dq)
        self.fill_updated(pairs, human_radii, human_vel, human_acc, q, dq, ddq, out)

    def fill_updated(self, pairs: ClosestPairs, human_radii: np.ndarray, human_vel: np.ndarray,
                     human_acc: np.ndarray, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
                     out: PairKinematics) -> None:
        """``fill_pairs`` on the pass of the last ``update(q, dq)`` (same q and dq)."""
        c = min(pairs.count, out.k)
        out.count = c
        out._pending = None
        if c == 0:
            return
        self._motion_kernel(self._J, self._dJ, self._mask, dq, ddq, c, pairs.robot_capsule,
                            pairs.human_capsule, pairs.p_robot, pairs.p_human, pairs.normal,
                            pairs.s_robot, pairs.t_human, pairs.axis_robot, pairs.axis_human,
                            pairs.distance, human_vel, human_acc, self.approach_only,
                            self._radii, human_radii, out.p, out.v, out.a, out.nJ,
                            out.radius_sum, out.robot_capsule, out.human_capsule, out.distance,
                            out.slide, out._motion)
        if self.with_jerk:
            self._ahead_kernel(q, dq, ddq, self.eps, self._q_ahead, self._dq_ahead)
            self._ddq[:] = ddq
            out._pending = self

    def fill_jerk(self, out: PairKinematics) -> None:
        """j_drift of the pairs of the last ``fill_pairs`` (A' by a forward difference)."""
        pin.computeJointJacobiansTimeVariation(self.model, self._ahead,
                                               self._to_pin(self._q_ahead, self._qpin_ahead),
                                               self._dq_ahead)
        self._jerk_kernel(self._J_ahead, self._dJ_ahead, self._mask, self._dq_ahead, self._ddq,
                          out.count, out.robot_capsule, out._motion, self.eps, out._snap,
                          out.j_drift)
