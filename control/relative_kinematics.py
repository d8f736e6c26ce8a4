"""Relative kinematics of the closest robot/human capsule pairs, for SSA and JSSA.

For each pair from ``robot_human_distance`` (witness points on the capsule axes, normal,
gradient n^T J) this fills the relative position p = p_r - p_h, velocity, acceleration
and the zero-jerk part of the relative jerk:

    v = J q' - v_h,   a = J q'' + J' q' - a_h,   j_drift = 2 J' q'' + J'' q' - j_h  (j_h = 0)

The robot point is held fixed on its link (as the lab codes and the gradient do).
Velocity and acceleration come from one Pinocchio second-order forward-kinematics pass
(joint spatial velocity and classical acceleration moved to the point); no Jacobian is
needed because n^T J is already the distance gradient. Pinocchio has no third-order
kinematics, so j_drift is the forward difference of the point's acceleration along the
zero-jerk motion over ``eps`` = 1e-4 s (truncation ~ eps/2 * snap, far below the jerk
bounds; checked against a central difference in the tests).
The human point's velocity/acceleration interpolate its capsule's endpoint estimates.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

__all__ = ["PairKinematics", "RelativeKinematics"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class PairKinematics:
    """Preallocated per-pair buffers for up to ``k`` pairs; ``count`` are valid."""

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


def _segment_parameter(point: np.ndarray, seg: np.ndarray) -> float:
    axis = seg[1] - seg[0]
    length2 = float(axis @ axis)
    if length2 <= 1e-12:
        return 0.0
    return min(1.0, max(0.0, float((point - seg[0]) @ axis) / length2))


class RelativeKinematics:
    """Fills ``PairKinematics`` from a distance result; one instance per control thread."""

    def __init__(self, robot, *, with_jerk: bool, eps: float = 1e-4) -> None:
        self.robot = robot
        self.model = robot.pin_model
        self.with_jerk = with_jerk
        self.eps = float(eps)
        self._now = self.model.createData()
        self._ahead = self.model.createData()
        # Pinocchio joint per capsule, from the capsule's link frame (public model API)
        self._joint = [self.model.frames[robot.frame_id(c.link)].parentJoint for c in robot.capsules]
        self._radii = np.array([c.radius for c in robot.capsules])
        self._qpin = pin.neutral(self.model)
        self._idx_q = [self.model.joints[j].idx_q for j in range(1, self.model.njoints)]
        self._nq_j = [self.model.joints[j].nq for j in range(1, self.model.njoints)]
        self._va = np.zeros(self.model.nv)
        self._q_ahead = np.zeros(robot.nq)
        self._dq_ahead = np.zeros(robot.nq)
        if len(self._idx_q) != robot.nq or self.model.nv != robot.nq:
            raise ValueError("RelativeKinematics expects one 1-DoF joint per robot joint")

    def _to_pin(self, q: np.ndarray) -> np.ndarray:
        qp = self._qpin
        for i, (iq, nq) in enumerate(zip(self._idx_q, self._nq_j)):
            if nq == 1:
                qp[iq] = q[i]
            else:                      # continuous joint: (cos, sin)
                qp[iq] = np.cos(q[i])
                qp[iq + 1] = np.sin(q[i])
        return qp

    def fill(self, dist, human_segments: np.ndarray,
             human_radii: np.ndarray, human_vel: np.ndarray, human_acc: np.ndarray,
             q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, out: PairKinematics) -> None:
        """``dist`` = ``robot_human_distance`` result at (q, dq) and the given human."""
        model = self.model
        pin.forwardKinematics(model, self._now, self._to_pin(q), dq, ddq)
        if self.with_jerk:
            e = self.eps
            np.multiply(dq, e, out=self._q_ahead)
            self._q_ahead += q
            self._q_ahead += (0.5 * e * e) * ddq
            np.multiply(ddq, e, out=self._dq_ahead)
            self._dq_ahead += dq
            pin.forwardKinematics(model, self._ahead, self._to_pin(self._q_ahead), self._dq_ahead, ddq)
        count = min(len(dist.pairs), out.k)
        out.count = count
        for i in range(count):
            w = dist.pairs[i]
            kr, kh = w.robot_capsule, w.human_capsule
            jid = self._joint[kr]
            p_r = w.p_robot
            v_r, a_r = self._point_motion(self._now, jid, p_r)
            th = _segment_parameter(w.p_human, human_segments[kh])
            v_h = (1.0 - th) * human_vel[kh, 0] + th * human_vel[kh, 1]
            a_h = (1.0 - th) * human_acc[kh, 0] + th * human_acc[kh, 1]
            out.p[i] = p_r - w.p_human
            out.v[i] = v_r - v_h
            out.a[i] = a_r - a_h
            if self.with_jerk:
                p_ahead = self._point_on_link(self._ahead, jid, self._now, p_r)
                _, a_ahead = self._point_motion(self._ahead, jid, p_ahead)
                out.j_drift[i] = (a_ahead - a_r) / self.eps
            out.radius_sum[i] = self._radii[kr] + human_radii[kh]
            out.nJ[i] = w.gradient
            out.robot_capsule[i] = kr
            out.human_capsule[i] = kh
            out.distance[i] = w.distance

    def _point_motion(self, data, jid: int, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(velocity, classical acceleration) of world point p fixed on joint jid's body."""
        r = p - data.oMi[jid].translation
        vel = pin.getVelocity(self.model, data, jid, _LWA)
        acc = pin.getClassicalAcceleration(self.model, data, jid, _LWA)
        w = vel.angular
        wr = np.cross(w, r)
        return vel.linear + wr, acc.linear + np.cross(acc.angular, r) + np.cross(w, wr)

    @staticmethod
    def _point_on_link(data_new, jid: int, data_old, p: np.ndarray) -> np.ndarray:
        """Where the body-fixed point p (world, at data_old) is at data_new's configuration."""
        local = data_old.oMi[jid].actInv(p)
        return data_new.oMi[jid].act(local)
