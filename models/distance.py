"""Robot-human capsule distance d(q, E), its witness points, normal and gradient.

Two paths over all robot-capsule x human-capsule pairs:
- the control tick's (``PairQuery``, ``closest_pairs``): one compiled kernel
  (``capsule_kernels``) computes every pair's segment-segment closest points under the
  rules below and keeps the k closest: 4.2-4.5 us a query for the FANUC's 8 capsules and
  the 12 of the sample Kinect person, call included (measured with timeit on the 2-core
  VM; the Coal-ranked path it replaced, k Coal passes plus numpy witnesses, was a
  quarter of a ~300 us tick in cProfile); capsule-capsule distance is the
  segment-segment distance minus the radii, and the tests check the kernel against Coal
  on thousands of random and degenerate pairs;
- the model-level API (``robot_human_distance``: witness objects, gradients, all pairs
  on request): Coal, as follows.

Coal solves all pairs in one C++ call: the robot
and human capsules live in a Pinocchio ``GeometryModel`` and ``pinocchio.computeDistances``
runs Coal's capsule-capsule distance over every pair and returns the closest. Why Coal:
measured by ``handover bench distance``, which times both paths, the full query with one
Coal call for all pairs takes a fifth to a third of the time of the vectorised numpy
segment-segment code (median ~20-30 us vs ~100-150 us, FANUC 8 x 11 human capsules,
2-core VM), whose ~60 small-array operations each cost about a microsecond of numpy
overhead; Coal called pair by pair from Python is slower still (~1 ms). The numpy code
(``capsule_distances``, the classic clamped segment-segment closest points, Ericson /
Sunday, as both lab codes use) stays as the independent reference the tests compare
Coal against, and it computes the witness points of the chosen pairs, where our
non-smooth rules apply.

Non-smooth cases (algorithms.md section 6):
- parallel or overlapping axes: the witness is not unique; we take the middle of the
  overlap, so the witness (and the gradient, a valid subgradient) does not jump around;
- point capsules (zero-length axis, e.g. a head sphere): the parameter on that axis is 0;
- touching axes (rho -> 0, deep penetration): n = p/rho is undefined; we use the
  direction between the two capsule centres, then a direction normal to the robot axis,
  so the normal is always a unit vector and the distance is still rho - r_r - r_h.
- the switch of the closest pair is non-smooth by nature: ``k`` > 1 returns the k
  closest pairs so that a controller can constrain each of them.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from handover.models.human import HumanCapsules
from handover.models.kinematics import RobotData

__all__ = ["PairWitness", "DistanceResult", "ClosestPairs", "PairQuery", "robot_human_distance", "closest_pairs",
           "segment_closest_points", "capsule_distances", "capsule_distances_coal"]

_DEGENERATE = 1e-12       # squared length under which an axis is a point (1e-6 m)
_PARALLEL = 1e-10         # sin^2 of the angle under which two axes are parallel
_TOUCHING = 1e-9          # axis distance (m) under which the normal is undefined


@dataclass(frozen=True)
class PairWitness:
    """One robot-capsule/human-capsule pair at its closest points.

    ``p_robot``/``p_human`` lie on the capsule axes; ``normal`` is the unit vector from
    the human toward the robot; ``gradient`` = d(distance)/dq = normal^T J(p_robot), the
    witness held fixed on its link.
    """

    robot_capsule: int
    human_capsule: int
    distance: float
    p_robot: np.ndarray
    p_human: np.ndarray
    normal: np.ndarray
    gradient: np.ndarray

    @property
    def axis_distance(self) -> float:
        """rho = |p_robot - p_human| (the distance between the axes, radii not subtracted)."""
        return float(np.linalg.norm(self.p_robot - self.p_human))


@dataclass(frozen=True)
class DistanceResult:
    """d(q, E): ``min_distance`` (m, negative = penetration), the ``k`` closest ``pairs``
    (closest first) and, when asked for (``all_pairs=True``), every pair's surface
    distance in ``distances`` (K robot x M human capsules; otherwise None)."""

    min_distance: float
    pairs: tuple[PairWitness, ...]
    distances: np.ndarray | None = None

    @property
    def closest(self) -> PairWitness:
        return self.pairs[0]


def _clamp01(x: np.ndarray) -> np.ndarray:
    return np.minimum(np.maximum(x, 0.0), 1.0)      # np.clip is ~2x slower on small arrays


def _closest_parameters(a, b, c, d, e) -> tuple[np.ndarray, np.ndarray]:
    """(s, t) minimising |w + s u - t v|^2 over [0, 1]^2 from its dot products.

    a = u.u, b = u.v, c = v.v, d = u.w, e = v.w (w = p0 - q0), all broadcast to one shape.
    The skew case is Ericson's clamped solution; the parallel and point cases are
    branches that only run when some pair needs them.
    """
    a_point = a <= _DEGENERATE
    c_point = c <= _DEGENERATE
    any_point = a_point.any() or c_point.any()
    if any_point:
        a = np.where(a_point, 1.0, a)
        c = np.where(c_point, 1.0, c)
    denom = a * c - b * b
    parallel = denom <= _PARALLEL * a * c
    if parallel.any():
        # The middle of the overlap of p's shadow on q (or q's nearer end), then its
        # projection back on p: a stable witness where the closest points are not unique.
        t_p0 = e / c
        t_p1 = (e + b) / c
        t_mid = 0.5 * (_clamp01(np.minimum(t_p0, t_p1)) + _clamp01(np.maximum(t_p0, t_p1)))
        s = np.where(parallel, _clamp01((b * t_mid - d) / a),
                     _clamp01((b * e - c * d) / np.where(parallel, 1.0, denom)))
    else:
        s = _clamp01((b * e - c * d) / denom)
    if any_point:
        s = np.where(a_point, 0.0, s)
        t = np.where(c_point, 0.0, _clamp01((b * s + e) / c))
        s = np.where(a_point, 0.0, _clamp01((b * t - d) / a))
    else:
        t = _clamp01((b * s + e) / c)
        s = _clamp01((b * t - d) / a)
    return s, t


def segment_closest_points(p0, p1, q0, q1) -> tuple[np.ndarray, np.ndarray]:
    """Parameters (s, t) in [0, 1] of the closest points of segments p0-p1 and q0-q1.

    Inputs broadcast over leading axes (last axis = xyz); the closest points are
    p0 + s (p1 - p0) and q0 + t (q1 - q0).
    """
    p0, p1, q0, q1 = (np.asarray(x, dtype=float) for x in (p0, p1, q0, q1))
    u = p1 - p0
    v = q1 - q0
    w = p0 - q0
    dots = [np.sum(x * y, axis=-1) for x, y in ((u, u), (u, v), (v, v), (u, w), (v, w))]
    return _closest_parameters(*np.broadcast_arrays(*dots))


def capsule_distances(seg_a: np.ndarray, r_a: np.ndarray, seg_b: np.ndarray, r_b: np.ndarray):
    """Every pair of capsules A (K, 2, 3) x B (M, 2, 3).

    Returns the surface distances (K, M) and the segment parameters s, t (K, M): the
    axis witness points are ``seg_a[i, 0] + s (seg_a[i, 1] - seg_a[i, 0])`` and the same
    with t on B. All dot products come from three (K x 3) @ (3 x M) products, so no
    (K, M, 3) array is formed on the hot path.
    """
    # Every dot product needed comes from two Gram matrices of the endpoints: each
    # capsule's own 2x2 (P_i . P_j) and the (2K x 2M) cross products P_i(k) . Q_j(m).
    # Three numpy calls instead of dozens keeps the per-tick cost in microseconds.
    k_caps, m_caps = seg_a.shape[0], seg_b.shape[0]
    own_a = np.einsum("kai,kbi->kab", seg_a, seg_a)
    own_b = np.einsum("mai,mbi->mab", seg_b, seg_b)
    g = (seg_a.reshape(-1, 3) @ seg_b.reshape(-1, 3).T).reshape(k_caps, 2, m_caps, 2)
    p0q0, p0q1, p1q0, p1q1 = g[:, 0, :, 0], g[:, 0, :, 1], g[:, 1, :, 0], g[:, 1, :, 1]
    pp = own_a[:, 0, 0]
    qq = own_b[:, 0, 0]
    a = (own_a[:, 1, 1] - 2.0 * own_a[:, 0, 1] + pp)[:, None]       # u.u
    c = (own_b[:, 1, 1] - 2.0 * own_b[:, 0, 1] + qq)[None, :]       # v.v
    b = p1q1 - p1q0 - p0q1 + p0q0                                   # u.v
    d = (own_a[:, 0, 1] - pp)[:, None] - (p1q0 - p0q0)              # u.(p0 - q0)
    e = (p0q1 - p0q0) - (own_b[:, 0, 1] - qq)[None, :]              # v.(p0 - q0)
    ww = pp[:, None] + qq[None, :] - 2.0 * p0q0                     # |p0 - q0|^2
    s, t = _closest_parameters(a, b, c, d, e)
    # |w + s u - t v|^2 expanded; the selected pairs are recomputed from points exactly.
    rho2 = ww + s * s * a + t * t * c + 2.0 * (s * d - t * e - s * t * b)
    rho = np.sqrt(np.maximum(rho2, 0.0))
    return rho - r_a[:, None] - r_b[None, :], s, t


def _closest_parameters_scalar(a: float, b: float, c: float, d: float, e: float) -> tuple[float, float]:
    """``_closest_parameters`` for one pair in plain floats.

    The same rules, written again because numpy's per-call overhead (~15 us for one
    pair) would dominate the whole query; a test checks the two agree everywhere. Plain
    arithmetic and no calls, so ``capsule_kernels`` compiles this very function for the
    control tick's all-pairs kernel.
    """
    a_point = a <= _DEGENERATE
    c_point = c <= _DEGENERATE
    a = 1.0 if a_point else a
    c = 1.0 if c_point else c
    denom = a * c - b * b
    if denom <= _PARALLEL * a * c:
        t_p0, t_p1 = e / c, (e + b) / c
        lo, hi = (t_p0, t_p1) if t_p0 <= t_p1 else (t_p1, t_p0)
        lo = 0.0 if lo < 0.0 else 1.0 if lo > 1.0 else lo
        hi = 0.0 if hi < 0.0 else 1.0 if hi > 1.0 else hi
        s = (b * (0.5 * (lo + hi)) - d) / a
    else:
        s = (b * e - c * d) / denom
    s = 0.0 if a_point or s < 0.0 else 1.0 if s > 1.0 else s
    t = 0.0 if c_point else (b * s + e) / c
    t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t
    s = 0.0 if a_point else (b * t - d) / a
    s = 0.0 if s < 0.0 else 1.0 if s > 1.0 else s
    return s, t


def _witness(data: RobotData, i: int, human: HumanCapsules, j: int) -> PairWitness:
    """Closest points, normal and gradient of robot capsule i and human capsule j.

    Plain-float arithmetic throughout: for one pair it is several times cheaper than
    numpy calls, and this runs k times per control tick. The result equals
    ``segment_closest_points`` + ``data.point_gradient`` (a test checks it).
    """
    robot = data.robot
    jid = int(robot._capsule_joint[i])
    (r0, r1, r2) = data.pin_data.oMi[jid].homogeneous[:3].tolist()
    (a0x, a0y, a0z), (a1x, a1y, a1z) = robot._capsule_local[i].tolist()
    # capsule endpoints in the world: H_joint @ local
    p0x = r0[0] * a0x + r0[1] * a0y + r0[2] * a0z + r0[3]
    p0y = r1[0] * a0x + r1[1] * a0y + r1[2] * a0z + r1[3]
    p0z = r2[0] * a0x + r2[1] * a0y + r2[2] * a0z + r2[3]
    ux = r0[0] * (a1x - a0x) + r0[1] * (a1y - a0y) + r0[2] * (a1z - a0z)
    uy = r1[0] * (a1x - a0x) + r1[1] * (a1y - a0y) + r1[2] * (a1z - a0z)
    uz = r2[0] * (a1x - a0x) + r2[1] * (a1y - a0y) + r2[2] * (a1z - a0z)
    (q0x, q0y, q0z), (q1x, q1y, q1z) = human.segments[j].tolist()
    vx, vy, vz = q1x - q0x, q1y - q0y, q1z - q0z
    wx, wy, wz = p0x - q0x, p0y - q0y, p0z - q0z
    s, t = _closest_parameters_scalar(ux * ux + uy * uy + uz * uz, ux * vx + uy * vy + uz * vz,
                                      vx * vx + vy * vy + vz * vz, ux * wx + uy * wy + uz * wz,
                                      vx * wx + vy * wy + vz * wz)
    prx, pry, prz = p0x + s * ux, p0y + s * uy, p0z + s * uz
    phx, phy, phz = q0x + t * vx, q0y + t * vy, q0z + t * vz
    dx, dy, dz = prx - phx, pry - phy, prz - phz
    rho = (dx * dx + dy * dy + dz * dz) ** 0.5
    if rho > _TOUCHING:
        nx, ny, nz = dx / rho, dy / rho, dz / rho
    else:
        seg_r = np.array([[p0x, p0y, p0z], [p0x + ux, p0y + uy, p0z + uz]])
        nx, ny, nz = _touching_normal(seg_r, human.segments[j]).tolist()
    # gradient n^T J(p) = n^T J_v + (r x n)^T J_w, r = p - joint origin (point_gradient)
    rx, ry, rz = prx - r0[3], pry - r1[3], prz - r2[3]
    j6 = pin.getJointJacobian(robot.pin_model, data.pin_data, jid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    weights = np.array([nx, ny, nz, ry * nz - rz * ny, rz * nx - rx * nz, rx * ny - ry * nx])
    return PairWitness(robot_capsule=i, human_capsule=j,
                       distance=rho - float(data.capsule_radii[i]) - float(human.radii[j]),
                       p_robot=np.array([prx, pry, prz]), p_human=np.array([phx, phy, phz]),
                       normal=np.array([nx, ny, nz]), gradient=weights @ j6)


def _touching_normal(seg_a: np.ndarray, seg_b: np.ndarray) -> np.ndarray:
    """A unit normal for axes that touch (rho -> 0): from B's centre toward A's, else
    normal to A's axis, else (two identical points) +z."""
    centres = seg_a.mean(axis=0) - seg_b.mean(axis=0)
    n = float(np.linalg.norm(centres))
    if n > _TOUCHING:
        return centres / n
    axis = seg_a[1] - seg_a[0]
    for helper in (np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])):
        perp = np.cross(axis, helper)
        n = float(np.linalg.norm(perp))
        if n > _TOUCHING:
            return perp / n
    return np.array([0.0, 0.0, 1.0])      # both capsules are the same point: any direction


