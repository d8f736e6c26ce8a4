"""FANUC J2/J3 coupling: URDF joint angles <-> the angles the FANUC controller speaks.

In the URDF (and everywhere inside safe-handover) joint_3 is the angle of link_3 relative
to link_2. The FANUC controller's J3 is the forearm angle relative to the horizontal,
independent of J2 (J23_factor = 1 for the LR Mate 200iD family, as in the ROS-Industrial
driver and CMU's Stream Motion controller):

    J3_fanuc = q3_urdf - q2_urdf        (commands, PC -> robot)
    q3_urdf  = J3_fanuc + J2_fanuc      (status,   robot -> PC)

Velocities, accelerations and jerks convert the same way (the map is linear). The
controller also enforces a J2/J3 *interaction* limit that a URDF cannot express: the
coupled angle (q3 - q2) must stay inside the controller's J3 axis range.

Only the FANUC adapter calls these; units are whatever the caller passes (rad or deg),
as the map is linear and unit-free.
"""

from __future__ import annotations

import numpy as np

from handover.errors import ValidationError

__all__ = ["urdf_to_fanuc", "fanuc_to_urdf", "check_j2_j3_interaction",
           "J3_FANUC_RANGE_RAD"]

# Controller J3 axis range of the LR Mate 200iD/7L, -70..213 deg (Operator's Manual
# B-83494EN/03 via ROS-Industrial fanuc_lrmate200id_support, corrected 2020-08-07).
J3_FANUC_RANGE_RAD = (float(np.deg2rad(-70.0)), float(np.deg2rad(213.0)))


def urdf_to_fanuc(q: np.ndarray) -> np.ndarray:
    """Joint vector (6 or more axes) in URDF convention -> FANUC controller convention."""
    out = np.array(q, dtype=float, copy=True)
    out[..., 2] = out[..., 2] - out[..., 1]
    return out


def fanuc_to_urdf(j: np.ndarray) -> np.ndarray:
    """Joint vector in FANUC controller convention -> URDF convention."""
    out = np.array(j, dtype=float, copy=True)
    out[..., 2] = out[..., 2] + out[..., 1]
    return out


def check_j2_j3_interaction(q: np.ndarray,
                            j3_range: tuple[float, float] = J3_FANUC_RANGE_RAD) -> None:
    """Raise ``ValidationError`` if the coupled J3 angle (q3 - q2, rad) leaves the controller's range."""
    j3 = float(q[2] - q[1])
    lo, hi = j3_range
    if not lo <= j3 <= hi:
        raise ValidationError(
            f"J2/J3 interaction limit: J3_fanuc = q3 - q2 = {j3:.4f} rad is outside "
            f"{lo:.4f} <= J3 <= {hi:.4f} rad",
            field="q[2]-q[1]", value=j3, allowed=f"[{lo:.4f}, {hi:.4f}]")
