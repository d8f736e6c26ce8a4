"""The implementations the compiled kernels replaced, frozen as test oracles.

Copied from the numpy/Python code of the control tick before the kernels
(``control/kernels.py``, ``models/capsule_kernels.py``) took over; the equivalence tests
(tests/test_control_kernels.py, tests/test_models_capsule_kernels.py) run both on the
same inputs. Only the class names changed (``Old*``); nothing here is used by the product.
Two rules came later and are written into both: ``OldRelativeKinematics`` counts the
human's motion along the pair normal only where it closes the gap (see
``RelativeKinematics``), and ``OldJSSA`` keeps the pairs inside the margin first when it
has more than ``max_constraints`` (see ``kernels.screen_pairs``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import daqp
import numpy as np
import pinocchio as pin
from handover.control.joint_bounds import JointLimits, _check_period, peak_after_cycle
from handover.control.jssa import JSSA
from handover.control.linear_limits import LinearLimit, row_matrix
from handover.control.qp import _INF, ProjectionResult, project_single
from handover.control.relative_kinematics import PairKinematics
from handover.control.safe_set import SafetyInput, SafetyOutput, SafetyResult
from handover.control.safety_index import (
    DistanceRates,
    jssa_constraint_terms,
    jssa_index,
    ssa_constraint_terms,
    ssa_index,
)
from handover.control.ssa import SSA
from handover.models.distance import (
    _TOUCHING,
    ClosestPairs,
    _closest_parameters,
    _closest_pass,
    _more_pairs,
    _scene,
    _touching_normal,
)
from handover.models.human import HumanCapsules
from handover.models.kinematics import RobotData


class OldJerkBox:
    """Admissible jerk interval per joint for the triple integrator at cycle ``dt``.

    For jerk u held for one cycle from (q, v, a): a+ = a + u dt, v+ = v + a dt + u dt^2/2,
    q+ = q + v dt + a dt^2/2 + u dt^3/6. The box keeps
      |u| <= j_max, |a+| <= a_max,
      v+ + max(a+, 0)^2 / (2 j_max) + j_max dt^2 / 8 <= v_max (and the mirror),
      q+ + peak_displacement(v+, a+) <= q_upper - position_pad (and the mirror).
    All are monotone in u: the velocity bound has a closed form, the position bound is
    found by bisection only for joints whose unrestricted bound fails (near a limit).
    ``position_pad`` (1e-3 rad) absorbs the difference between the continuous braking
    profile and its zero-order-hold version on the cycle grid (measured up to ~1e-4 rad).
    When even maximal braking cannot satisfy a bound (state already outside the viable
    set), the box collapses onto that braking jerk.
    """

    def __init__(self, limits: JointLimits, dt: float, position_pad: float = 1e-3) -> None:
        _check_period(dt)
        self.limits = limits
        self.dt = float(dt)
        self.position_pad = float(position_pad)
        self._n = limits.n
        self._J = limits.j_max.tolist()
        self._A = limits.a_max.tolist()
        self._V = limits.v_max.tolist()
        self._vpad = (limits.j_max * dt * dt / 8.0).tolist()   # discrete braking overshoot bound
        self._top = (limits.q_upper - position_pad).tolist()
        self._bottom = (limits.q_lower + position_pad).tolist()
        self._lo_list = [0.0] * self._n
        self._hi_list = [0.0] * self._n

    def compute(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
                lo_out: np.ndarray, hi_out: np.ndarray) -> bool:
        """Fill ``lo_out``/``hi_out``; return True when a limit (not just |u| <= j_max) binds.

        Plain floats per joint: for six or seven joints this is several times faster
        than numpy's per-call overhead.
        """
        dt = self.dt
        qs, vs, as_ = q.tolist(), dq.tolist(), ddq.tolist()
        binding = False
        lo_list = self._lo_list
        hi_list = self._hi_list
        for i in range(self._n):
            J, A, V = self._J[i], self._A[i], self._V[i]
            qi, vi, ai = qs[i], vs[i], as_[i]
            hi = min(J, (A - ai) / dt, self._velocity_bound(vi, ai, J, V, i))
            lo = max(-J, (-A - ai) / dt, -self._velocity_bound(-vi, -ai, J, V, i))
            if hi < J or lo > -J:
                binding = True
            top = self._top[i]
            if top < math.inf and self._reach(qi, vi, ai, A, J) > top \
                    and self._peak(qi, vi, ai, hi, A, J) > top:
                hi = self._largest_viable(qi, vi, ai, lo, hi, top, A, J)
                binding = True
            bottom = self._bottom[i]
            if bottom > -math.inf and self._reach(-qi, -vi, -ai, A, J) > -bottom \
                    and self._peak(-qi, -vi, -ai, -lo, A, J) > -bottom:
                lo = -self._largest_viable(-qi, -vi, -ai, -hi, -lo, -bottom, A, J)
                binding = True
            if lo > hi:       # outside the viable set: brake as hard as possible
                lo = hi = -J if vi > 0 else J
                binding = True
            lo_list[i] = lo
            hi_list[i] = hi
        lo_out[:] = lo_list
        hi_out[:] = hi_list
        return binding

    def _reach(self, q: float, v: float, a: float, A: float, J: float) -> float:
        """A cheap upper bound of ``_peak`` for any u <= J: when it stays below the limit,
        the exact (costlier) peak is not needed. After the cycle v+ <= vb, a+ <= ab;
        braking then never exceeds the speed vpk = vb + ab^2/(2J) and travels at most
        vpk (ab + A)/J while the acceleration ramps down to -A, then vpk^2/(2A)."""
        dt = self.dt
        q1 = q + v * dt + a * dt * dt / 2.0 + J * dt * dt * dt / 6.0
        vb = max(0.0, v + a * dt + J * dt * dt / 2.0)
        ab = max(0.0, a + J * dt)
        vpk = vb + ab * ab / (2.0 * J)
        return q1 + vpk * (ab + A) / J + vpk * vpk / (2.0 * A)

    def _velocity_bound(self, v: float, a: float, J: float, V: float, i: int) -> float:
        """Largest u with v+ + max(a+, 0)^2/(2J) + pad <= V (closed form in x = a+)."""
        dt = self.dt
        c = v + a * dt / 2.0 - V + self._vpad[i]
        if c <= 0.0:
            x = J * (-dt / 2.0 + math.sqrt(dt * dt / 4.0 - 2.0 * c / J))
        else:
            x = -2.0 * c / dt
        return (x - a) / dt

    def _peak(self, q: float, v: float, a: float, u: float, A: float, J: float) -> float:
        return peak_after_cycle(q, v, a, u, self.dt, A, J)

    def _largest_viable(self, q, v, a, lo, hi, top, A, J) -> float:
        """Largest u in [lo, hi] with peak(u) <= top (peak is increasing in u); lo if none."""
        if self._peak(q, v, a, lo, A, J) > top:
            return lo
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if self._peak(q, v, a, mid, A, J) <= top:
                lo = mid
            else:
                hi = mid
            if hi - lo < 1e-6:
                break
        return lo


class OldAccelBox:
    """Admissible acceleration interval per joint for the double integrator at cycle ``dt``.

    For acceleration u held one cycle from (q, v): v+ = v + u dt, q+ = q + (v + v+) dt/2.
    The box keeps |u| <= a_max, |v+| <= v_max and q+ + max(v+, 0)^2/(2 a_max) <= q_upper
    (and the mirror); every side has a closed form.
    """

    def __init__(self, limits: JointLimits, dt: float, position_pad: float = 1e-3) -> None:
        _check_period(dt)
        self.limits = limits
        self.dt = float(dt)
        self.position_pad = float(position_pad)
        self._top = np.where(np.isfinite(limits.q_upper), limits.q_upper - position_pad, np.inf)
        self._bottom = np.where(np.isfinite(limits.q_lower), limits.q_lower + position_pad, -np.inf)

    def compute(self, q: np.ndarray, dq: np.ndarray, lo_out: np.ndarray, hi_out: np.ndarray) -> bool:
        lim = self.limits
        dt = self.dt
        A, V = lim.a_max, lim.v_max
        x_hi = np.minimum(V, self._x_max(q, dq, self._top))
        x_lo = np.maximum(-V, -self._x_max(-q, -dq, -self._bottom))
        np.subtract(x_hi, dq, out=hi_out)
        hi_out /= dt
        np.subtract(x_lo, dq, out=lo_out)
        lo_out /= dt
        np.minimum(hi_out, A, out=hi_out)
        np.maximum(lo_out, -A, out=lo_out)
        binding = bool((hi_out < A).any() or (lo_out > -A).any())
        bad = lo_out > hi_out
        if bad.any():
            mid = np.where(dq[bad] > 0, -A[bad], A[bad])
            lo_out[bad] = mid
            hi_out[bad] = mid
            binding = True
        return binding

    def _x_max(self, q: np.ndarray, v: np.ndarray, top: np.ndarray) -> np.ndarray:
        """Largest v+ with q + (v + v+) dt/2 + max(v+,0)^2/(2A) <= top (inf for no limit)."""
        dt = self.dt
        A = self.limits.a_max
        with np.errstate(invalid="ignore"):
            room = top - q                                   # +inf for a continuous joint
            c = v * dt / 2.0 - room                          # x^2/(2A) + x dt/2 + c <= 0
            disc = np.maximum(dt * dt / 4.0 - 2.0 * c / A, 0.0)
            x_pos = A * (-dt / 2.0 + np.sqrt(disc))
            x_neg = 2.0 * room / dt - v
            x = np.where(c <= 0.0, x_pos, x_neg)
        return np.where(np.isfinite(room), x, np.inf)



def _brake_share(reach: np.ndarray) -> float:
    """The strongest joint's share less every other one's (linear_limits._brake_jerk)."""
    shares = [float(x) for x in reach if x > 0]
    return max(shares) - (sum(shares) - max(shares))

class OldLinearJerkRows:
    """Viable interval [lo_i, hi_i] of a_i . u (jerk u held one cycle ``dt``) per limit.

    hi is the largest a.u after which c+ + peak_displacement(c'+, c''+, A_c, J_c) <=
    upper - position_pad (bisection: the peak increases with a.u), the mirror for lo.
    A state the model cannot save gives hi = -J_c (brake c as the model does). The model
    is conservative for a large |c''| (it removes c'' at J_c only), so far from a limit its
    bound can conflict with the other side's; then the nearer limit's bound is kept.
    """

    def __init__(self, limits: JointLimits, linear: Sequence[LinearLimit], dt: float, *,
                 position_pad: float = 1e-3) -> None:
        self.linear = tuple(linear)
        self.dt = float(dt)
        self.K = row_matrix(self.linear, limits.n)
        self.h = len(self.linear)
        absK = np.abs(self.K)
        self._Kp = np.maximum(self.K, 0.0)
        self._Kn = np.minimum(self.K, 0.0)
        self._range = (absK @ limits.j_max).tolist()                 # largest |a.u| in the box
        self._J = [_brake_share(absK[i] * limits.j_max) for i in range(self.h)]
        self._A = [float((absK[i] * limits.a_max)[absK[i] > 0].min()) for i in range(self.h)]
        self._top = [lim.upper - position_pad for lim in self.linear]
        self._bottom = [lim.lower + position_pad for lim in self.linear]

    def compute(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, box_lo: np.ndarray,
                box_hi: np.ndarray, lo_out: np.ndarray, hi_out: np.ndarray) -> bool:
        """Fill ``lo_out``/``hi_out`` (h,) for the state and the joint box [box_lo, box_hi]
        of this cycle; True when some row cuts into that box.

        A row is never left disjoint from the box: when the box cannot reach it (a joint
        held by its own limit), it is moved to the nearest a.u the box reaches (brake c
        as hard as the joints are free to), so the projection keeps both hard."""
        binding = False
        c, v, a = (self.K @ q).tolist(), (self.K @ dq).tolist(), (self.K @ ddq).tolist()
        Kp, Kn = self._Kp, self._Kn
        reach_lo = (Kp @ box_lo + Kn @ box_hi).tolist()    # the a.u the box reaches
        reach_hi = (Kp @ box_hi + Kn @ box_lo).tolist()
        for i in range(self.h):
            R, J, A = self._range[i], self._J[i], self._A[i]
            hi = self._largest_viable(c[i], v[i], a[i], self._top[i], R, J, A)
            lo = -self._largest_viable(-c[i], -v[i], -a[i], -self._bottom[i], R, J, A)
            if lo > hi:          # the sides conflict: the nearer limit is the one that counts
                if self._top[i] - c[i] < c[i] - self._bottom[i]:
                    lo = -R
                else:
                    hi = R
            hi = max(hi, reach_lo[i])
            lo = min(lo, reach_hi[i])
            binding |= hi < reach_hi[i] or lo > reach_lo[i]
            lo_out[i] = lo
            hi_out[i] = hi
        return binding

    def _largest_viable(self, c: float, v: float, a: float, top: float, R: float, J: float,
                        A: float) -> float:
        """Largest a.u in [-J, R] whose peak stays <= top; R when the whole range does."""
        if peak_after_cycle(c, v, a, R, self.dt, A, J) <= top:
            return R
        lo, hi = -J, R
        if peak_after_cycle(c, v, a, lo, self.dt, A, J) > top:
            return lo
        while hi - lo > 1e-6 * R:
            mid = 0.5 * (lo + hi)
            if peak_after_cycle(c, v, a, mid, self.dt, A, J) <= top:
                lo = mid
            else:
                hi = mid
        return lo


_CROSS_A = np.array([1, 2, 0, 2, 0, 1])
_CROSS_B = np.array([2, 0, 1, 1, 2, 0])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    prod = a[:, _CROSS_A] * b[:, _CROSS_B]
    return prod[:, :3] - prod[:, 3:]


class OldRelativeKinematics:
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
        hv_p = hv[:, 0] + t * (hv[:, 1] - hv[:, 0])
        ha_p = ha[:, 0] + t * (ha[:, 1] - ha[:, 0])
        # (added with the kernels' approach-only rule: the human's motion along the normal
        # counts only where it closes the gap)
        hv_p = hv_p - np.minimum(np.sum(hv_p * n, axis=1), 0.0)[:, None] * n
        ha_p = ha_p - np.minimum(np.sum(ha_p * n, axis=1), 0.0)[:, None] * n
        np.subtract(p, pairs.p_human[:c], out=out.p[:c])
        np.subtract(v_p, hv_p, out=out.v[:c])
        np.subtract(a_p, ha_p, out=out.a[:c])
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

class _OldStep:
    """The safe-set filter's step before the kernels."""

    def step(self, inp: SafetyInput, out: SafetyOutput) -> SafetyResult:
        """One cycle: check the input, the index of every pair, project onto the active rows."""
        pk = inp.pairs
        count = pk.count
        if not self._inputs_finite(inp):
            self._stop(inp, out)
            return SafetyResult.ERROR_INPUT
        if count == 0:
            out.phi[:] = -np.inf
            out.active = 0
            out.max_slack = 0.0
            out.min_distance = np.inf
            return self.within_limits(inp, out)
        d, phi = self._index(pk, count)
        out.min_distance = float(d.min())
        out.phi[:] = -np.inf
        out.phi[:count] = phi
        out.max_slack = 0.0
        # A pair whose robot capsule the joints cannot move along the normal (the base,
        # the shoulder for a radial approach) gives a row L ~ 0 that no control can
        # satisfy; in the slack QP it would drive u to the box for nothing. Such pairs
        # are left out of the projection and watched: inside the margin they stop the robot.
        movable = np.abs(pk.nJ[:count]).sum(axis=1) >= self.min_gradient
        if bool((~movable & (pk.distance[:count] < self.margin)).any()):
            return self._protective_stop(inp, out)
        active = ((phi >= 0.0) | (d < self.margin)) & movable   # inside the margin: always
        m = int(np.count_nonzero(active))
        out.active = 0
        if m == 0:                    # nobody near: no rows, no jerk terms
            return self.within_limits(inp, out)
        rows = self._rows(pk, count)
        if rows is None:
            self._stop(inp, out)
            return SafetyResult.ERROR_INPUT
        L, S = rows
        if m > self.max_constraints:          # keep the most urgent pairs
            # (added with the kernels' rule: inside the margin first, nearest first, then
            # the largest phi; a stable sort keeps ties in pair order)
            inside = d < self.margin
            key = np.where(active & inside, -1e9 - (self.margin - d),
                           np.where(active, -phi, np.inf))
            order = np.argsort(key, kind="stable")[:self.max_constraints]
            active = np.zeros(count, dtype=bool)
            active[order] = True
            m = self.max_constraints
        out.active = m
        self._L[:m] = L[active]
        self._S[:m] = S[active]
        res = self.qp.solve(inp.u_ref, self._L, self._S, m, inp.lo, inp.hi, out.u,
                            inp.row_lo, inp.row_hi)
        if res == ProjectionResult.FAILED or not math.isfinite(float(out.u.sum())):
            return self._protective_stop(inp, out)
        if res == ProjectionResult.SLACK:
            out.max_slack = float(self.qp.last_slack[:m].max())
            return SafetyResult.SLACK
        return SafetyResult.PROJECTED

    def _inputs_finite(self, inp: SafetyInput) -> bool:
        """Every input finite (a sum is non-finite as soon as one term is: one check each).

        The jerk drift is checked where it is used (``_rows``): it is computed lazily."""
        c = inp.pairs.count
        pk = inp.pairs
        total = (inp.u_ref.sum() + inp.q.sum() + inp.dq.sum() + inp.ddq.sum() + pk.p[:c].sum()
                 + pk.v[:c].sum() + pk.a[:c].sum() + pk.nJ[:c].sum())
        return math.isfinite(float(total))


class OldJSSA(_OldStep, JSSA):
    def _index(self, pk, c: int):
        P = self.params
        self._rates = r = DistanceRates(pk.p[:c], pk.v[:c], pk.a[:c], pk.radius_sum[:c])
        return r.d, jssa_index(r.d, r.d1, r.d2, P.margin, P.k1, P.k2)

    def _rows(self, pk, c: int):
        """L u <= S of every pair; the jerk drift (a second kinematics pass) only now."""
        pk.ensure_jerk()
        j = pk.j_drift[:c]
        if not math.isfinite(float(j.sum())):
            return None
        P, r = self.params, self._rates
        d3_drift = r.third(pk.v[:c], pk.a[:c], j)
        return jssa_constraint_terms(r.d, r.d1, r.d2, d3_drift, pk.nJ[:c], P.k1, P.k2, P.eta)


class OldSSA(_OldStep, SSA):
    def _index(self, pk, c: int):
        P = self.params
        self._rates = r = DistanceRates(pk.p[:c], pk.v[:c], pk.a[:c], pk.radius_sum[:c])
        return r.d, ssa_index(r.d, r.d1, P.margin, P.k)

    def _rows(self, pk, c: int):
        P, r = self.params, self._rates
        return ssa_constraint_terms(r.d, r.d1, r.d2, pk.nJ[:c], P.k, P.eta)


def old_closest_pairs(data: RobotData, human: HumanCapsules, out: ClosestPairs) -> int:
    """The ``out.k`` closest pairs of the last ``data.update`` and ``human`` into ``out``.

    The same pairs, witness points, normals and distances as ``robot_human_distance(data,
    human, k=out.k)`` (a test checks it), computed for all pairs at once in numpy instead
    of one Python witness object per pair: the per-tick form for the control loop.
    Returns ``out.count`` (0 when the human has no capsules).
    """
    m = human.segments.shape[0]
    if m == 0:
        out.count = 0
        out.min_distance = float("inf")
        return 0
    scene = _scene(data, human)
    order = np.array(_more_pairs(scene, [_closest_pass(data, scene)], out.k), dtype=np.intp)
    c = len(order)
    hk, rk = np.divmod(order, scene.n_robot)
    # only the robot capsules in these pairs (usually two or three) are placed
    placed = {i: data.capsule_segment(i) for i in set(rk.tolist())}
    P = np.array([placed[i] for i in rk.tolist()])
    Q = human.segments[hk]
    u = P[:, 1] - P[:, 0]
    v = Q[:, 1] - Q[:, 0]
    w = P[:, 0] - Q[:, 0]
    s, t = _closest_parameters(np.vecdot(u, u), np.vecdot(u, v), np.vecdot(v, v),
                               np.vecdot(u, w), np.vecdot(v, w))
    p_r = P[:, 0] + s[:, None] * u
    p_h = Q[:, 0] + t[:, None] * v
    diff = p_r - p_h
    rho = np.sqrt(np.vecdot(diff, diff))
    touching = rho <= _TOUCHING
    normal = diff / np.where(touching, 1.0, rho)[:, None]
    for i in np.flatnonzero(touching):          # rare: axes touch, the rule of _witness
        normal[i] = _touching_normal(P[i], Q[i])
    out.count = c
    out.robot_capsule[:c] = rk
    out.human_capsule[:c] = hk
    np.subtract(rho, data.capsule_radii[rk], out=out.distance[:c])
    out.distance[:c] -= human.radii[hk]
    out.p_robot[:c] = p_r
    out.p_human[:c] = p_h
    out.normal[:c] = normal
    out.s_robot[:c] = s
    out.t_human[:c] = t
    out.min_distance = float(out.distance[0])
    return c


class OldSafetyProjection:
    """Preallocated QP for ``n`` controls and at most ``max_constraints`` constraints."""

    def __init__(self, n: int, max_constraints: int, weights=None, slack_weight: float = 1e4,
                 tolerance: float = 1e-9, fixed_rows: np.ndarray | None = None) -> None:
        self.n = int(n)
        self.max_constraints = int(max_constraints)
        self.K = np.zeros((0, n)) if fixed_rows is None else np.array(fixed_rows, dtype=float)
        self.h = h = self.K.shape[0]
        self.weights = np.ones(n) if weights is None else np.array(weights, dtype=float)
        self.slack_weight = float(slack_weight)
        self.tolerance = float(tolerance)
        self._H = np.diag(self.weights)
        self._f = np.zeros(n)
        self.last_slack = np.zeros(max_constraints)   # slack of the last solve (control units)
        # per active-constraint count m: preallocated hard / slack problems
        self._hard = {}
        self._soft = {}
        self._models: dict[int, daqp.Model] = {}       # DAQP workspaces of the hard problems
        self._A = {}
        self._no_rows = np.zeros(0)
        for m in range(0 if h else 1, max_constraints + 1):
            r = m + h
            self._hard[m] = (np.zeros(n + r), np.zeros(n + r), np.zeros(n + r, dtype=np.int32))
            A = np.zeros((r, n))
            A[m:] = self.K
            self._A[m] = A
            # slack problem: variables (u, s (m)); rows: m safe-set rows with their slack,
            # then the h fixed rows, hard
            hs = np.zeros((n + m, n + m))
            hs[:n, :n] = self._H
            hs[n:, n:] = np.eye(m) * self.slack_weight
            As = np.zeros((r, n + m))
            As[:m, n:] = -np.eye(m)
            As[m:, :n] = self.K
            self._soft[m] = (hs, np.zeros(n + m), As, np.zeros(n + m + r), np.zeros(n + m + r),
                             np.zeros(n + m + r, dtype=np.int32))

    def solve(self, u_ref: np.ndarray, L: np.ndarray, S: np.ndarray, m: int,
              lo: np.ndarray, hi: np.ndarray, u_out: np.ndarray,
              rlo: np.ndarray | None = None, rhi: np.ndarray | None = None) -> ProjectionResult:
        """Project ``u_ref`` onto {L[:m] u <= S[:m], lo <= u <= hi, rlo <= K u <= rhi}
        into ``u_out`` (``rlo``/``rhi``: the fixed rows' bounds, needed when K has rows)."""
        self.last_slack[:] = 0.0
        tol = self.tolerance
        inside_box = bool((u_ref >= lo).all() and (u_ref <= hi).all())
        if self.h == 0:
            rlo = rhi = self._no_rows
        if m == 0:
            np.clip(u_ref, lo, hi, out=u_out)          # W diagonal: the box projection
            if self._rows_hold(u_out, rlo, rhi):       # optimal without the rows: optimal
                return ProjectionResult.UNCHANGED if inside_box else ProjectionResult.PROJECTED
        else:
            Lm = L[:m]
            Sm = S[:m]
            if inside_box and self._rows_hold(u_ref, rlo, rhi) \
                    and bool((Lm @ u_ref <= Sm + tol).all()):
                u_out[:] = u_ref
                return ProjectionResult.UNCHANGED
            if m == 1:
                u = project_single(u_ref, Lm[0], float(Sm[0]), self.weights)
                if u is not None and bool((u >= lo).all() and (u <= hi).all()) \
                        and self._rows_hold(u, rlo, rhi):
                    u_out[:] = u
                    return ProjectionResult.PROJECTED
        Lm = L[:m]
        Sm = S[:m]
        if self._solve_hard(u_ref, Lm, Sm, m, lo, hi, u_out, rlo, rhi):
            return ProjectionResult.PROJECTED
        if self._solve_slack(u_ref, Lm, Sm, m, lo, hi, u_out, rlo, rhi):
            return ProjectionResult.SLACK
        return ProjectionResult.FAILED

    def _rows_hold(self, u: np.ndarray, rlo: np.ndarray, rhi: np.ndarray) -> bool:
        if self.h == 0:
            return True
        ku = self.K @ u
        tol = self.tolerance
        return bool((ku <= rhi + tol).all() and (ku >= rlo - tol).all())

    def _solve_hard(self, u_ref, Lm, Sm, m, lo, hi, u_out, rlo=None, rhi=None) -> bool:
        n = self.n
        if self.h == 0:
            rlo = rhi = self._no_rows
        bu, bl, sense = self._hard[m]
        bu[:n] = hi
        bl[:n] = lo
        bu[n:n + m] = Sm
        bl[n:n + m] = -_INF
        bu[n + m:] = rhi
        bl[n + m:] = rlo
        A = self._A[m]
        A[:m] = Lm
        np.multiply(self.weights, u_ref, out=self._f)
        self._f *= -1.0
        model = self._models.get(m)
        if model is None:                  # set up once per row count, then only updated
            model = self._models[m] = daqp.Model()
            if model.setup(self._H, self._f, A.copy(), bu, bl, sense)[0] < 0:
                del self._models[m]
                return False
        elif model.update(f=self._f, A=A, bupper=bu, blower=bl) < 0:
            return False
        x, _, exitflag, _ = model.solve()
        if exitflag != 1 or not np.isfinite(x).all():
            return False
        np.clip(x, lo, hi, out=u_out)      # only the solver's ~1e-9 tolerance on the box
        return True

    def _solve_slack(self, u_ref, Lm, Sm, m, lo, hi, u_out, rlo=None, rhi=None) -> bool:
        n = self.n
        if self.h == 0:
            rlo = rhi = self._no_rows
        H, f, A, bu, bl, sense = self._soft[m]
        norms = np.linalg.norm(Lm, axis=1)
        norms[norms == 0.0] = 1.0
        A[:m, :n] = Lm / norms[:, None]                # row i: L_i/|L_i| u - s_i <= S_i/|L_i|
        f[:n] = -self.weights * u_ref
        bu[:n] = hi
        bl[:n] = lo
        bu[n:n + m] = _INF                             # s >= 0
        bl[n:n + m] = 0.0
        bu[n + m:n + 2 * m] = Sm / norms
        bl[n + m:n + 2 * m] = -_INF
        bu[n + 2 * m:] = rhi
        bl[n + 2 * m:] = rlo
        x, _, exitflag, _ = daqp.solve(H, f, A, bu, bl, sense)
        if exitflag != 1 or not np.isfinite(x).all():
            return False
        np.clip(x[:n], lo, hi, out=u_out)  # only the solver's ~1e-9 tolerance on the box
        self.last_slack[:m] = x[n:]
        return True