class _CoalScene:
    """Coal capsules of one robot and of up to ``capacity`` human parts, with every
    robot x human pair registered in a Pinocchio ``GeometryModel``.

    ``pinocchio.computeDistances`` then runs all pairs in C++ in one call (Coal's
    capsule-capsule distance). Human capsules sit on the universe joint. They are
    re-synchronised only when the human's capsules differ from the last ones (same
    object, or equal segments and radii: nothing to do), with the placements computed
    for all capsules at once and written into the live Coal objects.
    """

    def __init__(self, data: RobotData, capacity: int) -> None:
        robot = data.robot
        self.n_robot = len(robot.capsules)
        self.capacity = capacity
        gm = pin.GeometryModel()
        for k, (cap, jid) in enumerate(zip(robot.capsules, robot._capsule_joint, strict=True)):
            geometry, placement = _coal_capsule(robot._capsule_local[k], cap.radius)
            gm.addGeometryObject(pin.GeometryObject(f"robot/{cap.name}", int(jid), placement, geometry))
        for j in range(capacity):
            geometry, placement = _coal_capsule(np.zeros((2, 3)), 0.0)
            gm.addGeometryObject(pin.GeometryObject(f"human/{j}", 0, placement, geometry))
        # Human-major pair order: the pairs of the first m human slots are the first
        # m * n_robot results, so reading them back is one contiguous pass.
        for j in range(capacity):
            for k in range(self.n_robot):
                gm.addCollisionPair(pin.CollisionPair(k, self.n_robot + j))
        self.geometry_model = gm
        self.geometry_data = pin.GeometryData(gm)
        # References into the model's own objects: writing them moves the capsules.
        self._objects = [gm.geometryObjects[self.n_robot + j] for j in range(capacity)]
        self._geometries = [obj.geometry for obj in self._objects]
        self._human = None
        self._segments = np.zeros((0, 2, 3))
        self._radii = np.zeros(0)
        self.count = 0

    def sync(self, human) -> None:
        if human is self._human:
            return
        segments, radii = human.segments, human.radii
        m = segments.shape[0]
        if m == self.count and np.array_equal(segments, self._segments) and np.array_equal(radii, self._radii):
            self._human = human
            return
        lengths, rotations, centres = _axis_frames(segments)
        for obj, geometry, rot, centre, radius, half in zip(
                self._objects, self._geometries, rotations, centres, radii.tolist(),
                (0.5 * lengths).tolist()):
            placement = obj.placement
            placement.rotation = rot
            placement.translation = centre
            geometry.radius = radius
            geometry.halfLength = half
        if m != self.count:
            self._activate(m)
        self._segments, self._radii = segments.copy(), radii.copy()
        self._human = human

    def _activate(self, count: int) -> None:
        gd = self.geometry_data
        for pair in range(self.capacity * self.n_robot):
            if pair < count * self.n_robot:
                gd.activateCollisionPair(pair)
            else:
                gd.deactivateCollisionPair(pair)
        self.count = count

    def all_distances(self) -> np.ndarray:
        """(n_robot, m) surface distances of the last ``computeDistances``."""
        results = itertools.islice(self.geometry_data.distanceResults, self.count * self.n_robot)
        return np.fromiter((r.min_distance for r in results), float,
                           self.count * self.n_robot).reshape(self.count, self.n_robot).T

    def pair(self, index: int) -> tuple[int, int]:
        """(robot capsule, human capsule) of a pair index."""
        j, k = divmod(index, self.n_robot)
        return k, j


