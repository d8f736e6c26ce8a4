"""The Kinova Gen3 backend interface: what the control path needs from the arm, in SI units.

Three implementations stand behind it: ``KortexBackend`` (Kinova's ``kortex_api`` over TCP
port 10000), ``FakeGen3`` (an in-process simulation of the arm's joint-speed behaviour) and
``RemoteFakeBackend`` (the same fake served from its own process). Everything here is in
radians, rad/s, N·m, metres and seconds; degrees exist only inside ``KortexBackend``.

Kortex errors arrive as (error code, sub-code) pairs; ``error_from_codes`` turns them into
this module's exceptions, which sit in the product's tree (``CommunicationError`` for the
link, ``RobotError`` for what the arm refused), so callers never see Kinova's classes.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from handover.errors import CommunicationError, RobotError

__all__ = [
    "N_JOINTS", "CONTINUOUS_JOINTS", "GEN3_HARD_SPEED_LIMIT", "ArmState", "ErrorCode",
    "SubErrorCode", "Feedback", "Backend", "KortexCommunicationError", "KortexTimeout",
    "KortexDisconnected", "KortexRobotError", "KortexInvalidParameter", "KortexRobotInFault",
    "KortexEmergencyStopped", "KortexWrongServoingMode", "KortexSessionError",
    "DeadmanTripped", "error_from_codes", "validate_joint_speeds", "wrap_angles",
]

N_JOINTS = 7
#: Joints 1, 3, 5 and 7 (indices 0, 2, 4, 6) turn without limit on the Gen3 7-DoF.
CONTINUOUS_JOINTS = np.array([True, False, True, False, True, False, True])
#: Firmware >= 2.2 hard joint-speed limits, 80 deg/s (j1-j4) and 70 deg/s (j5-j7), in rad/s
#: (kortex.md §4, Kinova staff in Kinova-kortex2_Gen3_G3L issue #14; the URDF agrees).
GEN3_HARD_SPEED_LIMIT = np.radians([80.0, 80.0, 80.0, 80.0, 70.0, 70.0, 70.0])


class ArmState(enum.IntEnum):
    """``Common.ArmState`` of the Kortex API (same numbers)."""

    UNSPECIFIED = 0
    BASE_INITIALIZATION = 1
    IDLE = 2
    INITIALIZATION = 3
    IN_FAULT = 4
    MAINTENANCE = 5
    SERVOING_LOW_LEVEL = 6
    SERVOING_READY = 7
    SERVOING_PLAYING_SEQUENCE = 8
    SERVOING_MANUALLY_CONTROLLED = 9


class ErrorCode(enum.IntEnum):
    """``Api.ErrorCodes``: which side failed."""

    NONE = 0
    PROTOCOL_SERVER = 1
    PROTOCOL_CLIENT = 2
    DEVICE = 3
    INTERNAL = 4


class SubErrorCode(enum.IntEnum):
    """The ``Api.SubErrorCodes`` this adapter acts on (same numbers as Kortex)."""

    NONE = 0
    INVALID_PARAM = 3
    INVALID_SESSION = 12
    ROBOT_MOVEMENT_IN_PROGRESS = 18
    ROBOT_NOT_MOVING = 19
    ROBOT_IN_FAULT = 22
    ROBOT_IN_EMERGENCY_STOP = 25
    INVALID_USER_SESSION_ACCESS = 54
    CONTROL_ACTUATOR_COUNT_MISMATCH = 57
    WRONG_SERVOING_MODE = 75
    SESSION_NOT_IN_CONTROL = 130
    METHOD_TIMEOUT = 131


# --- exceptions -------------------------------------------------------------------------

class KortexCommunicationError(CommunicationError):
    """The link to the arm failed: no answer, a broken connection, a protocol error."""

    def __init__(self, message: str, *, code: int = 0, sub_code: int = 0) -> None:
        super().__init__(message)
        self.code = code
        self.sub_code = sub_code


class KortexTimeout(KortexCommunicationError):
    """A call got no answer within its per-call timeout."""


class KortexDisconnected(KortexCommunicationError):
    """The connection is closed (or was never opened); ``connect()`` again."""


class KortexRobotError(RobotError):
    """The arm refused a call; ``code`` and ``sub_code`` are Kortex's numbers."""

    def __init__(self, message: str, *, code: int = int(ErrorCode.DEVICE),
                 sub_code: int = 0) -> None:
        super().__init__(message)
        self.code = code
        self.sub_code = sub_code


