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
V = J_i q', A = J_i q'' + J_i' q' (three small matrix products for every pair), and
the point moves as
    v_p = v_o + w x p,   a_p = a_o + alpha x p + w x v_p,
    j_p = v_o'' + alpha' x p + 2 alpha x v_p + w x a_p.
Pinocchio has no third-order kinematics, so only the spatial (v_o'', alpha') = A' is a
forward difference of A along the zero-jerk motion over ``eps`` = 1e-4 s (truncation
~ eps/2 * snap, far below the jerk bounds; checked against a central difference in the
tests); the point terms are exact. This replaces one Python call per pair and joint
(the per-call overhead dominated the tick): the cost no longer grows with the pairs.

The jerk drift needs a second Pinocchio pass; JSSA asks for it (``ensure_jerk``) only
when some pair has phi >= 0, so ticks with nobody near skip it.
The human point's velocity/acceleration interpolate its capsule's endpoint estimates
at the witness parameter.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from handover.models.distance import ClosestPairs

__all__ = ["PairKinematics", "RelativeKinematics"]

# row-wise cross product a x b of (N, 3) arrays as one gather and one product:
# [a_y b_z, a_z b_x, a_x b_y] - [a_z b_y, a_x b_z, a_y b_x]; np.cross costs ~4x more here
_CROSS_A = np.array([1, 2, 0, 2, 0, 1])
_CROSS_B = np.array([2, 0, 1, 1, 2, 0])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    prod = a[:, _CROSS_A] * b[:, _CROSS_B]
    return prod[:, :3] - prod[:, 3:]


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
        self.robot_capsule = np.zeros(k, dtype=int)
        self.human_capsule = np.zeros(k, dtype=int)
        self.distance = np.zeros(k)
        self._pending = None                  # the RelativeKinematics owing j_drift

    def ensure_jerk(self) -> None:
        """Fill ``j_drift`` if it is still owed (one extra kinematics pass)."""
        source = self._pending
        if source is not None:
            self._pending = None
            source.fill_jerk(self)


class RelativeKinematics:
    """Fills ``PairKinematics`` from the closest pairs; one instance per control thread."""

    def __init__(self, robot, *, with_jerk: bool, eps: float = 1e-4) -> None:
        model = robot.pin_model
        if model.nv != robot.nq or model.njoints - 1 != robot.nq:
            raise ValueError("RelativeKinematics expects one 1-DoF joint per robot joint")
        self.robot = robot
        self.model = model
        self.with_jerk = with_jerk
        self.eps = float(eps)
        self._now = model.createData()
        self._ahead = model.createData()
        self._radii = np.array([c.radius for c in robot.capsules])
        # column mask per capsule: the joints that move the capsule's link
        self._mask = np.zeros((len(robot.capsules), model.nv))
        for c, jid in enumerate(robot._capsule_joint):
            for j in model.supports[int(jid)]:
                if j > 0:
                    self._mask[c, model.joints[j].idx_v] = 1.0
        self._pin_idx = np.asarray(robot._pin_idx_q)
        self._cont = np.asarray(robot.continuous, dtype=bool)
        self._qpin = pin.neutral(model)
        self._pairs = ClosestPairs(1)
        self._grad = np.zeros((1, 6))
        # state of the last fill that fill_jerk continues from
        self._q = np.zeros(robot.nq)
        self._dq = np.zeros(robot.nq)
        self._ddq = np.zeros(robot.nq)
        self._last = None

    def _to_pin(self, q: np.ndarray) -> np.ndarray:
        if not self._cont.any():
            return q                              # the same layout: nothing to convert
        qp = self._qpin
        rev = ~self._cont
        qp[self._pin_idx[rev]] = q[rev]
        qp[self._pin_idx[self._cont]] = np.cos(q[self._cont])
        qp[self._pin_idx[self._cont] + 1] = np.sin(q[self._cont])
        return qp

    def fill(self, dist, human_segments: np.ndarray,
             human_radii: np.ndarray, human_vel: np.ndarray, human_acc: np.ndarray,
             q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, out: PairKinematics) -> None:
        """From a ``robot_human_distance`` result (all of it, ``j_drift`` included)."""
        count = min(len(dist.pairs), out.k)
        if self._pairs.k < count:
            self._pairs = ClosestPairs(count)
        cp = self._pairs
        cp.count = count
        for i, w in enumerate(dist.pairs[:count]):
            cp.robot_capsule[i] = w.robot_capsule
            cp.human_capsule[i] = w.human_capsule
            cp.distance[i] = w.distance
            cp.p_robot[i] = w.p_robot
            cp.p_human[i] = w.p_human
            cp.normal[i] = w.normal
            seg = human_segments[w.human_capsule]
            axis = seg[1] - seg[0]
            length2 = float(axis @ axis)
            th = float((w.p_human - seg[0]) @ axis) / length2 if length2 > 1e-12 else 0.0
            cp.t_human[i] = min(max(th, 0.0), 1.0)
        self.fill_pairs(cp, human_radii, human_vel, human_acc, q, dq, ddq, out)
        out.ensure_jerk()

    def fill_pairs(self, pairs: ClosestPairs, human_radii: np.ndarray, human_vel: np.ndarray,
                   human_acc: np.ndarray, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
                   out: PairKinematics) -> None:
        """p, v, a and n^T J of ``pairs`` (``models.closest_pairs`` at q) into ``out``;
        with ``with_jerk`` the jerk drift is owed until ``out.ensure_jerk()``."""
        c = min(pairs.count, out.k)
        out.count = c
        out._pending = None
        if c == 0:
            return
        data = self._now
        pin.computeJointJacobiansTimeVariation(self.model, data, self._to_pin(q), dq)
        J, dJ = data.J, data.dJ
        rk = pairs.robot_capsule[:c]
        hk = pairs.human_capsule[:c]
        mask = self._mask[rk]
        dq_m = mask * dq
        ddq_m = mask * ddq
        vel = dq_m @ J.T                          # (c, 6): [v_o, w] of each pair's link
        acc = dq_m @ dJ.T + ddq_m @ J.T           # (c, 6): [a_o, alpha]
        p = pairs.p_robot[:c]
        n = pairs.normal[:c]
        w = vel[:, 3:]
        # w x p, alpha x p, n x p in one product
        first = _cross(np.concatenate((w, acc[:, 3:], n)), np.concatenate((p, p, p)))
        v_p = vel[:, :3] + first[:c]
        a_p = acc[:, :3] + first[c:2 * c] + _cross(w, v_p)
        # n^T J of the point: n^T J_v + (p x n)^T J_w on the link's columns
        if self._grad.shape[0] < c:
            self._grad = np.zeros((out.k, 6))
        grad = self._grad[:c]
        grad[:, :3] = n
        np.negative(first[2 * c:], out=grad[:, 3:])
        np.multiply(grad @ J, mask, out=out.nJ[:c])
        # the human witness moves with its capsule's endpoints
        t = pairs.t_human[:c, None]
        hv = human_vel[hk]
        ha = human_acc[hk]
        np.subtract(p, pairs.p_human[:c], out=out.p[:c])
        np.subtract(v_p, hv[:, 0] + t * (hv[:, 1] - hv[:, 0]), out=out.v[:c])
        np.subtract(a_p, ha[:, 0] + t * (ha[:, 1] - ha[:, 0]), out=out.a[:c])
        np.add(self._radii[rk], human_radii[hk], out=out.radius_sum[:c])
        out.robot_capsule[:c] = rk
        out.human_capsule[:c] = hk
        out.distance[:c] = pairs.distance[:c]
        if self.with_jerk:
            self._q[:] = q
            self._dq[:] = dq
            self._ddq[:] = ddq
            self._last = (mask, ddq_m, acc, w, p, v_p, a_p)
            out._pending = self

    def fill_jerk(self, out: PairKinematics) -> None:
        """j_drift of the pairs of the last ``fill_pairs`` (A' by a forward difference)."""
        c = out.count
        mask, ddq_m, acc, w, p, v_p, a_p = self._last
        e = self.eps
        q_a = self._q + e * self._dq + (0.5 * e * e) * self._ddq
        dq_a = self._dq + e * self._ddq
        data = self._ahead
        pin.computeJointJacobiansTimeVariation(self.model, data, self._to_pin(q_a), dq_a)
        acc_a = (mask * dq_a) @ data.dJ.T + ddq_m @ data.J.T
        snap = (acc_a - acc) / e                  # (c, 6): [v_o'', alpha']
        # alpha' x p, alpha x v_p, w x a_p
        terms = _cross(np.concatenate((snap[:, 3:], acc[:, 3:], w)),
                       np.concatenate((p, v_p, a_p)))
        out.j_drift[:c] = snap[:, :3] + terms[:c] + 2.0 * terms[c:2 * c] + terms[2 * c:]

