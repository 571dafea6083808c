"""The JSON the recorder writes for each protocol message, and the JSON schema of each channel.

Each message is :func:`~cdmp.protocol.to_jsonable` JSON minus the optional fields that are
``None``; each channel's schema is generated from the protocol dataclass (:func:`json_schema`)
and keeps to what Foxglove's JSON-schema parser accepts.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

from cdmp.errors import ProtocolError
from cdmp.protocol import MESSAGE_TYPES, to_jsonable

__all__ = ["BAD_TOPIC", "BAD_SCHEMA", "HEAD_BYTES", "LIVELINESS_SCHEMA", "dumps", "json_schema",
           "message_json"]

BAD_TOPIC = "_bad"
"""Channel of the payloads that did not decode: ``{key, error, size, head}``."""
HEAD_BYTES = 32
"""Bytes of a bad payload kept (hex) on the ``_bad`` channel."""

BAD_SCHEMA = {
    "title": "BadMessage",
    "description": "A payload that did not decode as a protocol message.",
    "type": "object",
    "properties": {
        "key": {"type": "string", "description": "key expression it arrived on"},
        "error": {"type": "string", "description": "why it did not decode"},
        "size": {"type": "integer", "minimum": 0, "description": "payload size [bytes]"},
        "head": {"type": "string", "description": f"first {HEAD_BYTES} bytes, hex"},
    },
    "required": ["key", "error", "size", "head"],
}
LIVELINESS_SCHEMA = {
    "title": "Liveliness",
    "description": "A process's liveliness token appeared (alive) or went away.",
    "type": "object",
    "properties": {"process": {"type": "string"}, "alive": {"type": "boolean"}},
    "required": ["process", "alive"],
}


def json_schema(message_type: type) -> dict:
    """A JSON schema of the JSON the recorder writes for ``message_type``: field names, types,
    array lengths, enum names, ranges.

    The recorder writes :func:`~cdmp.protocol.to_jsonable` minus the optional fields that are
    ``None`` (so they are simply not ``required``). The schema keeps to what Foxglove's
    JSON-schema parser accepts: one ``type`` string per field, ``properties`` on every object,
    arrays of scalars; no ``null`` types, no ``anyOf``.

    Raises:
        ProtocolError: ``message_type`` is not a protocol message type, or has a field of a
            kind this function does not know.
    """
    tag = getattr(message_type, "TAG", None)
    if MESSAGE_TYPES.get(tag) is not message_type:
        raise ProtocolError(f"not a protocol message type: {message_type!r}",
                            value=message_type, allowed=sorted(MESSAGE_TYPES))
    props: dict[str, Any] = {"_t": {"type": "string", "const": tag}}
    required = ["_t"]
    for f in dataclasses.fields(message_type):
        spec = f.metadata["spec"]
        props[f.name] = _field_schema(tag, f.name, spec)
        if not spec.optional:
            required.append(f.name)
    doc = (message_type.__doc__ or "").strip().split("\n\n")[0]
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": tag,
        "description": " ".join(doc.split()),
        "type": "object",
        "properties": props,
        "required": required,
        "additionalProperties": False,
    }


def _field_schema(tag: str, name: str, spec: Any) -> dict:
    kind = spec.kind
    if kind in ("float", "int"):
        out: dict[str, Any] = {"type": "number" if kind == "float" else "integer"}
        if spec.lo is not None:
            out["minimum"] = spec.lo
        if spec.hi is not None:
            out["maximum"] = spec.hi
        return out
    if kind == "bool":
        return {"type": "boolean"}
    if kind == "str":
        return {"type": "string", "maxLength": spec.max_len}
    if kind == "enum":
        return {"type": "string", "enum": [m.value for m in spec.enum_type]}
    if kind == "counters":
        return {"type": "object", "properties": {}, "additionalProperties": {"type": "integer"}}
    if kind == "map":  # free-form data (a primitive, task arguments)
        return {"type": "object", "properties": {}}
    if kind == "array" and spec.shape is not None and len(spec.shape) == 1:
        out = {"type": "array", "items": {"type": "number"}}
        if spec.shape[0] is not None:
            out["minItems"] = out["maxItems"] = spec.shape[0]
        return out
    raise ProtocolError(f"{tag}.{name}: no JSON schema for a {kind!r} field of shape "
                        f"{spec.shape}", value=kind)


def message_json(msg: Any) -> dict:
    """What the recorder writes: to_jsonable() without the optional fields that are None."""
    return {k: v for k, v in to_jsonable(msg).items() if v is not None}



def dumps(obj: Any) -> bytes:
    """Compact JSON bytes; NaN and infinity refused (``ValueError``)."""
    return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode()
