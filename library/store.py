"""The on-disk library: primitives, demonstrations and tasks, one checksummed file per entry.

Layout under a configurable root::

    <root>/primitives/<name>.msgpack
    <root>/demos/<name>.msgpack
    <root>/tasks/<name>.msgpack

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

Writes are atomic: the envelope goes to a hidden temp file ``.<name>.msgpack.<hex>.tmp`` in the
same folder, which is written, fsynced, then renamed over the entry (or hard-linked into place
when ``overwrite=False``, so two writers cannot both create it), and the folder is fsynced.
A reader therefore sees the old or the new version, never a torn one. Temp files left by a
killed writer start with ``.`` and are never taken for entries; :meth:`Library.clean_temp`
removes stale ones.

An export archive is one msgpack map (``magic`` ``"cdmp-library-archive"``, ``version``,
``created``, ``checksum``, ``entries``: a list of envelope files, byte for byte), written
atomically too; importing validates every entry before writing any.
"""

from __future__ import annotations

import contextlib
import difflib
import errno
import hashlib
import logging
import os
import re
import secrets
import stat
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NamedTuple

import msgpack

from cdmp.errors import LibraryError

from .names import validate_name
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

ENTRY_MAGIC = "cdmp-library-entry"
ARCHIVE_MAGIC = "cdmp-library-archive"
ENVELOPE_VERSION = 1
ARCHIVE_VERSION = 1
KINDS = ("primitive", "demo", "task")
SUFFIX = ".msgpack"

DEFAULT_MAX_BODY_BYTES = 64 << 20
DEFAULT_MAX_ARCHIVE_BYTES = 1 << 30
MAX_LABEL_CHARS = 256
MAX_DESCRIPTION_CHARS = 16384
_ENVELOPE_SLACK = 1 << 20  # room for the envelope fields around the body [bytes]
_MAX_OUTER_ITEMS = 1_000_000  # container limit when decoding a whole file (entries in archives)
_ENVELOPE_KEYS = frozenset(
    ("magic", "version", "kind", "name", "created", "label", "description", "checksum", "body")
)
_ARCHIVE_KEYS = frozenset(("magic", "version", "created", "checksum", "entries"))
_TEMP_RE = re.compile(r"\..+\.[0-9a-f]{12}\.tmp")
_CHECKSUM_RE = re.compile(r"sha256:[0-9a-f]{64}")
_O_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
_O_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_O_NONBLOCK = getattr(os, "O_NONBLOCK", 0)
_NO_LINK_ERRNOS = frozenset(
    getattr(errno, n) for n in ("EPERM", "EOPNOTSUPP", "ENOTSUP", "ENOSYS") if hasattr(errno, n)
)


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


# --- envelope encoding -------------------------------------------------------------------------


class _Corrupt(Exception):
    """Internal: a file's bytes are not a valid entry; the argument says why."""


def _utc_now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def _entry_digest(
    kind: str, name: str, created: str, label: str | None, description: str | None, body: bytes
) -> str:
    head = msgpack.packb([ENTRY_MAGIC, ENVELOPE_VERSION, kind, name, created, label, description])
    h = hashlib.sha256(head)
    h.update(body)
    return "sha256:" + h.hexdigest()


def _archive_digest(created: str, blobs: list[bytes]) -> str:
    h = hashlib.sha256(msgpack.packb([ARCHIVE_MAGIC, ARCHIVE_VERSION, created, len(blobs)]))
    for blob in blobs:
        h.update(len(blob).to_bytes(8, "little"))
        h.update(blob)
    return "sha256:" + h.hexdigest()


def _unpack_outer(data: bytes, *, max_bin: int) -> Any:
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
        raise _Corrupt(f"trailing bytes after the msgpack data ({len(exc.extra)} extra)") from None
    except ValueError as exc:
        if "incomplete input" in str(exc):
            raise _Corrupt(
                f"truncated: the file ends inside the data ({len(data)} bytes)"
            ) from None
        if " exceeds max_" in str(exc):
            raise _Corrupt(
                f"not a library file (msgpack beyond the library's limits: {exc})"
            ) from None
        raise _Corrupt(f"not valid msgpack ({exc})") from None
    except (TypeError, RecursionError) as exc:
        raise _Corrupt(f"not valid msgpack ({exc})") from None