def _scene(data: RobotData, human) -> _CoalScene:
    scratch = _scratch(data)
    scene = scratch.scene
    m = human.segments.shape[0]
    if scene is None or m > scene.capacity:
        scene = scratch.scene = _CoalScene(data, capacity=max(16, m))
    scene.sync(human)
    return scene


def robot_human_distance(data: RobotData, human: HumanCapsules, k: int = 1,
                         all_pairs: bool = False) -> DistanceResult:
    """d(q, E) for the configuration of the last ``data.update`` and the given human.

    ``human`` needs only ``segments`` (M, 2, 3) and ``radii`` (M,) (a ``HumanCapsules``
    or any read-only view with those two arrays).

    Returns the minimum surface distance and the ``k`` closest pairs with witness
    points, unit normal and gradient n^T J(p_robot) w.r.t. q. With ``all_pairs`` every
    pair's distance is returned in ``distances`` too (reading all pairs back from Coal
    costs more than the query itself, so it is opt-in).
    """
    n_robot = len(data.capsule_radii)
    m = human.segments.shape[0]
    if m == 0:
        return DistanceResult(min_distance=float("inf"), pairs=(), distances=np.zeros((n_robot, 0)))
    scene = _scene(data, human)
    first = _closest_pass(data, scene)
    distances = scene.all_distances() if all_pairs else None
    order = _more_pairs(scene, [first], k)
    pairs = tuple(_witness(data, i, human, j) for i, j in map(scene.pair, order))
    return DistanceResult(min_distance=pairs[0].distance, pairs=pairs, distances=distances)


