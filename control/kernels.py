"""Compiled kernels of the control tick: viable jerk bounds, pair kinematics, safety rows.

Why compiled (``models/jit.py``): each of these was a few dozen numpy calls or a Python
loop over six joints or six pairs, on arrays of 3 to 40 numbers, so the 8 ms tick spent
its time in interpreter overhead (cProfile: ~300 us median, most of it outside any
arithmetic). No library computes these quantities for our layout. Each kernel is the
loop the Python code did, over preallocated arrays, in the same order of operations;
tests compare every kernel with the numpy/Python implementation it replaced
(tests/control_reference.py) and with Pinocchio.

Users bind the kernels at construction and run them once on their own buffers
(``warm_up``), so compiling or loading numba's cache never happens in a real-time tick.

Layouts shared with the callers:
- pair ``motion`` scratch (k, 21): the link's spatial acceleration at the world origin
  [0:6] (a_o, alpha) and velocity [6:12] (v_o, w), the robot witness p [12:15], its
  velocity v_p [15:18] and acceleration a_p [18:21] (what the jerk drift reuses); ``snap``
  (k, 6): the jerk drift's A' scratch;
- pair ``rates`` scratch (k, 8): rho, n (3), d', n.a, |v|^2 - d'^2 (>= 0), d'' (the
  ``safety_index.DistanceRates`` terms).
"""

from __future__ import annotations

import math

from handover.control import joint_bounds as _jb
from handover.control.safe_set import (SCREEN_ACTIVE, SCREEN_BAD_INPUT, SCREEN_INACTIVE,
                                       SCREEN_NO_PAIRS, SCREEN_STOP)
from handover.control.safety_index import RHO_MIN
from handover.models.jit import kernel

__all__ = ["jerk_box", "reach", "accel_box", "linear_rows", "peak_displacement", "peak_after_cycle", "joints_to_pin",
           "pair_motion", "ahead_state", "jerk_drift", "screen_pairs", "constraint_rows",
           "hard_problem_data", "projection_shortcuts", "clip_solution", "finite_state",
           "goal_inside", "clip_into", "rows_hold", "integrate_jerk", "next_state"]

# --------------------------------------------------------------------- viable jerk bounds
peak_displacement = kernel(_jb.peak_displacement)


@kernel
def peak_after_cycle(q, v, a, u, dt, a_max, j_max):
    """``joint_bounds.peak_after_cycle`` (same formula, calling the compiled peak)."""
    a1 = a + u * dt
    v1 = v + a * dt + u * dt * dt / 2.0
    q1 = q + v * dt + a * dt * dt / 2.0 + u * dt * dt * dt / 6.0
    return q1 + peak_displacement(v1, a1, a_max, j_max)


@kernel
def reach(q, v, a, A, J, dt):
    """``JerkBox._reach``: a cheap upper bound of the peak for any u <= J."""
    q1 = q + v * dt + a * dt * dt / 2.0 + J * dt * dt * dt / 6.0
    vb = max(0.0, v + a * dt + J * dt * dt / 2.0)
    ab = max(0.0, a + J * dt)
    vpk = vb + ab * ab / (2.0 * J)
    return q1 + vpk * (ab + A) / J + vpk * vpk / (2.0 * A)


@kernel
def _velocity_bound(v, a, J, V, vpad, dt):
    """Largest u with v+ + max(a+, 0)^2/(2J) + pad <= V (closed form in x = a+)."""
    c = v + a * dt / 2.0 - V + vpad
    if c <= 0.0:
        x = J * (-dt / 2.0 + math.sqrt(dt * dt / 4.0 - 2.0 * c / J))
    else:
        x = -2.0 * c / dt
    return (x - a) / dt


@kernel
def _largest_viable_joint(q, v, a, lo, hi, top, A, J, dt):
    """Largest u in [lo, hi] with peak(u) <= top (bisection, peak increasing in u); lo if none."""
    if peak_after_cycle(q, v, a, lo, dt, A, J) > top:
        return lo
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if peak_after_cycle(q, v, a, mid, dt, A, J) <= top:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-6:
            break
    return lo


