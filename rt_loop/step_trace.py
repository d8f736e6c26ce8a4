"""The last few FANUC control steps, kept so that a command the client refuses can be
explained after the fact.

Why: a refused command ends the session (the controller's buffer runs dry: MOTN-603),
and the refusal names only the rate that broke, e.g. "J2 jerk 1855 deg/s^3". Every
control step stays inside the bounds the client checks, so such a refusal means the
command sequence itself jumped, and only the steps before it can say where (a full
reliability run met one that no offline replay of the control chain reproduces). The
record is preallocated and filled in place: a few array copies per 8 ms step.
"""

from __future__ import annotations

import numpy as np

__all__ = ["StepTrace"]


class StepTrace:
    """Ring of the last ``depth`` steps: seq, kind ("track", "brake", "settle"), the
    commanded q, dq, ddq after the step and the jerk it applied (rad units)."""

    def __init__(self, nq: int, depth: int = 6) -> None:
        self.depth = depth
        self._seq = np.zeros(depth, dtype=np.int64)
        self._kind = [""] * depth
        self._state = np.zeros((depth, 4, nq))       # q, dq, ddq, jerk
        self._count = 0

    def record(self, seq: int, kind: str, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
               jerk: np.ndarray) -> None:
        i = self._count % self.depth
        self._seq[i] = seq
        self._kind[i] = kind
        row = self._state[i]
        row[0], row[1], row[2], row[3] = q, dq, ddq, jerk
        self._count += 1

    def describe(self, joint: int | None = None) -> str:
        """One line per step, oldest first; ``joint`` (URDF index) narrows the numbers to
        that joint, else every joint's jerk."""
        lines = []
        for k in range(max(0, self._count - self.depth), self._count):
            i = k % self.depth
            q, dq, ddq, jerk = self._state[i]
            if joint is None:
                numbers = "jerk " + " ".join(f"{u:+.2f}" for u in jerk)
            else:
                numbers = (f"q {q[joint]:+.6f} dq {dq[joint]:+.4f} ddq {ddq[joint]:+.3f} "
                           f"jerk {jerk[joint]:+.2f}")
            lines.append(f"seq {self._seq[i]} {self._kind[i]}: {numbers}")
        return "; ".join(lines) if lines else "no step recorded"
