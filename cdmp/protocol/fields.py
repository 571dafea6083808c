"""Protocol constants and field specifications: the schema version, size bounds, and the
field helpers (``num``, ``arr``, ``choice``...) that declare each message field's wire type and
range."""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass, field
from typing import Any

SCHEMA_VERSION = 2
"""Schema version written into every message (2: the hot messages' float64 block)."""
MIN_SCHEMA_VERSION = 2
"""Oldest schema version this code still decodes (version 1 kept every array in its own field;
it is refused, naming both versions)."""
N_JOINTS = 7
MAX_PAYLOAD_BYTES = 32 * 1024 * 1024
"""Payloads larger than this are refused before msgpack sees them [bytes]."""
_MAX_ARRAY_ELEMENTS = 4_000_000
_MAX_TEXT = 4096
_MAX_MAP_ITEMS = 256
_MAX_NEST_DEPTH = 16


# --------------------------------------------------------------------------------------------
# Field specifications


@dataclass(frozen=True)
class _Spec:
    kind: str  # float, int, bool, str, array, enum, map, list_str
    optional: bool = False
    lo: float | None = None
    hi: float | None = None
    shape: tuple[int | None, ...] | None = None  # None entries: any size along that axis
    enum_type: type[enum.Enum] | None = None
    max_len: int = _MAX_TEXT


def _f(spec: _Spec, default: Any = dataclasses.MISSING) -> Any:
    if default is dataclasses.MISSING:
        return field(metadata={"spec": spec})
    return field(default=default, metadata={"spec": spec})


def num(*, lo: float | None = None, hi: float | None = None, default: Any = dataclasses.MISSING):
    return _f(_Spec("float", lo=lo, hi=hi), default)


def integer(*, lo: int | None = 0, hi: int | None = None, default: Any = dataclasses.MISSING):
    return _f(_Spec("int", lo=lo, hi=hi), default)


def flag(*, default: Any = dataclasses.MISSING):
    return _f(_Spec("bool"), default)


def text(*, max_len: int = 256, default: Any = dataclasses.MISSING):
    return _f(_Spec("str", max_len=max_len), default)


def arr(
    *shape: int | None,
    lo: float | None = None,
    hi: float | None = None,
    optional: bool = False,
    default: Any = dataclasses.MISSING,
):
    if optional and default is dataclasses.MISSING:
        default = None
    return _f(_Spec("array", optional=optional, lo=lo, hi=hi, shape=tuple(shape)), default)


def choice(enum_type: type[enum.Enum], *, default: Any = dataclasses.MISSING):
    return _f(_Spec("enum", enum_type=enum_type), default)


def mapping(*, optional: bool = True):
    return _f(_Spec("map", optional=optional), None if optional else dataclasses.MISSING)


def counters():
    return field(default_factory=dict, metadata={"spec": _Spec("counters")})
