"""The prebuilt encoder and decoder of each message type, generated once from its field specs.

For every field the generated code holds an exact-type fast check (``type(v) is int`` and
its bounds as two compares, an enum member by lookup...), and calls the full conversion of
:mod:`cdmp.protocol.values` only when the fast check fails: that one says which field is wrong
and why. A fixed-layout type's float64 block (:mod:`cdmp.protocol.block`) is checked in one
vector pass, and its decoded arrays are read-only views of the received bytes.

A fixed-layout type also gets a typed msgspec decoder of its wire map (:meth:`Plan.decode_wire`,
bytes in): msgspec parses the map in C straight into the fields' types, and the same generated
checks then run on them. Whatever msgspec will not take (a wrong type, a missing or unknown
key, malformed bytes) goes to the full path (``msgpack`` unpack, :meth:`Plan.decode`), so every
refusal keeps its message and nothing is accepted that the full path would refuse. Encoding
packs with msgspec's encoder, which writes the same bytes as ``msgpack.packb``.
"""

from __future__ import annotations

import dataclasses
import struct
import sys
from collections.abc import Callable
from typing import Annotated, Any, Literal

import msgpack
import msgspec
import numpy as np

from cdmp.errors import ProtocolError
from cdmp.protocol.block import BLOCK_KEY, Block
from cdmp.protocol.fields import (
    _MAX_ARRAY_ELEMENTS,
    _MAX_MAP_ITEMS,
    MIN_SCHEMA_VERSION,
    SCHEMA_VERSION,
    _Spec,
)
from cdmp.protocol.values import ABSENT, decode_value, encode_value

__all__ = ["Plan", "WIRE_MISS"]

WIRE_MISS = (msgspec.MsgspecError, RecursionError)
"""What :meth:`Plan.decode_wire` raises for anything the full path must judge."""
_PACK = msgspec.msgpack.Encoder().encode  # same bytes as msgpack.packb(..., use_bin_type=True)
# the wire type msgspec checks for each field kind (the generated checks then do the rest):
# exact and bounded, so that nothing but a well-formed value is read here (no nesting to
# recurse into, no size that the full path's limits would refuse with another message)
_WIRE_TYPES: dict[str, Any] = {
    "int": int, "float": float, "str": str, "bool": bool, "enum": str,
    "counters": Annotated[dict[str, int], msgspec.Meta(max_length=_MAX_MAP_ITEMS)],
    # [[n], bytes] of a 1-D array field
    "array": Annotated[list[Annotated[list[int], msgspec.Meta(max_length=1)] | bytes],
                       msgspec.Meta(max_length=2)],
}

_BIG = sys.float_info.max
_HEADER = frozenset({"_t", "_v"})
_LE_F64 = np.dtype("<f8")


def _counters_ok(v: Any) -> bool:
    """A plain dict of str -> int (what the fast path passes through untouched)."""
    if type(v) is not dict or len(v) > _MAX_MAP_ITEMS:
        return False
    for k, c in v.items():  # noqa: SIM110 - a plain loop is faster than all() here
        if type(k) is not str or type(c) is not int:
            return False
    return True


def _vector_codec(spec: _Spec, slow_encode: Callable[[Any], Any],
                  slow_decode: Callable[[Any], Any]) -> tuple[Callable, Callable]:
    """Encoder and decoder of a 1-D array field outside a block: ``[[n], bytes]`` checked in
    one vector pass (as :meth:`Block.check`), the full conversion for anything else."""
    want = spec.shape[0]
    lo, hi = (-_BIG if spec.lo is None else spec.lo), (_BIG if spec.hi is None else spec.hi)
    fmin, fmax, frombuffer, ndarray = np.fmin, np.fmax, np.frombuffer, np.ndarray

    def encode(v: Any) -> Any:
        if (type(v) is ndarray and v.dtype is _LE_F64 and v.ndim == 1
                and (want is None or v.shape[0] == want)):
            buf = v.tobytes()
            if fmin(fmax(v, lo), hi).tobytes() == buf:
                return [[v.shape[0]], buf]
        return slow_encode(v)

    def decode(raw: Any) -> Any:
        if type(raw) is list and len(raw) == 2:
            shape, buf = raw
            if type(buf) is bytes and type(shape) is list and len(shape) == 1:
                n = shape[0]
                if (type(n) is int and 8 * n == len(buf) and (want is None or n == want)
                        and n <= _MAX_ARRAY_ELEMENTS):
                    a = frombuffer(buf, dtype=_LE_F64)
                    if fmin(fmax(a, lo), hi).tobytes() == buf:
                        return a
        return slow_decode(raw)

    return encode, decode