@kernel
def jerk_box(q, dq, ddq, j_max, a_max, v_max, vpad, top, bottom, dt, lo_out, hi_out):
    """``JerkBox.compute``: the viable jerk interval of every joint; True when a limit binds."""
    binding = False
    for i in range(q.shape[0]):
        J, A, V = j_max[i], a_max[i], v_max[i]
        qi, vi, ai = q[i], dq[i], ddq[i]
        hi = min(J, (A - ai) / dt, _velocity_bound(vi, ai, J, V, vpad[i], dt))
        lo = max(-J, (-A - ai) / dt, -_velocity_bound(-vi, -ai, J, V, vpad[i], dt))
        if hi < J or lo > -J:
            binding = True
        if lo > hi:
            lo = hi = _back_under_speed_limit(vi, ai, J, A, V, dt)
        t = top[i]
        if t < math.inf and reach(qi, vi, ai, A, J, dt) > t \
                and peak_after_cycle(qi, vi, ai, hi, dt, A, J) > t:
            hi = _largest_viable_joint(qi, vi, ai, lo, hi, t, A, J, dt)
            binding = True
        b = bottom[i]
        if b > -math.inf and reach(-qi, -vi, -ai, A, J, dt) > -b \
                and peak_after_cycle(-qi, -vi, -ai, -lo, dt, A, J) > -b:
            lo = -_largest_viable_joint(-qi, -vi, -ai, -hi, -lo, -b, A, J, dt)
            binding = True
        if lo > hi:       # past a position bound's braking curve: brake as hard as the
            # jerk and the acceleration bound allow
            lo = hi = max(-J, (-A - ai) / dt) if vi > 0 else min(J, (A - ai) / dt)
            binding = True
        lo_out[i] = lo
        hi_out[i] = hi
    return binding


@kernel
def _back_under_speed_limit(v, a, J, A, V, dt):
    """The jerk for a joint faster than its speed limit (a speed scale lowered under a
    moving joint): brake within the acceleration bound while the velocity at which the
    acceleration could next be ramped back to zero, v + a|a|/(2J), is above the limit,
    then ramp it back, so that the joint lands at the limit instead of swinging past
    zero (braking by the velocity's sign alone oscillated between +-v and drove the
    acceleration past a_max, which the FANUC client refuses)."""
    settle = v + a * abs(a) / (2.0 * J)
    if settle > V:
        return max(-J, (-A - a) / dt)
    if settle < -V:
        return min(J, (A - a) / dt)
    return min(J, max(-J, -a / dt))


@kernel
def _largest_viable_row(c, v, a, top, R, J, A, dt):
    """``LinearJerkRows._largest_viable``: largest a.u in [-J, R] whose peak stays <= top."""
    if peak_after_cycle(c, v, a, R, dt, A, J) <= top:
        return R
    lo, hi = -J, R
    if peak_after_cycle(c, v, a, lo, dt, A, J) > top:
        return lo
    while hi - lo > 1e-6 * R:
        mid = 0.5 * (lo + hi)
        if peak_after_cycle(c, v, a, mid, dt, A, J) <= top:
            lo = mid
        else:
            hi = mid
    return lo


@kernel
def _dot(row, x):
    s = 0.0
    for j in range(x.shape[0]):
        s += row[j] * x[j]
    return s


@kernel
def linear_rows(K, Kp, Kn, q, dq, ddq, box_lo, box_hi, R, Jc, Ac, top, bottom, dt, lo_out, hi_out):
    """``LinearJerkRows.compute``: the viable interval of every row a.u; True when one cuts
    into the box."""
    binding = False
    for i in range(K.shape[0]):
        c, v, a = _dot(K[i], q), _dot(K[i], dq), _dot(K[i], ddq)
        reach_lo = _dot(Kp[i], box_lo) + _dot(Kn[i], box_hi)
        reach_hi = _dot(Kp[i], box_hi) + _dot(Kn[i], box_lo)
        hi = _largest_viable_row(c, v, a, top[i], R[i], Jc[i], Ac[i], dt)
        lo = -_largest_viable_row(-c, -v, -a, -bottom[i], R[i], Jc[i], Ac[i], dt)
        if lo > hi:          # the sides conflict: the nearer limit is the one that counts
            if top[i] - c < c - bottom[i]:
                lo = -R[i]
            else:
                hi = R[i]
        hi = max(hi, reach_lo)
        lo = min(lo, reach_hi)
        binding |= hi < reach_hi or lo > reach_lo
        lo_out[i] = lo
        hi_out[i] = hi
    return binding


# --------------------------------------------------------------------- pair kinematics
@kernel
def joints_to_pin(q, pin_idx, continuous, q_pin):
    """Pinocchio's configuration of the joint angles q: (cos, sin) for a continuous joint."""
    for i in range(q.shape[0]):
        if continuous[i]:
            q_pin[pin_idx[i]] = math.cos(q[i])
            q_pin[pin_idx[i] + 1] = math.sin(q[i])
        else:
            q_pin[pin_idx[i]] = q[i]


