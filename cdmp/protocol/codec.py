"""Encoding and strict decoding of messages (msgpack maps; arrays as shape + raw bytes)."""

from __future__ import annotations

import dataclasses
import enum
import math
import struct
from collections.abc import Mapping
from typing import Any, TypeVar

import msgpack
import numpy as np

from cdmp.errors import ProtocolError
from cdmp.protocol.fields import (
    _MAX_ARRAY_ELEMENTS,
    _MAX_MAP_ITEMS,
    _MAX_NEST_DEPTH,
    MAX_PAYLOAD_BYTES,
    MIN_SCHEMA_VERSION,
    SCHEMA_VERSION,
    _Spec,
)
from cdmp.protocol.messages import (
    MESSAGE_TYPES,
)

_HEADER = frozenset({"_t", "_v"})
_ABSENT = object()

# --------------------------------------------------------------------------------------------
# Encoding

_LE_F64 = np.dtype("<f8")
_F64_STRUCTS = {n: struct.Struct(f"<{n}d") for n in range(1, 65)}
"""Unpackers of small little-endian float64 vectors (the hot-loop decode path)."""


def _encode_value(cls_name: str, name: str, spec: _Spec, value: Any) -> Any:
    kind = spec.kind
    if value is None:
        if spec.optional:
            return None
        raise ProtocolError(f"{cls_name}.{name}: missing value (None)", value=None)
    if kind == "array":
        a = np.asarray(value, dtype=_LE_F64)
        _check_array(cls_name, name, spec, a)
        return [list(a.shape), a.tobytes()]
    if kind == "enum":
        if not isinstance(value, spec.enum_type):
            try:
                value = spec.enum_type(value)
            except ValueError:
                raise ProtocolError(
                    f"{cls_name}.{name}: {value!r} is not one of "
                    f"{[m.value for m in spec.enum_type]}",
                    value=value,
                    allowed=[m.value for m in spec.enum_type],
                ) from None
        return value.value
    if kind == "float":
        v = float(value)
        _check_scalar(cls_name, name, spec, v)
        return v
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int | np.integer):
            raise ProtocolError(f"{cls_name}.{name}: expected int, got {value!r}", value=value)
        v = int(value)
        _check_scalar(cls_name, name, spec, v)
        return v
    if kind == "bool":
        return bool(value)
    if kind == "str":
        _check_text(cls_name, name, spec, value)
        return value
    if kind == "counters":
        _check_counters(cls_name, name, value)
        return {str(k): int(v) for k, v in value.items()}
    if kind == "map":
        return _plain(cls_name, name, value, 0)
    raise AssertionError(kind)  # pragma: no cover - spec kinds are closed


def _plain(cls_name: str, name: str, value: Any, depth: int) -> Any:
    """Validate and convert free-form data to plain msgpack types (numpy arrays become
    ``{"__nd__": [shape, bytes]}`` so they keep shape and dtype)."""
    if depth > _MAX_NEST_DEPTH:
        raise ProtocolError(f"{cls_name}.{name}: nested deeper than {_MAX_NEST_DEPTH}")
    if isinstance(value, int) and not isinstance(value, bool) and not (
        -(2**63) <= value < 2**64
    ):
        raise ProtocolError(f"{cls_name}.{name}: integer {value} does not fit 64 bits")
    if value is None or isinstance(value, bool | int | str | bytes):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ProtocolError(f"{cls_name}.{name}: non-finite number {value!r}", value=value)
        return value
    if isinstance(value, np.floating | np.integer):
        return _plain(cls_name, name, value.item(), depth)
    if isinstance(value, np.ndarray):
        a = np.asarray(value, dtype=_LE_F64)
        if not np.all(np.isfinite(a)):
            raise ProtocolError(f"{cls_name}.{name}: array contains NaN or inf")
        return {"__nd__": [list(a.shape), a.tobytes()]}
    if isinstance(value, Mapping):
        if len(value) > 100_000:
            raise ProtocolError(f"{cls_name}.{name}: map too large ({len(value)} items)")
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ProtocolError(f"{cls_name}.{name}: map key {k!r} is not a string", value=k)
            out[k] = _plain(cls_name, f"{name}.{k}", v, depth + 1)
        return out
    if isinstance(value, list | tuple):
        return [_plain(cls_name, name, v, depth + 1) for v in value]
    raise ProtocolError(
        f"{cls_name}.{name}: {type(value).__name__} cannot go on the bus", value=value
    )