def _check_version(obj: dict[str, Any], what: str, supported: int) -> int:
    version = obj.get("version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise _Corrupt(f"{what} version field missing or not an integer: {version!r}")
    if version > supported:
        raise _Corrupt(
            f"written by a newer library format ({what} version {version}; this build reads "
            f"up to {supported}); upgrade compliant-dmp to read it"
        )
    if version < 1:
        raise _Corrupt(f"unknown {what} version {version}")
    return version


def _opt_str(obj: dict[str, Any], key: str) -> str | None:
    value = obj[key]
    if value is not None and not isinstance(value, str):
        raise _Corrupt(f"envelope field {key!r} must be a string or nil, got {value!r}")
    return value


def _decode_entry(data: bytes, *, max_body_bytes: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """Decode and verify one envelope; return (metadata, body). Raises _Corrupt."""
    obj = _unpack_outer(data, max_bin=max_body_bytes + _ENVELOPE_SLACK)
    if not isinstance(obj, dict) or obj.get("magic") != ENTRY_MAGIC:
        if isinstance(obj, dict) and obj.get("magic") == ARCHIVE_MAGIC:
            raise _Corrupt("is a library export archive, not an entry (use import)")
        raise _Corrupt(
            f"foreign file: valid msgpack ({type(obj).__name__}) but not a compliant-dmp "
            f"library entry (no magic {ENTRY_MAGIC!r})"
        )
    version = _check_version(obj, "envelope", ENVELOPE_VERSION)
    keys = set(obj)
    if keys != _ENVELOPE_KEYS:
        missing, extra = sorted(_ENVELOPE_KEYS - keys), sorted(map(str, keys - _ENVELOPE_KEYS))
        raise _Corrupt(f"envelope fields wrong (missing {missing}, unexpected {extra})")
    for key in ("kind", "name", "created", "checksum"):
        if not isinstance(obj[key], str):
            raise _Corrupt(f"envelope field {key!r} must be a string, got {obj[key]!r}")
    label, description = _opt_str(obj, "label"), _opt_str(obj, "description")
    body = obj["body"]
    if not isinstance(body, bytes):
        raise _Corrupt(f"envelope body must be msgpack bin, got {type(body).__name__}")
    if len(body) > max_body_bytes:
        raise _Corrupt(f"body is {len(body)} bytes, more than the limit {max_body_bytes}")
    stored = obj["checksum"]
    if _CHECKSUM_RE.fullmatch(stored) is None:
        raise _Corrupt(f"checksum field is not 'sha256:<64 hex>': {stored[:80]!r}")
    computed = _entry_digest(obj["kind"], obj["name"], obj["created"], label, description, body)
    if computed != stored:
        raise _Corrupt(
            f"checksum mismatch (stored {stored[:19]}..., computed {computed[:19]}...): "
            "the file is corrupt or was modified"
        )
    try:
        decoded = msgpack.unpackb(body, raw=False)
    except (ValueError, TypeError, RecursionError) as exc:
        raise _Corrupt(f"body is not valid msgpack ({exc})") from None
    if not isinstance(decoded, dict):
        raise _Corrupt(f"body must be a map, got {type(decoded).__name__}")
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


# --- file system helpers -----------------------------------------------------------------------


def _read_regular_file(path: Path, limit: int) -> bytes:
    """Read a regular file of at most ``limit`` bytes, refusing symlinks, FIFOs and devices.

    Raises FileNotFoundError, _Corrupt or OSError.
    """
    try:
        fd = os.open(path, os.O_RDONLY | _O_CLOEXEC | _O_NOFOLLOW | _O_NONBLOCK)
    except OSError as exc:
        if _O_NOFOLLOW and os.path.islink(path):
            raise _Corrupt("is a symbolic link (refused)") from None
        if isinstance(exc, IsADirectoryError):
            raise _Corrupt("is a directory, not an entry file") from None
        raise
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise _Corrupt("is not a regular file")
        if st.st_size > limit:
            raise _Corrupt(f"file is {st.st_size} bytes, more than the limit {limit}")
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(limit + 1)
        if len(data) > limit:
            raise _Corrupt(f"file is more than the limit {limit} bytes")
        return data
    finally:
        os.close(fd)


def _fsync_dir(directory: Path) -> None:
    """Make a rename or unlink in ``directory`` durable (no-op where that is unsupported)."""
    try:
        fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0) | _O_CLOEXEC)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems refuse fsync on directories
        pass
    finally:
        os.close(fd)


