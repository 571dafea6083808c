"""Child process of the crash test: saves entries back to back until it is killed.

    PYTHONPATH=tests/_lib python -m library_save_loop ROOT FIRST_VERSION BODY_BYTES NAME...
        [--naive]

Before each save it writes ``start <name> <version>`` to stdout, after it ``done <name>
<version>`` (unbuffered ``os.write``, one line per call, so a kill never leaves half a line).
Each body is self-checking: ``blob`` is ``version`` repeated, so a mix of two versions shows.
``--naive`` replaces the atomic write with an in-place truncate-write-fsync (the control
experiment: the test must then find torn entries).
"""

from __future__ import annotations

import itertools
import os
import sys
from pathlib import Path

from library import store
from library.store import Library


def body_for(version: int, size: int) -> dict[str, object]:
    return {"version": version, "blob": version.to_bytes(8, "little") * (size // 8)}


def _naive_write(dest: Path, data: bytes, *, overwrite: bool) -> None:
    """Careful but not atomic: truncate, write, fsync, in place."""
    with open(dest, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def main(argv: list[str]) -> None:
    naive = "--naive" in argv
    root, first, size, *names = (a for a in argv if a != "--naive")
    if naive:
        store.atomic_write = _naive_write  # what Library.put writes with
    lib = Library(root)
    size = int(size)
    os.write(1, b"ready\n")
    for version, name in zip(itertools.count(int(first)), itertools.cycle(names)):
        body = body_for(version, size)
        os.write(1, f"start {name} {version}\n".encode())
        lib.put("demo", name, body)
        os.write(1, f"done {name} {version}\n".encode())


if __name__ == "__main__":
    main(sys.argv[1:])
