"""One error root for the whole project, one subclass per subsystem.

Every error carries the offending value and, where it makes sense, what was allowed, so a
message read on a robot PC at night says what to fix.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "CdmpError",
    "ProtocolError",
    "BusError",
    "DmpError",
    "KinematicsError",
    "DriverError",
    "CommandRejected",
    "SimError",
    "LibraryError",
    "SupervisorError",
    "GeneratorError",
    "ConfigError",
]


class CdmpError(Exception):
    """Root of every error raised by compliant-dmp.

    Args:
        message: what was wrong, in words.
        value: the offending value (kept for programs; shown in the message by the raiser).
        allowed: what would have been accepted (a range, a set of names), if known.
    """

    def __init__(self, message: str, *, value: Any = None, allowed: Any = None) -> None:
        super().__init__(message)
        self.message = message
        self.value = value
        self.allowed = allowed


class ProtocolError(CdmpError):
    """A message could not be encoded or decoded: bad type, shape, value, version or bytes."""


class BusError(CdmpError):
    """Zenoh session or configuration problem."""


class ConfigError(CdmpError):
    """A configuration file or option is invalid."""


class DmpError(CdmpError):
    """Invalid DMP parameters, demonstration data or primitive dict."""


class KinematicsError(CdmpError):
    """Model loading, frame lookup or inverse kinematics failure."""


class DriverError(CdmpError):
    """Driver-side failure (model, controller, session)."""


class CommandRejected(DriverError):
    """A joint command was refused by the command guard.

    Attributes:
        reason: a short machine-readable reason (``"nan"``, ``"joint_limit"``, ``"step"``...).
    """

    def __init__(self, message: str, *, reason: str, value: Any = None, allowed: Any = None):
        super().__init__(message, value=value, allowed=allowed)
        self.reason = reason


class SimError(DriverError):
    """Simulation control-surface request failure (unknown body, bad obstacle...)."""


class LibraryError(CdmpError):
    """Primitive library failure: bad name, corrupt file, missing entry."""


class SupervisorError(CdmpError):
    """Supervisor request refused: bad mode transition, unknown task, bad parameters."""


class GeneratorError(CdmpError):
    """Generator request refused: unknown primitive, bad goal, an operation its state forbids."""