def _ensure_dir(directory: Path) -> None:
    """Create ``directory`` and missing parents, fsyncing each new one's parent."""
    if directory.is_dir():
        return
    _ensure_dir(directory.parent)
    try:
        directory.mkdir()
    except FileExistsError:
        if not directory.is_dir():
            raise LibraryError(
                f"{directory} exists and is not a directory", value=str(directory)
            ) from None
        return
    except OSError as exc:
        raise LibraryError(
            f"cannot create {directory}: {exc.strerror or exc}", value=str(directory)
        ) from None
    _fsync_dir(directory.parent)


def _atomic_write(dest: Path, data: bytes, *, overwrite: bool) -> None:
    """Write ``data`` to ``dest`` so that readers see the old file or the new one, never a mix.

    temp file in the same folder -> write -> fsync -> rename over (or link if not
    ``overwrite``) -> fsync the folder. On any failure the temp file is removed.

    Raises:
        LibraryError: ``dest`` exists and not ``overwrite``, or an OS error.
    """
    directory = dest.parent
    tmp = directory / f".{dest.name}.{secrets.token_hex(6)}.tmp"
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _O_CLOEXEC | _O_NOFOLLOW, 0o644)
    except OSError as exc:
        raise LibraryError(f"cannot write in {directory}: {exc.strerror or exc}") from None
    try:
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view) :]
            os.fsync(fd)
        finally:
            os.close(fd)
        if overwrite:
            os.replace(tmp, dest)
        else:
            _place_new(tmp, dest)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise LibraryError(f"cannot write {dest}: {exc.strerror or exc}") from None
        raise
    _fsync_dir(directory)


