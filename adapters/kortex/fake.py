"""FakeGen3: an in-process Kinova Gen3 7-DoF that behaves like the arm under joint speeds.

The behaviour model follows ros_kortex's ``kortex_arm_simulation.cpp`` (kortex.md §3) and
adds what that simulator leaves out:

- motion advances in 10 ms steps; each step moves every joint's speed toward the commanded
  one by at most ``a_max * 10 ms``, caps it at ``v_max``, zeroes speeds below 0.001 rad/s,
  and clamps bounded joints (2, 4, 6) at their URDF limits, where the speed into the limit
  is dropped; joints 1, 3, 5, 7 are continuous;
- commands are taken at most every 25 ms (the arm handles high-level commands at 40 Hz):
  a command waits for the next 25 ms handling tick, and a newer one received before that
  tick replaces it (counted in ``superseded``);
- speeds persist until replaced or stopped (``duration`` does not exist here either);
- ``emergency_stop()`` halts at once and latches IN_FAULT; motion commands then fail with
  ROBOT_IN_EMERGENCY_STOP until ``clear_faults()``;
- a wrong joint count, a non-finite or over-limit speed fail with INVALID_PARAM;
- injectable latency, timeouts and disconnects (``inject_*``);
- a gripper whose finger opening moves toward its target at a finite speed.

Time comes from an injectable ``clock`` and ``sleep``: with ``ManualClock`` a test owns
time completely and nothing depends on the wall clock. The physics is evaluated lazily up
to ``clock()`` on each call, so no thread is needed. Torques are not modelled (reported 0).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from handover.adapters.kortex.backend import (
    CONTINUOUS_JOINTS, GEN3_HARD_SPEED_LIMIT, N_JOINTS, ArmState, Backend, ErrorCode, Feedback,
    KortexDisconnected, KortexTimeout, SubErrorCode, error_from_codes, validate_joint_speeds,
    wrap_angles,
)

__all__ = ["Gen3Params", "ManualClock", "FakeGen3", "BASE_FAULT_EMERGENCY_STOP"]

#: The base fault bit the fake sets on an e-stop (bit position of our choosing; the real
#: bank layout is Kortex's ``Base.SafetyIdentifier``).
BASE_FAULT_EMERGENCY_STOP = 1 << 0


def _default_lower() -> np.ndarray:
    return np.array([-np.inf, -2.24, -np.inf, -2.57, -np.inf, -2.09, -np.inf])


@dataclass(frozen=True)
class Gen3Params:
    """The fake arm's physical figures (robots.md §2, kortex.md §4).

    Limits are the URDF's (ros2_kortex gen3_macro.xacro); ``v_max`` the firmware hard
    limits; ``a_max`` kortex_driver's joint_limits.yaml, which its own simulator uses.
    """

    q_lower: np.ndarray = field(default_factory=_default_lower)
    q_upper: np.ndarray = field(default_factory=lambda: -_default_lower())
    v_max: np.ndarray = field(default_factory=lambda: GEN3_HARD_SPEED_LIMIT.copy())
    a_max: np.ndarray = field(
        default_factory=lambda: np.array([1.0, 1.0, 1.0, 1.0, 10.0, 10.0, 10.0]))
    v_min: float = 0.001
    step_s: float = 0.010
    command_period_s: float = 0.025
    gripper_stroke_m: float = 0.085           # Robotiq 2F-85
    gripper_speed_m_s: float = 0.050
    has_gripper: bool = True


class ManualClock:
    """A clock that moves only when told: ``clock()``, ``clock.advance(dt)``, ``sleep``."""

    def __init__(self, t0: float = 0.0) -> None:
        self.t = float(t0)

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        if dt < 0:
            raise ValueError(f"time cannot go back (dt={dt})")
        self.t += dt

    sleep = advance


class FakeGen3(Backend):
    """The fake arm behind the ``Backend`` interface (see the module docstring).

    ``call_timeout_s`` is how long an injected timeout keeps the caller waiting, like the
    per-call timeout of the real backend.
    """

    def __init__(self, q0=None, *, params: Gen3Params | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep,
                 call_timeout_s: float = 0.05) -> None:
        self.params = params or Gen3Params()
        self._clock = clock
        self._sleep = sleep
        self.call_timeout_s = call_timeout_s
        q = np.zeros(N_JOINTS) if q0 is None else np.array(q0, dtype=float).reshape(-1)
        if q.shape != (N_JOINTS,) or not np.all(np.isfinite(q)):
            raise ValueError(f"q0 must be {N_JOINTS} finite joint angles, got {q0!r}")
        p = self.params
        if np.any(q < p.q_lower) or np.any(q > p.q_upper):
            raise ValueError(f"q0 {q} is outside the joint limits")
        self.q = q
        self.dq = np.zeros(N_JOINTS)
        self._target = np.zeros(N_JOINTS)
        self._pending: np.ndarray | None = None
        t0 = clock()
        self._t_step = t0                         # physics has been advanced to here
        self._t_handle = t0 + p.command_period_s  # next command-handling tick
        self.arm_state = ArmState.SERVOING_READY
        self.base_fault_bank_a = 0
        self.gripper_opening = p.gripper_stroke_m
        self._gripper_target = p.gripper_stroke_m
        self.connected = False
        # fault injection
        self._latency_s = 0.0
        self._timeouts_left = 0
        self._timeout_calls: frozenset[str] | None = None
        # counters
        self.commands_received = 0
        self.commands_applied = 0
        self.superseded = 0
        self.limit_hits = 0
        self.stops = 0
        self.calls: list[str] = []

    # --- fault injection -----------------------------------------------------------------

    def inject_latency(self, seconds: float) -> None:
        """Every following call takes ``seconds`` longer (0 to remove)."""
        if seconds < 0:
            raise ValueError("latency must be >= 0")
        self._latency_s = float(seconds)

    def inject_timeouts(self, count: int = 1, calls: tuple[str, ...] | None = None) -> None:
        """The next ``count`` calls (of the named methods, or any) wait ``call_timeout_s``
        and raise ``KortexTimeout`` without taking effect."""
        self._timeouts_left = int(count)
        self._timeout_calls = None if calls is None else frozenset(calls)

    def inject_disconnect(self) -> None:
        """The link drops: every call fails until ``connect()``; the arm keeps moving."""
        self.connected = False

    # --- the Backend interface ------------------------------------------------------------

    def connect(self) -> None:
        self._enter("connect", needs_link=False)
        self.connected = True

    def refresh_feedback(self) -> Feedback:
        self._enter("refresh_feedback")
        return Feedback(
            t=self._clock(), q=wrap_angles(self.q), dq=self.dq.copy(), tau=np.zeros(N_JOINTS),
            arm_state=self.arm_state, base_fault_bank_a=self.base_fault_bank_a,
            gripper_opening=self.gripper_opening if self.params.has_gripper else None)

    def send_joint_speeds(self, dq) -> None:
        self._enter("send_joint_speeds")
        speeds = validate_joint_speeds(dq, self.params.v_max)
        self._refuse_motion_in_fault()
        self.commands_received += 1
        if self._pending is not None:
            self.superseded += 1
        self._pending = speeds

    def stop(self) -> None:
        self._enter("stop")
        self.stops += 1
        self._pending = None
        self._target = np.zeros(N_JOINTS)

    def emergency_stop(self) -> None:
        self._enter("emergency_stop")
        self._pending = None
        self._target = np.zeros(N_JOINTS)
        self.dq = np.zeros(N_JOINTS)
        self.arm_state = ArmState.IN_FAULT
        self.base_fault_bank_a |= BASE_FAULT_EMERGENCY_STOP

    def clear_faults(self) -> None:
        self._enter("clear_faults")
        self.arm_state = ArmState.SERVOING_READY
        self.base_fault_bank_a = 0

    def send_gripper_opening(self, opening_m: float) -> None:
        self._enter("send_gripper_opening")
        stroke = self.params.gripper_stroke_m
        if not self.params.has_gripper:
            raise error_from_codes(ErrorCode.DEVICE, SubErrorCode.INVALID_PARAM,
                                   "no gripper is attached")
        if not (np.isfinite(opening_m) and 0.0 <= opening_m <= stroke):
            raise error_from_codes(ErrorCode.DEVICE, SubErrorCode.INVALID_PARAM,
                                   f"gripper opening {opening_m} m outside 0 <= w <= {stroke}")
        self._refuse_motion_in_fault()
        self._gripper_target = float(opening_m)

    def close(self) -> None:
        if self.connected:
            self.stop()
        self.connected = False

    # --- internals -----------------------------------------------------------------------

    def _enter(self, name: str, needs_link: bool = True) -> None:
        """Common prologue: latency, injected timeouts, link check, physics catch-up."""
        self.calls.append(name)
        if self._latency_s:
            self._sleep(self._latency_s)
        if self._timeouts_left and (self._timeout_calls is None or name in self._timeout_calls):
            self._timeouts_left -= 1
            self._sleep(self.call_timeout_s)
            self.advance()
            raise KortexTimeout(f"{name}: no answer within {self.call_timeout_s * 1e3:.0f} ms")
        if needs_link and not self.connected:
            raise KortexDisconnected(f"{name}: not connected to the (fake) Gen3")
        self.advance()

    def _refuse_motion_in_fault(self) -> None:
        if self.arm_state == ArmState.IN_FAULT:
            sub = (SubErrorCode.ROBOT_IN_EMERGENCY_STOP
                   if self.base_fault_bank_a & BASE_FAULT_EMERGENCY_STOP
                   else SubErrorCode.ROBOT_IN_FAULT)
            raise error_from_codes(ErrorCode.DEVICE, sub, "clear the faults first")

    def advance(self) -> None:
        """Run the 10 ms physics steps and 25 ms command ticks due up to ``clock()``."""
        now = self._clock()
        p = self.params
        self._skip_steady_interval(now)
        while True:
            t_next_step = self._t_step + p.step_s
            if self._t_handle <= t_next_step and self._t_handle <= now:
                if self._pending is not None:
                    self._target = self._pending
                    self._pending = None
                    self.commands_applied += 1
                self._t_handle += p.command_period_s
                continue
            if t_next_step > now:
                return
            self._step(p.step_s)
            self._t_step = t_next_step

    def _skip_steady_interval(self, now: float) -> None:
        """Nothing pending and every speed at its target: the next steps are all alike
        (constant speed, clamped at limits), so take them as one; keeps a long idle gap
        between calls cheap."""
        p = self.params
        n = int((now - self._t_step) / p.step_s)
        if (n < 2 or self._pending is not None or not np.array_equal(self.dq, self._target)
                or self.gripper_opening != self._gripper_target):
            return
        self._step(n * p.step_s)
        self._t_step += n * p.step_s
        ticks = max(0, int((self._t_step - self._t_handle) / p.command_period_s) + 1)
        self._t_handle += ticks * p.command_period_s

    def _step(self, dt: float) -> None:
        p = self.params
        dv = np.clip(self._target - self.dq, -p.a_max * dt, p.a_max * dt)
        v = np.clip(self.dq + dv, -p.v_max, p.v_max)
        v[np.abs(v) < p.v_min] = 0.0
        q = self.q + v * dt
        low, high = q < p.q_lower, q > p.q_upper
        hit = (low | high) & ~CONTINUOUS_JOINTS
        if np.any(hit):
            self.limit_hits += int(np.count_nonzero(hit))
            q = np.clip(q, p.q_lower, p.q_upper)
            v[low & (v < 0)] = 0.0
            v[high & (v > 0)] = 0.0
        self.q, self.dq = q, v
        step = p.gripper_speed_m_s * dt
        self.gripper_opening += float(np.clip(self._gripper_target - self.gripper_opening,
                                              -step, step))
