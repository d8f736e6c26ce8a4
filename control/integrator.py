"""The exact per-joint triple integrator: jerk held for one cycle, state (q, q', q'').

This is the robot model of the jerk interface (FANUC Stream Motion at 8 ms): the
position sent each cycle is the integral of a piecewise-constant jerk.
"""

from __future__ import annotations

import numpy as np

__all__ = ["integrate_jerk", "integrate_accel"]


def integrate_jerk(q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, u: np.ndarray, dt: float,
                   q_out: np.ndarray, dq_out: np.ndarray, ddq_out: np.ndarray) -> None:
    """State after ``dt`` with jerk ``u``; outputs may alias the inputs."""
    dt2 = dt * dt / 2.0
    dt3 = dt * dt * dt / 6.0
    q_new = q + dq * dt + ddq * dt2 + u * dt3
    dq_new = dq + ddq * dt + u * dt2
    np.add(ddq, u * dt, out=ddq_out)
    dq_out[:] = dq_new
    q_out[:] = q_new


def integrate_accel(q: np.ndarray, dq: np.ndarray, u: np.ndarray, dt: float,
                    q_out: np.ndarray, dq_out: np.ndarray) -> None:
    """State after ``dt`` with acceleration ``u`` (double integrator); outputs may alias."""
    q_new = q + dq * dt + u * (dt * dt / 2.0)
    np.add(dq, u * dt, out=dq_out)
    q_out[:] = q_new
