"""Stream Motion joint limit tables and the per-cycle finite-difference check.

The controller checks, every cycle, the joint velocity, acceleration and jerk of the
commanded positions (finite differences over the period) against tables it reports with
threshold packets: per axis and kind, 20 columns for flange speeds up to k x 5 % of Vmax,
one row without payload and one with the maximum payload. With ``$LMT_MODE`` = 0 it
interpolates between speed stages (the first stage below Vmax/20, extrapolated above
Vmax) and then between payloads (reference §3).

Client and emulator share this module, so "the client refused it" and "the controller
would have alarmed" are the same computation. The client additionally takes the minimum
of the table over every speed stage up to a margin above its own flange-speed estimate,
so an error in that estimate can only make it stricter.

Flange speed comes from the LR Mate 200iD/7L DH table (robots.md §1, CMU's
``Fanuc_DH.txt``): a 6-joint product of four elementary transforms is cheap enough to
run every cycle without pinocchio, which the emulator process does not need to load.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple

import numpy as np

from handover.adapters.fanuc.codec import LimitKind, ThresholdResponse
from handover.models.fanuc_coupling import fanuc_to_urdf

__all__ = ["STAGES", "LimitTables", "LimitViolation", "MotionHistory",
           "flange_pose", "flange_position_m", "flange_speed_mm_s", "lrmate_assumed_tables"]

STAGES = 20
"""Speed stages per table: column k holds the limit up to (k+1) x 5 % of Vmax."""

_KINDS = (LimitKind.VELOCITY, LimitKind.ACCELERATION, LimitKind.JERK)
_KIND_NAMES = {LimitKind.VELOCITY: "velocity", LimitKind.ACCELERATION: "acceleration",
               LimitKind.JERK: "jerk"}


class LimitViolation(NamedTuple):
    """Why a commanded position breaks a limit (joint axis 1-based, deg-based units)."""
    kind: str        # "velocity" | "acceleration" | "jerk"
    axis: int        # 1..6, FANUC axis numbering (J3 = forearm angle)
    value: float     # deg/s, deg/s^2 or deg/s^3
    limit: float

    def describe(self) -> str:
        unit = {"velocity": "deg/s", "acceleration": "deg/s^2", "jerk": "deg/s^3"}[self.kind]
        return (f"J{self.axis} {self.kind} {self.value:.1f} {unit} exceeds the limit "
                f"|{self.kind}| <= {self.limit:.1f} {unit}")


class LimitTables:
    """Threshold tables of ``axes`` joints: shape (3 kinds, axes, 20 stages), deg units."""

    def __init__(self, vmax_mm_s: float, no_payload: np.ndarray, max_payload: np.ndarray):
        no_payload = np.asarray(no_payload, dtype=float)
        max_payload = np.asarray(max_payload, dtype=float)
        if no_payload.shape != max_payload.shape or no_payload.shape[0] != 3 \
                or no_payload.shape[2] != STAGES:
            raise ValueError(f"limit tables must be (3, axes, {STAGES}); got "
                             f"{no_payload.shape} and {max_payload.shape}")
        if not (vmax_mm_s > 0 and np.all(np.isfinite(no_payload))
                and np.all(np.isfinite(max_payload))):
            raise ValueError("limit tables must be finite with Vmax > 0")
        self.vmax_mm_s = float(vmax_mm_s)
        self.no_payload = no_payload
        self.max_payload = max_payload
        self.axes = no_payload.shape[1]
        self._cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    @classmethod
    def from_responses(cls, responses: Mapping[tuple[int, int], ThresholdResponse],
                       axes: int) -> "LimitTables":
        """Build from threshold replies keyed by (axis 1-based, kind)."""
        no = np.zeros((3, axes, STAGES))
        mx = np.zeros((3, axes, STAGES))
        vmax = set()
        for kind in _KINDS:
            for axis in range(1, axes + 1):
                r = responses[(axis, int(kind))]
                no[int(kind), axis - 1] = r.no_payload
                mx[int(kind), axis - 1] = r.max_payload
                vmax.add(r.vmax_mm_s)
        if len(vmax) != 1:
            raise ValueError(f"threshold replies disagree on Vmax: {sorted(vmax)}")
        return cls(vmax.pop(), no, mx)

    def response(self, axis: int, kind: int, interval: int = 8) -> ThresholdResponse:
        """The threshold reply for one axis (1-based) and kind, as the controller sends it."""
        return ThresholdResponse(axis=axis, kind=kind, vmax_mm_s=int(self.vmax_mm_s),
                                 interval=interval,
                                 no_payload=tuple(self.no_payload[kind, axis - 1].tolist()),
                                 max_payload=tuple(self.max_payload[kind, axis - 1].tolist()))

    def _column(self, speed_mm_s: float) -> tuple[int, int, float]:
        """Two stage columns and the blend between them for a flange speed."""
        x = max(speed_mm_s, 0.0) / (self.vmax_mm_s / STAGES) - 1.0   # 0 at stage 1
        if x <= 0.0:
            return 0, 0, 0.0
        if x >= STAGES - 1:                  # above Vmax: extrapolate the last segment
            return STAGES - 2, STAGES - 1, x - (STAGES - 2)
        lo = int(math.floor(x))
        return lo, lo + 1, x - lo

    def _blended(self, payload_fraction: float) -> tuple[np.ndarray, np.ndarray]:
        """Stage table at one payload (3, axes, 20) and its running minimum over stages."""
        key = float(np.clip(payload_fraction, 0.0, 1.0))
        cached = self._cache.get(key)
        if cached is None:
            table = self.no_payload + (self.max_payload - self.no_payload) * key
            cached = (table, np.minimum.accumulate(table, axis=2))
            self._cache[key] = cached
        return cached

    def at(self, speed_mm_s: float, payload_fraction: float = 1.0) -> np.ndarray:
        """Limits (3, axes) at one flange speed, interpolated by stage then payload."""
        table, _ = self._blended(payload_fraction)
        lo, hi, t = self._column(speed_mm_s)
        return np.maximum(table[:, :, lo] + (table[:, :, hi] - table[:, :, lo]) * t, 0.0)

    def lowest_up_to(self, speed_mm_s: float, payload_fraction: float = 1.0) -> np.ndarray:
        """Element-wise minimum of ``at(s)`` for every 0 <= s <= speed_mm_s.

        The table is piecewise linear in speed, so the minimum is at a stage breakpoint
        below the speed or at the speed itself.
        """
        _, running_min = self._blended(payload_fraction)
        out = self.at(speed_mm_s, payload_fraction)
        below = int(math.ceil(speed_mm_s / (self.vmax_mm_s / STAGES))) - 1   # stages < s
        if below >= 1:
            out = np.minimum(out, running_min[:, :, min(below, STAGES) - 1])
        return out


class MotionHistory:
    """The last three commanded positions (deg), for finite-difference v, a and j.

    ``reset(q)`` puts the robot at rest at q; ``derivatives(q)`` gives the velocity,
    acceleration and jerk that commanding q next would have; ``push(q)`` accepts it.
    """

    def __init__(self, axes: int, period_s: float) -> None:
        self.axes = axes
        self.period_s = period_s
        self._q = np.zeros((3, axes))          # q[k-1], q[k-2], q[k-3]
        self._flange_of: np.ndarray | None = None
        self._flange_last = (0.0, 0.0, 0.0)

    def reset(self, q_deg: np.ndarray) -> None:
        self._q[:] = np.asarray(q_deg, dtype=float)[: self.axes]

    def snapshot(self) -> np.ndarray:
        return self._q.copy()

    def restore(self, snapshot: np.ndarray) -> None:
        self._q[:] = snapshot

    @property
    def last(self) -> np.ndarray:
        return self._q[0].copy()

    def derivatives(self, q_deg: np.ndarray) -> np.ndarray:
        """(3, axes): velocity, acceleration, jerk of commanding q next."""
        q = np.asarray(q_deg, dtype=float)[: self.axes]
        dt = self.period_s
        v0 = (q - self._q[0]) / dt
        v1 = (self._q[0] - self._q[1]) / dt
        v2 = (self._q[1] - self._q[2]) / dt
        a0 = (v0 - v1) / dt
        a1 = (v1 - v2) / dt
        return np.stack([v0, a0, (a0 - a1) / dt])

    def rates(self) -> tuple[np.ndarray, np.ndarray]:
        """Velocity and acceleration of the last accepted step."""
        dt = self.period_s
        v = (self._q[0] - self._q[1]) / dt
        a = (self._q[0] - 2.0 * self._q[1] + self._q[2]) / (dt * dt)
        return v, a

    def push(self, q_deg: np.ndarray) -> None:
        self._q[2] = self._q[1]
        self._q[1] = self._q[0]
        self._q[0] = np.asarray(q_deg, dtype=float)[: self.axes]

    def speed_mm_s(self, q_deg: np.ndarray) -> float:
        """Flange speed of the step from the last position to q (the last position's
        flange point is kept, so each call runs the kinematics once)."""
        last = self._q[0]
        if self._flange_of is None or not np.array_equal(self._flange_of, last):
            self._flange_last = _flange_of_fanuc_deg(last)
            self._flange_of = last.copy()
        p = _flange_of_fanuc_deg(q_deg)
        return float(math.dist(p, self._flange_last) * 1000.0 / self.period_s)

    def check(self, q_deg: np.ndarray, limits: np.ndarray) -> LimitViolation | None:
        """The first limit that commanding q next would break, or None."""
        d = np.abs(self.derivatives(q_deg))
        over = d > limits
        if not over.any():
            return None
        kind, axis = (int(i) for i in np.argwhere(over)[0])
        return LimitViolation(_KIND_NAMES[LimitKind(kind)], axis + 1, float(d[kind, axis]),
                              float(limits[kind, axis]))


# --- LR Mate 200iD/7L kinematics for the flange speed --------------------------------

# Standard DH rows (theta0, d, a, alpha) with q_DH = q_URDF; base at z = 0.33 m.
_DH = np.array([
    (0.0, 0.0, 0.050, -math.pi / 2),
    (-math.pi / 2, 0.0, 0.440, math.pi),
    (0.0, 0.0, 0.035, -math.pi / 2),
    (0.0, -0.420, 0.0, math.pi / 2),
    (0.0, 0.0, 0.0, -math.pi / 2),
    (0.0, -0.080, 0.0, math.pi),
])
_BASE_Z = 0.330
_DH_ROWS = [(float(t), float(d), float(a), math.cos(al), math.sin(al)) for t, d, a, al in _DH]


def flange_pose(q_urdf_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flange origin (m) and rotation in base_link for URDF joint angles (rad), by DH.

    Plain float arithmetic: for 3x3 products numpy's per-call overhead costs more than
    the arithmetic, and this runs for every command the client checks.
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    px, py, pz = 0.0, 0.0, _BASE_Z
    for (theta0, d, a, ca, sa), q in zip(_DH_ROWS, q_urdf_rad[:6]):
        th = theta0 + float(q)
        ct, st = math.cos(th), math.sin(th)
        # p += R @ (a ct, a st, d)
        x, y = a * ct, a * st
        px += r00 * x + r01 * y + r02 * d
        py += r10 * x + r11 * y + r12 * d
        pz += r20 * x + r21 * y + r22 * d
        # R = R @ [[ct, -st ca, st sa], [st, ct ca, -ct sa], [0, sa, ca]]
        m01, m02, m11, m12 = -st * ca, st * sa, ct * ca, -ct * sa
        r00, r01, r02 = r00 * ct + r01 * st, r00 * m01 + r01 * m11 + r02 * sa, \
            r00 * m02 + r01 * m12 + r02 * ca
        r10, r11, r12 = r10 * ct + r11 * st, r10 * m01 + r11 * m11 + r12 * sa, \
            r10 * m02 + r11 * m12 + r12 * ca
        r20, r21, r22 = r20 * ct + r21 * st, r20 * m01 + r21 * m11 + r22 * sa, \
            r20 * m02 + r21 * m12 + r22 * ca
    return (np.array([px, py, pz]),
            np.array([[r00, r01, r02], [r10, r11, r12], [r20, r21, r22]]))


def flange_position_m(q_urdf_rad: np.ndarray) -> np.ndarray:
    """Flange origin in base_link (m) for URDF joint angles (rad)."""
    return flange_pose(q_urdf_rad)[0]


def _flange_of_fanuc_deg(j_deg: np.ndarray) -> np.ndarray:
    return flange_position_m(fanuc_to_urdf(np.deg2rad(np.asarray(j_deg, dtype=float)[:6])))


def flange_speed_mm_s(j_prev_deg: np.ndarray, j_next_deg: np.ndarray, period_s: float) -> float:
    """Flange speed (mm/s) between two FANUC-convention joint vectors (deg)."""
    p0, p1 = _flange_of_fanuc_deg(j_prev_deg), _flange_of_fanuc_deg(j_next_deg)
    return float(np.linalg.norm(p1 - p0) * 1000.0 / period_s)


# --- Assumed tables of the LR Mate 200iD/7L -------------------------------------------

# Joint speeds: URDF / Operator's Manual B-83494EN/03 (deg/s).
_LRMATE_VELOCITY = np.array([370.0, 310.0, 410.0, 550.0, 545.0, 1000.0])
# Acceleration and jerk at Vmax with the maximum payload: CMU Stream_Motion_Controller
# Robot.cpp qdd_max / qddd_max (deg/s^2, deg/s^3), the only published figures.
_LRMATE_ACCELERATION = np.array([770.0, 645.0, 1025.0, 2022.0, 2128.0, 1785.0])
_LRMATE_JERK = np.array([3211.0, 2690.0, 5125.0, 14868.0, 16632.0, 6377.0])
_LOW_SPEED_GAIN = 1.5     # assumed: stage 1 allows 1.5x the Vmax figure, linear in between
_NO_PAYLOAD_GAIN = 1.3    # assumed: without payload 1.3x the max-payload figure


def lrmate_assumed_tables(vmax_mm_s: float = 2000.0) -> LimitTables:
    """Threshold tables the emulator reports for the LR Mate 200iD/7L (ASSUMED).

    FANUC publishes no tables for this arm (reference §3: query them at runtime). These
    are built from the URDF joint speeds (flat over stages, as a CRX reports them) and
    CMU's qdd_max / qddd_max, taken as the max-payload value at Vmax, growing linearly to
    1.5x at the lowest stage; the no-payload row is 1.3x the max-payload row.
    """
    stage_gain = np.linspace(_LOW_SPEED_GAIN, 1.0, STAGES)
    mx = np.zeros((3, 6, STAGES))
    mx[LimitKind.VELOCITY] = _LRMATE_VELOCITY[:, None]
    mx[LimitKind.ACCELERATION] = _LRMATE_ACCELERATION[:, None] * stage_gain
    mx[LimitKind.JERK] = _LRMATE_JERK[:, None] * stage_gain
    no = mx * _NO_PAYLOAD_GAIN
    no[LimitKind.VELOCITY] = mx[LimitKind.VELOCITY]
    return LimitTables(vmax_mm_s, no, mx)
