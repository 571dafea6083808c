"""Encoding and strict decoding of messages: msgpack maps ``{"_t": tag, "_v": version, ...}``.

The fixed-layout hot messages carry their fixed-size float fields in one float64 block (layout
in :mod:`cdmp.protocol.block`); other arrays travel as ``[shape, raw little-endian float64
bytes]``. Each message type has a prebuilt encoder / decoder (:mod:`cdmp.protocol.plan`).
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any, TypeVar

import msgpack
import numpy as np

from cdmp.errors import ProtocolError
from cdmp.protocol.fields import (
    _MAX_ARRAY_ELEMENTS,
    MAX_PAYLOAD_BYTES,
    MIN_SCHEMA_VERSION,
    SCHEMA_VERSION,
)
from cdmp.protocol.messages import MESSAGE_TYPES
from cdmp.protocol.plan import WIRE_MISS, Plan

T = TypeVar("T")


def _as_bytes(payload: Any) -> bytes:
    if type(payload) is bytes:
        return payload
    if isinstance(payload, memoryview | bytearray | bytes):
        return bytes(payload)
    to_bytes = None if isinstance(payload, int) else getattr(payload, "to_bytes", None)
    if to_bytes is None:  # (an int has a to_bytes of another meaning)
        raise ProtocolError(f"payload must be bytes, got {type(payload).__name__}")
    return to_bytes()  # zenoh.ZBytes


def _unpack(payload: Any) -> dict:
    payload = _as_bytes(payload)
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ProtocolError(
            f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}", value=len(payload)
        )
    try:
        obj = msgpack.unpackb(
            payload,
            raw=False,
            strict_map_key=True,
            max_array_len=_MAX_ARRAY_ELEMENTS,
            max_map_len=100_000,
        )
    except Exception as e:  # msgpack raises several unrelated types for bad bytes
        raise ProtocolError(f"undecodable payload ({type(e).__name__}: {e})") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"payload is a msgpack {type(obj).__name__}, not a message map")
    return obj


def _header(obj: dict) -> type:
    tag = obj.get("_t")
    version = obj.get("_v")
    cls = MESSAGE_TYPES.get(tag) if isinstance(tag, str) else None
    if cls is None:
        raise ProtocolError(
            f"unknown message type {tag!r}", value=tag, allowed=sorted(MESSAGE_TYPES)
        )
    if isinstance(version, bool) or not isinstance(version, int):
        raise ProtocolError(f"{tag}: schema version missing or not an int: {version!r}")
    if version > SCHEMA_VERSION:
        raise ProtocolError(
            f"{tag}: schema version {version} is newer than supported {SCHEMA_VERSION}",
            value=version,
            allowed=(MIN_SCHEMA_VERSION, SCHEMA_VERSION),
        )
    if version < MIN_SCHEMA_VERSION:
        raise ProtocolError(
            f"{tag}: schema version {version} is no longer read: this build speaks "
            f"{SCHEMA_VERSION} (oldest it reads: {MIN_SCHEMA_VERSION})",
            value=version,
            allowed=(MIN_SCHEMA_VERSION, SCHEMA_VERSION),
        )
    return cls


_PLANS: dict[type, Plan] = {cls: Plan(cls) for cls in MESSAGE_TYPES.values()}
_WIRE: dict[type, Any] = {cls: p.decode_wire for cls, p in _PLANS.items()
                          if p.decode_wire is not None}


def encode(msg: Any) -> bytes:
    """Encode a message dataclass to msgpack bytes, validating every field.

    Raises:
        ProtocolError: a field is missing, of the wrong type or shape, non-finite or out of
            range, or ``msg`` is not a protocol message.
    """
    plan = _PLANS.get(type(msg))
    if plan is None:
        raise ProtocolError(f"not a protocol message: {type(msg).__name__}", value=msg)
    return plan.encode(msg)


def decode(payload: Any, expected: type[T]) -> T:
    """Decode bytes (or a ``zenoh.ZBytes``) into a message of type ``expected``.

    A fixed-layout type is read by its typed msgspec decoder (:mod:`cdmp.protocol.plan`);
    anything that one does not take is judged by :func:`decode_full`, which names the error.

    Raises:
        ProtocolError: garbage or truncated bytes, a message of another type, an unknown,
            older or newer schema version, or any invalid field.
    """
    wire = _WIRE.get(expected)
    if wire is not None:
        if type(payload) is not bytes:
            payload = _as_bytes(payload)
        if len(payload) <= MAX_PAYLOAD_BYTES:
            try:
                return wire(payload)
            except WIRE_MISS:
                pass
    return decode_full(payload, expected)


def decode_full(payload: Any, expected: type[T]) -> T:
    """:func:`decode` through the generic path only: msgpack unpack, the header, then every
    field (the reference the typed decoders are tested against)."""
    obj = _unpack(payload)
    cls = _header(obj)
    if cls is not expected:
        raise ProtocolError(
            f"expected a {expected.TAG} message, got {cls.TAG}", value=cls.TAG,
            allowed=getattr(expected, "TAG", repr(expected)),
        )
    return _PLANS[cls].decode(obj)


def decode_any(payload: Any) -> Any:
    """Decode a message of any protocol type (for telemetry recorders and tools)."""
    obj = _unpack(payload)
    return _PLANS[_header(obj)].decode(obj)

def to_jsonable(msg: Any) -> dict:
    """A JSON-friendly dict of a decoded message (arrays as lists, enums as names)."""
    out: dict[str, Any] = {"_t": msg.TAG}
    for f in dataclasses.fields(msg):
        out[f.name] = _jsonable(getattr(msg, f.name))
    return out


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, enum.Enum):
        return v.value
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, bytes):
        return f"<{len(v)} bytes>"
    return v