def _closest_pass(data: RobotData, scene: _CoalScene) -> int:
    """Place the robot capsules and run Coal over every active pair: the closest pair."""
    gm, gd = scene.geometry_model, scene.geometry_data
    pin.updateGeometryPlacements(data.robot.pin_model, data.pin_data, gm, gd)
    return pin.computeDistances(gm, gd)


def _more_pairs(scene: _CoalScene, order: list[int], k: int) -> list[int]:
    """Extend ``order`` (the closest pair) to the k closest pairs, closest first: switch
    off the pairs found so far and let Coal find the minimum of the rest again (k C++
    passes are far cheaper than reading all pairs back into Python)."""
    gm, gd = scene.geometry_model, scene.geometry_data
    k = min(max(int(k), 1), scene.n_robot * scene.count)
    try:
        while len(order) < k:
            gd.deactivateCollisionPair(order[-1])
            order.append(pin.computeDistances(gm, gd))
    finally:
        for index in order:
            gd.activateCollisionPair(index)
    return order


class ClosestPairs:
    """The k closest robot/human capsule pairs as preallocated arrays, closest first.

    ``count`` rows are valid: capsule indices, surface ``distance``, axis witness points
    ``p_robot``/``p_human`` and their segment parameters ``s_robot``/``t_human`` (the
    witness is ``seg[0] + s (seg[1] - seg[0])``), the two capsules' axes
    ``axis_robot``/``axis_human`` (``seg[1] - seg[0]``), the unit ``normal`` from the
    human toward the robot. No gradient: a caller that needs n^T J for all pairs gets it from
    one Jacobian pass (``handover.control.relative_kinematics``).
    """

    __slots__ = ("k", "count", "min_distance", "robot_capsule", "human_capsule", "distance",
                 "p_robot", "p_human", "normal", "s_robot", "t_human", "axis_robot",
                 "axis_human")

    def __init__(self, k: int) -> None:
        self.k = int(k)
        self.count = 0
        self.min_distance = float("inf")
        self.robot_capsule = np.zeros(k, dtype=np.intp)
        self.human_capsule = np.zeros(k, dtype=np.intp)
        self.distance = np.zeros(k)
        self.p_robot = np.zeros((k, 3))
        self.p_human = np.zeros((k, 3))
        self.normal = np.zeros((k, 3))
        self.s_robot = np.zeros(k)
        self.t_human = np.zeros(k)
        self.axis_robot = np.zeros((k, 3))
        self.axis_human = np.zeros((k, 3))