def encode(msg: Any) -> bytes:
    """Encode a message dataclass to msgpack bytes, validating every field.

    Raises:
        ProtocolError: a field is missing, of the wrong type or shape, non-finite or out of
            range, or ``msg`` is not a protocol message.
    """
    cls = type(msg)
    if MESSAGE_TYPES.get(getattr(cls, "TAG", None)) is not cls:
        raise ProtocolError(f"not a protocol message: {cls.__name__}", value=msg)
    out: dict[str, Any] = {"_t": cls.TAG, "_v": SCHEMA_VERSION}
    for name, spec in cls._SPECS:
        out[name] = _encode_value(cls.TAG, name, spec, getattr(msg, name))
    try:
        return msgpack.packb(out, use_bin_type=True)
    except (OverflowError, ValueError, TypeError) as e:
        raise ProtocolError(f"{cls.TAG}: cannot encode ({e})") from None


# --------------------------------------------------------------------------------------------
# Decoding

T = TypeVar("T")


def _check_scalar(cls_name: str, name: str, spec: _Spec, v: float) -> None:
    if isinstance(v, float) and not math.isfinite(v):
        raise ProtocolError(f"{cls_name}.{name}: non-finite value {v!r}", value=v)
    if (spec.lo is not None and v < spec.lo) or (spec.hi is not None and v > spec.hi):
        raise ProtocolError(
            f"{cls_name}.{name}: {v!r} out of range [{spec.lo}, {spec.hi}]",
            value=v,
            allowed=(spec.lo, spec.hi),
        )


def _check_text(cls_name: str, name: str, spec: _Spec, v: Any) -> None:
    if not isinstance(v, str):
        raise ProtocolError(f"{cls_name}.{name}: expected str, got {type(v).__name__}", value=v)
    if len(v) > spec.max_len:
        raise ProtocolError(
            f"{cls_name}.{name}: text of {len(v)} chars exceeds {spec.max_len}", value=len(v)
        )


def _check_counters(cls_name: str, name: str, v: Any) -> None:
    if not isinstance(v, Mapping) or len(v) > _MAX_MAP_ITEMS:
        raise ProtocolError(f"{cls_name}.{name}: expected a small map of counters", value=v)
    for k, c in v.items():
        if not isinstance(k, str) or isinstance(c, bool) or not isinstance(c, int | np.integer):
            raise ProtocolError(
                f"{cls_name}.{name}: counter {k!r} must map a string to an int", value=(k, c)
            )


def _check_values(cls_name: str, name: str, spec: _Spec, values, a: Any) -> None:
    """Finite and in range, for the values of a small array as Python floats."""
    if not math.isfinite(sum(values)):
        raise ProtocolError(f"{cls_name}.{name}: contains NaN or inf", value=a)
    lo_v, hi_v = min(values), max(values)
    if (spec.lo is not None and lo_v < spec.lo) or (spec.hi is not None and hi_v > spec.hi):
        raise ProtocolError(
            f"{cls_name}.{name}: values [{lo_v:.6g}, {hi_v:.6g}] out of range "
            f"[{spec.lo}, {spec.hi}]",
            value=a,
            allowed=(spec.lo, spec.hi),
        )


