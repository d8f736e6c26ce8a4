"""Inverse kinematics: damped least squares inside the joint limits, with random restarts.

Position-only (3 equations; the arm's redundancy is left free) or full pose (6). Each
iteration solves dq = J^T (J J^T + lambda^2 I)^-1 e (algorithms.md section 4), caps the step,
and clamps to the joint limits (continuous joints are wrapped to (-pi, pi]). An attempt
stops when the error is inside tolerance or stops improving; after ``restarts`` failed
attempts from random configurations ``NoSolutionFound`` carries the best residual and q.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from handover.errors import NoSolutionFound, ValidationError
from handover.models.kinematics import RobotData, orientation_error
from handover.models.robot import RobotModel

__all__ = ["IKResult", "solve_ik"]


@dataclass(frozen=True)
class IKResult:
    """A configuration ``q`` reaching the target within tolerance.

    ``position_error`` in m, ``orientation_error`` in rad (0 when not asked for),
    ``iterations`` summed over all attempts.
    """

    q: np.ndarray
    position_error: float
    orientation_error: float
    iterations: int


def _target(value, what: str, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape or not np.isfinite(arr).all():
        raise ValidationError(f"IK {what} must be a finite array of shape {shape}, got {value!r}",
                              field=what, value=value, allowed=f"shape {shape}")
    return arr


class _Attempt:
    """One damped-least-squares descent from a start configuration."""

    def __init__(self, robot: RobotModel, data: RobotData, frame: str, position: np.ndarray,
                 orientation: np.ndarray | None, damping: float, max_step: float) -> None:
        self.robot, self.data, self.frame = robot, data, frame
        self.position, self.orientation = position, orientation
        self.damping2, self.max_step = damping * damping, max_step
        self.lo = np.where(robot.continuous, -np.inf, robot.q_lower)
        self.hi = np.where(robot.continuous, np.inf, robot.q_upper)

    def error(self, q: np.ndarray) -> tuple[np.ndarray, float, float]:
        self.data.update(q)
        R, p = self.data.frame_pose(self.frame)
        e_pos = self.position - p
        if self.orientation is None:
            return e_pos, float(np.linalg.norm(e_pos)), 0.0
        e_rot = orientation_error(R, self.orientation)
        return np.concatenate([e_pos, e_rot]), float(np.linalg.norm(e_pos)), float(np.linalg.norm(e_rot))

    def direction(self, e: np.ndarray) -> np.ndarray:
        J = self.data.frame_jacobian(self.frame)[: e.size]
        dq = J.T @ np.linalg.solve(J @ J.T + self.damping2 * np.eye(e.size), e)
        norm = float(np.linalg.norm(dq))
        return dq * (self.max_step / norm) if norm > self.max_step else dq

    def moved(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        q_new = np.clip(q + dq, self.lo, self.hi)
        cont = self.robot.continuous
        q_new[cont] = np.mod(q_new[cont] + np.pi, 2 * np.pi) - np.pi
        return q_new

    def descend(self, q: np.ndarray, max_iterations: int, tol: float, orientation_tol: float):
        """Iterate from ``q``; return (q, position error, orientation error, iterations)."""
        e, ep, eo = self.error(q)
        for it in range(max_iterations):
            if ep <= tol and eo <= orientation_tol:
                return q, ep, eo, it
            dq = self.direction(e)
            for _ in range(6):                # backtracking: halve the step until it helps
                q_next = self.moved(q, dq)
                e_next, ep_next, eo_next = self.error(q_next)
                if ep_next + eo_next < ep + eo:
                    break
                dq = 0.5 * dq
            else:
                return q, ep, eo, it + 1      # no descent left: a limit or a local minimum
            q, e, ep, eo = q_next, e_next, ep_next, eo_next
        return q, ep, eo, max_iterations


def solve_ik(robot: RobotModel, position, *, orientation=None, q0=None, frame: str | None = None,
             restarts: int = 8, tol: float = 1e-4, orientation_tol: float = 1e-3,
             max_iterations: int = 300, damping: float = 1e-2, max_step: float = 0.3,
             rng: np.random.Generator | None = None) -> IKResult:
    """Joint angles putting ``frame`` (default ``robot.ee_frame``) at ``position`` (m, base frame).

    With ``orientation`` (a 3x3 rotation) the frame's orientation is matched too. The
    first attempt starts at ``q0`` (default: mid-range), then ``restarts`` attempts from
    random configurations. Raises ``NoSolutionFound`` when none gets inside ``tol``.
    """
    frame = frame or robot.ee_frame
    robot.frame_id(frame)
    position = _target(position, "position", (3,))
    orientation = None if orientation is None else _target(orientation, "orientation", (3, 3))
    rng = rng if rng is not None else np.random.default_rng(0)
    if q0 is None:
        q0 = np.where(robot.continuous, 0.0, 0.5 * (np.where(robot.continuous, 0.0, robot.q_lower)
                                                  + np.where(robot.continuous, 0.0, robot.q_upper)))
    q0 = robot.check_q(q0, what="q0")
    attempt = _Attempt(robot, robot.make_data(), frame, position, orientation, damping, max_step)

    best = (np.inf, q0, np.inf, np.inf)
    total = 0
    for start in [q0] + [robot.random_q(rng) for _ in range(restarts)]:
        q, ep, eo, iterations = attempt.descend(start.copy(), max_iterations, tol, orientation_tol)
        total += iterations
        if ep <= tol and eo <= orientation_tol:
            return IKResult(q=q, position_error=ep, orientation_error=eo, iterations=total)
        if ep + eo < best[0]:
            best = (ep + eo, q, ep, eo)
    _, q_best, ep_best, eo_best = best
    raise NoSolutionFound(
        f"no IK solution for {frame} at {np.round(position, 4).tolist()}"
        + (" with the given orientation" if orientation is not None else "")
        + f" within {tol} m / {orientation_tol} rad after {restarts + 1} attempts; best "
          f"residual {ep_best:.4g} m, {eo_best:.4g} rad", residual=ep_best, q_best=q_best)