@kernel
def _link_acceleration(J, dJ, mask, dq, ddq, r):
    """Row r of a link's spatial acceleration at the world origin, J_i q'' + J_i' q'
    (``mask``: the joints that move the link)."""
    s1 = 0.0
    s2 = 0.0
    for j in range(dq.shape[0]):
        s1 += (mask[j] * dq[j]) * dJ[r, j]
        s2 += (mask[j] * ddq[j]) * J[r, j]
    return s1 + s2


@kernel
def pair_motion(J, dJ, mask, dq, ddq, count, rk, hk, p_robot, p_human, normal, s_robot, t_human,
                axis_robot, axis_human, distance, human_vel, human_acc, approach_only,
                robot_radii, human_radii, out_p, out_v, out_a, out_nJ, out_radius_sum, out_rk,
                out_hk, out_distance, out_slide, motion):
    """p, v, a, n^T J and the sliding term of the first ``count`` pairs
    (``RelativeKinematics.fill_pairs``).

    ``approach_only``: of the human point's velocity and acceleration along the normal
    only what closes the gap is kept (see ``RelativeKinematics``). ``out_slide``: what
    the witnesses' sliding takes off the fixed-witness d'' (``_slide``).

    J, dJ: Pinocchio's whole-chain Jacobian and its rate (WORLD); ``mask`` (K, nv): the
    joints that move each robot capsule. The link's twist at the world origin is
    V = J_i q', A = J_i q'' + J_i' q'; the point moves as v_p = v_o + w x p,
    a_p = a_o + alpha x p + w x v_p; n^T J = n^T J_v + (p x n)^T J_w on the link's columns.
    """
    nv = dq.shape[0]
    for c in range(count):
        i, h = rk[c], hk[c]
        for r in range(6):
            sv = 0.0
            for j in range(nv):
                sv += (mask[i, j] * dq[j]) * J[r, j]
            motion[c, r] = _link_acceleration(J, dJ, mask[i], dq, ddq, r)
            motion[c, 6 + r] = sv
        px, py, pz = p_robot[c, 0], p_robot[c, 1], p_robot[c, 2]
        wx, wy, wz = motion[c, 9], motion[c, 10], motion[c, 11]
        bx, by, bz = motion[c, 3], motion[c, 4], motion[c, 5]
        vpx = motion[c, 6] + (wy * pz - wz * py)
        vpy = motion[c, 7] + (wz * px - wx * pz)
        vpz = motion[c, 8] + (wx * py - wy * px)
        apx = motion[c, 0] + (by * pz - bz * py) + (wy * vpz - wz * vpy)
        apy = motion[c, 1] + (bz * px - bx * pz) + (wz * vpx - wx * vpz)
        apz = motion[c, 2] + (bx * py - by * px) + (wx * vpy - wy * vpx)
        nx, ny, nz = normal[c, 0], normal[c, 1], normal[c, 2]
        g3, g4, g5 = -(ny * pz - nz * py), -(nz * px - nx * pz), -(nx * py - ny * px)
        for j in range(nv):
            out_nJ[c, j] = (nx * J[0, j] + ny * J[1, j] + nz * J[2, j] + g3 * J[3, j]
                            + g4 * J[4, j] + g5 * J[5, j]) * mask[i, j]
        motion[c, 12], motion[c, 13], motion[c, 14] = px, py, pz
        motion[c, 15], motion[c, 16], motion[c, 17] = vpx, vpy, vpz
        motion[c, 18], motion[c, 19], motion[c, 20] = apx, apy, apz
        t = t_human[c]
        hvx = human_vel[h, 0, 0] + t * (human_vel[h, 1, 0] - human_vel[h, 0, 0])
        hvy = human_vel[h, 0, 1] + t * (human_vel[h, 1, 1] - human_vel[h, 0, 1])
        hvz = human_vel[h, 0, 2] + t * (human_vel[h, 1, 2] - human_vel[h, 0, 2])
        hax = human_acc[h, 0, 0] + t * (human_acc[h, 1, 0] - human_acc[h, 0, 0])
        hay = human_acc[h, 0, 1] + t * (human_acc[h, 1, 1] - human_acc[h, 0, 1])
        haz = human_acc[h, 0, 2] + t * (human_acc[h, 1, 2] - human_acc[h, 0, 2])
        if approach_only:          # drop the normal part that opens the gap (n: human -> robot)
            hv_n = min(nx * hvx + ny * hvy + nz * hvz, 0.0)
            ha_n = min(nx * hax + ny * hay + nz * haz, 0.0)
            hvx, hvy, hvz = hvx - hv_n * nx, hvy - hv_n * ny, hvz - hv_n * nz
            hax, hay, haz = hax - ha_n * nx, hay - ha_n * ny, haz - ha_n * nz
        for r in range(3):
            out_p[c, r] = p_robot[c, r] - p_human[c, r]
        out_v[c, 0], out_v[c, 1], out_v[c, 2] = vpx - hvx, vpy - hvy, vpz - hvz
        out_a[c, 0], out_a[c, 1], out_a[c, 2] = apx - hax, apy - hay, apz - haz
        out_radius_sum[c] = robot_radii[i] + human_radii[h]
        out_rk[c] = i
        out_hk[c] = h
        out_distance[c] = distance[c]
        out_slide[c] = _slide(out_p[c], out_v[c], normal[c], s_robot[c], t_human[c],
                              axis_robot[c], axis_human[c], wx, wy, wz,
                              human_vel[h, 1, 0] - human_vel[h, 0, 0],
                              human_vel[h, 1, 1] - human_vel[h, 0, 1],
                              human_vel[h, 1, 2] - human_vel[h, 0, 2])