class PairQuery:
    """The per-tick form of the k closest pairs: all robot x human capsule pairs in one
    compiled kernel (``capsule_kernels``), robot capsules placed from the joint placements
    of ``pin_data`` (a Pinocchio Data of ``robot``'s model, after any kinematics pass).

    The same pairs (ranked by the same distance) as ``robot_human_distance`` and the
    witness rules of this module; preallocated, so a query allocates nothing. Building
    one compiles or loads the kernel (numba's on-disk cache) and runs it once, so no
    compilation happens on the first real query.
    """

    def __init__(self, robot, pin_data) -> None:
        from handover.models import capsule_kernels
        joints = np.unique(robot._capsule_joint)
        self._kernel = capsule_kernels.k_closest_pairs
        # Pinocchio's own views of the placements: they follow every pass on pin_data
        self._rotations, self._translations = capsule_kernels.placement_views(pin_data, joints)
        self._slot = np.searchsorted(joints, robot._capsule_joint).astype(np.int64)
        self._local = np.ascontiguousarray(robot._capsule_local, dtype=float)
        self._radii = np.ascontiguousarray(robot._capsule_radii, dtype=float)
        self._placed = np.zeros_like(self._local)
        # the mask is always this writable buffer: numba compiles a kernel per argument
        # type, and a caller's read-only mask would be a second type compiled on the
        # first contact tick, a 1.2 s stall inside the real-time loop
        self._skip = np.zeros(16, dtype=np.bool_)
        self.warm_up()

    def warm_up(self) -> None:
        """Run the kernel once on a dummy person, with and without an exemption (compile
        or load it now, not in a tick)."""
        self.run(np.zeros((1, 2, 3)), np.full(1, 0.1), ClosestPairs(1))
        self.run(np.zeros((1, 2, 3)), np.full(1, 0.1), ClosestPairs(1), np.ones(1, dtype=bool))

    def run(self, segments: np.ndarray, radii: np.ndarray, out: ClosestPairs,
            contact: np.ndarray | None = None) -> int:
        """The ``out.k`` closest pairs with the human capsules ``segments`` (M, 2, 3) and
        ``radii`` (M,) into ``out``; returns ``out.count``. ``contact`` (M,) bool: the
        human capsules the robot may touch (contact mode: the receiving hand and forearm);
        their pairs are left out, every other pair counts."""
        m = segments.shape[0]
        if m > len(self._skip):
            self._skip = np.zeros(m, dtype=np.bool_)
        skip = self._skip
        if contact is None:
            skip[:m] = False
        else:
            skip[:m] = contact
        c = self._kernel(self._rotations, self._translations, self._slot, self._local, self._radii,
                         segments, radii, self._placed, out.robot_capsule, out.human_capsule,
                         out.distance, out.p_robot, out.p_human, out.normal, out.s_robot,
                         out.t_human, out.axis_robot, out.axis_human, skip)
        out.count = c
        out.min_distance = float(out.distance[0]) if c else float("inf")
        return c