def _check_array(cls_name: str, name: str, spec: _Spec, a: np.ndarray) -> None:
    if spec.shape is not None and a.shape != spec.shape and (a.ndim != len(spec.shape) or any(
        s is not None and s != n for s, n in zip(spec.shape, a.shape, strict=True)
    )):
        want = tuple("N" if s is None else s for s in spec.shape)
        raise ProtocolError(
            f"{cls_name}.{name}: shape {a.shape} != expected {want}",
            value=a.shape,
            allowed=want,
        )
    if not a.size:
        return
    if a.size <= 64:  # fast path for the hot-loop messages: Python floats beat numpy here
        values = a.ravel().tolist()
        finite = math.isfinite(sum(values))
        lo_v, hi_v = min(values), max(values)
    else:
        finite = bool(np.isfinite(a).all())
        lo_v, hi_v = (float(a.min()), float(a.max())) if finite else (0.0, 0.0)
    if not finite:
        raise ProtocolError(f"{cls_name}.{name}: contains NaN or inf", value=a)
    if (spec.lo is not None and lo_v < spec.lo) or (spec.hi is not None and hi_v > spec.hi):
        a_min, a_max = lo_v, hi_v
        raise ProtocolError(
            f"{cls_name}.{name}: values [{a_min:.6g}, {a_max:.6g}] out of range "
            f"[{spec.lo}, {spec.hi}]",
            value=a,
            allowed=(spec.lo, spec.hi),
        )


def _decode_array(cls_name: str, name: str, spec: _Spec, raw: Any) -> np.ndarray:
    # fast path for the hot-loop messages: a well-formed vector of a fixed small size, checked
    # from its unpacked floats (same checks as below, without building lists and arrays twice)
    if type(raw) is list and len(raw) == 2:
        shape, buf = raw
        want = spec.shape
        if (type(shape) is list and len(shape) == 1 and type(buf) is bytes
                and want is not None and len(want) == 1):
            n = shape[0]
            unpack = _F64_STRUCTS.get(n) if type(n) is int and n == want[0] else None
            if unpack is not None and len(buf) == 8 * n:
                values = unpack.unpack(buf)
                a = np.frombuffer(buf, dtype=_LE_F64)
                _check_values(cls_name, name, spec, values, a)
                return a
    if not (isinstance(raw, list) and len(raw) == 2):
        raise ProtocolError(f"{cls_name}.{name}: expected [shape, bytes] for an array", value=raw)
    shape, buf = raw
    if not (isinstance(shape, list) and all(type(n) is int and n >= 0 for n in shape)):
        raise ProtocolError(f"{cls_name}.{name}: bad array shape {shape!r}", value=shape)
    if not isinstance(buf, bytes):
        raise ProtocolError(
            f"{cls_name}.{name}: array data must be bytes, got {type(buf).__name__}"
        )
    n = math.prod(shape)
    if n > _MAX_ARRAY_ELEMENTS:
        raise ProtocolError(f"{cls_name}.{name}: array of {n} elements is too large", value=n)
    if len(buf) != 8 * n:
        raise ProtocolError(
            f"{cls_name}.{name}: {len(buf)} bytes do not hold float64 shape {tuple(shape)}",
            value=len(buf),
        )
    a = np.frombuffer(buf, dtype=_LE_F64).reshape(shape)
    _check_array(cls_name, name, spec, a)
    return a