_SLIDE_EPS = 1e-9      # a witness parameter this close to 0 or 1 sits on the capsule's end


@kernel
def _axis_term(vx, vy, vz, nx, ny, nz, ax, ay, az, dx, dy, dz, rho):
    """d^2 rho / (dt d sigma) of a witness sliding along the axis (ax, ay, az) whose end
    moves relative to its start at (dx, dy, dz) (rotation rate of the axis from it):
    (v.u)/rho + n.u'; and the unit axis u. (0, u = 0) for a degenerate axis."""
    length = math.sqrt(ax * ax + ay * ay + az * az)
    if length < 1e-9:
        return 0.0, 0.0, 0.0, 0.0
    ux, uy, uz = ax / length, ay / length, az / length
    du = (dx * ux + dy * uy + dz * uz)
    rx, ry, rz = (dx - du * ux) / length, (dy - du * uy) / length, (dz - du * uz) / length
    g = (vx * ux + vy * uy + vz * uz) / rho + (nx * rx + ny * ry + nz * rz)
    return g, ux, uy, uz


@kernel
def _slide(p, v, n, s, t, axis_r, axis_h, wx, wy, wz, dhx, dhy, dhz):
    """How much smaller the pair's true d'' is than the fixed-witness d'' (>= 0, m/s^2).

    The distance is a minimum over the witness parameters, f = min |r(sigma, tau, t)|,
    and a minimum's second derivative is f_tt - g^T H^-1 g with g = d^2 f/(dt d params)
    and H = d^2 f/d params^2 (positive definite at a strict minimum). The fixed-witness
    model (the lab's, and ours before) stops at f_tt, so for a witness inside its segment
    it overestimates d'': a forearm sliding past a torso read as curving away at 1-2 m/s^2
    while it was not (the demo's 0.03 m dips). A witness on an end does not slide (it is
    a sphere's centre) and contributes nothing. With u, u_h the unit axes (both normal to
    n when inside), g_r = (v.u)/rho + n.u', g_h = -((v.u_h)/rho + n.u_h') and
    H = (1/rho) [[1, -c], [-c, 1]], c = u.u_h; the robot axis turns with the link,
    u' = w x u, the human axis with its endpoint velocities. Near-parallel axes (H
    singular, the witnesses not unique) take the larger single-axis term.
    """
    px, py, pz = p[0], p[1], p[2]
    rho = math.sqrt(px * px + py * py + pz * pz)
    if rho < 1e-9:
        return 0.0
    vx, vy, vz = v[0], v[1], v[2]
    nx, ny, nz = n[0], n[1], n[2]
    robot_slides = _SLIDE_EPS < s < 1.0 - _SLIDE_EPS
    human_slides = _SLIDE_EPS < t < 1.0 - _SLIDE_EPS
    gr, ux, uy, uz = 0.0, 0.0, 0.0, 0.0
    if robot_slides:
        ax, ay, az = axis_r[0], axis_r[1], axis_r[2]
        # the end moves relative to the start by w x axis (one rigid link)
        gr, ux, uy, uz = _axis_term(vx, vy, vz, nx, ny, nz, ax, ay, az,
                                    wy * az - wz * ay, wz * ax - wx * az, wx * ay - wy * ax,
                                    rho)
    gh, hx, hy, hz = 0.0, 0.0, 0.0, 0.0
    if human_slides:
        gh, hx, hy, hz = _axis_term(vx, vy, vz, nx, ny, nz, axis_h[0], axis_h[1],
                                    axis_h[2], dhx, dhy, dhz, rho)
        gh = -gh
    if robot_slides and human_slides:
        c = ux * hx + uy * hy + uz * hz
        det = 1.0 - c * c
        if det > 1e-6:
            return max(rho * (gr * gr + 2.0 * c * gr * gh + gh * gh) / det, 0.0)
        return rho * max(gr * gr, gh * gh)
    return rho * (gr * gr + gh * gh)          # at most one of them is non-zero