class _Scratch:
    """What this module keeps in ``RobotData.distance_scratch``: the Coal scene and the
    compiled pair query, each made on first use."""

    __slots__ = ("scene", "query")

    def __init__(self) -> None:
        self.scene: _CoalScene | None = None
        self.query: PairQuery | None = None


def _scratch(data: RobotData) -> _Scratch:
    if data.distance_scratch is None:
        data.distance_scratch = _Scratch()
    return data.distance_scratch


def closest_pairs(data: RobotData, human: HumanCapsules, out: ClosestPairs) -> int:
    """The ``out.k`` closest pairs of the last ``data.update`` and ``human`` into ``out``.

    The same pairs, witness points, normals and distances as ``robot_human_distance(data,
    human, k=out.k)`` (a test checks it), by the compiled all-pairs kernel (``PairQuery``)
    instead of Coal and one Python witness object per pair. Returns ``out.count`` (0
    when the human has no capsules).
    """
    scratch = _scratch(data)
    if scratch.query is None:
        scratch.query = PairQuery(data.robot, data.pin_data)
    return scratch.query.run(_as_float(human.segments), _as_float(human.radii), out)


def _as_float(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=float)


def robot_human_distance_numpy(data: RobotData, human: HumanCapsules, k: int = 1) -> DistanceResult:
    """``robot_human_distance`` by the vectorised numpy code alone, every pair included.

    The reference the tests compare Coal with and the benchmark times against it.
    """
    if human.segments.shape[0] == 0:
        return DistanceResult(min_distance=float("inf"), pairs=(), distances=np.zeros((len(data.capsule_radii), 0)))
    distances, _, _ = capsule_distances(data.capsule_segments, data.capsule_radii, human.segments, human.radii)
    pairs = tuple(_witness(data, i, human, j) for i, j in _k_smallest(distances, k))
    return DistanceResult(min_distance=pairs[0].distance, pairs=pairs, distances=distances)