def _decode_plain(value: Any, depth: int = 0) -> Any:
    if depth > _MAX_NEST_DEPTH:
        raise ProtocolError(f"free-form data nested deeper than {_MAX_NEST_DEPTH}")
    if isinstance(value, dict):
        nd = value.get("__nd__")
        if nd is not None and len(value) == 1:
            return _decode_array("map", "__nd__", _Spec("array"), nd)
        return {k: _decode_plain(v, depth + 1) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode_plain(v, depth + 1) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        raise ProtocolError(f"free-form data holds a non-finite number {value!r}", value=value)
    return value


def _decode_value(cls_name: str, name: str, spec: _Spec, raw: Any) -> Any:
    kind = spec.kind
    if raw is None:
        if spec.optional:
            return None
        raise ProtocolError(f"{cls_name}.{name}: missing value (nil)")
    if kind == "array":
        return _decode_array(cls_name, name, spec, raw)
    if kind == "float":
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise ProtocolError(
                f"{cls_name}.{name}: expected a number, got {type(raw).__name__}", value=raw
            )
        v = float(raw)
        _check_scalar(cls_name, name, spec, v)
        return v
    if kind == "int":
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ProtocolError(
                f"{cls_name}.{name}: expected an int, got {type(raw).__name__}", value=raw
            )
        _check_scalar(cls_name, name, spec, raw)
        return raw
    if kind == "bool":
        if not isinstance(raw, bool):
            raise ProtocolError(
                f"{cls_name}.{name}: expected a bool, got {type(raw).__name__}", value=raw
            )
        return raw
    if kind == "str":
        _check_text(cls_name, name, spec, raw)
        return raw
    if kind == "enum":
        try:
            return spec.enum_type(raw)
        except (ValueError, TypeError):
            allowed = [m.value for m in spec.enum_type]
            raise ProtocolError(
                f"{cls_name}.{name}: {raw!r} is not one of {allowed}", value=raw, allowed=allowed
            ) from None
    if kind == "counters":
        _check_counters(cls_name, name, raw)
        return dict(raw)
    if kind == "map":
        if not isinstance(raw, dict):
            raise ProtocolError(
                f"{cls_name}.{name}: expected a map, got {type(raw).__name__}", value=raw
            )
        return _decode_plain(raw)
    raise AssertionError(kind)  # pragma: no cover


def _unpack(payload: Any) -> dict:
    if isinstance(payload, memoryview | bytearray):
        payload = bytes(payload)
    elif not isinstance(payload, bytes):
        to_bytes = getattr(payload, "to_bytes", None)  # zenoh.ZBytes
        if to_bytes is None:
            raise ProtocolError(f"payload must be bytes, got {type(payload).__name__}")
        payload = to_bytes()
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


def _header(obj: dict) -> tuple[type, int]:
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
            f"{tag}: schema version {version} is unknown (oldest supported "
            f"{MIN_SCHEMA_VERSION})",
            value=version,
            allowed=(MIN_SCHEMA_VERSION, SCHEMA_VERSION),
        )
    return cls, version


def _build(cls: type, obj: dict) -> Any:
    tag = cls.TAG
    if len(obj) - 2 > len(cls._SPECS) or not obj.keys() - _HEADER <= cls._NAMES:
        extra = sorted(set(obj) - _HEADER - cls._NAMES)
        raise ProtocolError(f"{tag}: unknown field(s) {extra}", value=extra)
    kwargs = {}
    for name, spec in cls._SPECS:
        raw = obj.get(name, _ABSENT)
        if raw is not _ABSENT:
            kwargs[name] = _decode_value(tag, name, spec, raw)
        elif name in cls._REQUIRED:
            raise ProtocolError(f"{tag}: missing field {name!r}", value=name)
    return cls(**kwargs)


def decode(payload: Any, expected: type[T]) -> T:
    """Decode bytes (or a ``zenoh.ZBytes``) into a message of type ``expected``.

    Raises:
        ProtocolError: garbage or truncated bytes, a message of another type, an unknown or
            newer schema version, or any invalid field.
    """
    obj = _unpack(payload)
    cls, _ = _header(obj)
    if cls is not expected:
        raise ProtocolError(
            f"expected a {expected.TAG} message, got {cls.TAG}", value=cls.TAG,
            allowed=expected.TAG,
        )
    return _build(cls, obj)


def decode_any(payload: Any) -> Any:
    """Decode a message of any protocol type (for telemetry recorders and tools)."""
    obj = _unpack(payload)
    cls, _ = _header(obj)
    return _build(cls, obj)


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
