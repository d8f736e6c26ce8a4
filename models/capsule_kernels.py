"""Compiled kernel of the per-tick distance query: the k closest robot x human capsule pairs.

Why a kernel and not Coal here: Coal's capsule-capsule distance is exact and stays the
model-level path (``robot_human_distance``), but the control tick needs the k closest
pairs *and* their witness points under our non-smooth rules (``distance.py``): through
Coal that was one ``computeDistances`` pass per pair wanted (k passes over every pair)
plus a numpy recomputation of the chosen pairs, ~100 us of Python overhead per tick. One
compiled loop over all pairs does both in a few microseconds. Capsule-capsule distance
is the segment-segment distance minus the radii, so the same classic clamped closest
points (``distance._closest_parameters_scalar``, compiled here from that one source) give
Coal's distances; tests/test_models_capsule_kernels.py checks the kernel against Coal on
thousands of random and degenerate cases.

Robot capsules are placed from Pinocchio's joint placements: ``rotations``/
``translations`` are tuples of the numpy views Pinocchio gives of ``data.oMi[j]`` (they
follow every kinematics pass on that Data), one per joint carrying a capsule.
"""

from __future__ import annotations

import math

import numpy as np
from handover.models import distance as _distance
from handover.models.jit import kernel

__all__ = ["k_closest_pairs"]

_closest_parameters = kernel(_distance._closest_parameters_scalar)
_TOUCHING = _distance._TOUCHING


@kernel
def _touching_normal(p0, p1, q0, q1, out):
    """``distance._touching_normal`` for one pair in scalars (the same rule and order)."""
    cx = 0.5 * (p0[0] + p1[0]) - 0.5 * (q0[0] + q1[0])
    cy = 0.5 * (p0[1] + p1[1]) - 0.5 * (q0[1] + q1[1])
    cz = 0.5 * (p0[2] + p1[2]) - 0.5 * (q0[2] + q1[2])
    n = math.sqrt(cx * cx + cy * cy + cz * cz)
    if n > _TOUCHING:
        out[0], out[1], out[2] = cx / n, cy / n, cz / n
        return
    ax, ay, az = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    # axis x e_z, then axis x e_x
    for hx, hy, hz in ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0)):
        px = ay * hz - az * hy
        py = az * hx - ax * hz
        pz = ax * hy - ay * hx
        n = math.sqrt(px * px + py * py + pz * pz)
        if n > _TOUCHING:
            out[0], out[1], out[2] = px / n, py / n, pz / n
            return
    out[0], out[1], out[2] = 0.0, 0.0, 1.0


@kernel
def k_closest_pairs(rotations, translations, slot, local, robot_radii, segments, human_radii,
                    placed, rk, hk, distance, p_robot, p_human, normal, s_robot, t_human,
                    axis_robot, axis_human, skip):
    """The ``len(rk)`` closest pairs, closest first, into the output arrays; returns their
    count (0 without human capsules).

    ``skip`` (at least M) bool: the human capsules whose pairs are left out (contact mode:
    the receiving arm). ``axis_robot``/``axis_human`` get each pair's two capsule axes
    (end minus start; the witnesses slide along them, ``kernels.pair_motion``).

    ``slot`` (K,): each robot capsule's index into the placement tuples; ``local``
    (K, 2, 3): its endpoints in that joint's frame; ``placed`` (K, 2, 3): scratch for the
    world endpoints. Pairs are visited human-major, and a pair replaces a chosen one only
    when strictly closer, so equal distances keep the order Coal reports them in. A pair
    whose distance is not a number ranks first: its NaN witness reaches the safety
    filter, whose input check stops the robot.
    """
    n_robot = local.shape[0]
    m = segments.shape[0]
    k = min(rk.shape[0], n_robot * m)
    if k == 0:
        return 0
    for i in range(n_robot):
        R = rotations[slot[i]]
        t = translations[slot[i]]
        for e in range(2):
            lx, ly, lz = local[i, e, 0], local[i, e, 1], local[i, e, 2]
            for r in range(3):
                placed[i, e, r] = R[r, 0] * lx + R[r, 1] * ly + R[r, 2] * lz + t[r]
    count = 0
    for j in range(m):
        if skip[j]:
            continue
        q0x, q0y, q0z = segments[j, 0, 0], segments[j, 0, 1], segments[j, 0, 2]
        vx, vy, vz = segments[j, 1, 0] - q0x, segments[j, 1, 1] - q0y, segments[j, 1, 2] - q0z
        for i in range(n_robot):
            p0x, p0y, p0z = placed[i, 0, 0], placed[i, 0, 1], placed[i, 0, 2]
            ux, uy, uz = placed[i, 1, 0] - p0x, placed[i, 1, 1] - p0y, placed[i, 1, 2] - p0z
            wx, wy, wz = p0x - q0x, p0y - q0y, p0z - q0z
            s, tt = _closest_parameters(ux * ux + uy * uy + uz * uz, ux * vx + uy * vy + uz * vz,
                                        vx * vx + vy * vy + vz * vz, ux * wx + uy * wy + uz * wz,
                                        vx * wx + vy * wy + vz * wz)
            dx = (p0x + s * ux) - (q0x + tt * vx)
            dy = (p0y + s * uy) - (q0y + tt * vy)
            dz = (p0z + s * uz) - (q0z + tt * vz)
            d = math.sqrt(dx * dx + dy * dy + dz * dz) - robot_radii[i] - human_radii[j]
            key = -math.inf if math.isnan(d) else d
            if count == k and key >= distance[k - 1]:
                continue
            slot_at = count if count < k else k - 1      # insert, keeping the list sorted
            while slot_at > 0 and key < distance[slot_at - 1]:
                distance[slot_at] = distance[slot_at - 1]
                rk[slot_at] = rk[slot_at - 1]
                hk[slot_at] = hk[slot_at - 1]
                s_robot[slot_at] = s_robot[slot_at - 1]
                t_human[slot_at] = t_human[slot_at - 1]
                slot_at -= 1
            distance[slot_at] = key
            rk[slot_at] = i
            hk[slot_at] = j
            s_robot[slot_at] = s
            t_human[slot_at] = tt
            if count < k:
                count += 1
    for c in range(count):
        i, j = rk[c], hk[c]
        s, tt = s_robot[c], t_human[c]
        for r in range(3):
            axis_robot[c, r] = placed[i, 1, r] - placed[i, 0, r]
            axis_human[c, r] = segments[j, 1, r] - segments[j, 0, r]
            p_robot[c, r] = placed[i, 0, r] + s * axis_robot[c, r]
            p_human[c, r] = segments[j, 0, r] + tt * axis_human[c, r]
        dx = p_robot[c, 0] - p_human[c, 0]
        dy = p_robot[c, 1] - p_human[c, 1]
        dz = p_robot[c, 2] - p_human[c, 2]
        rho = math.sqrt(dx * dx + dy * dy + dz * dz)
        if rho > _TOUCHING:
            normal[c, 0], normal[c, 1], normal[c, 2] = dx / rho, dy / rho, dz / rho
        else:
            _touching_normal(placed[i, 0], placed[i, 1], segments[j, 0], segments[j, 1], normal[c])
        distance[c] = rho - robot_radii[i] - human_radii[j]
    return count


def placement_views(pin_data, joints) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """(rotations, translations): Pinocchio's views of ``pin_data.oMi[j]`` for ``joints``."""
    oMi = pin_data.oMi
    return (tuple(oMi[int(j)].rotation for j in joints),
            tuple(oMi[int(j)].translation for j in joints))
