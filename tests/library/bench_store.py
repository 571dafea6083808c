"""Save/load timings of the library (prints, asserts nothing).

    PYTHONPATH=tests/_lib .venv/bin/python tests/library/bench_store.py [ROOT]

ROOT defaults to a temporary folder; pass one on the file system the library will live on.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from typing import Any

import msgpack
from library_helpers import demo_body, primitive_body

from library.store import Library


def _bench(lib: Library, kind: str, name: str, body: dict[str, Any], n: int) -> None:
    size = len(msgpack.packb(body))
    put, get = [], []
    for _ in range(n):
        t0 = time.perf_counter()
        lib.put(kind, name, body)
        t1 = time.perf_counter()
        lib.get(kind, name)
        put.append(t1 - t0)
        get.append(time.perf_counter() - t1)
    print(
        f"{kind:9s} {name:24s} body {size / 1e6:7.3f} MB  "
        f"put median {statistics.median(put) * 1e3:7.2f} ms (max {max(put) * 1e3:7.2f})  "
        f"get median {statistics.median(get) * 1e3:7.2f} ms"
    )


def main(root: str) -> None:
    lib = Library(root)
    _bench(lib, "primitive", "14dof-100-basis", primitive_body(100), 50)
    _bench(lib, "primitive", "14dof-500-basis", primitive_body(500), 50)
    _bench(lib, "demo", "10s-1kHz-14dof", demo_body(10_000), 20)
    _bench(lib, "demo", "60s-1kHz-14dof", demo_body(60_000), 10)
    _bench(lib, "demo", "blob-60MiB", {"blob": b"x" * (60 << 20)}, 3)
    lib.delete("demo", "blob-60MiB")
    for i in range(100):
        lib.put("primitive", f"p{i}", primitive_body(100, seed=i))
    t0 = time.perf_counter()
    n = len(lib.list().entries)
    print(f"list() of {n} entries, all verified: {(time.perf_counter() - t0) * 1e3:.1f} ms")


if __name__ == "__main__":
    if len(sys.argv) > 1:
        main(sys.argv[1])
    else:
        with tempfile.TemporaryDirectory() as tmp:
            main(tmp)
