"""Full conversion of one field value to and from its wire form, with every check: the slow
path of the prebuilt plans (:mod:`cdmp.protocol.plan`), which they call whenever their
exact-type fast check does not hold, so that every refusal says which field is wrong and why.

Arrays outside a block travel as ``[shape, raw little-endian float64 bytes]``; enums by value;
free-form maps as plain msgpack (numpy arrays in them as ``{"__nd__": [shape, bytes]}``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from cdmp.errors import ProtocolError
from cdmp.protocol.checks import check_array, check_counters, check_scalar, check_text
from cdmp.protocol.fields import _MAX_ARRAY_ELEMENTS, _MAX_NEST_DEPTH, _Spec

__all__ = ["ABSENT", "encode_value", "decode_value", "to_plain"]

ABSENT = object()
"""A field not in the message map."""
_LE_F64 = np.dtype("<f8")


def encode_value(cls_name: str, name: str, spec: _Spec, value: Any) -> Any:
    kind = spec.kind
    if value is None:
        if spec.optional:
            return None
        raise ProtocolError(f"{cls_name}.{name}: missing value (None)", value=None)
    if kind == "array":
        a = np.asarray(value, dtype=_LE_F64)
        check_array(cls_name, name, spec, a)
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
        check_scalar(cls_name, name, spec, v)
        return v
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int | np.integer):
            raise ProtocolError(f"{cls_name}.{name}: expected int, got {value!r}", value=value)
        v = int(value)
        check_scalar(cls_name, name, spec, v)
        return v
    if kind == "bool":
        return bool(value)
    if kind == "str":
        check_text(cls_name, name, spec, value)
        return value
    if kind == "counters":
        check_counters(cls_name, name, value)
        return {str(k): int(v) for k, v in value.items()}
    if kind == "map":
        return _plain(cls_name, name, value, 0)
    raise AssertionError(kind)  # pragma: no cover - spec kinds are closed


def to_plain(value: Any, *, what: str = "data") -> Any:
    """Free-form data as plain msgpack types, the bus's one array encoding (numpy arrays as
    ``{"__nd__": [shape, little-endian float64 bytes]}``), validated as on the bus.

    Raises:
        ProtocolError: a non-finite number, a too deep or too large map, a type that cannot
            go on the bus; the message names ``what``.
    """
    return _plain(what, "value", value, 0)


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


def _decode_array(cls_name: str, name: str, spec: _Spec, raw: Any) -> np.ndarray:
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
    check_array(cls_name, name, spec, a)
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


def decode_value(cls_name: str, name: str, spec: _Spec, raw: Any) -> Any:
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
        check_scalar(cls_name, name, spec, v)
        return v
    if kind == "int":
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ProtocolError(
                f"{cls_name}.{name}: expected an int, got {type(raw).__name__}", value=raw
            )
        check_scalar(cls_name, name, spec, raw)
        return raw
    if kind == "bool":
        if not isinstance(raw, bool):
            raise ProtocolError(
                f"{cls_name}.{name}: expected a bool, got {type(raw).__name__}", value=raw
            )
        return raw
    if kind == "str":
        check_text(cls_name, name, spec, raw)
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
        check_counters(cls_name, name, raw)
        return dict(raw)
    if kind == "map":
        if not isinstance(raw, dict):
            raise ProtocolError(
                f"{cls_name}.{name}: expected a map, got {type(raw).__name__}", value=raw
            )
        return _decode_plain(raw)
    raise AssertionError(kind)  # pragma: no cover