class KortexInvalidParameter(KortexRobotError):
    """A command with a wrong joint count, a non-finite value or a value over a limit."""

    def __init__(self, message: str, *, code: int = int(ErrorCode.DEVICE),
                 sub_code: int = int(SubErrorCode.INVALID_PARAM), field: str | None = None,
                 value: object = None, allowed: str | None = None) -> None:
        super().__init__(message, code=code, sub_code=sub_code)
        self.field = field
        self.value = value
        self.allowed = allowed


class KortexRobotInFault(KortexRobotError):
    """The arm is in fault and rejects motion until ``clear_faults()``."""


class KortexEmergencyStopped(KortexRobotInFault):
    """The arm is emergency-stopped; motion is rejected until ``clear_faults()``."""


class KortexWrongServoingMode(KortexRobotError):
    """The arm is not in SINGLE_LEVEL_SERVOING, where high-level joint speeds apply."""


class KortexSessionError(KortexRobotError):
    """The session is invalid, expired, or has no control of the arm."""


class DeadmanTripped(KortexRobotError):
    """Our deadman stopped the arm because the control loop fell silent.

    Raised by the next motion command after the trip, so that a stalled loop that wakes
    up learns it was stopped instead of silently moving again; ``stop()`` acknowledges it.
    """


_BY_SUB_CODE: dict[int, type[Exception]] = {
    SubErrorCode.INVALID_PARAM: KortexInvalidParameter,
    SubErrorCode.CONTROL_ACTUATOR_COUNT_MISMATCH: KortexInvalidParameter,
    SubErrorCode.ROBOT_IN_FAULT: KortexRobotInFault,
    SubErrorCode.ROBOT_IN_EMERGENCY_STOP: KortexEmergencyStopped,
    SubErrorCode.WRONG_SERVOING_MODE: KortexWrongServoingMode,
    SubErrorCode.INVALID_SESSION: KortexSessionError,
    SubErrorCode.INVALID_USER_SESSION_ACCESS: KortexSessionError,
    SubErrorCode.SESSION_NOT_IN_CONTROL: KortexSessionError,
    SubErrorCode.METHOD_TIMEOUT: KortexTimeout,
}


def _code_name(enum_type: type[enum.IntEnum], value: int) -> str:
    try:
        return enum_type(value).name
    except ValueError:
        return str(value)


def error_from_codes(code: int, sub_code: int, detail: str = "") -> Exception:
    """The product exception for a Kortex (error code, sub-code) pair.

    The sub-code decides when it is one we know; otherwise a client-side protocol error
    is a communication failure and anything else is the arm refusing the call.
    """
    text = (f"Kortex error {_code_name(ErrorCode, code)}/{_code_name(SubErrorCode, sub_code)}"
            + (f": {detail}" if detail else ""))
    cls = _BY_SUB_CODE.get(sub_code)
    if cls is None:
        cls = (KortexCommunicationError if code == ErrorCode.PROTOCOL_CLIENT
               else KortexRobotError)
    return cls(text, code=int(code), sub_code=int(sub_code))


# --- feedback ---------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class Feedback:
    """One ``BaseCyclic.RefreshFeedback`` in SI units.

    ``q`` is in radians with continuous joints wrapped to [-pi, pi) (the arm reports
    [0, 360) degrees); ``t`` is the monotonic time at which it arrived; fault banks are
    Kortex's bit fields (0 = no fault). ``gripper_opening`` is the finger opening in metres,
    None without a gripper.
    """

    t: float
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    arm_state: ArmState
    base_fault_bank_a: int = 0
    base_fault_bank_b: int = 0
    actuator_fault_bank_a: tuple[int, ...] = (0,) * N_JOINTS
    actuator_fault_bank_b: tuple[int, ...] = (0,) * N_JOINTS
    gripper_opening: float | None = None

    @property
    def in_fault(self) -> bool:
        """True when the arm is IN_FAULT or any base or actuator fault bit is set."""
        return (self.arm_state == ArmState.IN_FAULT or bool(self.base_fault_bank_a)
                or bool(self.base_fault_bank_b) or any(self.actuator_fault_bank_a)
                or any(self.actuator_fault_bank_b))

    def fault_summary(self) -> str:
        """The active faults as one readable line ('' when there are none)."""
        parts = []
        if self.arm_state == ArmState.IN_FAULT:
            parts.append("arm IN_FAULT")
        if self.base_fault_bank_a or self.base_fault_bank_b:
            parts.append(f"base banks a=0x{self.base_fault_bank_a:x} b=0x{self.base_fault_bank_b:x}")
        for i, (a, b) in enumerate(zip(self.actuator_fault_bank_a, self.actuator_fault_bank_b)):
            if a or b:
                parts.append(f"joint_{i + 1} banks a=0x{a:x} b=0x{b:x}")
        return ", ".join(parts)


