"""Library export archives: many entries, byte for byte, in one checksummed file.

An export archive is one msgpack map (``magic`` ``"cdmp-library-archive"``, ``version``,
``created``, ``checksum``, ``entries``: a list of envelope files, byte for byte), written
atomically too; importing validates every entry before writing any. The archive
keeps every entry's own envelope (created time, checksum), so an import restores it exactly.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path

import msgpack

from cdmp.errors import LibraryError

from .envelope import (
    ARCHIVE_MAGIC,
    ENTRY_MAGIC,
    ENVELOPE_SLACK,
    KINDS,
    Corrupt,
    EntryInfo,
    check_version,
    decode_entry,
    entry_info,
    unpack_outer,
    utc_now_iso,
)
from .names import validate_name
from .task import Task

__all__ = ["ARCHIVE_VERSION", "archive_digest", "decode_archive", "encode_archive",
           "stage_import"]

ARCHIVE_VERSION = 1
_ARCHIVE_KEYS = frozenset(("magic", "version", "created", "checksum", "entries"))


def archive_digest(created: str, blobs: list[bytes]) -> str:
    h = hashlib.sha256(msgpack.packb([ARCHIVE_MAGIC, ARCHIVE_VERSION, created, len(blobs)]))
    for blob in blobs:
        h.update(len(blob).to_bytes(8, "little"))
        h.update(blob)
    return "sha256:" + h.hexdigest()


def encode_archive(blobs: list[bytes], *, max_bytes: int) -> bytes:
    """An archive of entry files (each byte for byte).

    Raises:
        LibraryError: the archive would be over ``max_bytes``.
    """
    created = utc_now_iso()
    archive = msgpack.packb(
        {
            "magic": ARCHIVE_MAGIC,
            "version": ARCHIVE_VERSION,
            "created": created,
            "checksum": archive_digest(created, blobs),
            "entries": blobs,
        }
    )
    if len(archive) > max_bytes:
        raise LibraryError(
            f"archive would be {len(archive)} bytes, more than max_archive_bytes {max_bytes}",
            value=len(archive),
            allowed=max_bytes,
        )
    return archive


def decode_archive(data: bytes, *, max_body_bytes: int) -> list[bytes]:
    """The entry files of an archive, after checking its format and checksum.

    Raises:
        Corrupt: not an archive, a newer version, or a checksum mismatch.
    """
    obj = unpack_outer(data, max_bin=max_body_bytes + ENVELOPE_SLACK)
    if not isinstance(obj, dict) or obj.get("magic") != ARCHIVE_MAGIC:
        if isinstance(obj, dict) and obj.get("magic") == ENTRY_MAGIC:
            raise Corrupt("is a single library entry, not an export archive")
        raise Corrupt(f"not a compliant-dmp library archive (no magic {ARCHIVE_MAGIC!r})")
    check_version(obj, "archive", ARCHIVE_VERSION)
    if set(obj) != _ARCHIVE_KEYS:
        raise Corrupt(f"archive fields wrong: {sorted(map(str, obj))}")
    created, entries, stored = obj["created"], obj["entries"], obj["checksum"]
    if not isinstance(created, str) or not isinstance(stored, str):
        raise Corrupt("archive 'created' and 'checksum' must be strings")
    if not isinstance(entries, list) or not all(isinstance(b, bytes) for b in entries):
        raise Corrupt("archive 'entries' must be a list of bin")
    if archive_digest(created, entries) != stored:
        raise Corrupt("archive checksum mismatch: the archive is corrupt or was modified")
    return entries


def stage_import(src: Path, blobs: list[bytes], *, max_body_bytes: int,
                 path_of: Callable[[str, str], Path]) -> list[tuple[EntryInfo, bytes]]:
    """Decode and verify every entry of an archive before anything is written.

    Each entry's format, checksum, kind, name, body size and (for a task) validity is checked,
    and duplicates are refused.

    Args:
        src: the archive (named in errors).
        blobs: its entry files (:func:`decode_archive`).
        max_body_bytes: largest body accepted [bytes].
        path_of: where an entry ``(kind, name)`` goes in the library.

    Returns:
        ``(metadata at its library path, entry file)`` for each entry, in archive order.

    Raises:
        LibraryError: naming the archive, the entry index and what was wrong.
    """
    staged: list[tuple[EntryInfo, bytes]] = []
    seen: set[tuple[str, str]] = set()
    for i, blob in enumerate(blobs):
        try:
            meta, body = decode_entry(blob, max_body_bytes=max_body_bytes)
            kind, name = meta["kind"], meta["name"]
            if kind not in KINDS:
                raise Corrupt(f"unknown kind {kind!r} (known: {', '.join(KINDS)})")
            try:
                validate_name(name, what=f"{kind} name")
                if kind == "task":
                    Task.from_dict(body, source=f"task {name!r}")
            except LibraryError as exc:
                raise Corrupt(exc.message) from None
            if (kind, name) in seen:
                raise Corrupt(f"duplicate {kind} {name!r} in the archive")
        except Corrupt as exc:
            raise LibraryError(f"{src}: entry {i}: {exc}; nothing imported", value=i) from None
        seen.add((kind, name))
        staged.append((entry_info(meta, path_of(kind, name)), blob))
    return staged
