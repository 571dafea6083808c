"""POSIX file operations of the library: atomic writes, careful reads, durable folders.

Writes are atomic: the envelope goes to a hidden temp file ``.<name>.msgpack.<hex>.tmp`` in the
same folder, which is written, fsynced, then renamed over the entry (or hard-linked into place
when ``overwrite=False``, so two writers cannot both create it), and the folder is fsynced.
A reader therefore sees the old or the new version, never a torn one. Temp files left by a
killed writer start with ``.`` and are never taken for entries; :meth:`Library.clean_temp`
removes stale ones.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import secrets
import stat
from pathlib import Path

from cdmp.errors import LibraryError

from .envelope import Corrupt

__all__ = ["TEMP_RE", "atomic_write", "ensure_dir", "fsync_dir", "listdir", "read_regular_file"]

TEMP_RE = re.compile(r"\..+\.[0-9a-f]{12}\.tmp")
"""The name of a write's temp file, ``.<name>.msgpack.<12 hex>.tmp``."""
_O_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
_O_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_O_NONBLOCK = getattr(os, "O_NONBLOCK", 0)
_NO_LINK_ERRNOS = frozenset(
    getattr(errno, n) for n in ("EPERM", "EOPNOTSUPP", "ENOTSUP", "ENOSYS") if hasattr(errno, n)
)


def read_regular_file(path: Path, limit: int) -> bytes:
    """Read a regular file of at most ``limit`` bytes, refusing symlinks, FIFOs and devices.

    Raises FileNotFoundError, Corrupt or OSError.
    """
    try:
        fd = os.open(path, os.O_RDONLY | _O_CLOEXEC | _O_NOFOLLOW | _O_NONBLOCK)
    except OSError as exc:
        if _O_NOFOLLOW and os.path.islink(path):
            raise Corrupt("is a symbolic link (refused)") from None
        if isinstance(exc, IsADirectoryError):
            raise Corrupt("is a directory, not an entry file") from None
        raise
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise Corrupt("is not a regular file")
        if st.st_size > limit:
            raise Corrupt(f"file is {st.st_size} bytes, more than the limit {limit}")
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(limit + 1)
        if len(data) > limit:
            raise Corrupt(f"file is more than the limit {limit} bytes")
        return data
    finally:
        os.close(fd)


def fsync_dir(directory: Path) -> None:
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


def ensure_dir(directory: Path) -> None:
    """Create ``directory`` and missing parents, fsyncing each new one's parent."""
    if directory.is_dir():
        return
    ensure_dir(directory.parent)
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
    fsync_dir(directory.parent)


def atomic_write(dest: Path, data: bytes, *, overwrite: bool) -> None:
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
            place_new(tmp, dest)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise LibraryError(f"cannot write {dest}: {exc.strerror or exc}") from None
        raise
    fsync_dir(directory)


def place_new(tmp: Path, dest: Path) -> None:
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


def listdir(directory: Path) -> list[Path]:
    """The entries of a folder (none if it does not exist).

    Raises:
        LibraryError: the folder cannot be listed.
    """
    try:
        with os.scandir(directory) as it:
            return [Path(e.path) for e in it]
    except (FileNotFoundError, NotADirectoryError):
        return []
    except OSError as exc:
        raise LibraryError(f"cannot list {directory}: {exc.strerror or exc}") from None