@kernel
def ahead_state(q, dq, ddq, eps, q_ahead, dq_ahead):
    """The joint state ``eps`` later along the zero-jerk motion (the forward difference)."""
    for j in range(q.shape[0]):
        q_ahead[j] = q[j] + eps * dq[j] + (0.5 * eps * eps) * ddq[j]
        dq_ahead[j] = dq[j] + eps * ddq[j]


@kernel
def jerk_drift(J_ahead, dJ_ahead, mask, dq_ahead, ddq, count, rk, motion, eps, snap, out_j):
    """Zero-jerk relative jerk of the robot points (``RelativeKinematics.fill_jerk``):
    A' = (A(ahead) - A) / eps, j_p = a_o' + alpha' x p + 2 alpha x v_p + w x a_p."""
    for c in range(count):
        i = rk[c]
        for r in range(6):
            accel = _link_acceleration(J_ahead, dJ_ahead, mask[i], dq_ahead, ddq, r)
            snap[c, r] = (accel - motion[c, r]) / eps
        sx, sy, sz = snap[c, 3], snap[c, 4], snap[c, 5]
        bx, by, bz = motion[c, 3], motion[c, 4], motion[c, 5]
        wx, wy, wz = motion[c, 9], motion[c, 10], motion[c, 11]
        px, py, pz = motion[c, 12], motion[c, 13], motion[c, 14]
        vx, vy, vz = motion[c, 15], motion[c, 16], motion[c, 17]
        ax, ay, az = motion[c, 18], motion[c, 19], motion[c, 20]
        out_j[c, 0] = snap[c, 0] + (sy * pz - sz * py) + 2.0 * (by * vz - bz * vy) + (wy * az - wz * ay)
        out_j[c, 1] = snap[c, 1] + (sz * px - sx * pz) + 2.0 * (bz * vx - bx * vz) + (wz * ax - wx * az)
        out_j[c, 2] = snap[c, 2] + (sx * py - sy * px) + 2.0 * (bx * vy - by * vx) + (wx * ay - wy * ax)


# --------------------------------------------------------------------- safety index rows
@kernel
def _sum(x):
    s = 0.0
    for v in x.ravel():
        s += v
    return s


@kernel
def _sum_rows(x, count):
    s = 0.0
    for c in range(count):
        for j in range(x.shape[1]):
            s += x[c, j]
    return s


@kernel
def _less_urgent(a, b, phi, rates, radius_sum, margin):
    """Pair ``a`` is no more urgent than pair ``b`` (so ``a`` is dropped first, and of
    equals the later one): a pair inside the margin comes before any pair outside it, the
    nearer of two inside first, and outside it the larger phi first. By phi alone a pair
    already inside but barely moving (phi ~ margin^2 - d^2, a few 1e-3) lost its row to a
    pair 10 cm away approaching at 0.5 m/s (phi ~ k1 d' = 5e-2), and the arm went on into
    the person (the FANUC demo's forearm past the torso, measured 0.032 m)."""
    da = rates[a, 0] - radius_sum[a]
    db = rates[b, 0] - radius_sum[b]
    inside_a, inside_b = da < margin, db < margin
    if inside_a != inside_b:
        return inside_b
    if inside_a:
        return da >= db
    return phi[a] <= phi[b]


