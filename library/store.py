"""The on-disk library: primitives, demonstrations and tasks, one checksummed file per entry.

Layout under a configurable root::

    <root>/primitives/<name>.msgpack
    <root>/demos/<name>.msgpack
    <root>/tasks/<name>.msgpack

Each file is an envelope around the entry's body (format, checksum and versioning in
:mod:`library.envelope`), written atomically (:mod:`library.posix`: a reader sees the old or the
new version, never a torn one). :meth:`Library.export` and :meth:`Library.import_` move entries
in archives (:mod:`library.archive`). This module is the store itself: :class:`Library`, which
reads, writes, lists and deletes entries by kind and name.
"""

from __future__ import annotations

import contextlib
import difflib
import logging
import os
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import msgpack

from cdmp.errors import LibraryError

from .archive import decode_archive, encode_archive, stage_import
from .envelope import (
    ARCHIVE_MAGIC,
    ENTRY_MAGIC,
    ENVELOPE_SLACK,
    ENVELOPE_VERSION,
    KINDS,
    MAX_DESCRIPTION_CHARS,
    MAX_LABEL_CHARS,
    SUFFIX,
    Corrupt,
    EntryInfo,
    decode_entry,
    encode_entry,
    entry_info,
)
from .names import validate_name
from .posix import TEMP_RE, atomic_write, ensure_dir, fsync_dir, listdir, read_regular_file
from .task import Task

__all__ = [
    "ARCHIVE_MAGIC",
    "ENTRY_MAGIC",
    "ENVELOPE_VERSION",
    "KINDS",
    "BrokenEntry",
    "Entry",
    "EntryInfo",
    "ExportResult",
    "Library",
    "ListResult",
    "default_root",
]

_log = logging.getLogger(__name__)

DEFAULT_MAX_BODY_BYTES = 64 << 20
DEFAULT_MAX_ARCHIVE_BYTES = 1 << 30


def default_root() -> Path:
    """The library root when none is configured: ``$CDMP_LIBRARY``, else
    ``$XDG_DATA_HOME/cdmp/library``, else ``~/.local/share/cdmp/library``. No I/O."""
    if env := os.environ.get("CDMP_LIBRARY"):
        return Path(env)
    data_home = os.environ.get("XDG_DATA_HOME") or os.path.join(
        os.path.expanduser("~"), ".local", "share"
    )
    return Path(data_home) / "cdmp" / "library"


# --- results -----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Entry:
    """A stored entry: its metadata and its body exactly as stored (tuples come back as lists)."""

    info: EntryInfo
    body: dict[str, Any]


@dataclass(frozen=True, slots=True)
class BrokenEntry:
    """A file in the library that could not be loaded.

    Attributes:
        path: the file.
        kind: the folder's kind.
        name: the entry name the file name implies, or None if it implies none.
        reason: what was wrong.
    """

    path: Path
    kind: str
    name: str | None
    reason: str


class ListResult(NamedTuple):
    """Good entries (sorted by kind, then name) and the files that failed to load."""

    entries: tuple[EntryInfo, ...]
    broken: tuple[BrokenEntry, ...]


class ExportResult(NamedTuple):
    """What :meth:`Library.export` wrote, and the broken entries it left out."""

    path: Path
    entries: tuple[EntryInfo, ...]
    skipped: tuple[BrokenEntry, ...]


# --- the library -------------------------------------------------------------------------------


