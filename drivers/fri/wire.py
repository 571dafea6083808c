"""The datagram format between :class:`~drivers.fri.transport.FakeTransport` and the fake
controller (:mod:`drivers.fri.fake_controller`).

This is this repository's own format (fixed-layout little-endian structs), not KUKA's: the
real link is reached only through the user's ``pyfri`` bindings. It carries what an FRI
monitoring / command message carries (see :mod:`drivers.fri.session`); the command message
also carries the client's monotonic send time, used by the fake only for latency statistics
(never for its session logic).
"""

from __future__ import annotations

import struct

import numpy as np

from cdmp.errors import DriverError
from drivers.fri.session import (
    N_JOINTS,
    ClientCommandMode,
    Command,
    CommandSource,
    ConnectionQuality,
    ControlMode,
    DriveState,
    Monitoring,
    OperationMode,
    SafetyState,
    SessionState,
)

__all__ = ["encode_monitoring", "decode_monitoring", "encode_command", "decode_command",
           "MONITORING_SIZE", "COMMAND_SIZE", "WIRE_VERSION"]

WIRE_VERSION = 1
_MON_HEAD = struct.Struct("<2sBIddB8B")  # magic, version, seq, time, sample_time, mult, enums
_CMD_HEAD = struct.Struct("<2sBIIBBd")  # magic, version, seq, reflected, source, has_tau, t
_ARRAYS_MON = 6
_ARRAYS_CMD = 2
_VEC = 8 * N_JOINTS
MONITORING_SIZE = _MON_HEAD.size + _ARRAYS_MON * _VEC + 8
COMMAND_SIZE = _CMD_HEAD.size + _ARRAYS_CMD * _VEC
_SOURCES = tuple(CommandSource)
_NAN = np.full(N_JOINTS, np.nan)


def encode_monitoring(m: Monitoring) -> bytes:
    head = _MON_HEAD.pack(
        b"FM", WIRE_VERSION, m.seq, m.time, m.sample_time, m.receive_multiplier,
        int(m.session), int(m.quality), int(m.safety), int(m.operation_mode), int(m.drive),
        int(m.control_mode), int(m.command_mode), 0,
    )
    arrays = np.concatenate([m.q, m.q_ipo, m.q_commanded, m.tau_measured, m.tau_commanded,
                             m.tau_ext, [m.tracking]]).astype("<f8")
    return head + arrays.tobytes()


def _enum(kind, value: int, what: str):
    try:
        return kind(value)
    except ValueError:
        raise DriverError(f"fake FRI message: bad {what} {value}", value=value,
                          allowed=[int(v) for v in kind]) from None


def decode_monitoring(data: bytes) -> Monitoring:
    """Raises: DriverError on a malformed datagram."""
    if len(data) != MONITORING_SIZE or data[:2] != b"FM":
        raise DriverError(f"not a fake FRI monitoring message ({len(data)} bytes)",
                          value=len(data), allowed=MONITORING_SIZE)
    (_, version, seq, t, sample_time, mult, session, quality, safety, op, drive, control,
     cmd_mode, _pad) = _MON_HEAD.unpack_from(data)
    if version != WIRE_VERSION:
        raise DriverError(f"fake FRI wire version {version}, expected {WIRE_VERSION}",
                          value=version, allowed=WIRE_VERSION)
    a = np.frombuffer(data, "<f8", offset=_MON_HEAD.size).astype(float)
    n = N_JOINTS
    return Monitoring(
        seq=seq, time=t, sample_time=sample_time, receive_multiplier=mult,
        session=_enum(SessionState, session, "session state"),
        quality=_enum(ConnectionQuality, quality, "connection quality"),
        safety=_enum(SafetyState, safety, "safety state"),
        operation_mode=_enum(OperationMode, op, "operation mode"),
        drive=_enum(DriveState, drive, "drive state"),
        control_mode=_enum(ControlMode, control, "control mode"),
        command_mode=_enum(ClientCommandMode, cmd_mode, "client command mode"),
        q=a[0:n], q_ipo=a[n:2 * n], q_commanded=a[2 * n:3 * n], tau_measured=a[3 * n:4 * n],
        tau_commanded=a[4 * n:5 * n], tau_ext=a[5 * n:6 * n], tracking=float(a[6 * n]),
    )


def encode_command(c: Command, client_time: float) -> bytes:
    head = _CMD_HEAD.pack(b"FC", WIRE_VERSION, c.seq, c.reflected_seq,
                          _SOURCES.index(c.source), c.tau is not None, client_time)
    q = _NAN if c.q is None else c.q
    tau = _NAN if c.tau is None else c.tau
    return head + np.concatenate([q, tau]).astype("<f8").tobytes()


def decode_command(data: bytes) -> tuple[Command, float]:
    """Returns the command and the client's monotonic send time [s].

    Raises: DriverError on a malformed datagram.
    """
    if len(data) != COMMAND_SIZE or data[:2] != b"FC":
        raise DriverError(f"not a fake FRI command message ({len(data)} bytes)",
                          value=len(data), allowed=COMMAND_SIZE)
    _, version, seq, reflected, source, has_tau, t = _CMD_HEAD.unpack_from(data)
    if version != WIRE_VERSION or source >= len(_SOURCES):
        raise DriverError(f"bad fake FRI command header (version {version}, source {source})",
                          value=(version, source))
    a = np.frombuffer(data, "<f8", offset=_CMD_HEAD.size).astype(float)
    src = _SOURCES[source]
    q = None if src is CommandSource.NONE else a[:N_JOINTS]
    tau = a[N_JOINTS:] if has_tau else None
    return Command(seq, reflected, src, q, tau), t