@kernel
def screen_pairs(u_ref, q, dq, ddq, count, p, v, a, slide, nJ, radius_sum, distance, margin,
                 c1, c2, min_gradient, max_constraints, phi_out, rates, selected):
    """The safe-set filter's screening of the pairs (``SafeSetFilter.step`` up to the rows).

    phi = margin^2 - d |d| - c1 d' - c2 d'' per pair (JSSA: c1 = k1, c2 = k2; SSA: c1 = k,
    c2 = 0), the rate terms into ``rates``, phi into ``phi_out`` (-inf past ``count``;
    untouched when an input is not finite).
    Returns (code, m, min distance): ``SCREEN_*``; with ``SCREEN_ACTIVE`` the m pairs
    for the projection (phi >= 0 or inside the margin, and movable; at most
    ``max_constraints``: the pairs inside the margin, nearest first, then the largest phi,
    ties to the lower index) are ``selected[:m]`` in pair order.
    """
    total = (_sum(u_ref) + _sum(q) + _sum(dq) + _sum(ddq) + _sum_rows(p, count)
             + _sum_rows(v, count) + _sum_rows(a, count) + _sum_rows(nJ, count))
    for c in range(count):
        total += slide[c]
    if not math.isfinite(total):
        return SCREEN_BAD_INPUT, 0, math.inf
    for c in range(phi_out.shape[0]):
        phi_out[c] = -math.inf
    if count == 0:
        return SCREEN_NO_PAIRS, 0, math.inf
    min_d = math.inf
    stop = False
    m = 0
    for c in range(count):
        px, py, pz = p[c, 0], p[c, 1], p[c, 2]
        rho = max(math.sqrt(px * px + py * py + pz * pz), RHO_MIN)
        nx, ny, nz = px / rho, py / rho, pz / rho
        d1 = nx * v[c, 0] + ny * v[c, 1] + nz * v[c, 2]
        na = nx * a[c, 0] + ny * a[c, 1] + nz * a[c, 2]
        vv = v[c, 0] * v[c, 0] + v[c, 1] * v[c, 1] + v[c, 2] * v[c, 2]
        tangential = max(vv - d1 * d1, 0.0)
        d = rho - radius_sum[c]
        d2 = na + tangential / rho - slide[c]    # the witnesses' sliding: pair_motion
        # d |d|, not d^2: the surface distance is negative inside (safety_index.py)
        if c2 == 0.0:
            phi = margin * margin - d * abs(d) - c1 * d1
        else:
            phi = margin * margin - d * abs(d) - c1 * d1 - c2 * d2
        rates[c, 0], rates[c, 1], rates[c, 2], rates[c, 3] = rho, nx, ny, nz
        rates[c, 4], rates[c, 5], rates[c, 6], rates[c, 7] = d1, na, tangential, d2
        phi_out[c] = phi
        min_d = min(min_d, d)
        g = 0.0
        for j in range(nJ.shape[1]):
            g += abs(nJ[c, j])
        movable = g >= min_gradient
        if not movable and distance[c] < margin:
            stop = True
        # inside the margin a pair is constrained whatever its rates say: phi's velocity
        # terms read a slow outward creep as safe, and the projection then chattered
        # there (a forearm ended 3 mm from a hand placed at its goal)
        if (phi >= 0.0 or d < margin) and movable:
            selected[m] = c
            m += 1
    if stop:
        return SCREEN_STOP, 0, min_d
    if m == 0:
        return SCREEN_INACTIVE, 0, min_d
    while m > max_constraints:          # drop the least urgent (see _less_urgent)
        worst = 0
        for s in range(1, m):
            if _less_urgent(selected[s], selected[worst], phi_out, rates, radius_sum, margin):
                worst = s
        for s in range(worst, m - 1):
            selected[s] = selected[s + 1]
        m -= 1
    return SCREEN_ACTIVE, m, min_d


@kernel
def constraint_rows(selected, m, count, p, v, a, j_drift, nJ, rates, radius_sum, gain, k_d2,
                    k_d3, eta, L_out, S_out):
    """Rows L u <= S of the ``selected[:m]`` pairs: L = -gain n^T J,
    S = -eta + 2 |d| d' + k_d2 d'' + k_d3 d''' (zero-control d''' from ``j_drift``; SSA:
    k_d3 = 0, no jerk). False when the jerk drift is not finite (then no rows)."""
    if k_d3 != 0.0 and not math.isfinite(_sum_rows(j_drift, count)):
        return False
    for s in range(m):
        c = selected[s]
        rho, nx, ny, nz = rates[c, 0], rates[c, 1], rates[c, 2], rates[c, 3]
        d1, na, tangential, d2 = rates[c, 4], rates[c, 5], rates[c, 6], rates[c, 7]
        d = rho - radius_sum[c]
        S = -eta + 2.0 * abs(d) * d1 + k_d2 * d2
        if k_d3 != 0.0:
            va = v[c, 0] * a[c, 0] + v[c, 1] * a[c, 1] + v[c, 2] * a[c, 2]
            nj = nx * j_drift[c, 0] + ny * j_drift[c, 1] + nz * j_drift[c, 2]
            d3 = nj + 3.0 * ((va - d1 * na) / rho - d1 * tangential / (rho * rho))
            S += k_d3 * d3
        S_out[s] = S
        for j in range(nJ.shape[1]):
            L_out[s, j] = -gain * nJ[c, j]
    return True


# --------------------------------------------------------------------- safety projection
PROJECTION_UNCHANGED = 0      # qp.ProjectionResult.UNCHANGED
PROJECTION_PROJECTED = 1      # qp.ProjectionResult.PROJECTED
PROJECTION_NEEDS_QP = 2       # the hard QP's data are filled in: DAQP's turn


@kernel
def _clip(x, lo, hi):
    """np.clip for one value (NaN stays NaN)."""
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    return x


