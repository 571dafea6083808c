"""Protobuf messages decoded with the schema a Foxglove server advertises, for the tests.

A server advertises a protobuf channel with its schema as a ``FileDescriptorSet`` (base64 in
the ``advertise`` message) and the root message's full name. :class:`ProtoSchema` reads that
set (the few fields of ``descriptor.proto`` it needs) and decodes messages of it into dicts
keyed by the fields' names, on the wire format alone (varints, 64/32-bit, length-delimited,
packed repeated scalars): no code from the SDK that encoded them, and no ``protobuf``
package. A scalar field absent from the wire has its proto3 default (0, "", False), a
repeated one ``[]``, an absent message ``None``; an enum is its number.
"""

from __future__ import annotations

import struct
from typing import Any, NamedTuple

_VARINT, _I64, _LEN, _I32 = 0, 1, 2, 5
# FieldDescriptorProto.Type
_DOUBLE, _FLOAT, _INT64, _UINT64, _INT32, _FIXED64, _FIXED32, _BOOL, _STRING = range(1, 10)
_MESSAGE, _BYTES, _UINT32, _ENUM, _SFIXED32, _SFIXED64, _SINT32, _SINT64 = range(11, 19)
_REPEATED = 3
_PACKABLE = {_DOUBLE: ("<d", 8), _FLOAT: ("<f", 4), _FIXED64: ("<Q", 8), _FIXED32: ("<I", 4),
             _SFIXED64: ("<q", 8), _SFIXED32: ("<i", 4)}
_DEFAULTS = {_DOUBLE: 0.0, _FLOAT: 0.0, _BOOL: False, _STRING: "", _BYTES: b""}


class _Field(NamedTuple):
    name: str
    type: int
    repeated: bool
    type_name: str  # a message's or enum's full name, ".pkg.Name"


def _varint(data: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        b = data[i]
        i += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, i
        shift += 7


def _fields(data: bytes):
    """``(number, wire type, value, raw bytes of a LEN)`` of every field on the wire."""
    i, n = 0, len(data)
    while i < n:
        key, i = _varint(data, i)
        number, wire = key >> 3, key & 7
        if wire == _VARINT:
            value, i = _varint(data, i)
        elif wire == _I64:
            value, i = data[i:i + 8], i + 8
        elif wire == _I32:
            value, i = data[i:i + 4], i + 4
        elif wire == _LEN:
            size, i = _varint(data, i)
            value, i = data[i:i + size], i + size
        else:
            raise ValueError(f"unsupported protobuf wire type {wire} (field {number})")
        yield number, wire, value


def _signed(value: int, bits: int) -> int:
    return value - (1 << bits) if value >= 1 << (bits - 1) else value


class ProtoSchema:
    """The messages of one ``FileDescriptorSet``; :meth:`decode` reads one of them."""

    def __init__(self, descriptor_set: bytes) -> None:
        self.messages: dict[str, dict[int, _Field]] = {}
        for number, _, file in _fields(descriptor_set):
            if number != 1:  # FileDescriptorSet.file
                continue
            package = ""
            types = []
            for fnum, _, value in _fields(file):
                if fnum == 2:  # FileDescriptorProto.package
                    package = value.decode()
                elif fnum == 4:  # .message_type
                    types.append(value)
            for t in types:
                self._message(f".{package}" if package else "", t)

    def _message(self, scope: str, descriptor: bytes) -> None:
        name, fields, nested = "", {}, []
        for number, _, value in _fields(descriptor):
            if number == 1:
                name = value.decode()
            elif number == 2:  # DescriptorProto.field
                f: dict[int, Any] = {}
                for fnum, _, v in _fields(value):
                    f[fnum] = v
                fields[f[3]] = _Field(f[1].decode(), f[5], f.get(4) == _REPEATED,
                                      f.get(6, b"").decode())
            elif number == 3:
                nested.append(value)
        full = f"{scope}.{name}"
        self.messages[full] = fields
        for n in nested:
            self._message(full, n)

    def decode(self, data: bytes, message: str) -> dict[str, Any]:
        """``data`` as the message ``message`` (full name, with or without the leading dot).

        Raises:
            KeyError: a message the set does not hold.
            ValueError: bytes that are not such a message.
        """
        fields = self.messages[message if message.startswith(".") else f".{message}"]
        out: dict[str, Any] = {}
        for number, wire, value in _fields(data):
            field = fields.get(number)
            if field is None:
                continue  # unknown fields are skipped, as protobuf does
            if field.repeated and wire == _LEN and field.type not in (
                    _MESSAGE, _STRING, _BYTES):
                out.setdefault(field.name, []).extend(self._packed(field, value))
                continue
            v = self._scalar(field, wire, value)
            if field.repeated:
                out.setdefault(field.name, []).append(v)
            else:
                out[field.name] = v
        for field in fields.values():
            if field.name not in out:
                out[field.name] = [] if field.repeated else (
                    None if field.type == _MESSAGE else _DEFAULTS.get(field.type, 0))
        return out

    def _packed(self, field: _Field, value: bytes) -> list:
        if field.type in _PACKABLE:
            fmt, size = _PACKABLE[field.type]
            return [struct.unpack_from(fmt, value, k)[0] for k in range(0, len(value), size)]
        out, i = [], 0
        while i < len(value):
            v, i = _varint(value, i)
            out.append(self._scalar(field, _VARINT, v))
        return out

    def _scalar(self, field: _Field, wire: int, value) -> Any:
        t = field.type
        if t == _MESSAGE:
            return self.decode(value, field.type_name)
        if t == _STRING:
            return value.decode()
        if t == _BYTES:
            return bytes(value)
        if t in _PACKABLE:
            return struct.unpack(_PACKABLE[t][0], value)[0]
        if t == _BOOL:
            return bool(value)
        if t in (_INT64, _INT32, _ENUM):
            return _signed(value, 64)
        if t in (_SINT32, _SINT64):
            return (value >> 1) ^ -(value & 1)
        return value  # uint32, uint64
