"""The exception tree of safe-handover.

One root, split by cause (as libfranka does): a caller can catch ``HandoverError`` for
"anything this product raised on purpose", or one branch for one kind of failure.
Every message names the thing that is wrong, the value and the allowed range where there
is one, and the same facts are attributes so that code need not parse text.

Expected outcomes inside the real-time tick are ``Result`` values, not exceptions; these
are raised at the edges (configuration, validation of outside input, set-up, RPC).
"""

from __future__ import annotations

__all__ = [
    "HandoverError",
    "ConfigError",
    "ValidationError",
    "ModelError",
    "UnknownRobotError",
    "KinematicsError",
    "NoSolutionFound",
    "CommunicationError",
    "RobotError",
    "RealtimeError",
]


class HandoverError(Exception):
    """Root of every error safe-handover raises on purpose."""


class ConfigError(HandoverError):
    """A configuration, profile or scenario file is missing, malformed or out of range.

    ``path`` is the file (or None), ``field`` the dotted field name, ``line`` and
    ``column`` (1-based) where known; the text starts ``path:line:column:`` as compilers
    write it, so editors and terminals can jump there.
    """

    def __init__(self, message: str, *, path: str | None = None, field: str | None = None,
                 line: int | None = None, column: int | None = None) -> None:
        where = []
        if path:
            place = f":{line}" + (f":{column}" if column else "") if line else ""
            where.append(str(path) + place)
        if field:
            where.append(f"field '{field}'")
        super().__init__(f"{': '.join(where)}: {message}" if where else message)
        self.reason = message
        self.path = path
        self.field = field
        self.line = line
        self.column = column


class ValidationError(HandoverError):
    """Input from outside (a message, a request, a CLI argument) failed a check.

    ``field`` names what was checked, ``value`` what was given, ``allowed`` the
    allowed range or set as text.
    """

    def __init__(self, message: str, *, field: str | None = None, value: object = None,
                 allowed: str | None = None) -> None:
        super().__init__(message)
        self.field = field
        self.value = value
        self.allowed = allowed


class ModelError(HandoverError):
    """A robot or human model could not be built or queried."""


class UnknownRobotError(ModelError, ValidationError):
    """A robot id that the product does not know."""


class KinematicsError(ModelError):
    """A kinematics query was given something it cannot work with (a bad frame name...)."""


class NoSolutionFound(KinematicsError):
    """An inverse-kinematics or adaptation problem has no solution within its limits.

    ``residual`` is the best remaining position error in metres, ``q_best`` the best
    configuration found (or None).
    """

    def __init__(self, message: str, *, residual: float | None = None, q_best=None) -> None:
        super().__init__(message)
        self.residual = residual
        self.q_best = q_best


class CommunicationError(HandoverError):
    """A link to a robot, a process or the Zenoh network failed or timed out."""


class RobotError(HandoverError):
    """The robot (or its stand-in) reported a fault or alarm, or refused a command."""


class RealtimeError(HandoverError):
    """The real-time capabilities that the configuration demands are not available."""