def _place_new(tmp: Path, dest: Path) -> None:
    """Move ``tmp`` to ``dest`` only if ``dest`` does not exist (atomic where hard links work)."""
    try:
        os.link(tmp, dest, follow_symlinks=False)
    except FileExistsError:
        raise LibraryError(
            f"{dest} already exists (pass overwrite=True to replace it)", value=str(dest)
        ) from None
    except OSError as exc:
        if exc.errno not in _NO_LINK_ERRNOS:
            raise
        # A file system without hard links: check, then rename (not race free).
        if os.path.lexists(dest):
            raise LibraryError(
                f"{dest} already exists (pass overwrite=True to replace it)", value=str(dest)
            ) from None
        os.replace(tmp, dest)
        return
    with contextlib.suppress(OSError):  # a leftover is a hidden temp file, cleaned later
        os.unlink(tmp)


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
        created = _utc_now_iso()
        checksum = _entry_digest(kind, name, created, label, description, body_bytes)
        envelope = {
            "magic": ENTRY_MAGIC,
            "version": ENVELOPE_VERSION,
            "kind": kind,
            "name": name,
            "created": created,
            "label": label,
            "description": description,
            "checksum": checksum,
            "body": body_bytes,
        }
        _ensure_dir(path.parent)
        _atomic_write(path, msgpack.packb(envelope), overwrite=overwrite)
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
        _fsync_dir(path.parent)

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
        except _Corrupt as exc:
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
            for path in _listdir(directory):
                if _TEMP_RE.fullmatch(path.name) is None:
                    continue
                with contextlib.suppress(OSError):
                    if path.lstat().st_mtime <= cutoff:
                        path.unlink()
                        removed.append(path)
            if removed:
                _fsync_dir(directory)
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
                except _Corrupt as exc:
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
        created = _utc_now_iso()
        raw = [blob for _, blob in blobs.values()]
        archive = msgpack.packb(
            {
                "magic": ARCHIVE_MAGIC,
                "version": ARCHIVE_VERSION,
                "created": created,
                "checksum": _archive_digest(created, raw),
                "entries": raw,
            }
        )
        if len(archive) > self._max_archive_bytes:
            raise LibraryError(
                f"archive would be {len(archive)} bytes, more than max_archive_bytes "
                f"{self._max_archive_bytes}",
                value=len(archive),
                allowed=self._max_archive_bytes,
            )
        out = Path(path)
        if not out.parent.is_dir():
            raise LibraryError(f"cannot export to {out}: {out.parent} is not a directory")
        _atomic_write(out, archive, overwrite=overwrite)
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
            data = _read_regular_file(src, self._max_archive_bytes)
        except FileNotFoundError:
            raise LibraryError(f"no archive at {src}", value=str(src)) from None
        except _Corrupt as exc:
            raise LibraryError(f"{src}: {exc}", value=str(src)) from None
        except OSError as exc:
            raise LibraryError(f"cannot read {src}: {exc.strerror or exc}") from None
        try:
            blobs = self._decode_archive(data)
        except _Corrupt as exc:
            raise LibraryError(f"{src}: {exc}", value=str(src)) from None

        staged: list[tuple[EntryInfo, bytes]] = []
        seen: set[tuple[str, str]] = set()
        for i, blob in enumerate(blobs):
            try:
                meta, body = _decode_entry(blob, max_body_bytes=self._max_body_bytes)
                kind, name = meta["kind"], meta["name"]
                if kind not in KINDS:
                    raise _Corrupt(f"unknown kind {kind!r} (known: {', '.join(KINDS)})")
                try:
                    validate_name(name, what=f"{kind} name")
                    if kind == "task":
                        Task.from_dict(body, source=f"task {name!r}")
                except LibraryError as exc:
                    raise _Corrupt(exc.message) from None
                if (kind, name) in seen:
                    raise _Corrupt(f"duplicate {kind} {name!r} in the archive")
            except _Corrupt as exc:
                raise LibraryError(f"{src}: entry {i}: {exc}; nothing imported", value=i) from None
            seen.add((kind, name))
            staged.append((_info(meta, self.path(kind, name)), blob))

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
            _ensure_dir(info.path.parent)
            _atomic_write(info.path, blob, overwrite=overwrite)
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
        """Read and verify one file. Raises FileNotFoundError or _Corrupt."""
        try:
            data = _read_regular_file(path, self._max_body_bytes + _ENVELOPE_SLACK)
        except (FileNotFoundError, _Corrupt):
            raise
        except OSError as exc:
            raise _Corrupt(f"cannot read: {exc.strerror or exc}") from None
        meta, body = _decode_entry(data, max_body_bytes=self._max_body_bytes)
        if meta["kind"] != kind or meta["name"] != name:
            raise _Corrupt(
                f"envelope holds {meta['kind']} {meta['name']!r} but the file is for "
                f"{kind} {name!r} (renamed or copied by hand?)"
            )
        return _info(meta, path), body, data

    def _scan(
        self, kind: str | None, *, keep_blobs: bool = False
    ) -> Iterator[EntryInfo | BrokenEntry | tuple[EntryInfo, bytes]]:
        kinds = KINDS if kind is None else (_check_kind(kind),)
        for k in kinds:
            for path in sorted(_listdir(self._root / f"{k}s")):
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
                except _Corrupt as exc:
                    _log.debug("broken library file %s: %s", path, exc)
                    yield BrokenEntry(path, k, stem, str(exc))
                    continue
                yield (info, blob) if keep_blobs else info

    def _unknown(self, kind: str, name: str) -> LibraryError:
        names = sorted(
            p.name[: -len(SUFFIX)]
            for p in _listdir(self._root / f"{kind}s")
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

    def _decode_archive(self, data: bytes) -> list[bytes]:
        obj = _unpack_outer(data, max_bin=self._max_body_bytes + _ENVELOPE_SLACK)
        if not isinstance(obj, dict) or obj.get("magic") != ARCHIVE_MAGIC:
            if isinstance(obj, dict) and obj.get("magic") == ENTRY_MAGIC:
                raise _Corrupt("is a single library entry, not an export archive")
            raise _Corrupt(f"not a compliant-dmp library archive (no magic {ARCHIVE_MAGIC!r})")
        _check_version(obj, "archive", ARCHIVE_VERSION)
        if set(obj) != _ARCHIVE_KEYS:
            raise _Corrupt(f"archive fields wrong: {sorted(map(str, obj))}")
        created, entries, stored = obj["created"], obj["entries"], obj["checksum"]
        if not isinstance(created, str) or not isinstance(stored, str):
            raise _Corrupt("archive 'created' and 'checksum' must be strings")
        if not isinstance(entries, list) or not all(isinstance(b, bytes) for b in entries):
            raise _Corrupt("archive 'entries' must be a list of bin")
        if _archive_digest(created, entries) != stored:
            raise _Corrupt("archive checksum mismatch: the archive is corrupt or was modified")
        return entries


def _info(meta: dict[str, Any], path: Path) -> EntryInfo:
    return EntryInfo(path=path, **meta)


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


def _listdir(directory: Path) -> list[Path]:
    try:
        with os.scandir(directory) as it:
            return [Path(e.path) for e in it]
    except (FileNotFoundError, NotADirectoryError):
        return []
    except OSError as exc:
        raise LibraryError(f"cannot list {directory}: {exc.strerror or exc}") from None