@kernel
def _inside(u, lo, hi, K, rlo, rhi, tol):
    """u inside the box (exactly) and the fixed rows (within ``tol``)."""
    for j in range(u.shape[0]):
        if not (u[j] >= lo[j] and u[j] <= hi[j]):
            return False
    return rows_hold(u, K, rlo, rhi, tol)


@kernel
def rows_hold(u, K, rlo, rhi, tol):
    """rlo - tol <= K u <= rhi + tol for every row."""
    for r in range(K.shape[0]):
        ku = _dot(K[r], u)
        if not (ku <= rhi[r] + tol and ku >= rlo[r] - tol):
            return False
    return True


@kernel
def hard_problem_data(u_ref, L, S, m, lo, hi, rlo, rhi, weights, A, bu, bl, f):
    """DAQP's data of the hard problem: bounds [lo, hi] on u, rows L[:m] u <= S (lower
    bound -1e30: none) then rlo <= K u <= rhi (K sits in A below the m rows already),
    f = -W u_ref (cost 0.5 u^T W u + f^T u)."""
    n = u_ref.shape[0]
    for j in range(n):
        bu[j] = hi[j]
        bl[j] = lo[j]
        f[j] = -(weights[j] * u_ref[j])
    for i in range(m):
        bu[n + i] = S[i]
        bl[n + i] = -1e30
        A[i, :] = L[i]
    for r in range(rlo.shape[0]):
        bu[n + m + r] = rhi[r]
        bl[n + m + r] = rlo[r]


@kernel
def projection_shortcuts(u_ref, L, S, m, lo, hi, K, rlo, rhi, tol, weights, u_out, cand,
                         A, bu, bl, f):
    """``qp.SafetyProjection.solve`` up to the QP: the exact shortcuts, else the hard QP's
    data (A, bupper, blower, f of ``0.5 u^T W u + f^T u``, rows: L[:m] then K).

    - m = 0: the box clip, optimal when it satisfies the rows (W is diagonal);
    - u_ref inside the box and the rows and every L_i u_ref <= S_i + tol: u_ref;
    - m = 1: the closed form (``qp.project_single``), optimal when it lies inside the box
      and the rows (optimal without them, feasible with them).
    Returns ``PROJECTION_*``; with the first two codes u_out holds the result (``cand``:
    scratch for the closed form).
    """
    n = u_ref.shape[0]
    if m == 0:
        inside_box = True
        for j in range(n):
            if not (u_ref[j] >= lo[j] and u_ref[j] <= hi[j]):
                inside_box = False
            u_out[j] = _clip(u_ref[j], lo[j], hi[j])
        if rows_hold(u_out, K, rlo, rhi, tol):
            return PROJECTION_UNCHANGED if inside_box else PROJECTION_PROJECTED
    else:
        feasible = _inside(u_ref, lo, hi, K, rlo, rhi, tol)
        for i in range(m):
            if not feasible:
                break
            feasible = _dot(L[i], u_ref) <= S[i] + tol
        if feasible:
            u_out[:] = u_ref
            return PROJECTION_UNCHANGED
        if m == 1:
            excess = _dot(L[0], u_ref) - S[0]
            denom = 0.0
            for j in range(n):
                denom += L[0, j] * (L[0, j] / weights[j])
            if excess <= 0.0 or denom > 1e-15:
                for j in range(n):
                    cand[j] = u_ref[j] if excess <= 0.0 else \
                        u_ref[j] - (L[0, j] / weights[j]) * (excess / denom)
                if _inside(cand, lo, hi, K, rlo, rhi, tol):
                    u_out[:] = cand
                    return PROJECTION_PROJECTED
    hard_problem_data(u_ref, L, S, m, lo, hi, rlo, rhi, weights, A, bu, bl, f)
    return PROJECTION_NEEDS_QP


@kernel
def clip_solution(x, lo, hi, u_out):
    """The QP's solution into the box (only the solver's ~1e-9 tolerance); False when it
    is not finite (u_out untouched)."""
    for j in range(x.shape[0]):
        if not math.isfinite(x[j]):
            return False
    for j in range(u_out.shape[0]):
        u_out[j] = _clip(x[j], lo[j], hi[j])
    return True


# --------------------------------------------------------------------- planner and state
@kernel
def finite_state(q, dq, ddq, goal):
    """Every entry finite (a sum is non-finite as soon as one term is: ``jpc._finite_state``)."""
    return math.isfinite(_sum(q) + _sum(dq) + _sum(ddq) + _sum(goal))


@kernel
def goal_inside(goal, q_lower, q_upper, K, lower, upper, tol):
    """Goal inside the joint limits and within ``tol`` of every linear limit."""
    for j in range(goal.shape[0]):
        if not (goal[j] >= q_lower[j] and goal[j] <= q_upper[j]):
            return False
    for r in range(K.shape[0]):
        c = _dot(K[r], goal)
        if not (lower[r] - tol <= c <= upper[r] + tol):
            return False
    return True