class Library:
    """A store of primitives, demonstrations and tasks under ``root``.

    The constructor does no I/O; folders are created by the first write. Every method validates
    the kind and name first. Thread- and process-safe in the sense that readers never see torn
    files and ``overwrite=False`` never replaces an existing entry; concurrent writers of the
    same name with ``overwrite=True`` race, and the last rename wins.

    Args:
        root: the library folder (``<root>/<kind>s/<name>.msgpack``).
        max_body_bytes: largest encoded body accepted or read [bytes].
        max_archive_bytes: largest export archive written or imported [bytes].

    Raises:
        LibraryError: non-positive limits.
    """

    def __init__(
        self,
        root: str | os.PathLike[str],
        *,
        max_body_bytes: int = DEFAULT_MAX_BODY_BYTES,
        max_archive_bytes: int = DEFAULT_MAX_ARCHIVE_BYTES,
    ) -> None:
        for label, value in (
            ("max_body_bytes", max_body_bytes),
            ("max_archive_bytes", max_archive_bytes),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise LibraryError(
                    f"{label} must be a positive integer, got {value!r}",
                    value=value,
                    allowed="> 0",
                )
        self._root = Path(root)
        self._max_body_bytes = max_body_bytes
        self._max_archive_bytes = max_archive_bytes

    def __repr__(self) -> str:
        return f"Library({str(self._root)!r})"

    @property
    def root(self) -> Path:
        """The library folder."""
        return self._root

    @property
    def max_body_bytes(self) -> int:
        """Largest encoded body accepted [bytes]."""
        return self._max_body_bytes

    def path(self, kind: str, name: str) -> Path:
        """The file an entry lives in (whether or not it exists)."""
        kind = _check_kind(kind)
        validate_name(name, what=f"{kind} name")
        return self._root / f"{kind}s" / f"{name}{SUFFIX}"

    # -- write --

    def put(
        self,
        kind: str,
        name: str,
        body: dict[str, Any],
        *,
        label: str | None = None,
        description: str | None = None,
        overwrite: bool = True,
    ) -> EntryInfo:
        """Store ``body`` as entry ``name`` of ``kind``, atomically.

        Args:
            kind: ``"primitive"``, ``"demo"`` or ``"task"``.
            name: entry name (see :func:`library.names.validate_name`).
            body: a msgpack-able dict with string keys (arrays as bytes + shape, no numpy
                objects). Task bodies must pass :meth:`library.task.Task.from_dict`.
            label: short human label (<= 256 characters).
            description: free text (<= 16384 characters).
            overwrite: replace an existing entry; if False an existing entry is an error.

        Returns:
            The new entry's metadata.

        Raises:
            LibraryError: bad kind, name, label, body (not a dict, not msgpack-able, too
                large, an invalid task), an existing entry with ``overwrite=False``, or an
                OS error.
        """
        path = self.path(kind, name)
        _check_text(label, "label", MAX_LABEL_CHARS)
        _check_text(description, "description", MAX_DESCRIPTION_CHARS)
        body_bytes = self._encode_body(kind, name, body)
        data, created, checksum = encode_entry(kind, name, body_bytes, label=label,
                                               description=description)
        ensure_dir(path.parent)
        atomic_write(path, data, overwrite=overwrite)
        _log.debug("stored %s %r (%d body bytes) in %s", kind, name, len(body_bytes), path)
        return EntryInfo(
            kind=kind,
            name=name,
            path=path,
            created=created,
            label=label,
            description=description,
            checksum=checksum,
            body_bytes=len(body_bytes),
            version=ENVELOPE_VERSION,
        )

    def delete(self, kind: str, name: str) -> None:
        """Remove an entry (without reading it, so broken entries can be removed too).

        Raises:
            LibraryError: bad kind or name, no such entry (listing close names), OS error.
        """
        path = self.path(kind, name)
        try:
            os.unlink(path)
        except FileNotFoundError:
            raise self._unknown(kind, name) from None
        except OSError as exc:
            raise LibraryError(f"cannot delete {path}: {exc.strerror or exc}") from None
        fsync_dir(path.parent)

    # -- read --

    def get(self, kind: str, name: str) -> Entry:
        """Load and verify one entry.

        Raises:
            LibraryError: bad kind or name; no such entry (the message lists close or
                available names); a corrupt, truncated, foreign, newer-version or oversized
                file (the message names the file and what was wrong).
        """
        path = self.path(kind, name)
        try:
            info, body, _ = self._load(path, kind, name)
        except FileNotFoundError:
            raise self._unknown(kind, name) from None
        except Corrupt as exc:
            raise LibraryError(f"{path}: {exc}", value=str(path)) from None
        return Entry(info, body)

    def list(self, kind: str | None = None) -> ListResult:
        """Every entry of ``kind`` (or of all kinds), fully verified.

        A corrupt or foreign file does not stop the others: it is reported in
        ``ListResult.broken`` with its path and the reason. Hidden files (temp files of
        writes in progress or killed) are ignored.

        Raises:
            LibraryError: bad kind.
        """
        good: list[EntryInfo] = []
        broken: list[BrokenEntry] = []
        for item in self._scan(kind):
            (good if isinstance(item, EntryInfo) else broken).append(item)
        return ListResult(tuple(good), tuple(broken))

    def clean_temp(self, *, older_than: float = 3600.0) -> tuple[Path, ...]:
        """Remove temp files left by killed writers.

        Args:
            older_than: only files last modified at least this long ago [s] (a live writer's
                temp file is younger than one write takes).

        Returns:
            The removed files.
        """
        removed: list[Path] = []
        cutoff = time.time() - older_than
        for kind in KINDS:
            directory = self._root / f"{kind}s"
            for path in listdir(directory):
                if TEMP_RE.fullmatch(path.name) is None:
                    continue
                with contextlib.suppress(OSError):
                    if path.lstat().st_mtime <= cutoff:
                        path.unlink()
                        removed.append(path)
            if removed:
                fsync_dir(directory)
        return tuple(removed)

    # -- archives --

    def export(
        self,
        path: str | os.PathLike[str],
        *,
        kinds: Iterable[str] | None = None,
        entries: Iterable[tuple[str, str]] | None = None,
        overwrite: bool = False,
    ) -> ExportResult:
        """Write the selected entries, verified and byte for byte, to one archive file.

        Args:
            path: the archive to write (atomically).
            kinds: export every good entry of these kinds (broken ones are skipped and
                reported in ``ExportResult.skipped``).
            entries: export exactly these ``(kind, name)`` pairs; a missing or broken one is
                an error. Give ``kinds`` or ``entries``, or neither for the whole library.
            overwrite: replace an existing archive file.

        Raises:
            LibraryError: both selectors given, a bad kind or name, a missing or broken
                selected entry, an archive over ``max_archive_bytes``, an existing file, OS
                errors.
        """
        if kinds is not None and entries is not None:
            raise LibraryError("give kinds or entries to export, not both")
        blobs: dict[tuple[str, str], tuple[EntryInfo, bytes]] = {}
        skipped: list[BrokenEntry] = []
        if entries is not None:
            for pair in entries:
                if not isinstance(pair, tuple | list) or len(pair) != 2:
                    raise LibraryError(
                        f"export entries must be (kind, name) pairs, got {pair!r}", value=pair
                    )
                kind, name = pair
                entry_path = self.path(kind, name)
                try:
                    info, _, blob = self._load(entry_path, kind, name)
                except FileNotFoundError:
                    raise self._unknown(kind, name) from None
                except Corrupt as exc:
                    raise LibraryError(
                        f"cannot export {entry_path}: {exc}", value=str(entry_path)
                    ) from None
                blobs[kind, name] = (info, blob)
        else:
            for kind in tuple(kinds) if kinds is not None else KINDS:
                for item in self._scan(kind, keep_blobs=True):
                    if isinstance(item, BrokenEntry):
                        skipped.append(item)
                    else:
                        info, blob = item
                        blobs[info.kind, info.name] = (info, blob)
        archive = encode_archive([blob for _, blob in blobs.values()],
                                 max_bytes=self._max_archive_bytes)
        out = Path(path)
        if not out.parent.is_dir():
            raise LibraryError(f"cannot export to {out}: {out.parent} is not a directory")
        atomic_write(out, archive, overwrite=overwrite)
        return ExportResult(out, tuple(info for info, _ in blobs.values()), tuple(skipped))

    def import_(
        self, path: str | os.PathLike[str], *, overwrite: bool = False
    ) -> tuple[EntryInfo, ...]:
        """Import an archive written by :meth:`export`.

        Every entry is decoded and verified (format, checksum, kind, name, body size, task
        validity), duplicates and, unless ``overwrite``, entries that already exist are
        refused — all before anything is written. Entries are then written one by one,
        atomically each, keeping their original envelope (created time, checksum).

        Returns:
            The imported entries' metadata (paths in this library).

        Raises:
            LibraryError: naming the archive (and the entry index) and what was wrong;
                nothing has been written in that case.
        """
        src = Path(path)
        try:
            data = read_regular_file(src, self._max_archive_bytes)
        except FileNotFoundError:
            raise LibraryError(f"no archive at {src}", value=str(src)) from None
        except Corrupt as exc:
            raise LibraryError(f"{src}: {exc}", value=str(src)) from None
        except OSError as exc:
            raise LibraryError(f"cannot read {src}: {exc.strerror or exc}") from None
        try:
            blobs = decode_archive(data, max_body_bytes=self._max_body_bytes)
        except Corrupt as exc:
            raise LibraryError(f"{src}: {exc}", value=str(src)) from None
        staged = stage_import(src, blobs, max_body_bytes=self._max_body_bytes, path_of=self.path)

        if not overwrite:
            clashes = [f"{info.kind} {info.name!r}" for info, _ in staged if info.path.exists()]
            if clashes:
                raise LibraryError(
                    f"{src}: {len(clashes)} entr{'y' if len(clashes) == 1 else 'ies'} already "
                    f"exist: {', '.join(clashes[:10])}{' ...' if len(clashes) > 10 else ''}; "
                    "nothing imported (pass overwrite=True to replace them)",
                    value=clashes,
                )
        for info, blob in staged:
            ensure_dir(info.path.parent)
            atomic_write(info.path, blob, overwrite=overwrite)
        return tuple(info for info, _ in staged)

    # -- internals --

    def _encode_body(self, kind: str, name: str, body: Any) -> bytes:
        if not isinstance(body, dict):
            raise LibraryError(
                f"{kind} {name!r}: body must be a dict, got {type(body).__name__}",
                value=type(body).__name__,
                allowed="dict",
            )
        if kind == "task":
            Task.from_dict(body, source=f"task {name!r}")
        try:
            encoded = msgpack.packb(body)
        except (TypeError, ValueError, OverflowError) as exc:
            raise LibraryError(
                f"{kind} {name!r}: body is not msgpack-able ({exc}); encode arrays as "
                "little-endian bytes plus shape",
                value=str(exc),
            ) from None
        if len(encoded) > self._max_body_bytes:
            raise LibraryError(
                f"{kind} {name!r}: body is {len(encoded)} bytes, more than max_body_bytes "
                f"{self._max_body_bytes}",
                value=len(encoded),
                allowed=self._max_body_bytes,
            )
        try:  # what cannot be read back must not be stored (e.g. integer map keys)
            msgpack.unpackb(encoded, raw=False)
        except (ValueError, TypeError, RecursionError) as exc:
            raise LibraryError(
                f"{kind} {name!r}: body does not read back from msgpack ({exc}); map keys "
                "must be strings",
                value=str(exc),
            ) from None
        return encoded

    def _load(self, path: Path, kind: str, name: str) -> tuple[EntryInfo, dict[str, Any], bytes]:
        """Read and verify one file. Raises FileNotFoundError or Corrupt."""
        try:
            data = read_regular_file(path, self._max_body_bytes + ENVELOPE_SLACK)
        except (FileNotFoundError, Corrupt):
            raise
        except OSError as exc:
            raise Corrupt(f"cannot read: {exc.strerror or exc}") from None
        meta, body = decode_entry(data, max_body_bytes=self._max_body_bytes)
        if meta["kind"] != kind or meta["name"] != name:
            raise Corrupt(
                f"envelope holds {meta['kind']} {meta['name']!r} but the file is for "
                f"{kind} {name!r} (renamed or copied by hand?)"
            )
        return entry_info(meta, path), body, data

    def _scan(
        self, kind: str | None, *, keep_blobs: bool = False
    ) -> Iterator[EntryInfo | BrokenEntry | tuple[EntryInfo, bytes]]:
        kinds = KINDS if kind is None else (_check_kind(kind),)
        for k in kinds:
            for path in sorted(listdir(self._root / f"{k}s")):
                if path.name.startswith("."):
                    continue  # temp files and other hidden files
                if not path.name.endswith(SUFFIX):
                    yield BrokenEntry(
                        path, k, None, f"unexpected file (entries are <name>{SUFFIX})"
                    )
                    continue
                stem = path.name[: -len(SUFFIX)]
                try:
                    validate_name(stem)
                except LibraryError as exc:
                    yield BrokenEntry(path, k, None, f"file name is not an entry name: {exc}")
                    continue
                try:
                    info, _, blob = self._load(path, k, stem)
                except FileNotFoundError:
                    continue  # deleted while listing
                except Corrupt as exc:
                    _log.debug("broken library file %s: %s", path, exc)
                    yield BrokenEntry(path, k, stem, str(exc))
                    continue
                yield (info, blob) if keep_blobs else info

    def _unknown(self, kind: str, name: str) -> LibraryError:
        names = sorted(
            p.name[: -len(SUFFIX)]
            for p in listdir(self._root / f"{kind}s")
            if p.name.endswith(SUFFIX) and not p.name.startswith(".")
        )
        close = difflib.get_close_matches(name, names, n=5, cutoff=0.6)
        if close:
            hint = f"did you mean {', '.join(map(repr, close))}?"
            allowed: tuple[str, ...] = tuple(close)
        elif names:
            shown = ", ".join(map(repr, names[:20]))
            hint = f"available: {shown}{f' and {len(names) - 20} more' if len(names) > 20 else ''}"
            allowed = tuple(names)
        else:
            hint = f"the library has no {kind} entries"
            allowed = ()
        return LibraryError(
            f"no {kind} named {name!r} in {self._root}; {hint}", value=name, allowed=allowed
        )


def _check_kind(kind: Any) -> str:
    if not isinstance(kind, str) or kind not in KINDS:
        raise LibraryError(
            f"unknown library kind {kind!r}; known: {', '.join(map(repr, KINDS))}",
            value=kind,
            allowed=KINDS,
        )
    return kind


def _check_text(value: Any, field: str, limit: int) -> None:
    if value is None:
        return
    if not isinstance(value, str):
        raise LibraryError(
            f"{field} must be a string or None, got {type(value).__name__}", value=value
        )
    if len(value) > limit:
        raise LibraryError(
            f"{field} must be at most {limit} characters, got {len(value)}",
            value=len(value),
            allowed=limit,
        )
