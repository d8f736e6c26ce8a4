"""The last few FANUC control steps, kept so that a command the client refuses can be
explained after the fact.

Why: a refused command is a FAULT (the arm brakes from the last command the robot took),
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
        self._count = 0          # steps recorded (the newest is at (count - 1) % depth)
        self._held = 0           # of them still in the ring (at most depth)

    def record(self, seq: int, kind: str, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
               jerk: np.ndarray) -> None:
        i = self._count % self.depth
        self._seq[i] = seq
        self._kind[i] = kind
        row = self._state[i]
        row[0], row[1], row[2], row[3] = q, dq, ddq, jerk
        self._count += 1
        self._held = min(self._held + 1, self.depth)

    def drop(self, n: int) -> None:
        """Forget the newest ``n`` steps (computed, never sent: a refused command and the
        catch-up after it), so that the brake's steps for the same seqs replace them."""
        n = min(max(0, n), self._held)
        self._count -= n
        self._held -= n

    def describe(self, joint: int | None = None, pair: tuple[int, int] | None = None,
                 until: int | None = None) -> str:
        """One line per step, oldest first, up to the step of seq ``until`` (default:
        all). ``joint`` (URDF index) narrows the numbers to that joint, ``pair`` (i, j)
        to q_i - q_j (the FANUC's J3 = q3 - q2 is (2, 1)); else every joint's jerk.
        Positions with 9 decimals: the client's jerk is a third difference over 8 ms,
        and rounding to 1e-6 rad would be up to 8 rad/s^3 (450 deg/s^3) of it."""
        lines = []
        for k in range(self._count - self._held, self._count):
            i = k % self.depth
            lines.append(f"seq {self._seq[i]} {self._kind[i]}: "
                         f"{self._numbers(self._state[i], joint, pair)}")
            if until is not None and self._seq[i] == until:
                break
        return "; ".join(lines) if lines else "no step recorded"

    @staticmethod
    def _numbers(state: np.ndarray, joint: int | None, pair: tuple[int, int] | None) -> str:
        if pair is not None:
            state = state[:, pair[0]:pair[0] + 1] - state[:, pair[1]:pair[1] + 1]
            joint = 0
        if joint is None:
            return "jerk " + " ".join(f"{u:+.2f}" for u in state[3])
        q, dq, ddq, jerk = state[:, joint]
        return f"q {q:+.9f} dq {dq:+.5f} ddq {ddq:+.4f} jerk {jerk:+.2f}"