def wrap_angles(q) -> np.ndarray:
    """Angles wrapped to [-pi, pi).

    The arm reports every joint in [0, 360) degrees; the bounded joints' ranges (at most
    +-2.57 rad) lie inside (-pi, pi), so one wrap gives them back unchanged and puts the
    continuous joints on a fixed branch.
    """
    return (np.asarray(q, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def validate_joint_speeds(dq, v_limit: np.ndarray = GEN3_HARD_SPEED_LIMIT) -> np.ndarray:
    """A copy of ``dq`` as float64 (7,), or ``KortexInvalidParameter`` naming the joint.

    The same check the arm makes (wrong actuator count is INVALID_PARAM) plus finiteness
    and the hard speed limits, done before anything is converted or sent.
    """
    arr = np.array(dq, dtype=float).reshape(-1)
    if arr.shape != (N_JOINTS,):
        raise KortexInvalidParameter(
            f"joint speeds: {arr.size} values given, the Gen3 needs exactly {N_JOINTS}",
            field="joint_speeds", value=arr.size, allowed=str(N_JOINTS))
    for i, (v, lim) in enumerate(zip(arr, v_limit)):
        if not np.isfinite(v):
            raise KortexInvalidParameter(f"joint_{i + 1} speed is {v}; it must be finite",
                                         field=f"joint_{i + 1}", value=float(v),
                                         allowed="finite")
        if abs(v) > lim + 1e-12:
            raise KortexInvalidParameter(
                f"joint_{i + 1} speed {v:.4f} rad/s is outside -{lim:.4f} <= v <= {lim:.4f}",
                field=f"joint_{i + 1}", value=float(v), allowed=f"|v| <= {lim:.4f} rad/s")
    return arr


# --- the interface ----------------------------------------------------------------------

class Backend(ABC):
    """A Kinova Gen3 7-DoF as the 30 Hz joint-speed control path sees it.

    Lifecycle: ``connect()`` (session up, single-level servoing, motion allowed), then any
    number of ``refresh_feedback()`` / ``send_joint_speeds()`` cycles, ``close()`` at the
    end (always ends with a Stop). Joint speeds persist on the arm until replaced or
    stopped, so implementations that talk to a real (or remote) arm also run a deadman.
    Backends are used from one control thread; the deadman thread is their own business.
    """

    n_joints: int = N_JOINTS

    @abstractmethod
    def connect(self) -> None:
        """Open the link and make the arm ready for joint-speed commands."""

    @abstractmethod
    def refresh_feedback(self) -> Feedback:
        """The arm's current state."""

    @abstractmethod
    def send_joint_speeds(self, dq: np.ndarray) -> None:
        """Command all 7 joint speeds in rad/s; they hold until replaced or stopped."""

    @abstractmethod
    def stop(self) -> None:
        """Halt motion (Kortex ``Stop()``); also acknowledges a deadman trip."""

    @abstractmethod
    def emergency_stop(self) -> None:
        """Emergency stop: the arm halts and latches a fault."""

    @abstractmethod
    def clear_faults(self) -> None:
        """Release a latched fault (after an e-stop) so commands are accepted again."""

    @abstractmethod
    def send_gripper_opening(self, opening_m: float) -> None:
        """Move the gripper fingers to an opening in metres (0 = closed)."""

    @abstractmethod
    def close(self) -> None:
        """Stop the arm and release the link. Safe to call more than once."""

    def __enter__(self) -> Backend:
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()
