"""Forward kinematics, point Jacobians and J-dot q-dot on Pinocchio, one pass per tick.

``RobotData.update(q, dq)`` runs Pinocchio's forward kinematics (with velocities when
``dq`` is given, accelerations zero) and the joint Jacobians once. All queries afterwards
read that pass (capsule endpoints are placed on first use):

- ``frame_pose`` / ``frame_position``: any frame of the model (links, flange, tool0, tcp);
- ``point_jacobian(k, p)``: the 3xN Jacobian of the world point ``p`` *held fixed on the
  link of capsule k* (what the distance gradient needs: n^T J);
- ``point_jdot_qdot(k, p)``: the same point's classical acceleration at ddq = 0, i.e.
  J-dot q-dot, which SSA/JSSA need in d-dot-dot.

World = the robot's ``base_link`` frame, metres, radians.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from handover.errors import ValidationError
from handover.models.robot import RobotModel

__all__ = ["RobotData", "orientation_error"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _skew(r: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross costs ~10 us per call on 3-vectors; this is the same product at ~1 us.
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


class RobotData:
    """Per-thread kinematic state of one ``RobotModel``; not thread-safe, cheap to create."""

    def __init__(self, robot: RobotModel) -> None:
        self.robot = robot
        self._model = robot.pin_model
        self._data = self._model.createData()
        cont = robot.continuous
        self._rev_idx = robot._pin_idx_q[~cont]
        self._rev_mask = ~cont
        self._cont_idx = robot._pin_idx_q[cont]
        self._cont_mask = cont.copy()
        self._has_continuous = bool(cont.any())
        self._q_pin = pin.neutral(self._model)
        self._zero_v = np.zeros(self._model.nv)
        self._joints_used = np.unique(robot._capsule_joint)
        self._cap_slot = np.searchsorted(self._joints_used, robot._capsule_joint)
        self._homog = np.zeros((len(self._joints_used), 4, 4))
        self._homog_fresh = False
        local = robot._capsule_local
        self._local_h = np.concatenate([local, np.ones(local.shape[:2] + (1,))], axis=2)
        self.q = np.zeros(robot.nq)
        self.dq: np.ndarray | None = None
        self._segments = np.zeros((len(robot.capsules), 2, 3))
        self._segments_fresh = False
        self.capsule_radii = robot._capsule_radii
        self.distance_scratch = None      # owned by handover.models.distance (Coal scene)
        self.update(np.where(cont, 0.0, np.clip(0.0, robot.q_lower, robot.q_upper)))

    @property
    def pin_data(self) -> pin.Data:
        """The Pinocchio Data of the last ``update`` (for Pinocchio algorithms on top)."""
        return self._data

    # ------------------------------------------------------------------ update
    def _to_pin(self, q: np.ndarray) -> np.ndarray:
        if not self._has_continuous:
            return q                          # same layout (the FANUC): nothing to convert
        qp = self._q_pin
        qp[self._rev_idx] = q[self._rev_mask]
        qc = q[self._cont_mask]
        qp[self._cont_idx] = np.cos(qc)
        qp[self._cont_idx + 1] = np.sin(qc)
        return qp

    def update(self, q, dq=None) -> None:
        """One kinematics pass at ``q`` (and joint velocity ``dq`` for the J-dot terms).

        Checks shape and finiteness only (cheap, every tick); joint limits are the
        caller's business (``robot.check_q`` for outside input).
        """
        q = np.asarray(q, dtype=float)
        nq = self.robot.nq
        if q.shape != (nq,) or not np.isfinite(q).all():
            raise ValidationError(f"q must be {nq} finite joint angles, got {q!r}",
                                  field="q", value=q, allowed=f"{nq} finite numbers")
        qp = self._to_pin(q)
        if dq is None:
            pin.computeJointJacobians(self._model, self._data, qp)
            self.dq = None
        else:
            dq = np.asarray(dq, dtype=float)
            if dq.shape != (nq,) or not np.isfinite(dq).all():
                raise ValidationError(f"dq must be {nq} finite joint velocities, got {dq!r}",
                                      field="dq", value=dq, allowed=f"{nq} finite numbers")
            pin.forwardKinematics(self._model, self._data, qp, dq, self._zero_v)
            pin.computeJointJacobians(self._model, self._data)
            self.dq = dq.copy()
        self.q = q.copy()
        self._segments_fresh = False
        self._homog_fresh = False

    def _joint_placements(self) -> np.ndarray:
        """(J, 4, 4) world placements of the joints that carry capsules (cached per update)."""
        if not self._homog_fresh:
            oMi = self._data.oMi
            for slot, jid in enumerate(self._joints_used):
                self._homog[slot] = oMi[int(jid)].homogeneous
            self._homog_fresh = True
        return self._homog

    @property
    def capsule_segments(self) -> np.ndarray:
        """(K, 2, 3) world endpoints of every robot capsule at the last ``update``.

        Computed on first use after each update (read-only view)."""
        if not self._segments_fresh:
            homog = self._joint_placements()
            # world endpoint = H_joint @ [p_local; 1] for both endpoints of every capsule
            placed = self._local_h @ homog[self._cap_slot].transpose(0, 2, 1)
            self._segments[...] = placed[..., :3]
            self._segments_fresh = True
        view = self._segments.view()
        view.flags.writeable = False
        return view

    def capsule_segment(self, capsule_index: int) -> np.ndarray:
        """(2, 3) world endpoints of one capsule (cheaper than all of ``capsule_segments``)."""
        if self._segments_fresh:
            return self._segments[capsule_index].copy()
        h = self._data.oMi[int(self.robot._capsule_joint[capsule_index])].homogeneous
        return self._local_h[capsule_index] @ h[:3].T

    # ------------------------------------------------------------------ frames
    def frame_pose(self, frame: str) -> tuple[np.ndarray, np.ndarray]:
        """(R (3, 3), p (3,)) of ``frame`` in the base frame at the last ``update``."""
        placement = pin.updateFramePlacement(self._model, self._data, self.robot.frame_id(frame))
        return placement.rotation.copy(), placement.translation.copy()

    def frame_position(self, frame: str) -> np.ndarray:
        return self.frame_pose(frame)[1]

    def frame_jacobian(self, frame: str) -> np.ndarray:
        """(6, nq) Jacobian of ``frame``: rows 0-2 origin velocity, 3-5 angular, base axes."""
        fid = self.robot.frame_id(frame)
        pin.updateFramePlacement(self._model, self._data, fid)
        return pin.getFrameJacobian(self._model, self._data, fid, _LWA)

    # ------------------------------------------------------------------ points on links
    # ``body`` is a capsule index (the point moves with that capsule's link) or the name
    # of any link or frame of the model.
    def _joint_and_offset(self, body: int | str, point_world) -> tuple[int, np.ndarray]:
        if isinstance(body, str):
            jid = self._model.frames[self.robot.frame_id(body)].parentJoint
        else:
            jid = int(self.robot._capsule_joint[body])
        return jid, np.asarray(point_world, dtype=float) - self._data.oMi[jid].translation

    def point_jacobian(self, capsule_index: int | str, point_world) -> np.ndarray:
        """(3, nq) Jacobian of the point at ``point_world`` moving rigidly with the link of
        capsule ``capsule_index`` (or with the link/frame of that name)."""
        jid, r = self._joint_and_offset(capsule_index, point_world)
        j6 = pin.getJointJacobian(self._model, self._data, jid, _LWA)
        # v_point = v_origin + w x r  =>  J_point = J_v - [r]x J_w
        return j6[:3] - _skew(r) @ j6[3:]

    def point_gradient(self, capsule_index: int | str, point_world, direction) -> np.ndarray:
        """(nq,) direction^T J(point): the rate of the point's motion along ``direction``
        per joint, i.e. the distance gradient n^T J for a unit normal n.

        Same value as ``direction @ point_jacobian(...)`` with one (6,) x (6, nq) product:
        n^T (J_v - [r]x J_w) = n^T J_v + (r x n)^T J_w.
        """
        jid, r = self._joint_and_offset(capsule_index, point_world)
        j6 = pin.getJointJacobian(self._model, self._data, jid, _LWA)
        n = np.asarray(direction, dtype=float)
        return np.concatenate([n, _cross(r, n)]) @ j6

    def point_jdot_qdot(self, capsule_index: int | str, point_world) -> np.ndarray:
        """(3,) classical acceleration of that body-fixed point at ddq = 0 (= J-dot q-dot)."""
        if self.dq is None:
            raise ValidationError("point_jdot_qdot needs the joint velocity: call update(q, dq)",
                                  field="dq", value=None, allowed="update(q, dq) first")
        jid, r = self._joint_and_offset(capsule_index, point_world)
        vel = pin.getVelocity(self._model, self._data, jid, _LWA)
        acc = pin.getAcceleration(self._model, self._data, jid, _LWA)
        w = vel.angular
        v_point = vel.linear + _cross(w, r)
        # Spatial acceleration moved to the point, plus w x v for the classical (d2p/dt2) one.
        return acc.linear + _cross(acc.angular, r) + _cross(w, v_point)

    def point_velocity(self, capsule_index: int | str, point_world) -> np.ndarray:
        """(3,) velocity of that body-fixed point (J dq); needs ``update(q, dq)``."""
        if self.dq is None:
            raise ValidationError("point_velocity needs the joint velocity: call update(q, dq)",
                                  field="dq", value=None, allowed="update(q, dq) first")
        return self.point_jacobian(capsule_index, point_world) @ self.dq


def orientation_error(R_current: np.ndarray, R_desired: np.ndarray) -> np.ndarray:
    """(3,) axis-angle vector (base axes) of the rotation taking ``R_current`` onto ``R_desired``.

    Driving the frame's angular velocity along this vector reduces the error; its norm
    is the angle between the two orientations (0..pi).
    """
    return pin.log3(np.asarray(R_desired, float) @ np.asarray(R_current, float).T)
