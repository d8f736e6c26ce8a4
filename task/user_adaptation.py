"""f(): user adaptation (paper section 3.2, eq. 4, Algorithm 1).

Given the delivery position p_G (from g()) and the person's capsules E, find the joint goal
q_g that keeps the tool centre point exactly at p_G (hard constraint) and minimises

    V(q) = -d(q, E) + lambda_w * ||e_w(q)||,

d the robot-human capsule distance, e_w the orientation error against the nominal
IK solution q_G = IK(x_G). Both solvers start from q_G and walk the null space of the
TCP position Jacobian, re-projecting onto FK_pos(q) = p_G after each step with ICOP
(closed form: q += J^T (J J^T + mu^2 I)^-1 (p_G - FK(q)), algorithms.md section 4).

- ``solve_adaptation`` (the default, "fast"): steepest descent of V projected into the
  null space (the gradient of d is n^T J at the witness points, soft-min over the closest
  pairs so the closest-pair switch does not zig-zag; the orientation term's gradient is
  -(e/|e|)^T J_w), backtracking line search from 0.1 rad, stop when V gains less than
  ``min_gain_m`` or the step shrinks below ``min_step_rad``. Joint limits are kept inside
  the step (joints at a limit pushing outward are frozen, ICOP clips).
- ``solve_lab_procedure``: the lab's procedure as published in its code (algorithms.md
  section 5): the first SVD null-space basis vector, sign-aligned with the first one,
  fixed alpha = 0.1 rad, 100 iterations in each direction, the best V kept. Used to check
  that the fast solver does not lose distance (``handover bench adapt``).

``build_adaptation`` exposes the problem (nominal q, objective, projection) for
inspection and tuning; ``adapt`` is f() for the common case. Both solvers are pure in
the sense the planner needs: the same inputs give the same q_g.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from handover.errors import NoSolutionFound, ValidationError
from handover.models import HumanCapsules, RobotData, RobotModel, capsule_distances, solve_ik
from handover.models.kinematics import orientation_error

__all__ = ["AdaptParams", "AdaptResult", "AdaptationProblem", "build_adaptation",
           "solve_adaptation", "solve_lab_procedure", "adapt"]


@dataclass(frozen=True)
class AdaptParams:
    """Tuning of f(). Distances in m, angles in rad; ``lambda_w`` in m per rad.

    The lab code weighs 0.95 d against 0.05 theta, i.e. lambda_w = 0.05 / 0.95.
    """

    lambda_w: float = 0.05 / 0.95
    # Human parts the tool is *meant* to come close to (the receiving arm): their pairs
    # with the tool capsule are left out of d. The tool's tip is pinned at the goal next
    # to the hand, so those distances are (nearly) fixed by g() and would only flatten V;
    # the null space adapts the links (paper 4.2: "adjusts the intermediate links").
    tool_contact_parts: tuple[str, ...] = ("hand_right", "forearm_right", "upper_arm_right")
    position_tol_m: float = 1e-5
    icop_iterations: int = 20
    icop_damping: float = 1e-3
    # fast solver
    max_iterations: int = 30
    step_rad: float = 0.1
    max_step_rad: float = 0.4
    min_step_rad: float = 2e-3
    max_backtracks: int = 5
    min_gain_m: float = 1e-4
    # Narrower joint limits than the model's (rad), e.g. the FANUC profile's software
    # limits that the daemon checks goals against; None: the model's own.
    q_lower: tuple[float, ...] | None = None
    q_upper: tuple[float, ...] | None = None
    pairs: int = 6
    softmin_m: float = 0.01
    explore_step_rad: float = 0.4
    explore_steps: int = 3
    # lab procedure
    lab_alpha_rad: float = 0.1
    lab_iterations: int = 100

    def __post_init__(self) -> None:
        for name in ("lambda_w", "position_tol_m", "step_rad", "min_step_rad", "min_gain_m",
                     "softmin_m", "lab_alpha_rad", "icop_damping", "explore_step_rad"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValidationError(f"{name} must be a finite value >= 0, got {v}",
                                      field=name, value=v, allowed=">= 0")
        for name in ("icop_iterations", "max_iterations", "pairs", "lab_iterations",
                     "explore_steps", "max_backtracks"):
            if getattr(self, name) < 1:
                raise ValidationError(f"{name} must be at least 1", field=name,
                                      value=getattr(self, name), allowed=">= 1")


@dataclass(frozen=True)
class AdaptResult:
    """The adapted joint goal and how it was found (times in seconds)."""

    method: str
    q_nominal: np.ndarray
    q_adapted: np.ndarray
    d_nominal: float
    d_adapted: float
    v_nominal: float
    v_adapted: float
    position_error_m: float
    orientation_error_rad: float
    iterations: int
    evaluations: int
    stop_reason: str
    ik_s: float
    search_s: float
    nominal_position_error_m: float = 0.0

    @property
    def solve_s(self) -> float:
        return self.ik_s + self.search_s

    def to_json(self) -> dict:
        return {
            "method": self.method,
            "q_nominal": self.q_nominal.tolist(), "q_adapted": self.q_adapted.tolist(),
            "d_nominal": self.d_nominal, "d_adapted": self.d_adapted,
            "distance_gain_m": self.d_adapted - self.d_nominal,
            "v_nominal": self.v_nominal, "v_adapted": self.v_adapted,
            "position_error_m": self.position_error_m,
            "nominal_position_error_m": self.nominal_position_error_m,
            "orientation_error_rad": self.orientation_error_rad,
            "iterations": self.iterations, "evaluations": self.evaluations,
            "stop_reason": self.stop_reason,
            "ik_ms": self.ik_s * 1e3, "search_ms": self.search_s * 1e3,
            "solve_ms": self.solve_s * 1e3,
        }


@dataclass
class _Eval:
    q: np.ndarray
    v: float
    d: float
    e_w: float


@dataclass
class AdaptationProblem:
    """One f() problem: robot, person, goal and the nominal IK solution q_G.

    ``project(q)`` is ICOP onto FK_pos(q) = goal and leaves ``data`` updated at the
    returned q; ``evaluate(q)`` then gives V, d and |e_w| there, ``gradient()`` dV/dq.
    """

    robot: RobotModel
    data: RobotData
    human: HumanCapsules
    goal: np.ndarray
    R_nominal: np.ndarray
    q_nominal: np.ndarray
    ik_s: float
    params: AdaptParams
    nominal_position_error_m: float = 0.0
    evaluations: int = field(default=0)

    def __post_init__(self) -> None:
        r = self.robot
        self._lo = np.where(r.continuous, -np.inf, r.q_lower)
        self._hi = np.where(r.continuous, np.inf, r.q_upper)
        if self.params.q_lower is not None:
            self._lo = np.maximum(self._lo, np.asarray(self.params.q_lower, float))
        if self.params.q_upper is not None:
            self._hi = np.minimum(self._hi, np.asarray(self.params.q_upper, float))
        self._ee = r.ee_frame
        self._mask = np.zeros((len(r.capsules), len(self.human.names)))
        tool = r.tool_capsule_index
        if tool is not None:
            for j, name in enumerate(self.human.names):
                # inflated parts are named "forearm_right+hand_right": all must be contact parts
                if set(name.split("+")) <= set(self.params.tool_contact_parts):
                    self._mask[tool, j] = np.inf

    # ----------------------------------------------------------------- pieces
    def clip(self, q: np.ndarray) -> np.ndarray:
        return np.clip(q, self._lo, self._hi)

    def within_limits(self, q: np.ndarray) -> bool:
        return bool(np.all(q >= self._lo) and np.all(q <= self._hi))

    def position_error(self) -> float:
        """|FK_pos - goal| at the configuration ``data`` was last updated with."""
        return float(np.linalg.norm(self.data.frame_position(self._ee) - self.goal))

    def project(self, q: np.ndarray) -> tuple[np.ndarray, float]:
        """ICOP: the closest-in-norm q on FK_pos(q) = goal, inside the limits.

        Returns (q, residual m); ``data`` is left updated at the returned q.
        """
        p = self.params
        q = self.clip(np.asarray(q, float))
        mu2 = p.icop_damping ** 2
        for _ in range(p.icop_iterations):
            self.data.update(q)
            err = self.goal - self.data.frame_position(self._ee)
            if float(err @ err) < p.position_tol_m ** 2:
                return q, float(np.linalg.norm(err))
            J = self.data.frame_jacobian(self._ee)[:3]
            q = self.clip(q + self._bounded_step(q, J, err, mu2))
        self.data.update(q)
        return q, self.position_error()

    def _bounded_step(self, q: np.ndarray, J: np.ndarray, err: np.ndarray, mu2: float
                      ) -> np.ndarray:
        """Minimum-norm step J^T (J J^T + mu^2 I)^-1 err over the joints that can move:
        a joint at its limit that the step pushes outward is frozen and the step re-solved
        (clipping it afterwards would turn the quadratic convergence into a crawl)."""
        step = J.T @ _solve_spd3(J @ J.T, mu2, err)
        out = (q + step < self._lo) | (q + step > self._hi)
        if not out.any():
            return step
        free = np.ones(q.size, bool)
        for _ in range(3):
            free &= ~out
            if free.sum() < 3:
                return step
            Jf = J[:, free]
            step = np.zeros(q.size)
            step[free] = Jf.T @ _solve_spd3(Jf @ Jf.T, mu2, err)
            out = ((q + step < self._lo) | (q + step > self._hi)) & free
            if not out.any():
                return step
        return step

    def distances(self) -> np.ndarray:
        """Surface distance of every robot x human capsule pair at the last update (K, M),
        the tool/receiving-hand pairs set to +inf."""
        dist, self._s, self._t = capsule_distances(
            self.data.capsule_segments, self.data.capsule_radii, self.human.segments,
            self.human.radii)
        return dist + self._mask

    def evaluate(self, q: np.ndarray) -> _Eval:
        """V, d and |e_w| at q; ``data`` must already be updated at q."""
        self.evaluations += 1
        self._dist = self.distances()
        d = float(self._dist.min()) if self._dist.size else float("inf")
        R, _ = self.data.frame_pose(self._ee)
        e_w = float(np.linalg.norm(orientation_error(R, self.R_nominal)))
        return _Eval(q, -d + self.params.lambda_w * e_w, d, e_w)

    def gradient(self) -> np.ndarray:
        """dV/dq at the last ``evaluate``: soft-min over the closest pairs of n^T J(p_robot)
        (so the closest-pair switch does not zig-zag), plus -(e/|e|)^T J_w for e_w."""
        p = self.params
        flat = self._dist.ravel()
        k = min(p.pairs, flat.size)
        best = np.argpartition(flat, k - 1)[:k]
        best = best[np.isfinite(flat[best])]
        m = self._dist.shape[1]
        d = flat[best]
        w = np.exp(-(d - d.min()) / max(p.softmin_m, 1e-9))
        w /= w.sum()
        grad_d = np.zeros(self.robot.nq)
        for weight, idx in zip(w, best):
            i, j = divmod(int(idx), m)
            seg_r, seg_h = self.data.capsule_segments[i], self.human.segments[j]
            p_r = seg_r[0] + self._s[i, j] * (seg_r[1] - seg_r[0])
            diff = p_r - (seg_h[0] + self._t[i, j] * (seg_h[1] - seg_h[0]))
            rho = float(np.linalg.norm(diff))
            if rho > 1e-9:
                grad_d += weight * ((diff / rho) @ self.data.point_jacobian(i, p_r))
        J6 = self.data.frame_jacobian(self._ee)
        R, _ = self.data.frame_pose(self._ee)
        e = orientation_error(R, self.R_nominal)
        n = float(np.linalg.norm(e))
        grad_e = -(e / n) @ J6[3:] if n > 1e-9 else np.zeros(self.robot.nq)
        return -grad_d + p.lambda_w * grad_e

    def _result(self, method: str, best: _Eval, nominal: _Eval, iterations: int,
                stop: str, t0: float) -> AdaptResult:
        search_s = time.perf_counter() - t0
        self.data.update(best.q)
        R, _ = self.data.frame_pose(self._ee)
        return AdaptResult(
            method=method, q_nominal=self.q_nominal.copy(), q_adapted=best.q.copy(),
            d_nominal=nominal.d, d_adapted=best.d, v_nominal=nominal.v, v_adapted=best.v,
            position_error_m=self.position_error(),
            orientation_error_rad=float(np.linalg.norm(orientation_error(R, self.R_nominal))),
            iterations=iterations, evaluations=self.evaluations, stop_reason=stop,
            ik_s=self.ik_s, search_s=search_s,
            nominal_position_error_m=self.nominal_position_error_m)

    def _nominal_eval(self) -> _Eval:
        self.data.update(self.q_nominal)
        return self.evaluate(self.q_nominal.copy())


def _solve_spd3(A: np.ndarray, mu2: float, b: np.ndarray) -> np.ndarray:
    """(A + mu2 I)^-1 b for a symmetric 3x3 A by Cramer's rule on Python floats: this runs
    a few hundred times per solve, where numpy.linalg.solve's call overhead (~20 us)
    would be most of the cost."""
    a00, a01, a02 = A[0, 0] + mu2, A[0, 1], A[0, 2]
    a11, a12, a22 = A[1, 1] + mu2, A[1, 2], A[2, 2] + mu2
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    b0, b1, b2 = b
    return np.array([c00 * b0 + c01 * b1 + c02 * b2,
                     c01 * b0 + c11 * b1 + c12 * b2,
                     c02 * b0 + c12 * b1 + c22 * b2]) / det


def build_adaptation(robot: RobotModel, human: HumanCapsules, goal, *, orientation=None,
                     q0=None, data: RobotData | None = None,
                     params: AdaptParams = AdaptParams(), rng=None) -> AdaptationProblem:
    """Solve the nominal IK q_G = IK(x_G) and set up the adaptation problem.

    ``goal`` is the TCP position in the base frame (m); ``orientation`` an optional 3x3
    rotation the IK should meet; ``q0`` the IK seed (the planner passes the current
    configuration so the nominal solution is the one the robot would reach anyway).
    Raises ``NoSolutionFound`` when the goal is out of reach.
    """
    goal = np.asarray(goal, float).reshape(-1)
    if goal.shape != (3,) or not np.all(np.isfinite(goal)):
        raise ValidationError(f"goal must be 3 finite coordinates (m), got {goal.tolist()}",
                              field="goal", value=goal.tolist(), allowed="3 finite numbers")
    if orientation is not None:
        orientation = np.asarray(orientation, float).reshape(3, 3)
    if q0 is not None:
        q0 = robot.check_q(q0, "q0")
    data = data or robot.make_data()
    t0 = time.perf_counter()
    ik = solve_ik(robot, goal, orientation=orientation, q0=q0, rng=rng)
    problem = AdaptationProblem(robot, data, human, goal, np.eye(3), np.asarray(ik.q, float),
                                0.0, params)
    q_nominal, residual = problem.project(ik.q)  # polish to the adaptation's tolerance
    ik_s = time.perf_counter() - t0
    if residual > 1e-3:
        raise NoSolutionFound(f"goal {goal.tolist()} not reached: {residual * 1e3:.1f} mm left",
                              residual=residual, q_best=q_nominal)
    data.update(q_nominal)
    R_nominal, _ = data.frame_pose(robot.ee_frame)
    problem.q_nominal = q_nominal
    problem.R_nominal = orientation if orientation is not None else R_nominal
    problem.ik_s = ik_s
    problem.nominal_position_error_m = residual
    return problem


def solve_adaptation(problem: AdaptationProblem) -> AdaptResult:
    """The fast solver: a coarse walk along the null space, then projected descent.

    The walk (the lab's first-basis-vector path with ``explore_step_rad`` steps,
    ``explore_steps`` each way) finds the basin; the descent refines it. Without the walk a
    local method stays at the nominal when V has its kink there (|e_w| = 0).
    """
    p = problem.params
    t0 = time.perf_counter()
    problem.evaluations = 0
    nominal = problem._nominal_eval()
    if not np.isfinite(nominal.d):  # no capsule of the person to keep away from
        return problem._result("fast", nominal, nominal, 0, "no_person", t0)
    current = _best_of_walks(problem, nominal, p.explore_step_rad, p.explore_steps)
    problem.data.update(current.q)
    problem.evaluate(current.q)
    step = p.step_rad
    stop, it = "max_iterations", 0
    for it in range(1, p.max_iterations + 1):
        accepted, step = _descent_step(problem, current, step)
        if accepted is None:
            stop = "step_too_small"
            break
        gain = current.v - accepted.v
        current = accepted
        step = min(step * 2.0, p.max_step_rad)
        if gain < p.min_gain_m:
            stop = "converged"
            break
    problem.data.update(current.q)
    return problem._result("fast", current, nominal, it, stop, t0)


def _descent_step(problem: AdaptationProblem, current: _Eval, step: float
                  ) -> tuple[_Eval | None, float]:
    """One backtracking step from ``current`` (``data`` and the last evaluation at it).

    Tries the descent direction in the null space of the position Jacobian; on a
    redundant arm, if that fails, the one in the null space of the full pose Jacobian
    (self-motion: no orientation cost, which gets past the kink of |e_w| at 0).
    """
    p = problem.params
    J6 = problem.data.frame_jacobian(problem.robot.ee_frame)
    grad = problem.gradient()
    bases = [J6[:3]] + ([J6] if problem.robot.nq > 6 else [])
    for J in bases:
        direction = _null_space_descent(problem, J, grad, current.q)
        trial_step = step
        for _ in range(p.max_backtracks if direction is not None else 0):
            if trial_step < p.min_step_rad:
                break
            q_try, residual = problem.project(current.q + trial_step * direction)
            if residual <= p.position_tol_m * 10:
                trial = problem.evaluate(q_try)
                if trial.v < current.v - 1e-7:
                    return trial, trial_step
            trial_step *= 0.5
        problem.data.update(current.q)
        problem.evaluate(current.q)
    return None, step


def _walk(problem: AdaptationProblem, q_start: np.ndarray, sign: float, alpha: float,
          steps: int):
    """The lab's path: ``steps`` steps of ``alpha`` along the first SVD basis vector of
    null(J_pos), sign-aligned with the first one, each re-projected by ICOP; yields the
    evaluated configurations that reach the goal inside the limits."""
    ee = problem.robot.ee_frame
    q = q_start.copy()
    first = None
    for _ in range(steps):
        problem.data.update(q)
        dq = np.linalg.svd(problem.data.frame_jacobian(ee)[:3])[2][3]
        if first is None:
            first = dq
        elif dq @ first < 0:
            dq = -dq
        q, residual = problem.project(_wrap_continuous(problem, q + sign * alpha * dq))
        if residual <= problem.params.position_tol_m * 10:
            yield problem.evaluate(q.copy())


def _null_space_descent(problem: AdaptationProblem, Jp: np.ndarray, grad: np.ndarray,
                        q: np.ndarray) -> np.ndarray | None:
    """Unit descent direction -grad projected into null(Jp), joints at a limit frozen."""
    free = np.ones(q.size, bool)
    for _ in range(2):  # freeze joints that the step would push through their limit
        Jf = Jp[:, free]
        g = grad[free]
        step = -(g - np.linalg.pinv(Jf) @ (Jf @ g))
        full = np.zeros(q.size)
        full[free] = step
        blocked = ((q <= problem._lo + 1e-9) & (full < 0)) | ((q >= problem._hi - 1e-9) & (full > 0))
        if not blocked.any():
            break
        free &= ~blocked
        if free.sum() <= 3:
            return None
    n = float(np.linalg.norm(full))
    return full / n if n > 1e-9 else None


def solve_lab_procedure(problem: AdaptationProblem) -> AdaptResult:
    """Algorithm 1 as the lab ran it: first null-space basis vector, alpha 0.1 rad,
    ``lab_iterations`` steps each way, best V kept (candidates that leave the joint limits
    or miss the position are not kept, the walk goes on)."""
    p = problem.params
    t0 = time.perf_counter()
    problem.evaluations = 0
    nominal = problem._nominal_eval()
    if not np.isfinite(nominal.d):
        return problem._result("lab", nominal, nominal, 0, "no_person", t0)
    best = _best_of_walks(problem, nominal, p.lab_alpha_rad, p.lab_iterations)
    return problem._result("lab", best, nominal, 2 * p.lab_iterations, "done", t0)


def _best_of_walks(problem: AdaptationProblem, start: _Eval, alpha: float, steps: int
                   ) -> _Eval:
    """The lowest-V configuration of ``start`` and the walks both ways from it."""
    best = start
    for sign in (1.0, -1.0):
        for trial in _walk(problem, start.q, sign, alpha, steps):
            if trial.v < best.v:
                best = trial
    return best


def _wrap_continuous(problem: AdaptationProblem, q: np.ndarray) -> np.ndarray:
    cont = problem.robot.continuous
    q = q.copy()
    q[cont] = (q[cont] + np.pi) % (2 * np.pi) - np.pi
    return q


def adapt(robot: RobotModel, human: HumanCapsules, goal, *, orientation=None, q0=None,
          method: Literal["fast", "lab"] = "fast", params: AdaptParams = AdaptParams(),
          data: RobotData | None = None, rng=None) -> AdaptResult:
    """f(x_G, E): the adapted joint goal for TCP position ``goal`` near person ``human``."""
    problem = build_adaptation(robot, human, goal, orientation=orientation, q0=q0,
                               data=data, params=params, rng=rng)
    if method == "fast":
        return solve_adaptation(problem)
    if method == "lab":
        return solve_lab_procedure(problem)
    raise ValidationError(f"unknown adaptation method '{method}'", field="method",
                          value=method, allowed="fast, lab")