@kernel
def clip_into(u, lo, hi):
    """Clip u into [lo, hi] in place; True if any entry was outside."""
    moved = False
    for j in range(u.shape[0]):
        if u[j] < lo[j] or u[j] > hi[j]:
            moved = True
    if moved:
        for j in range(u.shape[0]):
            u[j] = _clip(u[j], lo[j], hi[j])
    return moved


@kernel
def integrate_jerk(q, dq, ddq, u, dt, q_out, dq_out, ddq_out):
    """``integrator.integrate_jerk`` joint by joint (same formula and order; may alias)."""
    dt2 = dt * dt / 2.0
    dt3 = dt * dt * dt / 6.0
    for j in range(q.shape[0]):
        qj, vj, aj, uj = q[j], dq[j], ddq[j], u[j]
        q_out[j] = qj + vj * dt + aj * dt2 + uj * dt3
        dq_out[j] = vj + aj * dt + uj * dt2
        ddq_out[j] = aj + uj * dt


_POSITION_MISS = 2.0 / (9.0 * math.sqrt(3.0))   # next_state: largest position miss / (J dt^3)


@kernel
def next_state(u, u_plan, q_plan, dq_plan, ddq_plan, q, dq, ddq, j_max, dt, q_out, dq_out,
               ddq_out):
    """The state the robot is sent; returns 0 (the planner's sample), 1 (the filter changed
    the jerk) or 2 (the sample was no jerk-limited step).

    The planner's own sample when the filter kept its jerk, else the exact triple-
    integrator step from (q, dq, ddq) with the safe jerk u. A sample is taken only if it
    lies where some jerk within ``j_max`` over the cycle could have taken the joint: a
    profile with |j| <= J that ends on the same acceleration as the constant-jerk step
    misses it by at most J dt^2 / 4 in velocity (bang-bang at mid-cycle, u = 0) and
    2 / (9 sqrt 3) J dt^3 = 0.128 J dt^3 in position (-J for 0.42 dt, then +J); the
    bounds are those largest values over u, with 5 % for rounding (ruckig's samples
    measured up to 0.128 J dt^3). Farther off, the sample is refused
    for the exact step with the planner's jerk: the filter's rows, the jerk box and the
    robot's own check all assume one. (A sample 20 x past the velocity bound once
    reached the FANUC, which refused the command for a J1 jerk of 7186 deg/s^3.)"""
    for j in range(u.shape[0]):
        if u[j] != u_plan[j]:
            integrate_jerk(q, dq, ddq, u, dt, q_out, dq_out, ddq_out)
            return 1
    integrate_jerk(q, dq, ddq, u_plan, dt, q_out, dq_out, ddq_out)
    for j in range(u.shape[0]):
        v_tol = 1.05 * j_max[j] * dt * dt / 4.0 + 1e-12
        q_tol = 1.05 * _POSITION_MISS * j_max[j] * dt * dt * dt + 1e-12
        if abs(dq_plan[j] - dq_out[j]) > v_tol or abs(q_plan[j] - q_out[j]) > q_tol:
            return 2
    q_out[:] = q_plan
    dq_out[:] = dq_plan
    ddq_out[:] = ddq_plan
    return 0


@kernel
def _speed_max(q, v, top, A, dt):
    """Largest v+ with q + (v + v+) dt/2 + max(v+, 0)^2/(2A) <= top (inf for no limit)."""
    room = top - q
    if not math.isfinite(room):                     # a continuous joint
        return math.inf
    c = v * dt / 2.0 - room                         # x^2/(2A) + x dt/2 + c <= 0
    if c <= 0.0:
        return A * (-dt / 2.0 + math.sqrt(max(dt * dt / 4.0 - 2.0 * c / A, 0.0)))
    return 2.0 * room / dt - v


@kernel
def accel_box(q, dq, a_max, v_max, top, bottom, dt, lo_out, hi_out):
    """``AccelBox.compute``: the viable acceleration interval of every joint; True when a
    limit binds."""
    binding = False
    for j in range(q.shape[0]):
        A, V, v = a_max[j], v_max[j], dq[j]
        hi = min((min(V, _speed_max(q[j], v, top[j], A, dt)) - v) / dt, A)
        lo = max((max(-V, -_speed_max(-q[j], -v, -bottom[j], A, dt)) - v) / dt, -A)
        if hi < A or lo > -A:
            binding = True
        if lo > hi:
            lo = hi = -A if v > 0 else A
            binding = True
        lo_out[j] = lo
        hi_out[j] = hi
    return binding