def _k_smallest(distances: np.ndarray, k: int) -> list[tuple[int, int]]:
    """(robot, human) indices of the k smallest entries, smallest first."""
    flat = distances.ravel()
    k = max(1, min(int(k), flat.size))
    top = np.argpartition(flat, k - 1)[:k] if k > 1 else np.array([int(np.argmin(flat))])
    m = distances.shape[1]
    return [divmod(int(i), m) for i in top[np.argsort(flat[top], kind="stable")]]


def _axis_frames(segments: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How Coal places a capsule on each of the segments (M, 2, 3): lengths (M,),
    rotations (M, 3, 3) taking local z onto the axis, midpoints (M, 3).

    A capsule is symmetric about its midpoint and its axis, so the axis direction is
    taken with z >= 0 and the rotation is the shortest one from e_z (Rodrigues, no
    singularity for z >= 0): a dozen array operations for all capsules at once.
    """
    axis = segments[:, 1] - segments[:, 0]
    lengths = np.sqrt(np.einsum("mi,mi->m", axis, axis))
    safe = np.where(lengths > 1e-12, lengths, np.inf)          # point capsule: z = e_z
    z = axis * (np.where(axis[:, 2] < 0.0, -1.0, 1.0) / safe)[:, None]
    z[:, 2] = np.where(lengths > 1e-12, z[:, 2], 1.0)
    zx, zy, zz = z[:, 0], z[:, 1], z[:, 2]
    f = 1.0 / (1.0 + zz)
    rot = np.empty((len(z), 3, 3))
    rot[:, 0, 0] = 1.0 - zx * zx * f
    rot[:, 0, 1] = rot[:, 1, 0] = -zx * zy * f
    rot[:, 1, 1] = 1.0 - zy * zy * f
    rot[:, 2, 0] = -zx
    rot[:, 2, 1] = -zy
    rot[:, :, 2] = z
    return np.where(lengths > 1e-12, lengths, 0.0), rot, 0.5 * (segments[:, 0] + segments[:, 1])


def _coal_capsule(seg: np.ndarray, radius: float):
    import coal
    lengths, rotations, centres = _axis_frames(np.asarray(seg, dtype=float)[None])
    # coal.Capsule(radius, lz): axis along local z from -lz/2 to +lz/2.
    return coal.Capsule(float(radius), float(lengths[0])), pin.SE3(rotations[0], centres[0])


def _coal_pose(seg: np.ndarray, radius: float):
    import coal
    geometry, placement = _coal_capsule(seg, radius)
    return geometry, coal.Transform3s(placement.rotation, placement.translation)


def capsule_distances_coal(seg_a: np.ndarray, r_a: np.ndarray, seg_b: np.ndarray, r_b: np.ndarray):
    """Same as ``capsule_distances`` computed by Coal (``coal.distance`` per pair).

    Coal returns the nearest points on the capsule *surfaces*; the witness points on the
    axes are recovered by stepping back by each radius along the pair's normal.
    Kept as the independent reference and for the benchmark's backend comparison.
    """
    import coal
    caps_a = [_coal_pose(s, r) for s, r in zip(seg_a, r_a, strict=True)]
    caps_b = [_coal_pose(s, r) for s, r in zip(seg_b, r_b, strict=True)]
    req = coal.DistanceRequest()
    req.enable_signed_distance = True
    res = coal.DistanceResult()
    dist = np.empty((len(caps_a), len(caps_b)))
    pa = np.empty(dist.shape + (3,))
    pb = np.empty(dist.shape + (3,))
    for i, (ga, ta) in enumerate(caps_a):
        for j, (gb, tb) in enumerate(caps_b):
            res.clear()
            dist[i, j] = coal.distance(ga, ta, gb, tb, req, res)
            n = np.asarray(res.normal)  # from A toward B
            pa[i, j] = np.asarray(res.getNearestPoint1()) - r_a[i] * n
            pb[i, j] = np.asarray(res.getNearestPoint2()) + r_b[j] * n
    return dist, pa, pb