class Plan:
    """How one message type goes on the wire: ``encode(msg) -> bytes`` and
    ``decode(map) -> msg`` (the map already unpacked, its header checked)."""

    def __init__(self, cls: type) -> None:
        self.cls = cls
        self.tag = cls.TAG
        self.block: Block | None = cls._BLOCK
        self.in_block = self.block.names if self.block is not None else frozenset()
        self.plain = [(n, s) for n, s in cls._SPECS if n not in self.in_block]
        self.keys = _HEADER | {n for n, _ in self.plain} | (
            {BLOCK_KEY} if self.block is not None else set())
        self.source = self._generate()
        ns = self._namespace()
        exec(compile(self.source, f"<cdmp.protocol.plan {self.tag}>", "exec"), ns)  # noqa: S102
        self.encode: Callable[[Any], bytes] = ns["encode"]
        self.decode: Callable[[dict], Any] = ns["decode"]
        self.decode_wire: Callable[[bytes], Any] | None = ns.get("decode_wire")

    def _wire_struct(self) -> type | None:
        """The msgspec type of this message's wire map, or ``None`` when a field is of a kind
        it does not model exactly (then only the full path decodes)."""
        fields: list[tuple] = [("t_", Literal[self.tag]), (
            "v_", Literal[tuple(range(MIN_SCHEMA_VERSION, SCHEMA_VERSION + 1))])]
        if self.block is not None:
            fields.append(("f64_", bytes))
        for name, spec in self.plain:
            one_d = spec.kind == "array" and spec.shape is not None and len(spec.shape) == 1
            if spec.kind not in _WIRE_TYPES or (spec.kind == "array" and not one_d):
                return None
            wire: Any = _WIRE_TYPES[spec.kind]
            if spec.optional:
                wire = wire | None
            f = next(f for f in dataclasses.fields(self.cls) if f.name == name)
            required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
            fields.append((name, wire) if required else (name, wire, ABSENT))
        rename = {"t_": "_t", "v_": "_v", "f64_": BLOCK_KEY}
        return msgspec.defstruct(f"{self.tag}Wire", fields, rename=rename, kw_only=True,
                                 forbid_unknown_fields=True)

    # ----------------------------------------------------------------------------------------
    # the slow paths the generated code falls back to

    def _slow_encoder(self, name: str, spec: _Spec) -> Callable[[Any], Any]:
        return lambda v: encode_value(self.tag, name, spec, v)

    def _slow_decoder(self, name: str, spec: _Spec) -> Callable[[Any], Any]:
        f = next(f for f in dataclasses.fields(self.cls) if f.name == name)
        tag = self.tag

        def slow(raw: Any) -> Any:
            if raw is ABSENT:
                if f.default is not dataclasses.MISSING:
                    return f.default
                if f.default_factory is not dataclasses.MISSING:
                    return f.default_factory()
                raise ProtocolError(f"{tag}: missing field {name!r}", value=name)
            return decode_value(tag, name, spec, raw)

        return slow

    def _refuse_keys(self, obj: dict) -> None:
        extra = sorted(set(obj) - self.keys, key=repr)
        if self.block is not None and not set(extra) - self.block.names:
            raise ProtocolError(
                f"{self.tag}: field(s) {extra} sent on their own; schema {SCHEMA_VERSION} "
                f"carries them in the {BLOCK_KEY!r} block ({self.block.doc})", value=extra)
        raise ProtocolError(f"{self.tag}: unknown field(s) {extra}", value=extra)

    def _refuse_packing(self, e: Exception) -> None:
        raise ProtocolError(f"{self.tag}: cannot encode ({e})") from None

    def _namespace(self) -> dict[str, Any]:
        ns: dict[str, Any] = {
            "ABSENT": ABSENT, "cls": self.cls, "KEYS": self.keys, "packb": msgpack.packb,
            "pack": _PACK,
            "F64": _LE_F64, "ndarray": np.ndarray, "frombuffer": np.frombuffer,
            "fmin": np.fmin, "fmax": np.fmax, "counters_ok": _counters_ok,
            "refuse_keys": self._refuse_keys, "refuse_packing": self._refuse_packing,
            "StructError": struct.error, "new": object.__new__,
        }
        if hasattr(self.cls, "__slots__"):
            ns.update({f"set_{n}": self.cls.__dict__[n].__set__ for n, _ in self.cls._SPECS})
        for name, spec in self.plain:
            ns[f"enc_{name}"] = self._slow_encoder(name, spec)
            ns[f"dec_{name}"] = self._slow_decoder(name, spec)
            if spec.kind == "array" and spec.shape is not None and len(spec.shape) == 1:
                ns[f"enc_{name}"], ns[f"dec_{name}"] = _vector_codec(
                    spec, ns[f"enc_{name}"], ns[f"dec_{name}"])
            ns[f"L_{name}"] = -_BIG if spec.lo is None else spec.lo
            ns[f"H_{name}"] = _BIG if spec.hi is None else spec.hi
            if spec.kind == "enum":
                ns[f"E_{name}"] = spec.enum_type
                ns[f"M_{name}"] = {m.value: m for m in spec.enum_type}.get
        b = self.block
        if b is not None:
            wire = self._wire_struct()
            if wire is not None:
                ns["wire_decode"] = msgspec.msgpack.Decoder(wire).decode
            ns.update(LO=b.lo, HI=b.hi, NBYTES=b.nbytes, block=b,
                      pack_scalars=b.scalar_struct.pack, unpack_scalars=b.scalar_struct.unpack_from)
            for name, _, _, shape in b.arrays:
                ns[f"S_{name}"] = shape
        return ns

    # ----------------------------------------------------------------------------------------
    # code generation

    def _generate(self) -> str:
        lines = [*self._gen_encode(), "", *self._gen_decode(), ""]
        if self.block is not None and self._wire_struct() is not None:
            lines += [*self._gen_decode(wire=True), ""]
        return "\n".join(lines)

    def _fast_check(self, name: str, spec: _Spec, encoding: bool) -> list[str]:
        """Lines that leave field ``name`` converted in ``f_<name>``."""
        v, slow = f"f_{name}", f"{'enc' if encoding else 'dec'}_{name}"
        kind = spec.kind
        if kind in ("int", "float"):
            t = "int" if kind == "int" else "float"
            return [f"    if type({v}) is not {t} or not (L_{name} <= {v} <= H_{name}):",
                    f"        {v} = {slow}({v})"]
        if kind == "str":
            return [f"    if type({v}) is not str or len({v}) > {spec.max_len}:",
                    f"        {v} = {slow}({v})"]
        if kind == "bool":
            return [f"    if type({v}) is not bool:", f"        {v} = {slow}({v})"]
        if kind == "enum" and encoding:
            return [f"    {v} = {v}._value_ if type({v}) is E_{name} else {slow}({v})"]
        if kind == "enum":
            return [f"    m = M_{name}({v}) if type({v}) is str else None",
                    f"    {v} = m if m is not None else {slow}({v})"]
        if kind == "counters":
            return [f"    if not counters_ok({v}):", f"        {v} = {slow}({v})"]
        return [f"    {v} = {slow}({v})"]

    def _gen_encode(self) -> list[str]:
        lines = ["def encode(msg):"]
        entries = ['"_t": ' + repr(self.tag), f'"_v": {SCHEMA_VERSION}']
        b = self.block
        if b is not None:
            scalars = ", ".join(f"msg.{n}" for n in b.scalars)
            lines += ["    try:", f"        head = pack_scalars({scalars})",
                      "    except StructError:",
                      "        head = pack_scalars(" + ", ".join(
                          f"block.scalar({n!r}, msg.{n})" for n in b.scalars) + ")"]
            parts = ["head"]
            for name, _, _, _ in b.arrays:
                a = f"b_{name}"
                lines += [f"    {a} = msg.{name}",
                          f"    if type({a}) is not ndarray or {a}.dtype is not F64 "
                          f"or {a}.shape != S_{name}:",
                          f"        {a} = block.array({name!r}, {a})"]
                parts.append(f"{a}.tobytes()")
            lines += [f"    raw = b''.join(({', '.join(parts)},))",
                      "    a = frombuffer(raw, F64)",
                      "    if fmin(fmax(a, LO), HI).tobytes() != raw:",
                      "        block.check_fields(a)"]
            entries.append(f"{BLOCK_KEY!r}: raw")
        for name, spec in self.plain:
            lines.append(f"    f_{name} = msg.{name}")
            lines += self._fast_check(name, spec, encoding=True)
            entries.append(f"{name!r}: f_{name}")
        packing = ("pack({" + ", ".join(entries) + "})" if b is not None else
                   "packb({" + ", ".join(entries) + "}, use_bin_type=True)")
        lines += ["    try:",
                  "        return " + packing,
                  "    except (OverflowError, ValueError, TypeError) as e:",
                  "        refuse_packing(e)"]
        return lines

    def _gen_decode(self, wire: bool = False) -> list[str]:
        """``decode(obj)`` from the unpacked map, or (``wire``) ``decode_wire(payload)`` from
        the bytes through the msgspec wire type; the same checks follow either."""
        if wire:
            lines = ["def decode_wire(payload):", "    w = wire_decode(payload)"]
        else:
            lines = ["def decode(obj):", "    if not obj.keys() <= KEYS:",
                     "        refuse_keys(obj)", "    get = obj.get"]
        values: dict[str, str] = {}
        b = self.block
        if b is not None:
            lines += ["    raw = w.f64_" if wire else f"    raw = get({BLOCK_KEY!r}, ABSENT)",
                      "    if type(raw) is not bytes or len(raw) != NBYTES:",
                      "        block.refuse_raw(raw)",
                      "    a = frombuffer(raw, F64)",
                      "    if fmin(fmax(a, LO), HI).tobytes() != raw:",
                      "        block.check_fields(a)"]
            if b.scalars:
                lines.append("    " + "".join(f"s_{n}, " for n in b.scalars)
                             + "= unpack_scalars(raw)")
                values.update({n: f"s_{n}" for n in b.scalars})
            values.update({n: f"a[{lo}:{hi}]" for n, lo, hi, _ in b.arrays})
        for name, spec in self.plain:
            source = f"w.{name}" if wire else f"get({name!r}, ABSENT)"
            lines.append(f"    f_{name} = {source}")
            lines += self._fast_check(name, spec, encoding=False)
            values[name] = f"f_{name}"
        if hasattr(self.cls, "__post_init__") or not hasattr(self.cls, "__slots__"):
            args = ", ".join(values[n] for n, _ in self.cls._SPECS)
            return [*lines, f"    return cls({args})"]
        # a frozen slots dataclass without __post_init__: fill its slots directly (what its
        # __init__ does, without the per-field object.__setattr__ lookups)
        lines.append("    o = new(cls)")
        lines += [f"    set_{n}(o, {values[n]})" for n, _ in self.cls._SPECS]
        return [*lines, "    return o"]
