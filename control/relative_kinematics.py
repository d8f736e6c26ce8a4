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


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (K, 3) arrays; np.cross costs ~10x more at this size."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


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
        if count == 0:
            return
        pairs = dist.pairs[:count]
        kr = [w.robot_capsule for w in pairs]
        kh = [w.human_capsule for w in pairs]
        p_r = np.array([w.p_robot for w in pairs])
        p_h = np.array([w.p_human for w in pairs])
        joints = [self._joint[k] for k in kr]
        uniq = sorted(set(joints))               # pairs share links: one lookup per joint
        idx = [uniq.index(j) for j in joints]
        rot, org, W, V, AL, AO = self._gather(self._now, uniq)
        R = p_r - org[idx]
        if self.with_jerk:
            # the same body-fixed points at the configuration eps later: r_ahead = R_a R^T r
            local = np.einsum("kji,kj->ki", rot[idx], R)
            rot_a, _, W_a, V_a, AL_a, AO_a = self._gather(self._ahead, uniq)
            R = np.concatenate([R, np.einsum("kij,kj->ki", rot_a[idx], local)])
            idx2 = idx + [i + len(uniq) for i in idx]
            W, V = np.concatenate([W, W_a])[idx2], np.concatenate([V, V_a])[idx2]
            AL, AO = np.concatenate([AL, AL_a])[idx2], np.concatenate([AO, AO_a])[idx2]
        else:
            W, V, AL, AO = W[idx], V[idx], AL[idx], AO[idx]
        # v = v_o + w x r,  a = a_o + alpha x r + w x (w x r), all pairs at once
        wr = _cross(W, R)
        vel = V + wr
        acc = AO + _cross(AL, R) + _cross(W, wr)
        # the human witness moves with its capsule's endpoints (linear interpolation)
        seg = human_segments[kh]
        axis = seg[:, 1] - seg[:, 0]
        length2 = np.einsum("ki,ki->k", axis, axis)
        th = np.einsum("ki,ki->k", p_h - seg[:, 0], axis) / np.maximum(length2, 1e-12)
        th = np.where(length2 > 1e-12, np.clip(th, 0.0, 1.0), 0.0)[:, None]
        v_h = (1.0 - th) * human_vel[kh, 0] + th * human_vel[kh, 1]
        a_h = (1.0 - th) * human_acc[kh, 0] + th * human_acc[kh, 1]
        out.p[:count] = p_r - p_h
        out.v[:count] = vel[:count] - v_h
        out.a[:count] = acc[:count] - a_h
        if self.with_jerk:
            np.subtract(acc[count:], acc[:count], out=out.j_drift[:count])
            out.j_drift[:count] /= self.eps
        out.radius_sum[:count] = self._radii[kr] + human_radii[kh]
        out.nJ[:count] = [w.gradient for w in pairs]
        out.robot_capsule[:count] = kr
        out.human_capsule[:count] = kh
        out.distance[:count] = [w.distance for w in pairs]

    def _gather(self, data, joints):
        """Per joint: rotation, origin, angular/linear velocity, classical acceleration (LWA)."""
        model = self.model
        rot, org, w, v, al, ao = [], [], [], [], [], []
        for jid in joints:
            vel = pin.getVelocity(model, data, jid, _LWA)
            acc = pin.getClassicalAcceleration(model, data, jid, _LWA)
            placement = data.oMi[jid]
            rot.append(placement.rotation)
            org.append(placement.translation)
            w.append(vel.angular)
            v.append(vel.linear)
            al.append(acc.angular)
            ao.append(acc.linear)
        return (np.array(rot), np.array(org), np.array(w), np.array(v), np.array(al), np.array(ao))
