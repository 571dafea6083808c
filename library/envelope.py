"""The library's file format: the checksummed, versioned envelope around each entry.

Each file is one msgpack map, the *envelope* (format version :data:`ENVELOPE_VERSION`)::

    magic        "cdmp-library-entry"     tells our files from foreign msgpack
    version      1                        envelope format version (newer is refused)
    kind         "primitive" | "demo" | "task"   (must match the folder)
    name         entry name               (must match the file name)
    created      UTC ISO 8601 time of this write, e.g. "2026-05-09T07:35:25.123+00:00"
    label        str or nil               short human label
    description  str or nil
    checksum     "sha256:<64 hex>" over msgpack([magic, version, kind, name, created, label,
                 description]) followed by the body bytes, so any flipped byte is caught
    body         bin: the msgpack encoding of the entry's body dict (not interpreted here;
                 a primitive's body carries its own schema version)

Decoding is strict and bounded (a garbage header cannot make it allocate much more than the
file's size); every failure is a :class:`Corrupt` naming what was wrong.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import msgpack

__all__ = [
    "ARCHIVE_MAGIC",
    "ENTRY_MAGIC",
    "ENVELOPE_SLACK",
    "ENVELOPE_VERSION",
    "KINDS",
    "MAX_DESCRIPTION_CHARS",
    "MAX_LABEL_CHARS",
    "SUFFIX",
    "Corrupt",
    "EntryInfo",
    "check_version",
    "decode_entry",
    "encode_entry",
    "entry_digest",
    "entry_info",
    "unpack_outer",
    "utc_now_iso",
]

ENTRY_MAGIC = "cdmp-library-entry"
ARCHIVE_MAGIC = "cdmp-library-archive"
ENVELOPE_VERSION = 1
KINDS = ("primitive", "demo", "task")
SUFFIX = ".msgpack"
MAX_LABEL_CHARS = 256
MAX_DESCRIPTION_CHARS = 16384
ENVELOPE_SLACK = 1 << 20
"""Room for the envelope fields around the body [bytes]."""
_MAX_OUTER_ITEMS = 1_000_000  # container limit when decoding a whole file (entries in archives)
_ENVELOPE_KEYS = frozenset(
    ("magic", "version", "kind", "name", "created", "label", "description", "checksum", "body")
)
_CHECKSUM_RE = re.compile(r"sha256:[0-9a-f]{64}")


@dataclass(frozen=True, slots=True)
class EntryInfo:
    """Envelope metadata of one stored entry.

    Attributes:
        kind: ``"primitive"``, ``"demo"`` or ``"task"``.
        name: entry name.
        path: the entry's file.
        created: UTC ISO 8601 time the entry was written.
        label: short human label, or None.
        description: free text, or None.
        checksum: ``"sha256:<hex>"`` of the envelope (see the module docstring).
        body_bytes: size of the encoded body [bytes].
        version: envelope format version of the file.
    """

    kind: str
    name: str
    path: Path
    created: str
    label: str | None
    description: str | None
    checksum: str
    body_bytes: int
    version: int


class Corrupt(Exception):
    """A file's bytes are not a valid entry or archive; the argument says why (the store turns
    it into a :class:`~cdmp.errors.LibraryError` naming the file)."""


def utc_now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def entry_digest(
    kind: str, name: str, created: str, label: str | None, description: str | None, body: bytes
) -> str:
    head = msgpack.packb([ENTRY_MAGIC, ENVELOPE_VERSION, kind, name, created, label, description])
    h = hashlib.sha256(head)
    h.update(body)
    return "sha256:" + h.hexdigest()


def unpack_outer(data: bytes, *, max_bin: int) -> Any:
    """Decode a whole envelope or archive file with bounded container sizes (a garbage
    header cannot make it allocate much more than the file's size)."""
    limit = min(len(data), _MAX_OUTER_ITEMS)
    try:
        return msgpack.unpackb(
            data,
            raw=False,
            max_bin_len=max_bin,
            max_str_len=max(limit, 4 * MAX_DESCRIPTION_CHARS + 1024),
            max_array_len=limit,
            max_map_len=limit,
            max_ext_len=limit,
        )
    except msgpack.ExtraData as exc:
        raise Corrupt(f"trailing bytes after the msgpack data ({len(exc.extra)} extra)") from None
    except ValueError as exc:
        if "incomplete input" in str(exc):
            raise Corrupt(
                f"truncated: the file ends inside the data ({len(data)} bytes)"
            ) from None
        if " exceeds max_" in str(exc):
            raise Corrupt(
                f"not a library file (msgpack beyond the library's limits: {exc})"
            ) from None
        raise Corrupt(f"not valid msgpack ({exc})") from None
    except (TypeError, RecursionError) as exc:
        raise Corrupt(f"not valid msgpack ({exc})") from None


def check_version(obj: dict[str, Any], what: str, supported: int) -> int:
    version = obj.get("version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise Corrupt(f"{what} version field missing or not an integer: {version!r}")
    if version > supported:
        raise Corrupt(
            f"written by a newer library format ({what} version {version}; this build reads "
            f"up to {supported}); upgrade compliant-dmp to read it"
        )
    if version < 1:
        raise Corrupt(f"unknown {what} version {version}")
    return version


def _opt_str(obj: dict[str, Any], key: str) -> str | None:
    value = obj[key]
    if value is not None and not isinstance(value, str):
        raise Corrupt(f"envelope field {key!r} must be a string or nil, got {value!r}")
    return value


def decode_entry(data: bytes, *, max_body_bytes: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """Decode and verify one envelope; return (metadata, body). Raises Corrupt."""
    obj = unpack_outer(data, max_bin=max_body_bytes + ENVELOPE_SLACK)
    if not isinstance(obj, dict) or obj.get("magic") != ENTRY_MAGIC:
        if isinstance(obj, dict) and obj.get("magic") == ARCHIVE_MAGIC:
            raise Corrupt("is a library export archive, not an entry (use import)")
        raise Corrupt(
            f"foreign file: valid msgpack ({type(obj).__name__}) but not a compliant-dmp "
            f"library entry (no magic {ENTRY_MAGIC!r})"
        )
    version = check_version(obj, "envelope", ENVELOPE_VERSION)
    keys = set(obj)
    if keys != _ENVELOPE_KEYS:
        missing, extra = sorted(_ENVELOPE_KEYS - keys), sorted(map(str, keys - _ENVELOPE_KEYS))
        raise Corrupt(f"envelope fields wrong (missing {missing}, unexpected {extra})")
    for key in ("kind", "name", "created", "checksum"):
        if not isinstance(obj[key], str):
            raise Corrupt(f"envelope field {key!r} must be a string, got {obj[key]!r}")
    label, description = _opt_str(obj, "label"), _opt_str(obj, "description")
    body = obj["body"]
    if not isinstance(body, bytes):
        raise Corrupt(f"envelope body must be msgpack bin, got {type(body).__name__}")
    if len(body) > max_body_bytes:
        raise Corrupt(f"body is {len(body)} bytes, more than the limit {max_body_bytes}")
    stored = obj["checksum"]
    if _CHECKSUM_RE.fullmatch(stored) is None:
        raise Corrupt(f"checksum field is not 'sha256:<64 hex>': {stored[:80]!r}")
    computed = entry_digest(obj["kind"], obj["name"], obj["created"], label, description, body)
    if computed != stored:
        raise Corrupt(
            f"checksum mismatch (stored {stored[:19]}..., computed {computed[:19]}...): "
            "the file is corrupt or was modified"
        )
    try:
        decoded = msgpack.unpackb(body, raw=False)
    except (ValueError, TypeError, RecursionError) as exc:
        raise Corrupt(f"body is not valid msgpack ({exc})") from None
    if not isinstance(decoded, dict):
        raise Corrupt(f"body must be a map, got {type(decoded).__name__}")
    meta = {
        "kind": obj["kind"],
        "name": obj["name"],
        "created": obj["created"],
        "label": label,
        "description": description,
        "checksum": stored,
        "body_bytes": len(body),
        "version": version,
    }
    return meta, decoded


def encode_entry(kind: str, name: str, body: bytes, *, label: str | None,
                 description: str | None) -> tuple[bytes, str, str]:
    """One envelope file around an encoded body.

    Returns:
        ``(file bytes, created, checksum)``.
    """
    created = utc_now_iso()
    checksum = entry_digest(kind, name, created, label, description, body)
    envelope = {
        "magic": ENTRY_MAGIC,
        "version": ENVELOPE_VERSION,
        "kind": kind,
        "name": name,
        "created": created,
        "label": label,
        "description": description,
        "checksum": checksum,
        "body": body,
    }
    return msgpack.packb(envelope), created, checksum


def entry_info(meta: dict[str, Any], path: Path) -> EntryInfo:
    """The :class:`EntryInfo` of decoded metadata (see :func:`decode_entry`) at ``path``."""
    return EntryInfo(path=path, **meta)
